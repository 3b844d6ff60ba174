"""After each validation: append its metrics to ``metrics.json`` in the run folder (atomic) and log them as one line;
the file also carries the run's training wall time, summed over the invocations of a resumed run."""
from __future__ import annotations

import logging
import time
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
    """Keeps {"history": [{epoch, step, val/...}], "first": {...}, "last": {...}, "train_s": seconds} on disk.

    ``train_s`` counts from each invocation's ``on_train_start`` and is carried over a resume in the checkpoint
    (this callback's state), so a job interrupted and resumed reports the time of the training it kept, not only
    of its last invocation. Sweep collation (sweeps/collate.py) reads this file from every job folder.
    """

    def __init__(self, filename: str = "metrics.json", prefix: str = "val/"):
        self.filename = filename
        self.prefix = prefix
        self.history: list[dict] = []
        self.train_s_before = 0.0  # the earlier invocations' training time (restored from the checkpoint)
        self._started: float | None = None  # perf_counter at this invocation's on_train_start

    def train_s(self) -> float:
        """Training wall time so far, in seconds, over every invocation of the run."""
        now = 0.0 if self._started is None else time.perf_counter() - self._started
        return self.train_s_before + now

    def state_dict(self):
        return {"history": self.history, "train_s": self.train_s()}

    def load_state_dict(self, state_dict):
        self.history = list(state_dict.get("history", []))
        self.train_s_before = float(state_dict.get("train_s", 0.0))  # checkpoints older than train_s: 0

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._started = time.perf_counter()

    def _write(self, trainer: L.Trainer) -> None:
        write_metrics(Path(trainer.default_root_dir) / self.filename, self.history, self.train_s())  # atomic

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
        self._write(trainer)

    @rank_zero_only
    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # the time after the last validation too, when training went on past it (a run that never validated writes
        # no file; one whose last step validated has just written it)
        if self.history and trainer.global_step > self.history[-1]["step"]:
            self._write(trainer)
