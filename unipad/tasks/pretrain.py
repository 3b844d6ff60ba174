"""Masked volumetric-rendering pre-training (the UniPAD objective) as a LightningModule.

One step: sample rays -> encode the masked input of each modality branch into the unified
volume (branches are summed) -> projection convs -> render depth (and RGB) along the rays
-> L1 losses weighted by ``loss_weights``.

Validation of rendering: the losses and the scores of the evaluator (``evaluator``:
:class:`unipad.eval.render_evaluator.RenderEvaluator`: depth errors over all / masked / visible rays, colour PSNR).

With a ``pretext`` (the ``pretext`` group other than ``render``: occupancy, mae, depth; :mod:`unipad.pretext`)
the same encoders and volume feed that objective instead of the renderer, and its terms and metrics are logged.
"""
from __future__ import annotations

from typing import Any, Callable

import torch
from torch import nn

from unipad.eval.render_evaluator import RenderEvaluator
from unipad.geometry import VolumeGrid
from unipad.losses.depth import depth_net_loss
from unipad.losses.render import render_losses
from unipad.pretext.base import Pretext, PretextInput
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
        renderer: volume renderer (``renderer`` group) with forward(volume, rays, need_rgb, generator);
            None with a ``pretext``.
        rays: ray selection (``rays`` group), called as rays(batch, generator) -> RayBundle; None with a ``pretext``.
        optimizer: partial optimizer ``f(params) -> Optimizer``.
        scheduler: partial ``f(optimizer, total_steps) -> LRScheduler`` stepped per batch, or None.
        loss_weights: weight per loss term, e.g. {"depth": 10, "rgb": 0}.
        seed: base seed of the mask/ray streams.
        lr_mult: learning-rate multiplier per parameter-name prefix, e.g.
            {"branches.camera.backbone": 0.1} (the official camera recipe); longest prefix wins.
        run_config: resolved run config, stored in checkpoints and exports.
        pretext: another objective in place of rendering (:class:`unipad.pretext.base.Pretext`), or None (rendering;
            ``pretext=render``). Its own weights are ``pretext.loss_weights``; ``loss_weights`` is rendering's.
        evaluator: scores the rendering validation (``RenderEvaluator``); None = ``RenderEvaluator()``. Not used with
            a ``pretext`` (the pretext scores itself: ``pretext.metrics``).
    """

    def __init__(
        self,
        grid: VolumeGrid,
        branches: dict[str, nn.Module],
        projection: nn.Module,
        renderer: nn.Module | None,
        rays: Callable[[SensorBatch, torch.Generator], RayBundle] | None,
        optimizer: Callable[..., torch.optim.Optimizer],
        scheduler: Callable[..., Any] | None = None,
        loss_weights: dict[str, float] | None = None,
        seed: int = 0,
        fuser: nn.Module | None = None,
        lr_mult: dict[str, float] | None = None,
        run_config: dict | None = None,
        pretext: Pretext | None = None,
        evaluator: RenderEvaluator | None = None,
    ):
        super().__init__(grid, branches, projection, fuser)
        if pretext is None and (renderer is None or rays is None):
            raise ValueError("task.renderer / task.rays: expected both for the rendering objective (pretext=render)")
        if pretext is not None and renderer is not None:
            raise ValueError("task.renderer: expected null with a pretext other than render (conf/pretext/ sets it)")
        self.renderer = renderer
        self.rays = rays
        self.pretext = pretext
        self._image_levels = _KeepOutput()
        self._camera: str | None = None  # the camera branch's name, for pretexts without needs_volume
        if pretext is not None and pretext.needs_image_features:
            cameras = [name for name, b in self.branches.items() if hasattr(b, "fpn")]
            if not pretext.needs_volume and len(cameras) != 1:
                raise ValueError(f"task.pretext={type(pretext).__name__} reads the camera branch's FPN levels: "
                                 f"expected one camera branch (modality=camera or fusion), got {len(cameras)}")
            self._camera = cameras[0] if cameras else None  # a name: a module attribute would register it twice
            for name in cameras:  # the camera branch's FPN output, kept for the pretext
                self.branches[name].fpn.register_forward_hook(self._image_levels)
        self.loss_weights = {k: float(v) for k, v in (loss_weights or {"depth": 10.0}).items()}
        unknown = set(self.loss_weights) - {"depth", "rgb", "depth_net"}
        if unknown:
            raise ValueError(f"task.loss_weights: unknown term(s) {sorted(unknown)}; expected depth, rgb, depth_net")
        self.seed = int(seed)
        self.set_optimisation(optimizer, scheduler, lr_mult, run_config)
        self.evaluator = evaluator if evaluator is not None else RenderEvaluator()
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
        if self.pretext is not None:
            return self.pretext_step(batch, gen)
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

    def pretext_step(self, batch: SensorBatch, gen: Callable[[str], torch.Generator]):
        """(total, terms, sums) of the pretext on this batch; its draws (query points, target subsets) use the
        ``rays`` stream, which the rendering objective would spend on ray selection."""
        self._image_levels.output = None
        if self.pretext.needs_volume:
            volume, outs = self.encode(batch, gen("mask"))
            image_hw = next((o.image_hw for o in outs if getattr(o, "image_hw", None) is not None), None)
        else:  # the camera branch's backbone + FPN only: no lift, fuser or projection (nothing of them is trained)
            volume, outs = None, []
            _, _, image_hw = self.branches[self._camera].image_levels(batch, gen("mask"))
        with torch.autocast(batch.points.device.type, enabled=False):  # float32, as the render head
            if volume is not None:
                volume = VoxelVolume(volume.features.float(), volume.grid)
            levels = self._image_levels.output
            levels = None if levels is None else [lv.float() for lv in levels]
            res = self.pretext(PretextInput(volume, batch, outs, levels, image_hw, self.grid), gen("pretext"))
        self._image_levels.output = None
        return self.pretext.total(res.terms), res.terms, res.sums

    def export_modules(self) -> dict[str, nn.Module]:
        """The parts handed to fine-tuning, by name (written by the stage-export callback), and the ``renderer``
        (field MLPs) and a weighted fuser, so that the export alone can be evaluated and rendered (fine-tuning
        loads neither by default)."""
        if self.pretext is not None:  # the objective's decoder instead of the renderer (fine-tuning ignores it)
            return {**self.volume_parts(), **self.fuser_part(), "pretext": self.pretext}
        return {**self.volume_parts(), **self.fuser_part(), "renderer": self.renderer}

    # ----- Lightning hooks ----------------------------------------------------------------
    def training_step(self, batch: SensorBatch, batch_idx: int):
        if self.pretext is not None:
            total, terms, _ = self.shared_step(batch, "train", self.global_step)
            self.log_train(total, terms, batch.batch_size)
            return total
        total, terms, rays, _, _ = self.shared_step(batch, "train", self.global_step)
        bs = batch.batch_size
        self.log_train(total, terms, bs)
        self.log("train/rays", rays.valid.sum().float() / bs, batch_size=bs, sync_dist=True)
        return total

    def log_train(self, total: torch.Tensor, terms: dict[str, torch.Tensor], bs: int) -> None:
        """Log a training step's total and terms."""
        # read by callbacks.nonfinite_guard to name a non-finite term
        self.last_loss_terms = {"total": total.detach(), **{k: v.detach() for k, v in terms.items()}}
        # sync_dist: the logged train values are means over DDP ranks (a no-op on one process)
        self.log("train/loss", total, prog_bar=True, batch_size=bs, sync_dist=True)
        for k, v in terms.items():
            self.log(f"train/loss_{k}", v, batch_size=bs, sync_dist=True)

    def on_validation_epoch_start(self):
        self._val_sums = {}
        self.evaluator.reset(self)

    def validation_step(self, batch: SensorBatch, batch_idx: int):
        # fixed masks and rays per validation batch, so epochs are comparable
        if self.pretext is not None:
            total, terms, extra = self.shared_step(batch, "val", batch_idx)
        else:
            total, terms, rays, render, outs = self.shared_step(batch, "val", batch_idx)
        sums = {"loss": total.detach(), "batches": torch.ones((), device=total.device)}
        sums.update({f"loss_{k}": v.detach() for k, v in terms.items()})
        if self.pretext is not None:
            sums.update({f"pretext_{k}": v.detach() for k, v in extra.items()})
        else:
            self.evaluator.update(self, rays, render, self.ray_masked(rays, outs))
        for k, v in sums.items():
            self._val_sums[k] = self._val_sums.get(k, 0) + v.double()

    def on_validation_epoch_end(self):
        if not self._val_sums:
            return
        s = self.reduce_sums(self._val_sums)
        n = s["batches"].clamp_min(1)
        metrics = {"val/loss": s["loss"] / n}
        metrics.update({f"val/{k}": s[k] / n for k in s if k.startswith("loss_")})
        if self.pretext is not None:
            pooled = {k[len("pretext_"):]: v for k, v in s.items() if k.startswith("pretext_")}
            metrics.update({f"val/{k}": v for k, v in self.pretext.metrics(pooled).items()})
        else:
            metrics.update(self.evaluator.compute(self))
        for k, v in metrics.items():
            self.log(k, v.float(), prog_bar=k in ("val/loss_depth", "val/depth_l1"), sync_dist=False, rank_zero_only=False)


class _KeepOutput:
    """A forward hook that keeps the module's last output (``output``); a class, so the task stays picklable."""

    def __init__(self):
        self.output = None

    def __call__(self, module, args, output):
        self.output = output
