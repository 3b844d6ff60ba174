"""LiDAR semantic-segmentation fine-tuning (SpUNet-style U-Net on the pre-training encoder).

One step: points (clamped into the grid) -> input voxels -> sparse U-Net (the pre-training
``lidar_encoder`` as the down path, a decoder back to the input voxels) -> voxel logits -> each
point takes its voxel's logits -> cross-entropy (optionally class-weighted) + Lovász-softmax over
the labelled points (lidarseg label 0 = ignore; logit k is label k + 1).

The U-Net and the point head are handed in (``unet``: ``encoders.spunet.SparseUNet``, or a partial of it that
gets the LiDAR branch's encoder; ``head``: ``heads.segmentation.PointSegHead``, or a partial of it that gets the
U-Net's output channels and the class count). Validation: the losses, and the scores of the evaluator (``evaluator``:
``unipad.eval.segmentation_evaluator``: ``val/miou``, ``val/acc``, ``val/fwiou``, ``val/iou_<class>``, and on
nuScenes-format data the devkit's ``val/miou_devkit`` / ``val/fwiou_devkit``). ``validation_step`` returns
``{"pred": [P] class index}`` for the picture callbacks (``pictures``: ``callbacks.pictures.SegmentationPicture``).
"""
from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import nn

from unipad.data.classes import LIDARSEG_CLASSES, NUM_LIDARSEG_CLASSES
from unipad.encoders.spunet import SparseUNet, voxelize_with_point_index
from unipad.eval.segmentation_evaluator import IGNORE, SegmentationEvaluator
from unipad.heads.segmentation import PointSegHead
from unipad.losses.segmentation import inverse_sqrt_frequency_weights, segmentation_losses
from unipad.tasks.base import TaskBase
from unipad.tasks.handoff import load_handoff
from unipad.types import SensorBatch

log = logging.getLogger("unipad")

CLASS_WEIGHTINGS = (None, "inverse_sqrt_frequency")
LOSS_TERMS = ("ce", "lovasz")


class SegmentationTask(TaskBase):
    """Fine-tunes the LiDAR encoder as the down path of a sparse U-Net for per-point segmentation.

    Args:
        branches: the modality's branches (``${branches}``); only ``lidar`` is used and its mask
            must be None (fine-tuning sees the whole cloud).
        optimizer: partial optimizer ``f(params) -> Optimizer``.
        scheduler: partial ``f(optimizer, total_steps) -> LRScheduler`` stepped per batch, or None.
        num_classes: K evaluated classes (16: nuScenes lidarseg labels 1..16).
        bn_momentum: momentum of every BatchNorm in the U-Net and head (None = keep the modules' own;
            the encoder is built with SECOND's 0.01, whose running statistics lag far behind in a
            short fine-tune from scratch, so eval-mode predictions are poor; 0.1 settles in ~50 steps).
        loss_weights: weight per term, ``{"ce": 1.0, "lovasz": 1.0}`` (0 switches a term off).
        class_weighting: None, or "inverse_sqrt_frequency" (CE weights from the training labels,
            counted once over the train loader at the start of fit).
        pretrained: a pre-training export (``pretrained.pt``) or None (from scratch).
        pretrained_parts: parts to load (None = every part the task has: ``lidar_encoder``).
        pretrained_strict: a missing / shape-mismatched key fails (False: report and go on).
        lr_mult: learning-rate multiplier per parameter-name prefix, e.g. ``{"unet.encoder": 0.1}``.
        seed: kept for the run record (the task draws no random numbers).
        run_config: resolved run config, stored in checkpoints and exports.
        unet: the sparse U-Net (``task.unet``): a ``SparseUNet`` on the LiDAR branch's encoder, or a partial of it
            called with that encoder (the config's form); None = ``SparseUNet(encoder)`` with its defaults.
        head: the per-point classifier (``task.head``): a ``PointSegHead`` on the U-Net's ``out_channels`` and
            ``num_classes``, or a partial ``f(in_channels, num_classes)`` of it (the config's form); None =
            ``PointSegHead(out_channels, num_classes)`` (one linear layer).
        evaluator: scores validation (``unipad.eval.segmentation_evaluator.SegmentationEvaluator``,
            ``task.evaluator``); None = one with its defaults (no devkit results folder).
        pictures: picture callbacks run with this task (``callbacks.pictures.SegmentationPicture``, ``task.pictures``);
            None = none.
    """

    def __init__(
        self,
        branches: dict[str, nn.Module],
        optimizer: Callable[..., torch.optim.Optimizer],
        scheduler: Callable[..., Any] | None = None,
        num_classes: int = NUM_LIDARSEG_CLASSES,
        bn_momentum: float | None = 0.1,
        loss_weights: dict[str, float] | None = None,
        class_weighting: str | None = None,
        pretrained: str | None = None,
        pretrained_parts: Sequence[str] | None = None,
        pretrained_strict: bool = True,
        lr_mult: dict[str, float] | None = None,
        seed: int = 0,
        run_config: dict | None = None,
        unet: nn.Module | Callable[[nn.Module], nn.Module] | None = None,
        evaluator: SegmentationEvaluator | None = None,
        pictures: list | None = None,
        head: nn.Module | Callable[[int, int], nn.Module] | None = None,
    ):
        super().__init__()
        branches = {k: v for k, v in dict(branches or {}).items() if v is not None}
        if "lidar" not in branches:
            raise ValueError(f"task.branches: segmentation needs a 'lidar' branch, got {sorted(branches)}")
        lidar = branches["lidar"]
        if getattr(lidar, "mask", None) is not None:
            raise ValueError("branches.lidar.mask: expected null when fine-tuning (set branches.lidar.mask: null)")
        if int(num_classes) != NUM_LIDARSEG_CLASSES:
            raise ValueError(f"task.num_classes={num_classes}: expected {NUM_LIDARSEG_CLASSES} (lidarseg labels 1..16)")
        if class_weighting not in CLASS_WEIGHTINGS:
            raise ValueError(f"task.class_weighting={class_weighting!r}: expected one of {list(CLASS_WEIGHTINGS)}")
        self.loss_weights = {k: float(v) for k, v in (loss_weights or {"ce": 1.0, "lovasz": 1.0}).items()}
        unknown = set(self.loss_weights) - set(LOSS_TERMS)
        if unknown:
            raise ValueError(f"task.loss_weights: unknown term(s) {sorted(unknown)}; expected {list(LOSS_TERMS)}")
        if any(v < 0 for v in self.loss_weights.values()) or not any(v > 0 for v in self.loss_weights.values()):
            raise ValueError(f"task.loss_weights={self.loss_weights}: expected non-negative weights, one of them > 0")

        self.point_features = int(lidar.point_features)
        self.num_classes = int(num_classes)
        self.class_names = tuple(LIDARSEG_CLASSES[1:])
        if unet is None:
            unet = SparseUNet(lidar.encoder)
        elif not isinstance(unet, nn.Module):  # a partial: the down path is the lidar branch's encoder
            unet = unet(lidar.encoder)
        if not isinstance(unet, SparseUNet):
            msg = f"task.unet: expected an encoders.spunet.SparseUNet (or a partial of it), got {type(unet).__name__}"
            raise ValueError(msg)  # noqa: TRY004 - bad config values are ValueErrors in this project
        self.unet = unet
        if head is None:
            head = PointSegHead(self.unet.out_channels, self.num_classes)
        elif not isinstance(head, nn.Module):  # a partial: the U-Net's width and the class count
            head = head(self.unet.out_channels, self.num_classes)
        if not isinstance(head, PointSegHead):
            msg = f"task.head: expected a heads.segmentation.PointSegHead (or a partial of it), got {type(head).__name__}"
            raise ValueError(msg)  # noqa: TRY004
        self.head = head
        if bn_momentum is not None:
            if not 0.0 < float(bn_momentum) <= 1.0:
                raise ValueError(f"task.bn_momentum={bn_momentum}: expected a value in (0, 1] or null")
            for m in [*self.unet.modules(), *self.head.modules()]:
                if isinstance(m, nn.modules.batchnorm._BatchNorm):
                    m.momentum = float(bn_momentum)
        self.class_weighting = class_weighting
        # CE class weights; all zeros = not computed yet (kept in checkpoints so a resume needs no recount)
        self.register_buffer("class_weights", torch.zeros(self.num_classes))
        self.set_optimisation(optimizer, scheduler, lr_mult, run_config)
        self.evaluator = evaluator if evaluator is not None else SegmentationEvaluator(num_classes=self.num_classes)
        self.seed = int(seed)
        self.set_pictures(pictures)
        # stage hand-off: the pre-trained encoder (a report of missing / unexpected keys is logged)
        self.handoff_report = load_handoff(pretrained, self.pretrained_modules(), pretrained_parts, pretrained_strict)
        self._val_sums: dict[str, torch.Tensor] = {}

    # ----- model ---------------------------------------------------------------------------
    @property
    def input_grid(self):
        return self.unet.input_grid

    def pretrained_modules(self) -> dict[str, nn.Module]:
        """Parts a pre-training export can fill, by export name."""
        return {"lidar_encoder": self.unet.encoder}

    def export_modules(self) -> dict[str, nn.Module]:
        """The fine-tuned parts (written by the stage-export callback)."""
        return {"lidar_encoder": self.unet.encoder, "seg_decoder": self.unet.decoder, "seg_head": self.head}

    def forward(self, points: torch.Tensor, points_batch: torch.Tensor, batch_size: int) -> torch.Tensor:
        """Point logits.

        Args:
            points: [P, 3+F] packed points (x, y, z, intensity, ...), LiDAR frame, metres.
            points_batch: [P] long frame index.
            batch_size: B.

        Returns:
            [P, K] logits; class k is lidarseg label k + 1.
        """
        if points.shape[1] < self.point_features:
            raise ValueError(f"points have {points.shape[1]} columns; the encoder expects {self.point_features}")
        voxels, point_voxel = voxelize_with_point_index(
            points[:, : self.point_features], points_batch, self.input_grid, batch_size
        )
        return self.head(self.unet(voxels), point_voxel)

    @staticmethod
    def targets(batch: SensorBatch) -> torch.Tensor:
        """[P] long class index label - 1, ``IGNORE`` (-1) for label 0."""
        if batch.point_labels is None:
            raise ValueError("batch.point_labels: segmentation needs per-point labels (lidarseg), got None")
        return batch.point_labels.long() - 1

    def losses(self, logits: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        weights = self.class_weights if bool((self.class_weights > 0).any()) else None
        terms = segmentation_losses(logits, target, weights, lovasz=self.loss_weights.get("lovasz", 0.0) > 0,
                                    ignore_index=IGNORE)
        total = sum(self.loss_weights.get(k, 0.0) * v for k, v in terms.items())
        return total, terms

    # ----- class weights ------------------------------------------------------------------------
    def label_counts(self) -> torch.Tensor:
        """[K] labelled training points per class, counted over the data module's train loader."""
        dm = getattr(self.trainer, "datamodule", None)
        if dm is None:
            raise ValueError("task.class_weighting=inverse_sqrt_frequency: needs a data module with train_dataloader()")
        counts = torch.zeros(NUM_LIDARSEG_CLASSES + 1, dtype=torch.long)
        for batch in dm.train_dataloader():
            if batch.point_labels is None:
                raise ValueError("task.class_weighting=inverse_sqrt_frequency: the training data has no point labels")
            counts += torch.bincount(batch.point_labels.long().cpu(), minlength=NUM_LIDARSEG_CLASSES + 1)
        return counts[1:]

    def _ensure_class_weights(self) -> None:
        if self.class_weighting is None or bool((self.class_weights > 0).any()):
            return
        counts = self.label_counts()
        self.class_weights.copy_(inverse_sqrt_frequency_weights(counts).to(self.class_weights))
        log.info("segmentation class weights (inverse sqrt frequency): %s",
                 ", ".join(f"{n}={w:.2f}" for n, w in zip(self.class_names, self.class_weights.tolist())))

    def on_fit_start(self) -> None:
        self._ensure_class_weights()

    # ----- training -----------------------------------------------------------------------------
    def training_step(self, batch: SensorBatch, batch_idx: int):
        logits = self(batch.points, batch.points_batch, batch.batch_size)
        target = self.targets(batch)
        total, terms = self.losses(logits, target)
        self.last_loss_terms = {"total": total.detach(), **{k: v.detach() for k, v in terms.items()}}  # for the guard
        bs = batch.batch_size
        self.log("train/loss", total, prog_bar=True, batch_size=bs)
        for k, v in terms.items():
            self.log(f"train/loss_{k}", v, batch_size=bs)
        valid = target != IGNORE
        if bool(valid.any()):
            acc = (logits.detach().argmax(-1)[valid] == target[valid]).float().mean()
            self.log("train/acc", acc, batch_size=bs)
        return total

    # ----- validation ---------------------------------------------------------------------------
    def on_validation_start(self) -> None:
        self._ensure_class_weights()

    def on_validation_epoch_start(self) -> None:
        self._val_sums = {}
        self.evaluator.reset(self)

    def validation_step(self, batch: SensorBatch, batch_idx: int):
        logits = self(batch.points, batch.points_batch, batch.batch_size)
        target = self.targets(batch)
        total, terms = self.losses(logits, target)
        pred = logits.argmax(-1)
        sums = {"loss": total.detach(), **{f"loss_{k}": v.detach() for k, v in terms.items()}}
        sums["batches"] = torch.ones((), device=total.device)
        for k, v in sums.items():
            self._val_sums[k] = self._val_sums.get(k, 0) + v.double()
        self.evaluator.update(self, batch, pred, target)
        return {"pred": pred}  # for the picture callbacks

    def on_validation_epoch_end(self) -> None:
        keys = sorted(self._val_sums)
        vec = torch.stack([torch.as_tensor(self._val_sums[k], dtype=torch.float64, device=self.device) for k in keys]) \
            if keys else torch.zeros(0, dtype=torch.float64, device=self.device)
        if self.trainer.world_size > 1:
            vec = self.all_gather(vec).sum(0)
        if not keys:
            return
        s = dict(zip(keys, vec))
        n = s["batches"].clamp_min(1)
        metrics = {f"val/{k}": s[k] / n for k in keys if k.startswith("loss")}
        metrics.update(self.evaluator.compute(self))  # on every rank: it gathers its confusion matrix over DDP ranks
        for k, v in metrics.items():
            self.log(k, v.float(), prog_bar=k in ("val/miou", "val/miou_devkit"), sync_dist=False, rank_zero_only=False)

    # ----- optimisation ---------------------------------------------------------------------------
