"""Learning-rate schedules as Hydra partials: ``f(optimizer, total_steps) -> LRScheduler`` (stepped per batch),
and their total on a resume.

A schedule's shape is fixed by its total step count, which is part of its saved state: a resumed run whose step
budget or data size changed rebuilds it for :func:`planned_total_steps` with :func:`retarget` (``TaskBase``).
"""
from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch.optim.lr_scheduler import LambdaLR, LRScheduler, OneCycleLR


class WarmupCosineFactor:
    """The lr factor of :func:`warmup_cosine` at a step. An object, not a closure: ``LambdaLR`` saves and restores
    its attributes (the total included) with the scheduler state."""

    def __init__(self, total_steps: int, warmup_steps: int, warmup_ratio: float, min_lr_ratio: float) -> None:
        self.total_steps = int(total_steps)
        self.warmup_steps = max(0, min(int(warmup_steps), self.total_steps - 1))
        self.warmup_ratio, self.min_lr_ratio = float(warmup_ratio), float(min_lr_ratio)

    def __call__(self, step: int) -> float:
        if step < self.warmup_steps:
            return self.warmup_ratio + (1.0 - self.warmup_ratio) * step / max(1, self.warmup_steps)
        progress = min(1.0, (step - self.warmup_steps) / max(1, self.total_steps - self.warmup_steps))
        return self.min_lr_ratio + (1.0 - self.min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def warmup_cosine(
    optimizer: torch.optim.Optimizer,
    total_steps: int,
    warmup_steps: int = 500,
    warmup_ratio: float = 1.0 / 3.0,
    min_lr_ratio: float = 1e-3,
) -> LRScheduler:
    """Linear warm-up from ``warmup_ratio * lr`` then cosine decay to ``min_lr_ratio * lr`` (camera recipe)."""
    return LambdaLR(optimizer, WarmupCosineFactor(total_steps, warmup_steps, warmup_ratio, min_lr_ratio))


def one_cycle(
    optimizer: torch.optim.Optimizer,
    total_steps: int,
    max_lr: float = 2e-4,
    pct_start: float = 0.4,
    div_factor: float = 10.0,
    final_div_factor: float = 1e4,
) -> LRScheduler:
    """One-cycle cosine schedule with cyclic momentum (LiDAR recipe: 2e-5 -> 2e-4 -> 2e-9).

    ``max_lr`` is the peak of a group at the optimizer's base lr; a group whose lr was scaled (the
    task's ``lr_mult``) peaks at the same multiple of it, so per-group multipliers survive the schedule.
    """
    base = float(optimizer.defaults["lr"])
    peaks = [max_lr * float(g["lr"]) / base for g in optimizer.param_groups] if base > 0 else max_lr
    return OneCycleLR(
        optimizer,
        max_lr=peaks,
        total_steps=max(2, int(total_steps)),
        pct_start=pct_start,
        div_factor=div_factor,
        final_div_factor=final_div_factor,
        anneal_strategy="cos",
    )


def schedule_total(sched: LRScheduler) -> int | None:
    """The step count a schedule of this module was built for (None for any other scheduler)."""
    if isinstance(sched, OneCycleLR):
        return int(sched.total_steps)
    if isinstance(sched, LambdaLR) and isinstance(sched.lr_lambdas[0], WarmupCosineFactor):
        return sched.lr_lambdas[0].total_steps
    return None


def retarget(sched: LRScheduler, factory: Callable[..., LRScheduler], total: int) -> None:
    """Rebuild ``sched`` (made by ``factory``, restored from a checkpoint) in place for ``total`` steps.

    Its step count (``last_epoch``) and the optimizer's current rates are kept: the next step continues at that
    step of the schedule for the new total. The shape depends on the total and the factory's arguments only, so
    the new one is built on a stand-in optimizer and its shape copied over.
    """
    dummy = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=sched.optimizer.defaults["lr"])
    fresh = factory(dummy, total_steps=total)
    if isinstance(sched, OneCycleLR):
        sched.total_steps, sched._schedule_phases = fresh.total_steps, fresh._schedule_phases
    elif schedule_total(sched) is not None:
        for fn in sched.lr_lambdas:
            fn.__dict__.update(fresh.lr_lambdas[0].__dict__)
    else:
        raise TypeError(f"retarget: {type(sched).__name__} is not a schedule of unipad.tasks.schedules")


def planned_total_steps(trainer, batch_idx: int | None = None) -> int:
    """The optimizer steps the fit will have made when it ends.

    A fresh run (``batch_idx`` None): Lightning's ``estimated_stepping_batches``. A resumed one, asked at its first
    training batch (``batch_idx``: that batch's index in ``trainer.current_epoch``): the restored ``global_step`` plus
    the rest of this epoch and the later epochs up to ``max_epochs`` with this run's data (which may have changed size
    since the checkpoint), all capped by ``max_steps``. Asked at the first batch, not at the fit's start: only then is
    it known whether Lightning trains the checkpoint's epoch again or goes on with the next one (a checkpoint at the
    end of an epoch that validated, with validation every N > 1 epochs, goes on; the restored counters look alike).
    """
    estimate = trainer.estimated_stepping_batches
    batches = trainer.num_training_batches
    if batch_idx is None or math.isinf(batches) or trainer.max_epochs in (None, -1):
        return max(1, int(min(estimate, trainer.max_steps if trainer.max_steps != -1 else estimate)))
    accumulate = max(1, int(trainer.accumulate_grad_batches))
    per_epoch = math.ceil(batches / accumulate)
    left = math.ceil(max(0, batches - int(batch_idx)) / accumulate)
    total = trainer.global_step + left + max(0, trainer.max_epochs - trainer.current_epoch - 1) * per_epoch
    return int(min(total, trainer.max_steps)) if trainer.max_steps != -1 else int(total)
