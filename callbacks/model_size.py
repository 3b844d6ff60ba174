"""One log line with the model's size at the start of training (in place of Lightning's summary table).

    model: 3.21 M parameters (3.10 M trainable), 12.8 MB; camera_encoder 2.40 M, view_transform 0.51 M, head 0.30 M

Parts are the task's direct child modules that hold parameters, largest first; a part with no trainable parameter
is marked ``(frozen)``. Lightning's own table (``trainer.enable_model_summary``) is off by default: without an
example input it prints ``Total FLOPs: 0`` and a table longer than the rest of a run's start.
"""
from __future__ import annotations

import logging

import lightning as L
import torch.nn as nn

log = logging.getLogger("unipad")


def _millions(n: int) -> str:
    return f"{n / 1e6:.2f} M" if n >= 10_000 else f"{n}"


def model_size_line(model: nn.Module) -> str:
    """The line logged for ``model`` (see the module docstring)."""
    params = list(model.parameters())
    total = sum(p.numel() for p in params)
    trainable = sum(p.numel() for p in params if p.requires_grad)
    mb = sum(p.numel() * p.element_size() for p in params) / 2**20
    parts = []
    for name, child in model.named_children():
        n = sum(p.numel() for p in child.parameters())
        if n:
            frozen = not any(p.requires_grad for p in child.parameters())
            parts.append((n, f"{name} {_millions(n)}{' (frozen)' if frozen else ''}"))
    by_part = ", ".join(text for _, text in sorted(parts, key=lambda t: -t[0]))
    return (f"model: {_millions(total)} parameters ({_millions(trainable)} trainable), {mb:.1f} MB"
            + (f"; {by_part}" if by_part else ""))


class ModelSize(L.Callback):
    """Logs :func:`model_size_line` once when fitting starts (rank 0)."""

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.is_global_zero:
            log.info(model_size_line(pl_module))
