"""LiDAR semantic-segmentation fine-tuning (SpUNet-style U-Net on the pre-training encoder).

One step: points (clamped into the grid) -> input voxels -> sparse U-Net (the pre-training
``lidar_encoder`` as the down path, a decoder back to the input voxels) -> voxel logits -> each
point takes its voxel's logits -> cross-entropy (optionally class-weighted) + Lovász-softmax over
the labelled points (lidarseg label 0 = ignore; logit k is label k + 1).

Metrics. Every validation epoch accumulates a 16 x 16 confusion matrix in torch and logs
``val/miou``, ``val/acc``, ``val/fwiou`` and ``val/iou_<class>`` (NaN for a class absent from both
ground truth and predictions). When the data is nuScenes-format (the data module has ``root``,
``version`` and a devkit ``val_split`` and the batches' meta carry ``lidar_token`` / ``sample_token``),
the predictions of the keyframe points are written in the devkit's results layout under
``results_dir`` and scored by nuscenes-devkit's ``LidarSegEval``: ``val/miou_devkit`` (the official
number) and ``val/fwiou_devkit``.
"""
from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from unipad.data.classes import LIDARSEG_CLASSES, NUM_LIDARSEG_CLASSES
from unipad.data.points import keyframe_mask
from unipad.encoders.spunet import SparseUNet, voxelize_with_point_index
from unipad.errors import reason
from unipad.eval.lidarseg import (
    LidarsegResultsWriter,
    eval_samples,
    lidar_token_of,
    load_nuscenes,
    missing_split_scenes,
    run_lidarseg_eval,
)
from unipad.heads.segmentation import PointSegHead
from unipad.losses.segmentation import inverse_sqrt_frequency_weights, segmentation_losses
from unipad.metrics.segmentation import confusion_matrix, segmentation_metrics
from unipad.tasks.base import TaskBase
from unipad.tasks.handoff import load_handoff
from unipad.types import SensorBatch

log = logging.getLogger("unipad")

CLASS_WEIGHTINGS = (None, "inverse_sqrt_frequency")
LOSS_TERMS = ("ce", "lovasz")
IGNORE = -1  # target index of unlabelled points (lidarseg label 0)


class SegmentationTask(TaskBase):
    """Fine-tunes the LiDAR encoder as the down path of a sparse U-Net for per-point segmentation.

    Args:
        branches: the modality's branches (``${branches}``); only ``lidar`` is used and its mask
            must be None (fine-tuning sees the whole cloud).
        optimizer: partial optimizer ``f(params) -> Optimizer``.
        scheduler: partial ``f(optimizer, total_steps) -> LRScheduler`` stepped per batch, or None.
        num_classes: K evaluated classes (16: nuScenes lidarseg labels 1..16).
        decoder_channels: decoder channels at encoder levels 0..L-2 (None = the encoder's).
        decoder_blocks: residual SubM blocks per decoder stage.
        head_hidden: hidden width of the point head (None = one linear layer).
        head_dropout: dropout before the classifier.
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
        results_dir: folder for devkit-format predictions (None = ``<trainer root>/lidarseg_results``).
        devkit_eval: score nuScenes-format validation data with the devkit each validation epoch.
        seed: kept for the run record (the task draws no random numbers).
        plot_every_n_epochs: bird's-eye picture of validation frame 0 (prediction | ground truth | errors) under
            ``<run>/segmentation/`` and in TensorBoard, every n epochs and the last (0 = never).
        run_config: resolved run config, stored in checkpoints and exports.
    """

    def __init__(
        self,
        branches: dict[str, nn.Module],
        optimizer: Callable[..., torch.optim.Optimizer],
        scheduler: Callable[..., Any] | None = None,
        num_classes: int = NUM_LIDARSEG_CLASSES,
        decoder_channels: Sequence[int] | None = None,
        decoder_blocks: int = 1,
        head_hidden: int | None = None,
        head_dropout: float = 0.0,
        bn_momentum: float | None = 0.1,
        loss_weights: dict[str, float] | None = None,
        class_weighting: str | None = None,
        pretrained: str | None = None,
        pretrained_parts: Sequence[str] | None = None,
        pretrained_strict: bool = True,
        lr_mult: dict[str, float] | None = None,
        results_dir: str | None = None,
        devkit_eval: bool = True,
        seed: int = 0,
        plot_every_n_epochs: int = 1,
        run_config: dict | None = None,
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
        self.unet = SparseUNet(lidar.encoder, decoder_channels, int(decoder_blocks))
        self.head = PointSegHead(self.unet.out_channels, self.num_classes, head_hidden, float(head_dropout))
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
        self.results_dir = results_dir
        self.devkit_eval = bool(devkit_eval)
        self.seed = int(seed)
        self.plot_every_n_epochs = int(plot_every_n_epochs)
        self._plot_frame: dict[str, np.ndarray] | None = None
        # stage hand-off: the pre-trained encoder (a report of missing / unexpected keys is logged)
        self.handoff_report = load_handoff(pretrained, self.pretrained_modules(), pretrained_parts, pretrained_strict)
        self._cm = torch.zeros(self.num_classes, self.num_classes, dtype=torch.long)
        self._val_sums: dict[str, torch.Tensor] = {}
        self._nusc = None  # devkit NuScenes object, loaded once per task when the data is nuScenes-format
        self._devkit: dict[str, Any] | None = None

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
        self._cm = torch.zeros(self.num_classes, self.num_classes, dtype=torch.long, device=self.device)
        self._val_sums = {}
        self._devkit = self._devkit_context()
        self._plot_frame = None

    def validation_step(self, batch: SensorBatch, batch_idx: int):
        logits = self(batch.points, batch.points_batch, batch.batch_size)
        target = self.targets(batch)
        total, terms = self.losses(logits, target)
        pred = logits.argmax(-1)
        self._cm += confusion_matrix(pred, target, self.num_classes, ignore_index=IGNORE)
        sums = {"loss": total.detach(), **{f"loss_{k}": v.detach() for k, v in terms.items()}}
        sums["batches"] = torch.ones((), device=total.device)
        for k, v in sums.items():
            self._val_sums[k] = self._val_sums.get(k, 0) + v.double()
        if self._devkit is not None:
            self._write_predictions(batch, pred + 1)
        if self._plot_frame is None:
            first = batch.points_batch == 0
            self._plot_frame = {k: v[first].detach().cpu().numpy() for k, v in
                                (("points", batch.points[:, :3]), ("pred", pred + 1), ("gt", target + 1))}

    def on_validation_epoch_end(self) -> None:
        cm = self._cm
        keys = sorted(self._val_sums)
        vec = torch.stack([torch.as_tensor(self._val_sums[k], dtype=torch.float64, device=self.device) for k in keys]) \
            if keys else torch.zeros(0, dtype=torch.float64, device=self.device)
        if self.trainer.world_size > 1:
            cm = self.all_gather(cm).sum(0)
            vec = self.all_gather(vec).sum(0)
        if not keys:
            return
        s = dict(zip(keys, vec))
        n = s["batches"].clamp_min(1)
        metrics = {f"val/{k}": s[k] / n for k in keys if k.startswith("loss")}
        metrics.update({f"val/{k}": v for k, v in segmentation_metrics(cm, self.class_names).items()})
        if self._devkit is not None:
            metrics.update(self._devkit_metrics())
        for k, v in metrics.items():
            self.log(k, v.float(), prog_bar=k in ("val/miou", "val/miou_devkit"), sync_dist=False, rank_zero_only=False)
        self._plot()

    def _plot(self) -> None:
        """The picture of validation frame 0 (every ``plot_every_n_epochs`` epochs and the last; rank 0)."""
        if self._plot_frame is None or not self.plot_due(self.plot_every_n_epochs):
            return
        from lightning.pytorch.loggers import TensorBoardLogger

        from unipad.eval.pictures import segmentation_picture

        f, r = self._plot_frame, self.input_grid.pc_range
        tag = f"epoch{self.current_epoch:03d}_step{self.global_step:06d}"
        path = Path(self.trainer.default_root_dir) / "segmentation" / f"seg_{tag}.png"
        img = segmentation_picture(path, f["points"], f["pred"], f["gt"], (r[0], r[1], r[3], r[4]),
                                   title=f"validation frame 0, epoch {self.current_epoch}")
        for lg in self.trainer.loggers:
            if isinstance(lg, TensorBoardLogger):
                lg.experiment.add_image("segmentation/bev", img, self.global_step, dataformats="HWC")

    # ----- devkit evaluation --------------------------------------------------------------------
    def _devkit_context(self) -> dict[str, Any] | None:
        """Where to write devkit predictions this epoch, or None when the data is not nuScenes-format."""
        if not self.devkit_eval or self.trainer.sanity_checking:
            return None
        dm = getattr(self.trainer, "datamodule", None)
        root, version, split = (getattr(dm, k, None) for k in ("root", "version", "val_split"))
        if root is None or version is None or split is None:
            return None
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
        results = Path(self.results_dir) if self.results_dir else Path(self.trainer.default_root_dir) / "lidarseg_results"
        if self.trainer.is_global_zero:  # predictions of an earlier epoch must not stand in for missing ones
            shutil.rmtree(results / "lidarseg" / split, ignore_errors=True)
        self.trainer.strategy.barrier()
        return {"writer": LidarsegResultsWriter(results, split), "results": results, "eval_set": split}

    def _write_predictions(self, batch: SensorBatch, labels: torch.Tensor) -> None:
        """Each frame's keyframe points (time lag 0; their count must equal its lidarseg label count) -> a .bin file."""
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

    def _devkit_metrics(self) -> dict[str, torch.Tensor]:
        """Run LidarSegEval on rank 0 once every sample of the split has predictions; {} otherwise."""
        self.trainer.strategy.barrier()
        res = None
        if self.trainer.is_global_zero:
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
        res = self.trainer.strategy.broadcast(res, src=0)
        if res is None:
            return {}
        return {"val/miou_devkit": torch.tensor(res[0], dtype=torch.float64),
                "val/fwiou_devkit": torch.tensor(res[1], dtype=torch.float64)}

    # ----- optimisation ---------------------------------------------------------------------------
