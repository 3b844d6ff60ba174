"""Validation scoring of LiDAR segmentation: the confusion-matrix metrics, and the devkit's ``LidarSegEval``.

Every epoch a K x K confusion matrix (rows = ground truth, K = 16 lidarseg classes 1..16, label 0 ignored)
gives ``val/miou``, ``val/acc``, ``val/fwiou`` and ``val/iou_<class>`` (NaN for a class absent from both ground
truth and predictions).

Devkit (nuScenes-format data, :func:`unipad.eval.evaluator.devkit_data` with a split name whose scenes the data
set has all, and batches whose meta carry ``lidar_token`` / ``sample_token``): the predictions of each frame's
keyframe points are written in the devkit's results layout under ``results_dir`` and, once every sample of the
split has one, scored by ``LidarSegEval``: ``val/miou_devkit`` (the official number), ``val/fwiou_devkit``.
Not during the sanity check.
"""
from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path
from typing import Any

import torch

from unipad.data.classes import LIDARSEG_CLASSES, NUM_LIDARSEG_CLASSES
from unipad.data.points import keyframe_mask
from unipad.errors import reason
from unipad.eval.evaluator import devkit_data, trainer_datamodule
from unipad.eval.lidarseg import (
    LidarsegResultsWriter,
    eval_samples,
    lidar_token_of,
    load_nuscenes,
    missing_split_scenes,
    run_lidarseg_eval,
)
from unipad.metrics.segmentation import confusion_matrix, segmentation_metrics

log = logging.getLogger("unipad")

IGNORE = -1  # target index of unlabelled points (lidarseg label 0)


class SegmentationEvaluator:
    """Scores a ``SegmentationTask``'s validation epoch (module docstring).

    Args:
        results_dir: folder for devkit-format predictions (None = ``<trainer root>/lidarseg_results``).
        devkit_eval: score nuScenes-format validation data with the devkit each validation epoch.
        num_classes: K evaluated classes (16: lidarseg labels 1..16).

    ``update(task, batch, pred, target)``: ``pred`` / ``target`` [P] class index (lidarseg label - 1; target
    ``IGNORE`` = -1 for label 0) of every point of ``batch``.
    """

    def __init__(self, results_dir: str | None = None, devkit_eval: bool = True,
                 num_classes: int = NUM_LIDARSEG_CLASSES):
        if int(num_classes) != NUM_LIDARSEG_CLASSES:
            raise ValueError(f"task.evaluator.num_classes={num_classes}: expected {NUM_LIDARSEG_CLASSES} (lidarseg labels 1..16)")
        self.results_dir = results_dir
        self.devkit_eval = bool(devkit_eval)
        self.num_classes = int(num_classes)
        self.class_names = tuple(LIDARSEG_CLASSES[1:])
        self._cm = torch.zeros(self.num_classes, self.num_classes, dtype=torch.long)
        self._nusc = None  # devkit NuScenes object, loaded once when the data is nuScenes-format
        self._devkit: dict[str, Any] | None = None

    def reset(self, task: Any) -> None:
        self._cm = torch.zeros(self.num_classes, self.num_classes, dtype=torch.long, device=task.device)
        self._devkit = self.devkit_context(task)

    def update(self, task: Any, batch, pred: torch.Tensor, target: torch.Tensor) -> None:
        self._cm += confusion_matrix(pred, target, self.num_classes, ignore_index=IGNORE)
        if self._devkit is not None:
            self.write_predictions(batch, pred + 1)

    def compute(self, task: Any) -> dict[str, torch.Tensor]:
        cm = self._cm
        if task.trainer.world_size > 1:
            cm = task.all_gather(cm).sum(0)
        metrics = {f"val/{k}": v for k, v in segmentation_metrics(cm, self.class_names).items()}
        if self._devkit is not None:
            metrics.update(self.devkit_metrics(task))
        return metrics

    # ----- devkit ---------------------------------------------------------------------------------
    def devkit_context(self, task: Any) -> dict[str, Any] | None:
        """Where to write devkit predictions this epoch, or None when the data is not nuScenes-format."""
        trainer = task.trainer
        if not self.devkit_eval or trainer.sanity_checking:
            return None
        data = devkit_data(trainer_datamodule(task))
        if data is None or data.val_split is None:
            return None
        root, version, split = data.root, data.version, data.val_split
        if not isinstance(split, str):
            log.warning("devkit lidarseg eval skipped: data.val_split is a scene list, LidarSegEval needs a devkit split")
            return None
        if self._nusc is None:
            self._nusc = load_nuscenes(root, version)
        try:
            missing = missing_split_scenes(self._nusc, split)
        except ValueError as e:
            log.warning("devkit lidarseg eval skipped: %s", e)
            return None
        if missing:
            log.warning("devkit lidarseg eval skipped: the data set lacks %d scene(s) of %s (e.g. %s); LidarSegEval "
                        "scores every scene of the split", len(missing), split, missing[0])
            return None
        results = Path(self.results_dir) if self.results_dir else Path(trainer.default_root_dir) / "lidarseg_results"
        if trainer.is_global_zero:  # predictions of an earlier epoch must not stand in for missing ones
            shutil.rmtree(results / "lidarseg" / split, ignore_errors=True)
        trainer.strategy.barrier()
        return {"writer": LidarsegResultsWriter(results, split), "results": results, "eval_set": split}

    def write_predictions(self, batch, labels: torch.Tensor) -> None:
        """Each frame's keyframe points (time lag 0; their count must equal its lidarseg label count) -> a .bin file;
        ``labels`` [P] lidarseg labels 1..16 of every point of ``batch``."""
        if not batch.meta or not all(("lidar_token" in m) or ("sample_token" in m) for m in batch.meta):
            self._devkit = None  # not nuScenes-format batches
            return
        nusc, writer = self._nusc, self._devkit["writer"]
        key = keyframe_mask(batch.points)  # sweep points carry no lidarseg label
        counts = torch.bincount(batch.points_batch[key], minlength=batch.batch_size).tolist()
        for m, frame_labels in zip(batch.meta, torch.split(labels[key], counts)):
            token = m.get("lidar_token") or lidar_token_of(nusc, m["sample_token"])
            n_key = os.path.getsize(Path(nusc.dataroot) / nusc.get("lidarseg", token)["filename"])
            if n_key != frame_labels.numel():
                raise ValueError(f"sample {m.get('sample_token')}: {frame_labels.numel()} keyframe points in the batch, "
                                 f"but its lidarseg file has {n_key} labels (the devkit needs every keyframe point: "
                                 "keep data.point_range=null for segmentation)")
            writer.write(token, frame_labels)

    def devkit_metrics(self, task: Any) -> dict[str, torch.Tensor]:
        """Run LidarSegEval on rank 0 once every sample of the split has predictions; {} otherwise."""
        trainer = task.trainer
        trainer.strategy.barrier()
        res = None
        if trainer.is_global_zero:
            ctx, nusc = self._devkit, self._nusc
            wanted = [lidar_token_of(nusc, t) for t in eval_samples(nusc, ctx["eval_set"])]
            folder = ctx["results"] / "lidarseg" / ctx["eval_set"]
            have = {p.name[: -len("_lidarseg.bin")] for p in folder.glob("*_lidarseg.bin")}
            missing = [t for t in wanted if t not in have]
            if missing:
                log.warning("devkit lidarseg eval skipped: %d of %d samples of %s have no prediction (limited "
                            "validation?)", len(missing), len(wanted), ctx["eval_set"])
            else:
                ctx["writer"].write_submission()
                try:
                    out = run_lidarseg_eval(ctx["results"], ctx["eval_set"], nusc=nusc)
                except (AssertionError, ValueError, KeyError) as e:  # nothing of a failed evaluation stays
                    shutil.rmtree(folder, ignore_errors=True)
                    raise ValueError(f"{folder}: the devkit's LidarSegEval failed ({reason(e)}); "
                                     "predictions removed") from e
                res = [out["miou"], out["fwiou"]]
                log.info("nuScenes-devkit LidarSegEval (%s): mIoU %.4f, FWIoU %.4f; predictions in %s",
                         ctx["eval_set"], out["miou"], out["fwiou"], ctx["results"])
        res = trainer.strategy.broadcast(res, src=0)
        if res is None:
            return {}
        return {"val/miou_devkit": torch.tensor(res[0], dtype=torch.float64),
                "val/fwiou_devkit": torch.tensor(res[1], dtype=torch.float64)}


__all__ = ["IGNORE", "SegmentationEvaluator"]
