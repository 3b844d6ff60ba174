"""What a task's evaluator is, and how an evaluator learns where the validation data comes from.

An evaluator scores one task's validation epoch; the task is handed it (``task.evaluator``, a Hydra
``_target_``) and calls, on every rank:

- ``reset(task)`` at the start of the epoch,
- ``update(task, ...)`` in each ``validation_step`` with that task's outputs (each evaluator documents its own),
- ``compute(task) -> {"val/<name>": tensor}`` at the end of the epoch (the sums over DDP ranks; devkit scoring
  on rank 0, broadcast). The task logs what it returns.

``task`` gives the evaluator the trainer (``task.trainer``) and the DDP reductions (``task.reduce_sums``,
``task.all_gather``); evaluators hold no weights (not ``nn.Module``), so no checkpoint key depends on them.

Data protocol (:func:`devkit_data`): a data module answers ``devkit_data() -> DevkitData | None``
(``unipad.data.datamodule.SensorDataModule``): where its validation frames sit in a nuScenes-format data root
(``NuScenesDataModule``, ``SyntheticNuScenesDataModule``), or None (plain synthetic data: devkit scoring off).
"""
from __future__ import annotations

from typing import Any, Protocol

import torch

from unipad.types import DevkitData


class Evaluator(Protocol):
    """The calls a task makes on its evaluator (``update``'s arguments are the task's own)."""

    def reset(self, task: Any) -> None: ...

    def compute(self, task: Any) -> dict[str, torch.Tensor]: ...


def devkit_data(datamodule: Any) -> DevkitData | None:
    """``datamodule.devkit_data()`` (the module docstring's protocol), or None (no data module, or one that is not a
    ``SensorDataModule`` and so has no nuScenes tables: no devkit scoring)."""
    answer = getattr(datamodule, "devkit_data", None)
    return answer() if callable(answer) else None


def trainer_datamodule(task: Any) -> Any:
    """The data module of the task's trainer (None without a trainer or data module)."""
    trainer = getattr(task, "_trainer", None)
    return getattr(trainer, "datamodule", None) if trainer is not None else None


__all__ = ["DevkitData", "Evaluator", "devkit_data", "trainer_datamodule"]
