"""Lightning checkpointing for exact resume: atomic I/O, the latest-checkpoint callback, resume state.

``AtomicCheckpointIO`` (atomic writes, no non-finite weights, one-line read errors),
``LatestCheckpoint`` (``last.ckpt`` every K steps, at epoch ends and at the end),
``ResumeState`` (train-loader position and global RNG states back into a resumed run) and
``GracefulStop`` (SIGTERM / SIGINT: ``last.ckpt`` at the step reached, then :class:`TrainingInterrupted`).

``AtomicCheckpointIO`` is passed through ``trainer.plugins`` (``conf/trainer/default.yaml``), so
every Lightning checkpoint (``last.ckpt`` every ``checkpoint_every_n_steps`` steps and at each
epoch end) is written by :func:`unipad.artifacts.checkpoint.atomic_torch_save`: a kill during a save leaves
the previous file, never a partial one.
"""
from __future__ import annotations

import logging
import os
import signal
import threading
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

import lightning as L
import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from lightning.fabric.utilities.seed import _collect_rng_states, _set_rng_states
from lightning.pytorch.callbacks import Checkpoint, ModelCheckpoint

from unipad.artifacts.checkpoint import atomic_torch_save, non_finite_tensors, read_checkpoint, remove_stale_temps

log = logging.getLogger("unipad")


class AtomicCheckpointIO(TorchCheckpointIO):
    """``TorchCheckpointIO`` with atomic local writes and validation on both sides.

    Save refuses a checkpoint whose ``state_dict`` holds NaN/Inf (``ValueError``, nothing written).
    Load is :func:`unipad.artifacts.checkpoint.read_checkpoint`: a missing file is a ``FileNotFoundError``, an
    unreadable one (truncated, not a torch file, no ``state_dict``, NaN/Inf weights) a one-line ``ValueError``,
    both naming ``ckpt_path=<file>``.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path: str | os.PathLike, storage_options: Any = None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__}: storage_options is not supported")
        path = Path(path)
        bad = non_finite_tensors(checkpoint.get("state_dict", {}))
        if bad:
            raise ValueError(
                f"checkpoint {path}: non-finite weights in {bad[:3]}{' ...' if len(bad) > 3 else ''}; "
                "refusing to write it (the previous checkpoint is kept)"
            )
        remove_stale_temps(path.parent, path.name)  # left by a process killed mid-save (a live writer's are kept)
        atomic_torch_save(checkpoint, path)  # (with the umask's mode, not mkstemp's 0600)

    def load_checkpoint(
        self,
        path: str | os.PathLike,
        map_location: Callable | Any = lambda storage, loc: storage,
        weights_only: bool | None = None,
    ) -> dict[str, Any]:
        # unipad checkpoints hold plain containers plus the resolved config: weights_only=False
        return read_checkpoint(path, "ckpt_path", map_location=map_location,
                               weights_only=False if weights_only is None else weights_only)


class LatestCheckpoint(ModelCheckpoint):
    """``ModelCheckpoint`` that also keeps ``last.ckpt`` current every ``every_n_steps`` steps and at the end.

    Lightning's ``every_n_train_steps`` excludes ``every_n_epochs``, its epoch-end ``last.ckpt`` is
    written only together with a top-k checkpoint (never with ``save_top_k=0``), and its
    end-of-training save is skipped once any ``last.ckpt`` exists, so a run that stops mid-epoch
    (``max_steps``) would leave a stale latest. Here ``last.ckpt`` is rewritten (atomically, through
    :class:`AtomicCheckpointIO`) whenever ``global_step`` is a multiple of ``every_n_steps``, on
    every trigger of the wrapped ``ModelCheckpoint`` (``every_n_epochs``...), and once more at the
    end of training unless that step was already saved.

    Args:
        every_n_steps: latest-checkpoint period in optimizer steps (0 = off).
        **kwargs: ``ModelCheckpoint`` arguments (``dirpath``, ``save_last`` must stay true, ...).
    """

    def __init__(self, every_n_steps: int | None = 0, **kwargs: Any) -> None:
        if every_n_steps is not None and int(every_n_steps) < 0:
            raise ValueError(f"checkpoint_every_n_steps={every_n_steps}: expected an integer >= 0")
        super().__init__(**kwargs)
        self.every_n_steps = int(every_n_steps or 0)

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        super().on_train_batch_end(trainer, pl_module, outputs, batch, batch_idx)
        if (self.every_n_steps and trainer.global_step % self.every_n_steps == 0
                and not self._should_skip_saving_checkpoint(trainer)):
            self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))

    # Lightning 2.6 writes last.ckpt at an epoch end only when a top-k checkpoint was written at the
    # same step, i.e. never with save_top_k=0: the epoch triggers are kept here for the latest.
    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        super().on_train_epoch_end(trainer, pl_module)
        if self._should_save_on_train_epoch_end(trainer):
            self._save_last_at_epoch_end(trainer)

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        super().on_validation_end(trainer, pl_module)
        if not self._should_save_on_train_epoch_end(trainer):
            self._save_last_at_epoch_end(trainer)

    def _save_last_at_epoch_end(self, trainer: L.Trainer) -> None:
        if (self.save_last and self._every_n_epochs >= 1 and (trainer.current_epoch + 1) % self._every_n_epochs == 0
                and not self._should_skip_saving_checkpoint(trainer)):
            self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.save_last and not self._should_skip_saving_checkpoint(trainer):
            self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))

    def save_latest(self, trainer: L.Trainer) -> None:
        """Write ``last.ckpt`` at the current step unless it is already there (an interrupted run's last save)."""
        if self.save_last and self._last_global_step_saved != trainer.global_step:
            self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))


class TrainingInterrupted(Exception):
    """Training stopped by a signal, with ``last.ckpt`` at ``step``; ``exit_code`` = 128 + the signal number."""

    def __init__(self, signum: int, step: int) -> None:
        self.signum, self.step = int(signum), int(step)
        self.exit_code = 128 + self.signum  # the shell's convention: 143 for SIGTERM, 130 for SIGINT
        super().__init__(f"interrupted by {signal.Signals(self.signum).name} at step {self.step}; "
                         "resume with resume=auto")


class GracefulStop(Checkpoint):
    """SIGTERM / SIGINT end training at the next step boundary, with ``last.ckpt`` at the step reached.

    :meth:`install` replaces both handlers (the run calls it before building anything; it is repeated at
    ``on_train_start``, over Lightning's own SIGTERM handler, whose stop exits 0 without a checkpoint). A
    signal only records a request; the step in progress finishes. Then, after that step's
    ``on_train_batch_end`` (or, at an epoch's last batch, after the epoch end, so validation and its
    checkpoint complete), ``last.ckpt`` is written at the current step through :class:`LatestCheckpoint`
    (when the run has one) and :class:`TrainingInterrupted` is raised: no export is written. A request
    arriving during the run's final step lets the run finish (its export included); the caller raises it
    afterwards (:meth:`raise_if_requested`). A second signal stops at once (SIGINT: ``KeyboardInterrupt``,
    SIGTERM: the default action).

    A ``Checkpoint`` subclass only so that Lightning orders it after the ``ModelCheckpoint`` callbacks
    (their saves of a step come first); it saves nothing itself. Under DDP the ranks agree at every check
    (a max-reduce of the signal number), so a signal to any rank stops all of them at the same step.
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        """Route SIGTERM and SIGINT here (main thread only; the handlers before the first call are kept)."""
        if threading.current_thread() is not threading.main_thread():
            return
        for s in self.SIGNALS:
            current = signal.getsignal(s)
            if s not in self._previous:
                self._previous[s] = current
            signal.signal(s, self._handle)

    def restore(self) -> None:
        """Put back the handlers that were there before :meth:`install`."""
        if threading.current_thread() is not threading.main_thread():
            return
        for s, handler in self._previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        self._previous = {}

    def __getstate__(self) -> dict:  # spawned processes install their own handlers (as Lightning's connector does)
        return {**self.__dict__, "_previous": {}}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is not None:  # the second signal: stop now
            self.restore()
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        self.signum = signum
        log.warning("received %s: stopping after the current step with last.ckpt at it (again: stop at once)",
                    signal.Signals(signum).name)

    def raise_if_requested(self, trainer: L.Trainer) -> None:
        """Raise :class:`TrainingInterrupted` at the trainer's step if a signal came."""
        if self.signum is not None:
            raise TrainingInterrupted(self.signum, trainer.global_step)

    def _agree(self, trainer: L.Trainer) -> bool:
        """Whether any rank got a signal (every rank calls this at the same points: a collective under DDP)."""
        if trainer.world_size > 1:
            got = trainer.strategy.reduce(torch.tensor(self.signum or 0, device=trainer.strategy.root_device),
                                          reduce_op="max")
            self.signum = int(got) or None
        return self.signum is not None

    def _stop(self, trainer: L.Trainer) -> None:
        for cb in trainer.callbacks:
            if isinstance(cb, LatestCheckpoint) and not cb._should_skip_saving_checkpoint(trainer):
                cb.save_latest(trainer)
        self.raise_if_requested(trainer)

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.install()
        if self._agree(trainer):  # a signal while the data and model were built: nothing new to save
            self.raise_if_requested(trainer)

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        steps_done = 0 < trainer.max_steps <= trainer.global_step
        if (self._agree(trainer) and not trainer.fit_loop.epoch_loop.batch_progress.is_last_batch
                and not steps_done):
            self._stop(trainer)

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        steps_done = 0 < trainer.max_steps <= trainer.global_step
        epochs_done = trainer.max_epochs not in (None, -1) and trainer.current_epoch + 1 >= trainer.max_epochs
        if self._agree(trainer) and not steps_done and not epochs_done:
            self._stop(trainer)


class ResumeState(L.Callback):
    """What an exact resume needs beyond Lightning's own restore: the train loader's position and RNG states.

    * Train-loader position: Lightning saves the ``state_dict`` of stateful train loaders
      (:class:`unipad.data.samplers.ResumableDataLoader`) but, in Lightning 2.6, never loads it back
      when ``configure_optimizers`` reads ``trainer.estimated_stepping_batches`` (every unipad task
      does, for its per-step schedule): the train loader is built before the checkpoint is
      restored and not set up again (Lightning issue #20550). This callback reads the saved states
      from the checkpoint and loads them into the train loaders at ``on_train_start``, before the
      first batch is drawn (loading twice is harmless: the state is absolute).
    * Global RNG states (torch, CUDA, numpy, Python): saved with the checkpoint and re-applied at
      the first training batch after a resume, so a mid-epoch resume continues the same streams.
      unipad's own masks and rays do not use them (they are step-seeded,
      :mod:`unipad.tasks.seeding`); this covers anything else that does (e.g. dropout).
    * An epoch-end ``last.ckpt``: its finished epoch is closed (:func:`close_finished_epoch`) and the next epoch
      started as a new one (:func:`start_epoch_afresh`), so steps, epochs and logging steps continue exactly.
    """

    def __init__(self) -> None:
        self._rng: dict[str, Any] | None = None
        self._loader_states: list[dict[str, Any]] | None = None
        self._closed_epoch = False

    def state_dict(self) -> dict[str, Any]:
        return {"rng": _collect_rng_states(include_cuda=True)}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._rng = state_dict.get("rng")

    def on_load_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict[str, Any]) -> None:
        fit = (checkpoint.get("loops") or {}).get("fit_loop") or {}
        self._loader_states = (fit.get("state_dict") or {}).get("combined_loader") or None
        self._closed_epoch = close_finished_epoch(fit)  # before Lightning restores the loops from the same dict

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._closed_epoch:  # the state is the next epoch's start: the epoch loop starts it as a new one
            self._closed_epoch = False
            start_epoch_afresh(trainer)
        states, self._loader_states = self._loader_states, None
        combined = trainer.fit_loop._combined_loader
        if not states or combined is None:
            return
        loaders = [dl for dl in combined.flattened if callable(getattr(dl, "load_state_dict", None))
                   and callable(getattr(dl, "state_dict", None))]
        if len(loaders) != len(states):
            raise ValueError(
                f"resume: the checkpoint has {len(states)} train-loader state(s), this run has {len(loaders)} "
                "stateful train loader(s); the data order cannot be continued"
            )
        for dl, state in zip(loaders, states):
            dl.load_state_dict(state)

    def on_train_batch_start(self, trainer: L.Trainer, pl_module: L.LightningModule, batch: Any, batch_idx: int) -> None:
        if self._rng is None:
            return
        states, self._rng = self._rng, None
        if not states.get("torch.cuda"):
            states = {k: v for k, v in states.items() if k != "torch.cuda"}
        try:
            _set_rng_states(states)
        except (RuntimeError, ValueError) as e:  # e.g. a CUDA checkpoint resumed with another GPU count
            log.warning("resume: could not restore the RNG states (%s); continuing with fresh ones", e)


def start_epoch_afresh(trainer: L.Trainer) -> None:
    """Make the epoch loop of a fit restored at an epoch boundary start its epoch as a new one (not restarting).

    With a step budget Lightning 2.6 restores every checkpoint as "restarting" (``_FitLoop.restarting`` is
    forced for iteration-based training), and an epoch loop whose batch counters are all equal as restarted
    "on last": its first iteration then skips the validation it takes as already run and trains nothing, but
    still adds 1 to ``_batches_that_stepped`` (the logging step). That iteration exists for a checkpoint of
    ``on_validation_end``, written before the step's increment; ``last.ckpt`` of an epoch end
    (:func:`close_finished_epoch`) is written after it, so every later row would be logged one step late.
    Called at ``on_train_start`` (after the loops' restart stage is set, before the epoch loop's reset); with
    ``max_steps=-1`` the loop is not restarting already and this changes nothing.
    """
    epoch_loop = trainer.fit_loop.epoch_loop
    epoch_loop.restarting = False  # (also its validation loop)
    epoch_loop.reset_restart_stage()


def close_finished_epoch(fit_loop: dict[str, Any]) -> bool:
    """Mark an epoch whose end hooks ran as completed in a checkpoint's fit-loop state (in place).

    ``last.ckpt`` written at an epoch end (``on_train_epoch_end``) holds that epoch as processed but not
    completed, with the batch counters at its last batch. Lightning 2.6 restores such a checkpoint
    correctly only when ``max_steps=-1``; with a step budget it counts the finished epoch a second time
    (it runs an empty "epoch end" for it) and a resume with ``max_epochs`` one higher stops at once, with
    a larger budget one epoch is skipped. Here the state becomes that of the next epoch's start: the
    epoch completed, this epoch's batch counters at zero (totals kept). Returns whether it changed anything.
    """
    epochs, batches = fit_loop.get("epoch_progress"), fit_loop.get("epoch_loop.batch_progress")
    if not epochs or not batches:
        return False
    total = epochs["total"]
    at_epoch_end = (total["ready"] == total["started"] == total["processed"] == total["completed"] + 1
                    and batches.get("is_last_batch"))
    if not at_epoch_end:
        return False
    for counts in (epochs["total"], epochs["current"]):
        counts["completed"] = counts["processed"]
    for key in ("epoch_loop.batch_progress", "epoch_loop.scheduler_progress"):
        current = fit_loop.get(key, {}).get("current", {})
        for name in current:
            current[name] = 0
    batches["is_last_batch"] = False
    return True
