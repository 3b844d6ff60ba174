"""3D object detection fine-tuning on the unified volume, scored by the nuScenes devkit.

One step: encode the (unmasked) input of each modality branch into the unified volume (branches
fused like pre-training) -> the fine-tune's own projection -> the detection head (``head`` group):
``center`` (BEV collapse + conv neck -> CenterPoint heatmaps and box codes, gaussian focal + L1) or
``uvtr`` (the paper's query head on the volume: Hungarian matching, focal + L1 + IoU, denoising
queries) -> the head's weighted losses (+ the depth-net loss, ``loss_weights.depth_net``).

Pre-trained weights: ``pretrained`` (a ``pretrained.pt`` export) with ``pretrained_parts`` choosing
what is loaded (``[encoder]``, ``[encoder, fpn]``, ``[encoder, fpn, view_transform]``: the paper's
Table 16; null = every exported part the model has except the projection). ``share_projection``
also loads the pre-training projection (the paper's shared-projection ablation).

Validation: the losses, and the scores of the evaluator (``evaluator``: ``unipad.eval.detection_evaluator``, a
non-official quick metric on any data and the devkit's NDS / mAP on nuScenes-format data). With ``tta_flip`` /
``tta_scales`` the boxes scored are those of the original input merged with its mirrored / scaled variants
(``unipad.tasks.tta``, the official test-time augmentation); the losses stay those of the original input.
``validation_step`` returns ``{"detections", "boxes", "labels"}`` per frame for the picture callbacks
(``pictures``: ``callbacks.pictures.DetectionPicture``, the BEV picture of frame 0).
"""
from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from unipad.eval.detection_evaluator import DetectionEvaluator
from unipad.geometry import VolumeGrid
from unipad.heads.base import DetectionHead
from unipad.losses.depth import depth_net_loss
from unipad.tasks.base import VolumeTask
from unipad.tasks.handoff import load_handoff, resolve_parts
from unipad.tasks.seeding import step_generator
from unipad.tasks.tta import tta_detect, variants
from unipad.types import SensorBatch

log = logging.getLogger("unipad")

LOSS_TERMS = ("depth_net",)  # the head's own terms are weighted by the head (``head.loss_weights``)


class DetectionTask(VolumeTask):
    """3D detection on the unified volume with a swappable head.

    Args:
        grid: the unified volume grid.
        branches: modality branches (``lidar`` / ``camera``), built without masks.
        projection: the fine-tune's projection convs (``neck`` group).
        head: the detection head (``heads.base.DetectionHead``: ``heads.center_head.CenterHead`` or
            ``heads.uvtr_head.UVTRHead``), given the projected volume.
        optimizer: partial ``f(params) -> Optimizer``.
        scheduler: partial ``f(optimizer, total_steps) -> LRScheduler`` stepped per batch, or None.
        loss_weights: {"depth_net": weight} of the BEVDepth-style depth loss (0 = off).
        seed: base seed of the training augmentation drawn in the branches (GridMask; fine-tuning masks nothing).
        fuser: combines branch volumes (SumFusion default, or ConcatFusion).
        lr_mult: learning-rate multiplier per parameter-name prefix, e.g. {"branches.camera.backbone": 0.1}.
        pretrained: path of a pre-training export, or None (scratch).
        pretrained_parts: exported parts to load (``encoder`` = every ``*_encoder``), None = all but projection.
        pretrained_strict: fail on missing / shape-mismatched keys.
        share_projection: also load the pre-training projection into this task's projection.
        evaluator: scores validation (``unipad.eval.detection_evaluator.DetectionEvaluator``, ``task.evaluator``);
            None = one with its defaults.
        pictures: picture callbacks run with this task (``callbacks.pictures.DetectionPicture``, ``task.pictures``);
            None = none.
        min_box_points: ground-truth boxes with fewer LiDAR points (``meta["num_lidar_pts"]``) are not
            trained on nor counted by the quick metric (the devkit drops boxes with no points).
        tta_flip: evaluate with flip test-time augmentation (x, y and x+y mirrored inputs merged with the original).
        tta_scales: point scale factors of the test-time variants (official 1.0, 1.06, 0.96; (1.0,) = none).
        run_config: resolved run config, stored in checkpoints and exports.
    """

    def __init__(
        self,
        grid: VolumeGrid,
        branches: dict[str, nn.Module],
        projection: nn.Module,
        head: DetectionHead,
        optimizer: Callable[..., torch.optim.Optimizer],
        scheduler: Callable[..., Any] | None = None,
        loss_weights: dict[str, float] | None = None,
        seed: int = 0,
        fuser: nn.Module | None = None,
        lr_mult: dict[str, float] | None = None,
        pretrained: str | None = None,
        pretrained_parts: Sequence[str] | None = None,
        pretrained_strict: bool = True,
        share_projection: bool = False,
        min_box_points: int = 1,
        tta_flip: bool = False,
        tta_scales: Sequence[float] = (1.0,),
        run_config: dict | None = None,
        evaluator: DetectionEvaluator | None = None,
        pictures: list | None = None,
    ):
        super().__init__(grid, branches, projection, fuser)
        for name, b in self.branches.items():
            if getattr(b, "mask", None) is not None:
                raise ValueError(f"branches.{name}.mask: fine-tuning uses unmasked input; set branches.{name}.mask=null")
        self.head = head
        self.loss_weights = {k: float(v) for k, v in (loss_weights or {}).items()}
        unknown = set(self.loss_weights) - set(LOSS_TERMS)
        if unknown:
            raise ValueError(f"task.loss_weights: unknown term(s) {sorted(unknown)}; expected {', '.join(LOSS_TERMS)}")
        self.evaluator = evaluator if evaluator is not None else DetectionEvaluator()
        if min_box_points < 0:
            raise ValueError(f"task.min_box_points={min_box_points}: expected >= 0")
        self.seed = int(seed)
        self.set_optimisation(optimizer, scheduler, lr_mult, run_config)
        self.min_box_points = int(min_box_points)
        self.set_pictures(pictures)
        if not isinstance(tta_flip, bool):
            raise ValueError(f"task.tta_flip={tta_flip!r}: expected true or false")  # noqa: TRY004
        self.tta_flip, self.tta_scales = tta_flip, tuple(float(v) for v in tta_scales)
        self.tta_variants = variants(self.tta_flip, self.tta_scales)  # checks the scales
        self.share_projection = bool(share_projection)
        self.handoff_report = None
        self.loaded_parts: list[str] = []
        if pretrained is not None:
            modules = {**self.handoff_modules(), "head": self.head}  # the head: only when asked (resolve_parts)
            given = pretrained_parts if pretrained_parts is None or isinstance(pretrained_parts, str) else list(
                pretrained_parts)  # one name (pretrained_parts=all) or a list
            parts = resolve_parts(given, list(modules))
            if self.share_projection and "projection" not in parts:
                parts.append("projection")
            self.handoff_report = load_handoff(str(pretrained), modules, parts, strict=bool(pretrained_strict))
            self.loaded_parts = list(self.handoff_report.loaded)
        elif pretrained_parts is not None or self.share_projection:
            log.info("pretrained=null: training from scratch (pretrained_parts / share_projection ignored)")
        self._val_sums: dict[str, torch.Tensor] = {}

    # ----- model -------------------------------------------------------------------------
    def handoff_modules(self) -> dict[str, nn.Module]:
        """Loadable parts by export name: every branch's parts plus ``projection``."""
        return self.volume_parts()

    def export_modules(self) -> dict[str, nn.Module]:
        """The fine-tuned parts by name (written by the stage-export callback): every weight of the model."""
        return {**self.handoff_modules(), **self.fuser_part(), "head": self.head}

    def forward(self, batch: SensorBatch, boxes: list[torch.Tensor] | None = None,
                labels: list[torch.Tensor] | None = None):
        """Raw head output and the branch outputs; ``boxes`` / ``labels`` feed the head's denoising queries in
        training (the query head), they are not read in evaluation."""
        # training augmentation inside the branches (GridMask) draws from the step's own stream: exact on resume
        gen = step_generator(self.seed, "train", self.global_step, self.global_rank, "mask") if self.training else None
        volume, outs = self.encode(batch, gen)
        return self.head(volume, boxes, labels), outs

    def training_boxes(self, batch: SensorBatch) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Ground truth per frame without boxes under ``min_box_points`` LiDAR points (when the data has counts)."""
        boxes, labels = [], []
        for i, (b, lab) in enumerate(zip(batch.boxes, batch.box_labels)):
            meta = batch.meta[i] if i < len(batch.meta) else {}
            n = meta.get("num_lidar_pts")
            if n is not None and self.min_box_points > 0:
                n = n if torch.is_tensor(n) else torch.as_tensor(np.asarray(n))
                keep = n.to(b.device).reshape(-1) >= self.min_box_points
                if keep.shape[0] != b.shape[0]:
                    raise ValueError(f"meta num_lidar_pts: {keep.shape[0]} counts for {b.shape[0]} boxes in frame {i}")
                b, lab = b[keep], lab[keep]
            boxes.append(b)
            labels.append(lab)
        return boxes, labels

    def shared_step(self, batch: SensorBatch):
        boxes, labels = self.training_boxes(batch)
        out, outs = self(batch, boxes, labels)
        terms = dict(self.head.loss(out, boxes, labels))
        total = sum(terms.values())
        if self.loss_weights.get("depth_net", 0.0) > 0:
            terms["depth_net"] = depth_net_loss(batch, outs)
            total = total + self.loss_weights["depth_net"] * terms["depth_net"]
        return total, terms, out, boxes, labels

    # ----- Lightning hooks ----------------------------------------------------------------
    def training_step(self, batch: SensorBatch, batch_idx: int):
        total, terms, _, _, _ = self.shared_step(batch)
        self.last_loss_terms = {"total": total.detach(), **{k: v.detach() for k, v in terms.items()}}  # for the guard
        bs = batch.batch_size
        self.log("train/loss", total, prog_bar=True, batch_size=bs)
        for k, v in terms.items():
            self.log(f"train/loss_{k}", v, batch_size=bs)
        return total

    def on_validation_epoch_start(self):
        self._val_sums = {}
        self.evaluator.reset(self)

    def _add(self, key: str, value: torch.Tensor | float) -> None:
        v = torch.as_tensor(value, dtype=torch.float64, device=self.device).detach()
        self._val_sums[key] = self._val_sums.get(key, 0) + v

    def validation_step(self, batch: SensorBatch, batch_idx: int):
        total, terms, out, boxes, labels = self.shared_step(batch)
        self._add("batches", 1.0)
        self._add("loss", total)
        for k, v in terms.items():
            self._add(f"loss_{k}", v)
        dets = self.head.decode(out)
        if self.tta_variants:
            dets = tta_detect(lambda b: self.head.decode(self(b)[0]), batch, dets, self.tta_flip, self.tta_scales)
        self.evaluator.update(self, batch, dets, boxes, labels)
        return {"detections": dets, "boxes": boxes, "labels": labels}  # for the picture callbacks

    def on_validation_epoch_end(self):
        if not self._val_sums:
            return
        s = self.reduce_sums(self._val_sums)
        n = s["batches"].clamp_min(1)
        metrics = {"val/loss": s["loss"] / n}
        metrics.update({f"val/{k}": s[k] / n for k in s if k.startswith("loss_")})
        metrics.update(self.evaluator.compute(self))
        for k, v in metrics.items():
            self.log(k, torch.as_tensor(v).float(), prog_bar=k in ("val/NDS", "val/mAP", "val/loss"), sync_dist=False,
                     rank_zero_only=False)


__all__ = ["DetectionTask"]
