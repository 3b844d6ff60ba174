"""``train(cfg)``: build everything from the composed Hydra config and fit.

Tests call this directly with a composed config; ``train.py`` is a thin Hydra wrapper.

Resuming: ``resume=auto`` continues from ``<paths.run_dir>/checkpoints/last.ckpt`` when it
exists (and starts fresh otherwise), ``ckpt_path=last`` requires it, ``ckpt_path=<file>`` names
one. The checkpoint holds the weights, optimizer, LR scheduler, loop counters, callback states
(metrics history, non-finite counters, global RNG states) and the train loader's position
(:mod:`unipad.data.samplers`); masks and rays are seeded by the global step
(:mod:`unipad.tasks.seeding`), so a resumed run continues exactly where it stopped.

The end of a run: a resume that finds the budget already reached trains nothing and writes what the
stopped run may have missed (the export, ``summary.json``) from the checkpoint; temp files of the atomic
writers whose writing process is gone are removed when a run starts. SIGTERM / SIGINT stop after the
current step with ``last.ckpt`` at it (:class:`unipad.callbacks.checkpointing.GracefulStop`): one line on stderr,
exit code 143 / 130, and no later stage starts.
"""
from __future__ import annotations

import logging
import os
import re
import sys
import time
from pathlib import Path

import lightning as L
import torch
from hydra.utils import instantiate
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import DictConfig, OmegaConf

from unipad.app.bad_input import EXIT_BAD_INPUT, bad_input_types, one_line_error
from unipad.app.config_checks import check_config, model_config_diff
from unipad.artifacts.checkpoint import peek_checkpoint, remove_stale_temps
from unipad.artifacts.run_folder import lock_run_dir, read_summary, write_run_config, write_summary
from unipad.callbacks.checkpointing import GracefulStop, TrainingInterrupted
from unipad.errors import storage_error

log = logging.getLogger("unipad")

EXIT_NONFINITE = 3        # training aborted by the non-finite guard


def _scalar_metrics(metrics: dict) -> dict[str, float]:
    return {k: float(v) for k, v in metrics.items() if (torch.is_tensor(v) and v.numel() == 1) or isinstance(v, (int, float))}


def checkpoint_dir(cfg: DictConfig) -> Path:
    """Where this run's Lightning checkpoints go (the checkpoint callback's ``dirpath``)."""
    ckpt = (cfg.get("callbacks") or {}).get("checkpoint")
    if ckpt is not None and ckpt.get("dirpath"):
        return Path(ckpt.dirpath)
    return Path(cfg.paths.run_dir) / "checkpoints"


def export_path(cfg: DictConfig) -> Path | None:
    """Where this run's export goes (``callbacks.export``: ``<dirpath>/<filename>``); None when it writes none."""
    export = (cfg.get("callbacks") or {}).get("export")
    if export is None or not export.get("dirpath"):
        return None
    return Path(export.dirpath) / export.filename


def resolve_ckpt_path(cfg: DictConfig) -> str | None:
    """The checkpoint to resume from, from ``ckpt_path`` and ``resume`` (None = fresh start).

    Raises:
        FileNotFoundError: ``ckpt_path`` names a file (or ``last``) that does not exist.
    """
    ckpt_path = cfg.get("ckpt_path")
    last = checkpoint_dir(cfg) / "last.ckpt"
    if ckpt_path is not None:
        if str(ckpt_path) == "last":
            if not last.is_file():
                raise FileNotFoundError(f"ckpt_path=last: no checkpoint at {last} (use resume=auto to start fresh then)")
            return str(last)
        if not Path(ckpt_path).is_file():
            raise FileNotFoundError(f"ckpt_path={ckpt_path}: checkpoint file not found")
        return str(ckpt_path)
    if str(cfg.get("resume", False)) == "auto":
        if last.is_file():
            log.info("resume=auto: continuing from %s", last)
            return str(last)
        log.info("resume=auto: no checkpoint at %s, starting fresh", last)
    return None


def check_same_model(ckpt_path: str, resolved: dict, peeked: dict | None = None) -> None:
    """One ValueError naming the differing keys when the checkpoint was trained with another model config.

    Runs before anything is written, so a refused resume leaves the run folder (its ``config.yaml``
    included) as it was. Checkpoints without a stored config (other tools) are not compared.
    ``peeked``: the checkpoint as :func:`peek_checkpoint` read it (read here when not given).
    """
    stored = (peeked if peeked is not None else peek_checkpoint(ckpt_path)).get("unipad_config")
    if not isinstance(stored, dict):
        return
    diffs = model_config_diff(stored, resolved)
    if diffs:
        raise ValueError(f"ckpt_path={ckpt_path}: the checkpoint was trained with another model ({'; '.join(diffs)}); "
                         "resume it with its own config, or start a new run folder (paths.run_dir=...)")


def best_checkpoint(dirpath: str, monitor: str | None = None, mode: str | None = None,
                    filename: str = "best") -> L.Callback | None:
    """``callbacks.best``: ``<dirpath>/<filename>.ckpt``, rewritten at each validation that improves ``monitor``
    (a logged metric, e.g. ``val/NDS``) in ``mode`` (``max`` or ``min``); None (off) while ``monitor`` is null.

    A full Lightning checkpoint, written atomically like ``last.ckpt``; its best value so far is in every
    checkpoint's callback state, so a resumed run keeps it. ``python eval.py ckpt=RUN/checkpoints/`` scores it
    beside the others.
    """
    from lightning.pytorch.callbacks import ModelCheckpoint

    if monitor in (None, ""):
        return None
    if mode not in ("max", "min"):
        raise ValueError(f"callbacks.best.mode={'null' if mode is None else mode}: expected max or min for "
                         f"callbacks.best.monitor={monitor}")
    return ModelCheckpoint(dirpath=dirpath, filename=filename, monitor=str(monitor), mode=mode, save_top_k=1,
                           save_last=False, enable_version_counter=False, auto_insert_metric_name=False)


def check_best_monitor(cfg: DictConfig, metrics: dict) -> None:
    """``callbacks.best.monitor`` is one of the validation ``metrics``, or one ValueError naming them."""
    best = (cfg.get("callbacks") or {}).get("best")
    monitor = None if best is None else best.get("monitor")
    if monitor and metrics and monitor not in metrics:
        raise ValueError(f"callbacks.best.monitor={monitor}: not a metric this run validates; expected one of "
                         f"{', '.join(sorted(metrics))}")


def _missing_monitor(e: BaseException) -> str | None:
    """Lightning's "ModelCheckpoint(monitor=...) could not find the monitored key" as one line, else None."""
    m = re.search(r"monitor='([^']*)'\)` could not find the monitored key in the returned metrics: \[(.*?)\]", str(e))
    if m is None:
        return None
    logged = sorted(k.strip(" '") for k in m.group(2).split(",") if k.strip(" '").startswith("val/"))
    return (f"callbacks.best.monitor={m.group(1)}: not a metric this run validates; expected one of "
            f"{', '.join(logged) or '(none logged)'}")


def check_writable(run_dir: Path) -> None:
    """Create the run folder and prove it writable, or one ValueError naming ``paths.run_dir``."""
    probe = run_dir / ".unipad-write-test"
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ValueError(f"paths.run_dir={run_dir}: cannot write the run folder ({type(e).__name__}: "
                         f"{e.strerror or e}); expected a writable directory") from None


def progress_bar(setting: bool | str) -> bool:
    """``trainer.enable_progress_bar``: true / false, or ``auto`` = only when stdout is a terminal."""
    if str(setting).lower() == "auto":
        return sys.stdout.isatty()
    if isinstance(setting, bool):
        return setting
    raise ValueError(f"trainer.enable_progress_bar={setting}: expected true, false or auto")


def train(cfg: DictConfig) -> dict[str, float]:
    """Run one job described by ``cfg`` and return its final validation metrics.

    Writes into ``cfg.paths.run_dir``: checkpoints, TensorBoard logs, render PNGs,
    ``metrics.json``, ``pretrained.pt`` (pre-training) and ``config.yaml``.
    """
    check_config(cfg)
    ckpt_path = resolve_ckpt_path(cfg)
    run_dir = Path(cfg.paths.run_dir)
    resolved = OmegaConf.to_container(cfg, resolve=True)
    ckpt_step = None
    if ckpt_path is not None:
        peeked = peek_checkpoint(ckpt_path)
        check_same_model(ckpt_path, resolved, peeked)
        ckpt_step = peeked.get("global_step")
    lock = None
    if rank_zero_only.rank == 0:  # DDP re-runs this function in every rank's process
        check_writable(run_dir)
        lock = lock_run_dir(run_dir)  # before anything in the folder is touched; held until the run ends
    try:
        if lock is not None:
            _remove_stale_temps(cfg)
            write_run_config(run_dir, cfg)  # read by a resume (unipad.app.resume_args), maybe a DDP rank's
        stop = GracefulStop()  # from here on, SIGTERM / SIGINT end the run at a step boundary with last.ckpt at it
        stop.install()
        try:
            return _train(cfg, ckpt_path, ckpt_step, resolved, stop)
        finally:
            stop.restore()
    finally:
        if lock is not None:
            lock.close()  # closing the file releases the lock


def _remove_stale_temps(cfg: DictConfig) -> None:
    """The temp files a killed (or out-of-space) earlier run left in the run, checkpoint and export folders."""
    export = export_path(cfg)
    folders = {Path(cfg.paths.run_dir), checkpoint_dir(cfg)}
    if export is not None:
        folders.add(export.parent)
    for folder in sorted(folders):
        for p in remove_stale_temps(folder):
            log.info("removed %s, a temp file left by a stopped run", p)


def _finish_from_checkpoint(trainer: L.Trainer, task: L.LightningModule, run_dir: Path, ckpt_path: str) -> dict:
    """A resumed run that trained nothing (its budget was reached): write the export it may lack, from the
    checkpoint's weights (loaded by ``fit``), and return the end metrics for ``summary.json``.

    The end metrics are the stored summary's, else the last validation in the checkpoint's metrics history.
    """
    from unipad.callbacks.export_stage import StageExport
    from unipad.callbacks.metrics_file import MetricsFile

    end = dict(read_summary(run_dir).get("end") or {})
    if not end:
        history = next((cb.history for cb in trainer.callbacks if isinstance(cb, MetricsFile) and cb.history), [])
        end = {k: v for k, v in (history[-1] if history else {}).items() if k.startswith("val/")}
    written = [cb.write_missing(trainer, task, end) for cb in trainer.callbacks if isinstance(cb, StageExport)]
    for path in filter(None, written):
        log.warning("%s had reached the step / epoch budget, but %s was missing or older: written from the "
                    "checkpoint (step %d)", ckpt_path, path, trainer.global_step)
    if not any(written):
        log.warning("%s had already reached the step / epoch budget: nothing was trained. To evaluate it: "
                    "python eval.py ckpt=%s; to train on: a larger trainer.max_epochs or trainer.max_steps",
                    ckpt_path, ckpt_path)
    return end


def _train(cfg: DictConfig, ckpt_path: str | None, ckpt_step: int | None, resolved: dict,
           stop: GracefulStop) -> dict[str, float]:
    run_dir = Path(cfg.paths.run_dir)
    t_start = time.perf_counter()

    L.seed_everything(cfg.seed, workers=True, verbose=False)
    datamodule = instantiate(cfg.data)
    # run_config is set afterwards, not passed to instantiate: Hydra would build every _target_ inside it
    # (a second Trainer, data module, loggers and callbacks)
    task = instantiate(cfg.task)
    task.run_config = resolved  # stored in checkpoints and exports
    callbacks = [cb for cb in (instantiate(c) for c in cfg.callbacks.values() if c is not None) if cb is not None]
    callbacks.append(stop)  # a factory (best_checkpoint) may answer None: that callback is off
    loggers = [instantiate(c) for c in (cfg.logger or {}).values() if c is not None]
    for logger in loggers:  # hparams.yaml: the resolved run config (the task itself saves no hyper-parameters)
        logger.log_hyperparams(resolved)
    trainer: L.Trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False,
                                     enable_progress_bar=progress_bar(cfg.trainer.get("enable_progress_bar", True)))
    if cfg.get("threads"):  # after every import the components made (one may set threads itself)
        torch.set_num_threads(int(cfg.threads))

    start: dict[str, float] = {}
    if ckpt_path is not None:
        start = dict(read_summary(run_dir).get("start", {}))  # measured by the interrupted run before its first step
    elif cfg.get("validate_before_fit", False):
        start = _scalar_metrics(trainer.validate(task, datamodule=datamodule, verbose=False)[0])
        check_best_monitor(cfg, start)  # a typo named now, not after the first epoch
        if trainer.is_global_zero:
            write_summary(run_dir, start, {})
    trainer.fit(task, datamodule=datamodule, ckpt_path=ckpt_path)
    final = _scalar_metrics(trainer.callback_metrics)
    if trainer.is_global_zero:
        end = {k: v for k, v in final.items() if k.startswith("val/")}
        if ckpt_path is not None and ckpt_step is not None and trainer.global_step == int(ckpt_step):
            end = _finish_from_checkpoint(trainer, task, run_dir, ckpt_path)  # nothing ran: complete the outputs
        write_summary(run_dir, start, end)
        if start and "val/loss_depth" in start and "val/loss_depth" in final:
            log.info(
                "val/loss_depth: %.4f at start -> %.4f at end (val/depth_l1 %.3f m -> %.3f m)",
                start["val/loss_depth"], final["val/loss_depth"], start.get("val/depth_l1", float("nan")),
                final.get("val/depth_l1", float("nan")),
            )
        for line in closing_lines(cfg, start, end, time.perf_counter() - t_start):
            log.info("%s", line)
        log.info("run folder: %s", os.path.abspath(run_dir))
    stop.raise_if_requested(trainer)  # a signal during the final step: the run finished, the caller still stops
    return final


def closing_lines(cfg: DictConfig, start: dict, end: dict, wall_s: float) -> list[str]:
    """The end of a run's log: its main metric (``optimized_metric``) start -> end, the wall time, the export and
    what to run next with it."""
    metric = cfg.get("optimized_metric") or "val/loss"
    a, b = start.get(metric), end.get(metric)
    lines = [(f"{metric}: {'-' if a is None else f'{a:.4g}'} at start -> {'-' if b is None else f'{b:.4g}'} at end; "
              f"wall time {int(wall_s // 60)} min {wall_s % 60:.0f} s")]
    export = export_path(cfg)
    if export is not None:
        path = os.path.abspath(export)
        lines.append(f"export: {path}")
        task = str((cfg.get("task") or {}).get("_target_", ""))
        if task.endswith("ImagePretrainTask"):
            lines.append(f"next: python train.py modality=camera encoder.init=stage encoder.weights={path}")
        elif task.endswith("PretrainTask"):
            modality = str((cfg.get("recipe") or {}).get("name", "pretrain_lidar")).rpartition("_")[2]
            scored = "" if (cfg.get("task") or {}).get("pretext") else f"; python eval.py ckpt={path}"  # renders
            lines.append(f"next: python train.py task=detection modality={modality} pretrained={path} (or "
                         f"task=segmentation for LiDAR){scored}")
        else:
            lines.append(f"next: python eval.py ckpt={path}; python predict.py ckpt={path} frames=0")
    return lines


def _logs_to_hydra() -> None:
    """Keep stderr for errors: Lightning's own console handler and Python warnings go to the configured logs.

    ``import lightning`` always adds a stderr handler to the ``lightning`` logger; under Hydra its
    records also reach the root logger (console on stdout + ``<run>/train.log``), so each line was
    printed twice. With the root logger configured, that handler is dropped and warnings are
    logged (``py.warnings``) instead of printed to stderr.
    """
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized() or not logging.getLogger().hasHandlers():
        return  # not under the command line (tests call guarded_train directly): leave logging alone
    lightning_log = logging.getLogger("lightning")
    for handler in list(lightning_log.handlers):
        if isinstance(handler, logging.StreamHandler) and getattr(handler, "stream", None) is sys.stderr:
            lightning_log.removeHandler(handler)
    logging.captureWarnings(True)


def guarded_train(cfg: DictConfig) -> dict[str, float]:
    """``train`` for the command line.

    Bad input (a config value, a data file, a checkpoint) ends with one ``error: ...`` line on
    stderr and exit code 2; a run stopped by the non-finite guard with one line and exit code 3; one
    stopped by SIGTERM / SIGINT with ``interrupted by SIGTERM at step N; resume with resume=auto`` and
    exit code 128 + the signal (143 / 130); a ``callbacks.best.monitor`` that validation does not log with one line
    naming the logged metrics (exit code 2). Anything else is a bug and keeps its traceback.
    """
    from hydra.errors import InstantiationException
    from lightning.fabric.utilities.exceptions import MisconfigurationException

    from unipad.callbacks.nonfinite_guard import NonFiniteTrainingError

    _logs_to_hydra()
    try:
        return train(cfg)
    except TrainingInterrupted as e:
        print(str(e), file=sys.stderr)
        raise SystemExit(e.exit_code) from None
    except NonFiniteTrainingError as e:
        print(f"error: {one_line_error(e)}", file=sys.stderr)
        raise SystemExit(EXIT_NONFINITE) from None
    except MisconfigurationException as e:
        line = _missing_monitor(e)
        if line is None:
            raise
        print(f"error: {line}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT) from None
    except bad_input_types() as e:
        root = e
        while isinstance(root, InstantiationException) and root.__cause__ is not None:
            root = root.__cause__
        if isinstance(root, InstantiationException) or not isinstance(root, bad_input_types()):
            raise  # an instantiation failure that is not a bad value: a bug, keep the traceback
        print(f"error: {one_line_error(e)}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT) from None
    except OSError as e:
        line = storage_error(e)
        if line is None:
            raise  # another OS error: a bug or the machine's, keep the traceback
        print(f"error: {line} (free space or give a writable place, then resume with resume=auto)", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT) from None
