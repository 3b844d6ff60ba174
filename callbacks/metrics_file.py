"""After each validation: append its metrics to ``metrics.json`` in the run folder (atomic) and log them as one line."""
from __future__ import annotations

import logging
from pathlib import Path

import lightning as L
from lightning.pytorch.utilities import rank_zero_only

from unipad.artifacts.run_folder import write_metrics

log = logging.getLogger("unipad")


def metrics_line(row: dict) -> str:
    """``validation at epoch E, step S: val/a 0.1234, val/b 5.678`` (4 significant digits, keys sorted)."""
    values = ", ".join(f"{k} {v:.4g}" for k, v in sorted(row.items()) if k not in ("epoch", "step"))
    return f"validation at epoch {row['epoch']}, step {row['step']}: {values}"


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
        log.info(metrics_line(row))  # one readable line per validation in train.log (the progress bar is not)
        self.history.append(row)
        write_metrics(Path(trainer.default_root_dir) / self.filename, self.history)  # atomic
