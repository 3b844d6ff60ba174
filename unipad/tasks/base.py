"""What the pre-training and fine-tuning LightningModules share.

:class:`TaskBase` (every task): a task calls :meth:`TaskBase.set_optimisation` at the end of its
constructor (once every parameter exists) and gets ``configure_optimizers`` with per-prefix
learning-rate multipliers, the per-step schedule, the resolved run config in every checkpoint,
:meth:`TaskBase.reduce_sums` for validation sums over DDP ranks, and the picture callbacks the task was handed
(``configure_callbacks``). Scoring is the task's evaluator (:mod:`unipad.eval.evaluator`); drawing is the
callbacks'.

:class:`VolumeTask` (pre-training and detection): the modality branches, their fuser and the
projection that make the unified volume; the attribute names (``branches``, ``fuser``,
``projection``) are the checkpoint key prefixes and the ``task.lr_mult`` prefixes.
"""
from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from typing import Any

import lightning as L
import torch
from torch import nn

from unipad.necks.fusion import SumFusion
from unipad.tasks.schedules import planned_total_steps, retarget, schedule_total
from unipad.types import BranchOutput, SensorBatch, VoxelVolume

log = logging.getLogger("unipad")


class TaskBase(L.LightningModule):
    """Base of PretrainTask, SegmentationTask and DetectionTask."""

    def set_optimisation(
        self,
        optimizer: Callable,
        scheduler: Callable | None,
        lr_mult: dict[str, float] | None,
        run_config: dict | None,
    ) -> None:
        """Store the optimiser partial (``f(params) -> Optimizer``), the schedule partial
        (``f(optimizer, total_steps) -> LRScheduler`` or None), ``lr_mult`` (name prefix -> multiplier;
        longest prefix wins; each must match a parameter) and the run config."""
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.lr_mult = {k: float(v) for k, v in (lr_mult or {}).items()}
        names = [n for n, _ in self.named_parameters()]
        for prefix in self.lr_mult:
            if not any(n.startswith(prefix) for n in names):
                raise ValueError(f"task.lr_mult: prefix '{prefix}' matches no parameter of the model")
        self.run_config = run_config

    def param_groups(self) -> list[dict]:
        """Trainable parameters grouped by learning-rate multiplier (``lr_mult``)."""
        groups: dict[float, list] = {}
        for name, p in self.named_parameters():
            if not p.requires_grad:
                continue
            match = max((k for k in self.lr_mult if name.startswith(k)), key=len, default=None)
            groups.setdefault(self.lr_mult.get(match, 1.0), []).append(p)
        base = self.optimizer_factory.keywords.get("lr") if hasattr(self.optimizer_factory, "keywords") else None
        if base is None and len(groups) > 1:
            raise ValueError("task.lr_mult needs task.optimizer.lr to be set")
        return [{"params": ps, **({"lr": base * m} if m != 1.0 else {})} for m, ps in groups.items()]

    def configure_optimizers(self):
        optimizer = self.optimizer_factory(params=self.param_groups())
        if self.scheduler_factory is None:
            return optimizer
        total = int(self.trainer.estimated_stepping_batches)
        scheduler = self.scheduler_factory(optimizer, total_steps=total)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["unipad_config"] = self.run_config

    def on_train_start(self) -> None:
        self._schedule_to_check = self.trainer.global_step > 0  # a resumed fit: checked at its first batch

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        """A resumed run, at its first batch: rebuild the restored schedule for the steps this fit will really have
        made at its end.

        The schedules keep their total in their state, so the restored one would end (``OneCycleLR`` raises
        "Tried to step N times") at the old total when the step budget or the data size changed since the
        checkpoint (``data.frames_per_scene``: each epoch has another number of steps). The step count is kept:
        the rate continues from that step of the schedule for the new total. Not at ``on_train_start``: only the
        first batch's epoch and index say whether Lightning trains the checkpoint's epoch again.
        """
        if not getattr(self, "_schedule_to_check", False):
            return
        self._schedule_to_check = False
        if self.scheduler_factory is None or not self.trainer.lr_scheduler_configs:
            return
        sched = self.trainer.lr_scheduler_configs[0].scheduler
        total, old = planned_total_steps(self.trainer, batch_idx), schedule_total(sched)
        if isinstance(sched, torch.optim.lr_scheduler.OneCycleLR):
            total = max(2, total)  # one_cycle's own minimum
        if old is None or old == total:
            return
        retarget(sched, self.scheduler_factory, total)
        log.info("resume: the lr schedule was built for %d steps; rebuilt for %d (continuing at step %d)",
                 old, total, sched.last_epoch)

    def lr_scheduler_step(self, scheduler, metric) -> None:
        """Step the schedule; past the end of a one-cycle schedule (a step count this fit could not foresee), hold
        its final rate instead of failing the run."""
        if isinstance(scheduler, torch.optim.lr_scheduler.OneCycleLR) and scheduler.last_epoch >= scheduler.total_steps:
            if not getattr(self, "_warned_schedule_end", False):
                log.warning("the lr schedule ended at step %d; training goes on at its final rate",
                            scheduler.total_steps)
                self._warned_schedule_end = True
            return
        super().lr_scheduler_step(scheduler, metric)

    def set_pictures(self, pictures) -> None:
        """The picture callbacks (``callbacks/pictures.py``) this task brings to every trainer it runs in (train.py and
        eval.py alike): Lightning merges :meth:`configure_callbacks` into the trainer's callbacks. ``pictures``: a
        list, or a mapping name -> callback whose None entries are dropped (``task.pictures.bev=null``)."""
        items = pictures.values() if isinstance(pictures, Mapping) else (pictures or [])
        self.pictures = [cb for cb in items if cb is not None]

    def configure_callbacks(self) -> list:
        return list(getattr(self, "pictures", []))

    def reduce_sums(self, sums: dict[str, torch.Tensor | float]) -> dict[str, torch.Tensor]:
        """Per-key float64 sums added over DDP ranks (every rank gets the totals)."""
        keys = sorted(sums)
        vec = torch.stack([torch.as_tensor(sums[k], device=self.device, dtype=torch.float64) for k in keys])
        if self.trainer.world_size > 1:
            vec = self.all_gather(vec).sum(0)
        return dict(zip(keys, vec))


class VolumeTask(TaskBase):
    """Base of the tasks that work on the unified volume (PretrainTask, DetectionTask).

    Args:
        grid: the unified volume's grid.
        branches: modality branches (``lidar``, ``camera``; None entries are dropped), each mapping
            (SensorBatch, generator) -> BranchOutput on ``grid``.
        projection: the projection convs applied to the fused volume.
        fuser: combines the branch volumes (``necks.fusion``: SumFusion or ConcatFusion); None = sum.
    """

    def __init__(self, grid, branches: dict[str, nn.Module], projection: nn.Module, fuser: nn.Module | None = None):
        super().__init__()
        branches = {k: v for k, v in dict(branches).items() if v is not None}
        if not branches:
            raise ValueError("task.branches: expected at least one modality branch (lidar or camera)")
        self.grid = grid
        self.branches = nn.ModuleDict(branches)
        self.projection = projection
        self.fuser = fuser if fuser is not None else SumFusion()

    def encode(
        self, batch: SensorBatch, generator: torch.Generator | None = None
    ) -> tuple[VoxelVolume, list[BranchOutput]]:
        """Input (masked by the branches when they have masks) -> projected unified volume
        [B, C_proj, Z, Y, X] and each branch's output."""
        outs = [branch(batch, generator) for branch in self.branches.values()]
        fused = self.fuser([o.volume.features for o in outs])
        return self.projection(VoxelVolume(fused, self.grid)), outs

    def volume_parts(self) -> dict[str, nn.Module]:
        """Every branch's exported parts plus ``projection``, by export name."""
        parts: dict[str, nn.Module] = {}
        for branch in self.branches.values():
            parts.update(branch.export_parts())
        parts["projection"] = self.projection
        return parts

    def fuser_part(self) -> dict[str, nn.Module]:
        """``{"fuser": ...}`` when the fuser has weights (ConcatFusion), else empty: exported, not handed off."""
        return {"fuser": self.fuser} if any(True for _ in self.fuser.parameters()) else {}
