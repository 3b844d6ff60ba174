"""Append validation metrics to ``metrics.json`` in the run folder after each validation (atomic)."""
from __future__ import annotations

import json
import os
from pathlib import Path

import lightning as L
from lightning.pytorch.utilities import rank_zero_only


class MetricsFile(L.Callback):
    """Keeps {"history": [{epoch, step, val/...}], "first": {...}, "last": {...}} on disk.

    Sweep collation (sweeps/collate.py) reads this file from every job folder.
    """

    def __init__(self, filename: str = "metrics.json", prefix: str = "val/"):
        self.filename = filename
        self.prefix = prefix
        self.history: list[dict] = []

    def state_dict(self):
        return {"history": self.history}

    def load_state_dict(self, state_dict):
        self.history = list(state_dict.get("history", []))

    @rank_zero_only
    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking:
            return
        row = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith(self.prefix) and v.numel() == 1}
        if not row:
            return
        row.update(epoch=trainer.current_epoch, step=trainer.global_step)
        self.history.append(row)
        out = {"history": self.history, "first": self.history[0], "last": self.history[-1]}
        path = Path(trainer.default_root_dir) / self.filename
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(out, indent=2))
        os.replace(tmp, path)
