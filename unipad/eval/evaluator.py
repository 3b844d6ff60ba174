"""What a task's evaluator is, and how an evaluator learns where the validation data comes from.

An evaluator scores one task's validation epoch; the task is handed it (``task.evaluator``, a Hydra
``_target_``) and calls, on every rank:

- ``reset(task)`` at the start of the epoch,
- ``update(task, ...)`` in each ``validation_step`` with that task's outputs (each evaluator documents its own),
- ``compute(task) -> {"val/<name>": tensor}`` at the end of the epoch (the sums over DDP ranks; devkit scoring
  on rank 0, broadcast). The task logs what it returns.

``task`` gives the evaluator the trainer (``task.trainer``) and the DDP reductions (``task.reduce_sums``,
``task.all_gather``); evaluators hold no weights (not ``nn.Module``), so no checkpoint key depends on them.

Data protocol (:func:`devkit_data`): a data module whose frames come from a nuScenes-format data root
(``NuScenesDataModule``, ``SyntheticNuScenesDataModule``) has the attributes ``root`` (the data root),
``version`` (the table folder, e.g. ``v1.0-mini``) and ``val_split`` (a devkit split name, or a list of
scenes); any other data module (plain synthetic data) lacks them, and the devkit scoring is off.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import torch


class Evaluator(Protocol):
    """The calls a task makes on its evaluator (``update``'s arguments are the task's own)."""

    def reset(self, task: Any) -> None: ...

    def compute(self, task: Any) -> dict[str, torch.Tensor]: ...


@dataclass(frozen=True)
class DevkitData:
    """Where nuScenes-format validation frames come from: ``root`` / ``version`` (devkit ``dataroot`` and
    table folder) and ``val_split`` (a devkit split name, a list of scene names, or None)."""

    root: Any
    version: str
    val_split: Any


def devkit_data(datamodule: Any) -> DevkitData | None:
    """The nuScenes data root of ``datamodule`` (the module docstring's protocol), or None (no devkit scoring)."""
    root, version = getattr(datamodule, "root", None), getattr(datamodule, "version", None)
    if root is None or version is None:
        return None
    return DevkitData(root, version, getattr(datamodule, "val_split", None))


def trainer_datamodule(task: Any) -> Any:
    """The data module of the task's trainer (None without a trainer or data module)."""
    trainer = getattr(task, "_trainer", None)
    return getattr(trainer, "datamodule", None) if trainer is not None else None


__all__ = ["DevkitData", "Evaluator", "devkit_data", "trainer_datamodule"]
