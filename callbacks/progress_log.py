"""One progress line every N optimizer steps when the progress bar is off (a job not on a terminal).

``trainer.enable_progress_bar=auto`` (unipad/app/run.py) turns the bar off when stdout is not a terminal, e.g. a
cluster job or ``python train.py > out.txt``; between validations such a run would print nothing. This callback
then logs, to the ``unipad`` logger (stdout and ``train.log``), every ``every_n_steps`` optimizer steps::

    epoch 1/12 step 40/3000 loss 1.234 lr 2.0e-04 0.50 s/step ETA 24m40s

``epoch`` counts from 1 of ``trainer.max_epochs``; ``step`` is the global optimizer step of the run's total
(``trainer.estimated_stepping_batches``, which a resumed run keeps); ``loss`` is the last logged ``train/loss``;
``lr`` the largest learning rate of the first optimizer's parameter groups (the base rate; ``lr_mult`` groups
are lower); ``s/step`` the mean wall time per step since the previous line, validation and epoch boundaries
excluded; ``ETA`` the remaining steps at that rate (training only). A missing or non-finite value prints as
``-`` / ``nan``, never an error. With the progress bar on, or ``every_n_steps=0``, it prints nothing.
"""
from __future__ import annotations

import logging
import math
import time
from typing import Any

import lightning as L

log = logging.getLogger("unipad")


def format_duration(seconds: float) -> str:
    """``45s``, ``12m34s``, ``3h05m``, ``2d03h`` (rounded down); ``-`` for a negative or non-finite value."""
    if not math.isfinite(seconds) or seconds < 0:
        return "-"
    s = int(seconds)
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    if s < 86400:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 86400}d{s % 86400 // 3600:02d}h"


def _number(value: Any, spec: str) -> str:
    """``value`` (a float or one-element tensor) formatted with ``spec``; ``-`` when missing or not a number."""
    try:
        v = float(value.item() if hasattr(value, "item") else value)
    except (TypeError, ValueError, RuntimeError):
        return "-"
    return format(v, spec) if math.isfinite(v) else str(v)  # nan / inf as such


def progress_line(epoch: int, max_epochs: int | None, step: int, total_steps: float | None, loss: Any, lr: Any,
                  sec_per_step: float | None) -> str:
    """The line itself: ``epoch e/E step s/S loss 1.234 lr 2.0e-04 0.61 s/step ETA 12m34s``.

    Args:
        epoch: 1-based epoch; ``max_epochs`` None or < 1 prints it without a total.
        step: global optimizer steps done; ``total_steps`` None, non-finite or < 1 prints no total and no ETA.
        loss, lr: numbers, one-element tensors or None (printed as ``-``).
        sec_per_step: mean seconds per step (None: ``-`` and no ETA).
    """
    known_total = total_steps is not None and math.isfinite(total_steps) and total_steps >= 1
    parts = [f"epoch {epoch}/{max_epochs}" if max_epochs and max_epochs > 0 else f"epoch {epoch}",
             f"step {step}/{int(total_steps)}" if known_total else f"step {step}",
             f"loss {_number(loss, '.4g')}", f"lr {_number(lr, '.1e')}"]
    rate_known = sec_per_step is not None and math.isfinite(sec_per_step)
    parts.append(f"{sec_per_step:.2f} s/step" if rate_known else "- s/step")
    eta = max(0, int(total_steps) - step) * sec_per_step if (known_total and rate_known) else math.nan
    parts.append(f"ETA {format_duration(eta)}")
    return " ".join(parts)


class ProgressLog(L.Callback):
    """Log :func:`progress_line` every ``every_n_steps`` optimizer steps while the progress bar is off.

    Args:
        every_n_steps: steps between lines (0 = never); the config default is ``trainer.log_every_n_steps``.
        loss_key: the ``callback_metrics`` key of the training loss.
    """

    def __init__(self, every_n_steps: int = 10, loss_key: str = "train/loss") -> None:
        if isinstance(every_n_steps, bool) or not isinstance(every_n_steps, int) or every_n_steps < 0:
            raise ValueError(f"callbacks.progress_log.every_n_steps={every_n_steps!r}: expected an integer >= 0")
        self.every_n_steps = every_n_steps
        self.loss_key = loss_key
        self.active = False
        self._clock: float | None = None  # wall time of the last step end (None: paused, e.g. by a validation)
        self._seconds = 0.0  # step time since the last line
        self._steps = 0  # optimizer steps since the last line
        self._last_step = 0

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # the bar's state is what unipad.app.run decided (trainer.enable_progress_bar=auto: a terminal or not)
        self.active = self.every_n_steps > 0 and trainer.progress_bar_callback is None and trainer.is_global_zero
        self._last_step = trainer.global_step
        self._seconds, self._steps = 0.0, 0

    def _resume_clock(self, *_: Any) -> None:
        self._clock = time.perf_counter()

    on_train_epoch_start = _resume_clock
    on_validation_end = _resume_clock  # validation time is not step time

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        if not self.active:
            return
        now = time.perf_counter()
        if self._clock is not None:
            self._seconds += now - self._clock
        self._clock = now
        step = trainer.global_step
        if step == self._last_step:  # gradient accumulation: no optimizer step yet
            return
        self._steps += step - self._last_step
        self._last_step = step
        if step % self.every_n_steps:
            return
        rate = self._seconds / self._steps if self._steps else None
        log.info(progress_line(trainer.current_epoch + 1, trainer.max_epochs, step, _total_steps(trainer),
                               trainer.callback_metrics.get(self.loss_key), _learning_rate(trainer), rate))
        self._seconds, self._steps = 0.0, 0


def _total_steps(trainer: L.Trainer) -> float | None:
    """The run's total optimizer steps (inf without a budget), or None when Lightning cannot tell."""
    try:
        return float(trainer.estimated_stepping_batches)
    except Exception:  # noqa: BLE001 - a progress line must never stop training
        return None


def _learning_rate(trainer: L.Trainer) -> float | None:
    """Largest learning rate over the first optimizer's parameter groups (None without an optimizer)."""
    groups = trainer.optimizers[0].param_groups if trainer.optimizers else []
    rates = [g["lr"] for g in groups if isinstance(g.get("lr"), (int, float))]
    return max(rates) if rates else None
