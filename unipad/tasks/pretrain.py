"""Masked volumetric-rendering pre-training (the UniPAD objective) as a LightningModule.

One step: sample rays -> encode the masked input of each modality branch into the unified
volume (branches are summed) -> projection convs -> render depth (and RGB) along the rays
-> L1 losses weighted by ``loss_weights``.
"""
from __future__ import annotations

from typing import Any, Callable

import torch
from torch import nn

from unipad.geometry import VolumeGrid
from unipad.losses.depth import depth_net_loss
from unipad.losses.render import depth_metrics, render_losses, rgb_metrics
from unipad.tasks.base import VolumeTask
from unipad.tasks.seeding import step_generator
from unipad.types import BranchOutput, RayBundle, SensorBatch, VoxelVolume


class PretrainTask(VolumeTask):
    """Pre-training task.

    Args:
        grid: the unified volume grid.
        branches: modality branches (``lidar``, later ``camera``) each mapping
            (SensorBatch, generator) -> BranchOutput on ``grid``; their volumes are summed.
        projection: projection convs on the fused volume (``neck`` group).
        fuser: combines the branch volumes (``necks.fusion``: SumFusion or ConcatFusion); default sum.
        renderer: volume renderer (``renderer`` group) with forward(volume, rays, need_rgb, generator).
        rays: ray selection (``rays`` group), called as rays(batch, generator) -> RayBundle.
        optimizer: partial optimizer ``f(params) -> Optimizer``.
        scheduler: partial ``f(optimizer, total_steps) -> LRScheduler`` stepped per batch, or None.
        loss_weights: weight per loss term, e.g. {"depth": 10, "rgb": 0}.
        seed: base seed of the mask/ray streams.
        lr_mult: learning-rate multiplier per parameter-name prefix, e.g.
            {"branches.camera.backbone": 0.1} (the official camera recipe); longest prefix wins.
        run_config: resolved run config, stored in checkpoints and exports.
    """

    def __init__(
        self,
        grid: VolumeGrid,
        branches: dict[str, nn.Module],
        projection: nn.Module,
        renderer: nn.Module,
        rays: Callable[[SensorBatch, torch.Generator], RayBundle],
        optimizer: Callable[..., torch.optim.Optimizer],
        scheduler: Callable[..., Any] | None = None,
        loss_weights: dict[str, float] | None = None,
        seed: int = 0,
        fuser: nn.Module | None = None,
        lr_mult: dict[str, float] | None = None,
        run_config: dict | None = None,
    ):
        super().__init__(grid, branches, projection, fuser)
        self.renderer = renderer
        self.rays = rays
        self.loss_weights = {k: float(v) for k, v in (loss_weights or {"depth": 10.0}).items()}
        unknown = set(self.loss_weights) - {"depth", "rgb", "depth_net"}
        if unknown:
            raise ValueError(f"task.loss_weights: unknown term(s) {sorted(unknown)}; expected depth, rgb, depth_net")
        self.seed = int(seed)
        self.set_optimisation(optimizer, scheduler, lr_mult, run_config)
        self._val_sums: dict[str, torch.Tensor] = {}

    # ----- model -------------------------------------------------------------------------
    @property
    def need_rgb(self) -> bool:
        return self.loss_weights.get("rgb", 0.0) > 0

    @staticmethod
    def ray_masked(rays: RayBundle, outs: list[BranchOutput]) -> torch.Tensor | None:
        """[B, R] bool: the ray's target point lies in a region masked in any branch."""
        target = rays.origins + rays.directions * rays.depth[..., None]
        flags = [m for m in (o.points_masked(target) for o in outs) if m is not None]
        if not flags:
            return None
        res = flags[0]
        for f in flags[1:]:
            res = res | f
        return res

    def shared_step(self, batch: SensorBatch, stage: str, step: int):
        gen = lambda stream: step_generator(self.seed, stage, step, self.global_rank, stream)  # noqa: E731
        rays = self.rays(batch, gen("rays"))
        volume, outs = self.encode(batch, gen("mask"))
        need_rgb = self.need_rgb and rays.rgb is not None
        # the render head runs in float32 under mixed precision (the official code's finding:
        # autocast off around the renderer and the volume cast to float32)
        with torch.autocast(volume.features.device.type, enabled=False):
            volume = VoxelVolume(volume.features.float(), volume.grid)
            render = self.renderer(volume, rays, need_rgb=need_rgb, generator=gen("render") if self.training else None)
            terms = render_losses(render, rays, self.grid.scene_scale)
        if self.loss_weights.get("depth_net", 0.0) > 0:
            terms["depth_net"] = depth_net_loss(batch, outs)
        total = sum(self.loss_weights.get(k, 0.0) * v for k, v in terms.items())
        return total, terms, rays, render, outs

    def export_modules(self) -> dict[str, nn.Module]:
        """The parts handed to fine-tuning, by name (written by the stage-export callback), and the ``renderer``
        (field MLPs) and a weighted fuser, so that the export alone can be evaluated and rendered (fine-tuning
        loads neither by default)."""
        return {**self.volume_parts(), **self.fuser_part(), "renderer": self.renderer}

    # ----- Lightning hooks ----------------------------------------------------------------
    def training_step(self, batch: SensorBatch, batch_idx: int):
        total, terms, rays, _, _ = self.shared_step(batch, "train", self.global_step)
        # read by callbacks.nonfinite_guard to name a non-finite term
        self.last_loss_terms = {"total": total.detach(), **{k: v.detach() for k, v in terms.items()}}
        bs = batch.batch_size
        # sync_dist: the logged train values are means over DDP ranks (a no-op on one process)
        self.log("train/loss", total, prog_bar=True, batch_size=bs, sync_dist=True)
        for k, v in terms.items():
            self.log(f"train/loss_{k}", v, batch_size=bs, sync_dist=True)
        self.log("train/rays", rays.valid.sum().float() / bs, batch_size=bs, sync_dist=True)
        return total

    def on_validation_epoch_start(self):
        self._val_sums = {}

    def validation_step(self, batch: SensorBatch, batch_idx: int):
        # fixed masks and rays per validation batch, so epochs are comparable
        total, terms, rays, render, outs = self.shared_step(batch, "val", batch_idx)
        masked = self.ray_masked(rays, outs)
        sums = {"loss": total.detach(), "batches": torch.ones((), device=total.device)}
        sums.update({f"loss_{k}": v.detach() for k, v in terms.items()})
        regions = {"": None}
        if masked is not None:
            regions.update({"_masked": masked, "_visible": ~masked})
        for suffix, region in regions.items():
            for k, v in depth_metrics(render, rays, region).items():
                sums[f"{k}{suffix}"] = v.detach().double()
        sums.update({k: v.detach().double() for k, v in rgb_metrics(render, rays).items()})
        for k, v in sums.items():
            self._val_sums[k] = self._val_sums.get(k, 0) + v.double()

    def on_validation_epoch_end(self):
        if not self._val_sums:
            return
        s = self.reduce_sums(self._val_sums)
        n = s["batches"].clamp_min(1)
        metrics = {"val/loss": s["loss"] / n}
        metrics.update({f"val/{k}": s[k] / n for k in s if k.startswith("loss_")})
        for suffix in ("", "_masked", "_visible"):
            if f"count{suffix}" in s:
                c = s[f"count{suffix}"].clamp_min(1)
                metrics[f"val/depth_l1{suffix}"] = s[f"l1_sum{suffix}"] / c
                metrics[f"val/depth_abs_rel{suffix}"] = s[f"absrel_sum{suffix}"] / c
        if "rgb_count" in s:  # PSNR of the pooled MSE over all validation rays ([0, 1] colours)
            mse = s["rgb_se_sum"] / s["rgb_count"].clamp_min(1)
            metrics["val/rgb_psnr"] = -10.0 * torch.log10(mse.clamp_min(1e-10))
        for k, v in metrics.items():
            self.log(k, v.float(), prog_bar=k in ("val/loss_depth", "val/depth_l1"), sync_dist=False, rank_zero_only=False)

