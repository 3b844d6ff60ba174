"""Per-epoch pictures of the fine-tunes' validation frame 0, as files and TensorBoard images.

Each callback keeps frame 0 of the first validation batch from what the task's ``validation_step``
returns, and at the end of the epoch (every ``every_n_epochs`` epochs and the last, rank 0, not the
sanity check; 0 = never) draws it with :mod:`unipad.plotting`:

- :class:`DetectionPicture`: ``<run>/detection/bev_epochEEE_stepSSSSSS.png`` and TensorBoard ``detection/bev``;
  the task's step returns ``{"detections": [Detections], "boxes": [[M, 9]], "labels": [[M]]}`` (LiDAR frame).
- :class:`SegmentationPicture`: ``<run>/segmentation/seg_epochEEE_stepSSSSSS.png`` and TensorBoard
  ``segmentation/bev``; the task's step returns ``{"pred": [P] class index}`` (lidarseg label - 1).

``<run>`` is the trainer's ``default_root_dir`` (eval.py: its ``out`` folder). The tasks bring these callbacks
themselves (``task.pictures``, Lightning's ``configure_callbacks``), so train.py and eval.py both draw them.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.pytorch.loggers import TensorBoardLogger

from unipad.plotting.detection import bev_plot
from unipad.plotting.segmentation import segmentation_picture


def picture_due(trainer: L.Trainer, every_n_epochs: int) -> bool:
    """Whether a per-epoch picture is due now: rank 0, not the sanity check, every ``every_n_epochs`` epochs
    and at the last epoch (0 = never)."""
    if trainer.sanity_checking or not trainer.is_global_zero or every_n_epochs <= 0:
        return False
    last = trainer.max_epochs is not None and trainer.current_epoch >= trainer.max_epochs - 1
    return last or trainer.current_epoch % every_n_epochs == 0


def log_image(trainer: L.Trainer, tag: str, image: np.ndarray) -> None:
    """``image`` [H, W, 3] uint8 RGB to every TensorBoard logger of the trainer at the current step."""
    for lg in trainer.loggers:
        if isinstance(lg, TensorBoardLogger):
            lg.experiment.add_image(tag, image, trainer.global_step, dataformats="HWC")


def _np(x: Any) -> np.ndarray:
    return x.detach().cpu().numpy() if torch.is_tensor(x) else np.asarray(x)


def _tag(trainer: L.Trainer) -> str:
    return f"epoch{trainer.current_epoch:03d}_step{trainer.global_step:06d}"


class _FramePicture(L.Callback):
    """Keeps frame 0 of the first validation batch (:meth:`keep`) and draws it when due (:meth:`draw`)."""

    def __init__(self, every_n_epochs: int = 1):
        if isinstance(every_n_epochs, bool) or int(every_n_epochs) < 0:
            raise ValueError(f"every_n_epochs={every_n_epochs}: expected a period in epochs >= 0 (0 = never)")
        self.every_n_epochs = int(every_n_epochs)
        self._frame: dict[str, np.ndarray] | None = None
        self.written: list[Path] = []

    def keep(self, pl_module, outputs: dict, batch) -> dict[str, np.ndarray] | None:
        raise NotImplementedError

    def draw(self, trainer: L.Trainer, pl_module, frame: dict[str, np.ndarray]) -> np.ndarray:
        raise NotImplementedError

    def on_validation_epoch_start(self, trainer, pl_module) -> None:
        self._frame = None

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        if self._frame is None and isinstance(outputs, dict) and self.every_n_epochs > 0 and trainer.is_global_zero:
            self._frame = self.keep(pl_module, outputs, batch)

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if self._frame is None or not picture_due(trainer, self.every_n_epochs):
            return
        self.draw(trainer, pl_module, self._frame)


class DetectionPicture(_FramePicture):
    """BEV picture of validation frame 0: points, ground truth, predictions at ``score_threshold`` or above.

    Args:
        every_n_epochs: period in epochs (0 = never); the last epoch always draws.
        score_threshold: predictions below it are not drawn (the title says how many are shown).
    """

    def __init__(self, every_n_epochs: int = 1, score_threshold: float = 0.3):
        super().__init__(every_n_epochs)
        self.score_threshold = float(score_threshold)

    def keep(self, pl_module, outputs: dict, batch) -> dict[str, np.ndarray] | None:
        dets = outputs.get("detections")
        if not dets:
            return None
        d = dets[0]
        return {"points": _np(batch.points[batch.points_batch == 0, :3]), "gt_boxes": _np(outputs["boxes"][0]),
                "gt_labels": _np(outputs["labels"][0]), "boxes": _np(d.boxes), "scores": _np(d.scores),
                "labels": _np(d.labels)}

    def draw(self, trainer, pl_module, frame) -> np.ndarray:
        r = pl_module.grid.pc_range
        path = Path(trainer.default_root_dir) / "detection" / f"bev_{_tag(trainer)}.png"
        img = bev_plot(path, frame["points"], frame["gt_boxes"], frame["gt_labels"], frame["boxes"], frame["scores"],
                       frame["labels"], (r[0], r[1], r[3], r[4]), self.score_threshold,
                       title=f"validation frame 0, epoch {trainer.current_epoch}")
        self.written.append(path)
        log_image(trainer, "detection/bev", img)
        return img


class SegmentationPicture(_FramePicture):
    """BEV picture of validation frame 0: prediction | ground truth | errors (the task's ``input_grid`` range).

    Args:
        every_n_epochs: period in epochs (0 = never); the last epoch always draws.
    """

    def keep(self, pl_module, outputs: dict, batch) -> dict[str, np.ndarray] | None:
        if "pred" not in outputs or batch.point_labels is None:
            return None
        first = batch.points_batch == 0
        return {"points": _np(batch.points[first, :3]), "pred": _np(outputs["pred"][first] + 1),
                "gt": _np(batch.point_labels[first].long())}

    def draw(self, trainer, pl_module, frame) -> np.ndarray:
        r = pl_module.input_grid.pc_range
        path = Path(trainer.default_root_dir) / "segmentation" / f"seg_{_tag(trainer)}.png"
        img = segmentation_picture(path, frame["points"], frame["pred"], frame["gt"], (r[0], r[1], r[3], r[4]),
                                   title=f"validation frame 0, epoch {trainer.current_epoch}")
        self.written.append(path)
        log_image(trainer, "segmentation/bev", img)
        return img


__all__ = ["DetectionPicture", "SegmentationPicture", "log_image", "picture_due"]
