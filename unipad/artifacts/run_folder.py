"""The run folder's own small files: ``config.yaml``, ``summary.json``, ``metrics.json`` and the run lock.

* ``config.yaml``: the resolved run config, with ``command_line`` (the run's overrides, set by ``train.py``). Written
  by :func:`write_run_config` when a run starts (and by ``eval.py`` into its output folder); read by a resume
  (:func:`stored_command_line`).
* ``summary.json``: ``{"start": {metric: value}, "end": {metric: value}}``, the validation before the first step
  (``validate_before_fit``) and at the end (:func:`write_summary` / :func:`read_summary`).
* ``metrics.json``: ``{"history": [{"epoch", "step", "val/...": value}], "first": row, "last": row, "train_s": s}``,
  one row per validation (:func:`write_metrics`, after each validation and at the end of training); ``train_s`` is
  the run's training wall time so far, summed over the invocations of a resumed run (each from its
  ``on_train_start``; the work an interruption lost after the last checkpoint is not counted). The sweep tables
  read it from every job (:func:`read_metrics`).
* ``.unipad-run.lock``: the PID of the process that runs in the folder (:func:`lock_run_dir`).

The checkpoints are :mod:`unipad.artifacts.checkpoint`'s, the exports :mod:`unipad.artifacts.export`'s. A run
config stored by an older unipad (in a checkpoint, an export or ``config.yaml``) is read through
:func:`upgrade_run_config`, so eval.py, predict.py and a resume accept it.
"""
from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path
from typing import IO

from omegaconf import DictConfig, OmegaConf

from unipad.artifacts.checkpoint import atomic_path, write_json

CONFIG_NAME = "config.yaml"
SUMMARY_NAME = "summary.json"
METRICS_NAME = "metrics.json"
LOCK_NAME = ".unipad-run.lock"


def write_run_config(folder: Path, cfg: DictConfig) -> Path:
    """``<folder>/config.yaml``: ``cfg`` resolved, atomically (a resume may read it while a DDP rank writes)."""
    path = Path(folder) / CONFIG_NAME
    with atomic_path(path) as tmp:
        tmp.write_text(OmegaConf.to_yaml(cfg, resolve=True))
    return path


def stored_command_line(run: Path) -> list[str] | None:
    """``command_line`` of ``run/config.yaml`` (None when the file or the entry is absent).

    Raises:
        ValueError: the file is not a YAML mapping or its ``command_line`` is not a list of strings.
    """
    import yaml  # omegaconf's own YAML parser

    path = run / CONFIG_NAME
    if not path.is_file():
        return None
    try:
        cfg = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ValueError(f"{path}: unreadable run config ({type(e).__name__}); expected the config.yaml train.py "
                         "writes (delete it to resume with the command line as given)") from None
    if not isinstance(cfg, dict):
        raise ValueError(  # noqa: TRY004 - bad input: one "error:" line, like every other
            f"{path}: expected the run config train.py writes (a mapping), got {type(cfg).__name__}")
    line = cfg.get("command_line")
    if line is None:
        return None
    if not isinstance(line, list) or not all(isinstance(o, str) for o in line):
        raise ValueError(f"{path}: command_line={line!r}: expected a list of override strings")
    return line


def read_summary(run_dir: Path) -> dict:
    """``<run_dir>/summary.json`` (``{}`` when absent or unreadable: a run that never validated)."""
    try:
        return dict(json.loads((Path(run_dir) / SUMMARY_NAME).read_text()))
    except (OSError, ValueError):
        return {}


def write_summary(run_dir: Path, start: dict, end: dict) -> None:
    """``<run_dir>/summary.json`` with the ``start`` and ``end`` metrics, atomically."""
    write_json(Path(run_dir) / SUMMARY_NAME, {"start": start, "end": end})


def write_metrics(path: Path, history: list[dict], train_s: float | None = None) -> None:
    """``metrics.json`` at ``path`` with the validation rows ``history`` (oldest first, not empty) and, when given,
    the training wall time ``train_s`` (seconds), atomically."""
    if not history:
        raise ValueError(f"{path}: no validation row to write; expected at least one")
    out = {"history": history, "first": history[0], "last": history[-1]}
    if train_s is not None:
        out["train_s"] = round(float(train_s), 1)
    write_json(path, out)


def read_metrics(path: Path) -> dict | None:
    """A ``metrics.json`` (None when there is none: a job that never validated), or one ValueError naming the file
    when it is not the JSON object :func:`write_metrics` writes."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        out = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: unreadable metrics file ({type(e).__name__}); expected the metrics.json a run "
                         "writes") from None
    if not isinstance(out, dict):
        raise ValueError(  # noqa: TRY004 - bad input: one "error:" line, like every other
            f"{path}: expected the metrics.json a run writes (an object), got {type(out).__name__}")
    return out


def lock_run_dir(run_dir: Path) -> IO[str]:
    """An exclusive lock on the run folder for this process (an open file; closing it releases the lock), or one
    ValueError naming ``paths.run_dir`` and the PID that holds it: two runs (or resumes) of one folder would
    delete each other's temp files and interleave their checkpoints and metrics. The kernel drops the lock of a
    killed process, so a stale lock file never blocks a resume (the waiting twin is
    :func:`unipad.artifacts.filelock.exclusive_lock`)."""
    f = open(Path(run_dir) / LOCK_NAME, "a+")  # noqa: SIM115 - held open for the run's lifetime
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = f.read().strip() or "?"
        f.close()
        raise ValueError(f"paths.run_dir={run_dir} is in use by PID {holder} (another run or resume of this folder); "
                         "wait for it to end or give another paths.run_dir") from None
    f.seek(0)
    f.truncate()
    f.write(str(os.getpid()))
    f.flush()
    return f


__all__ = ["CONFIG_NAME", "LOCK_NAME", "METRICS_NAME", "SUMMARY_NAME", "lock_run_dir", "read_metrics", "read_summary",
           "stored_command_line", "write_metrics", "write_run_config", "write_summary"]


STUB_ENTRIES = frozenset({".hydra", "train.log", CONFIG_NAME, LOCK_NAME})  # what starting a run writes


def remove_stub(folder: Path) -> bool:
    """Remove ``folder`` when it holds nothing but what starting a run writes (Hydra's ``.hydra/`` and
    ``train.log``, ``config.yaml``, the lock): a run refused at its start leaves no stub folder behind. A folder
    with anything else (a checkpoint, metrics, a file of the user's) is kept. Returns whether it was removed."""
    import shutil

    folder = Path(folder)
    if not folder.is_dir() or any(p.name not in STUB_ENTRIES for p in folder.iterdir()):
        return False
    shutil.rmtree(folder, ignore_errors=True)
    return not folder.exists()

# The task keys that became task.evaluator / task.pictures / task.unet (2026-12-24): old key -> where its value
# goes now (node path; the quick-metric score is also the BEV picture's threshold, as the config files say)
_MOVED = {
    "DetectionTask": {"eval_config": [("evaluator", "eval_config")], "attribute_rule": [("evaluator", "attribute_rule")],
                      "quick_metric_distance": [("evaluator", "quick_metric_distance")],
                      "quick_metric_score": [("evaluator", "quick_metric_score"), ("pictures", "bev", "score_threshold")],
                      "plot_every_n_epochs": [("pictures", "bev", "every_n_epochs")]},
    "SegmentationTask": {"decoder_channels": [("unet", "decoder_channels")], "decoder_blocks": [("unet", "decoder_blocks")],
                         "results_dir": [("evaluator", "results_dir")], "devkit_eval": [("evaluator", "devkit_eval")],
                         "plot_every_n_epochs": [("pictures", "seg", "every_n_epochs")],
                         "head_hidden": [("head", "hidden_channels")], "head_dropout": [("head", "dropout")]},
    "PretrainTask": {},
}
_NODES = {  # the nodes an old config gets: today's config-file values, the moved keys written over them
    "DetectionTask": {
        "evaluator": {"_target_": "unipad.eval.detection_evaluator.DetectionEvaluator", "class_range": "official"},
        "pictures": {"bev": {"_target_": "unipad.callbacks.pictures.DetectionPicture", "every_n_epochs": 1,
                             "score_threshold": 0.3}}},
    "SegmentationTask": {
        "unet": {"_target_": "unipad.encoders.spunet.SparseUNet", "_partial_": True},
        "head": {"_target_": "unipad.heads.segmentation.PointSegHead", "_partial_": True},
        "evaluator": {"_target_": "unipad.eval.segmentation_evaluator.SegmentationEvaluator"},
        "pictures": {"seg": {"_target_": "unipad.callbacks.pictures.SegmentationPicture", "every_n_epochs": 1}}},
    "PretrainTask": {"evaluator": {"_target_": "unipad.eval.render_evaluator.RenderEvaluator"}},
}


# modules that moved (2026-12-24, the package grouped by layer): a stored ``_target_`` in one of them names today's
_MOVED_MODULES = {
    "unipad.checkpoint_io": "unipad.callbacks.checkpointing",
    "unipad.artifacts.checkpoint_io": "unipad.callbacks.checkpointing",
    "unipad.csv_logger": "unipad.loggers.csv_logger", "unipad.wandb_logger": "unipad.loggers.wandb_logger",
    "unipad.run": "unipad.app.run", "unipad.multirun_summary": "unipad.sweeps.multirun_summary",
    "unipad.sweep_job": "unipad.sweeps.sweep_job", "unipad.dense_conv": "unipad.ops.dense_conv",
}


def _moved_targets(node):
    """``node`` with every ``_target_`` of a moved module renamed (the same object when none is)."""
    if isinstance(node, dict):
        out = {k: _moved_targets(v) for k, v in node.items()}
        target = out.get("_target_")
        if isinstance(target, str) and target.rpartition(".")[0] in _MOVED_MODULES:
            module, _, name = target.rpartition(".")
            out["_target_"] = f"{_MOVED_MODULES[module]}.{name}"
        return node if all(out[k] is node[k] for k in node) else out
    if isinstance(node, list):
        out = [_moved_targets(v) for v in node]
        return node if all(a is b for a, b in zip(out, node)) else out
    return node


def upgrade_run_config(config: dict) -> dict:
    """A resolved run config as today's code builds it: ``_target_`` s in modules that moved name today's modules,
    and a config stored before the tasks were handed their evaluator, pictures and U-Net (its task node has
    ``attribute_rule``, ``decoder_channels``, ...) gets those nodes from its own values; any other config is
    returned as it is (the same object). Returns a new dict (``config`` unchanged)."""
    import copy

    config = _moved_targets(config)
    task = config.get("task")
    kind = str(task.get("_target_", "")).rpartition(".")[2] if isinstance(task, dict) else ""
    if kind not in _NODES or all(node in task for node in _NODES[kind]):
        return config
    task = dict(task)
    nodes = {name: copy.deepcopy(default) for name, default in _NODES[kind].items() if name not in task}
    for old, targets in _MOVED[kind].items():
        if old not in task:
            continue
        value = task.pop(old)
        for node, *keys in targets:
            if node in nodes:  # a node the old config already had keeps its own values
                parent = nodes[node]
                for key in keys[:-1]:
                    parent = parent[key]
                parent[keys[-1]] = value
    return {**config, "task": {**task, **nodes}}
