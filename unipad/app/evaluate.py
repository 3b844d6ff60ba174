"""Evaluate any saved model: rebuild it from the run config the file carries, load every part, validate.

    python eval.py ckpt=<run>/checkpoints/last.ckpt            # a Lightning checkpoint: the whole task
    python eval.py ckpt=<run>/finetuned.pt data.root=/data/nuscenes data.version=v1.0-trainval
    python eval.py ckpt=<run>/pretrained.pt data=synthetic_nuscenes out=outputs/eval/pre
    python eval.py ckpt=<run>/checkpoints/                     # every checkpoint of the folder, in step order

Saved models (:func:`unipad.artifacts.saved.read_saved`): a Lightning ``.ckpt`` holds the task's whole ``state_dict``; an export
(``pretrained.pt`` of a pre-training, ``finetuned.pt`` of a fine-tune) holds named parts
(``export_modules`` of the task: encoders, FPN, view transform, projection, renderer or head). Both hold
the resolved run config, so no config has to be given.

Overrides (:func:`saved_run_config`): ``key=value`` sets a key of the stored config (``+key=value`` adds
one); ``group=option`` for a config group whose node is a top-level key (``data=nuscenes``,
``logger=csv``) recomposes that node from ``conf/`` with the run's own command line (stored as
``command_line``) plus the given overrides. Paths of the training run folder are redirected to the
output folder (``out=``, default ``<run folder>/eval_<file stem>``); ``pretrained`` is dropped (the
weights come from the file). The model nodes must stay those the file was trained with.

Outputs in ``out``: ``metrics.json`` (the validation metrics, the file, its kind and step),
``config.yaml``, ``eval.log``, and what validation writes (devkit results and ``metrics_summary.json``
under ``detection/``, lidarseg predictions, BEV plots).

A folder (:func:`evaluate_all`, OpenPCDet's ``--eval_all``): every ``*.ckpt`` in it (``last.ckpt``, the opt-in
``best.ckpt``, each epoch's with ``callbacks.epochs.every_n_epochs=1``) in step order, each into
``out/<file stem>/`` (default ``out=<run folder>/eval_checkpoints``), then the collated ``out/checkpoints.json``
(one row per file: file, step, metrics or the error) and ``out/checkpoints.md`` (a table of the main metrics).
"""
from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, ListConfig, OmegaConf, open_dict
from torch import nn

from unipad.app.config_checks import check_config, model_config_diff
from unipad.artifacts.checkpoint import atomic_path, peek_checkpoint, write_json
from unipad.artifacts.places import check_writable_folder
from unipad.artifacts.run_folder import write_run_config
from unipad.artifacts.saved import SavedModel, read_saved

log = logging.getLogger("unipad")

# compose(overrides) -> the composed train config (conf/train.yaml), as `python train.py <overrides>` would see it
ComposeFn = Callable[[list[str]], DictConfig]


def default_out_dir(saved: SavedModel, what: str = "eval") -> Path:
    """``<run folder>/<what>_<file stem>``: the run folder is the file's folder (its parent for checkpoints/)."""
    folder = saved.path.resolve().parent
    if folder.name == "checkpoints":
        folder = folder.parent
    return folder / f"{what}_{saved.path.stem}"


def _key(override: str) -> str:
    return override.partition("=")[0].lstrip("+~")


def _redirect(node: Any, old: str, new: str) -> Any:
    """Every string under ``node`` that is ``old`` or starts with ``old/``, with that prefix replaced by ``new``."""
    if isinstance(node, dict):
        return {k: _redirect(v, old, new) for k, v in node.items()}
    if isinstance(node, list):
        return [_redirect(v, old, new) for v in node]
    if isinstance(node, str) and (node == old or node.startswith(old.rstrip("/") + "/")):
        return new + node[len(old):]
    return node


def saved_run_config(saved: SavedModel, overrides: Sequence[str], out: Path,
                     compose_fn: ComposeFn | None = None) -> DictConfig:
    """The stored run config with ``overrides`` applied, writing into ``out`` (see the module docstring).

    Raises:
        ValueError: a malformed override, an unknown key, a group that cannot be recomposed, or overrides that
            change the model the file was trained with.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    stored = saved.config
    try:
        parsed = OverridesParser.create().parse_overrides([str(o) for o in overrides])
    except HydraException as e:
        raise ValueError(f"overrides {list(overrides)}: {str(e).splitlines()[0]}") from None
    plain = [o for o in parsed if "." not in o.key_or_group and isinstance(o.value(), str) and not o.is_delete()
             and not o.is_add()]
    groups = [o for o in plain if isinstance(stored.get(o.key_or_group), dict)]  # a group stored as a node: data=...
    whole = [o for o in plain if o.key_or_group not in stored]  # a group with no node of its own: preset=, modality=
    config = dict(stored)
    if groups or whole:
        line = stored.get("command_line")
        if line is None or compose_fn is None:
            g = (groups or whole)[0]
            raise ValueError(f"{g.key_or_group}={g.value()}: this file stores no command line to recompose the "
                             f"'{g.key_or_group}' group from (written before command_line was stored); set its keys "
                             f"instead ({g.key_or_group}.KEY=...)")
        mine = {o.key_or_group for o in groups + whole}
        fresh = compose_fn([o for o in line if _key(o) not in mine] + [o.input_line for o in groups + whole]
                           + [f"paths.run_dir={out}"])
        if whole:  # the run recomposed as a whole; the model check below refuses one that another model would be
            config = {**OmegaConf.to_container(fresh, resolve=True), "command_line": line}
        for o in groups:
            config[o.key_or_group] = OmegaConf.to_container(fresh[o.key_or_group], resolve=True)
    old_run = str(stored.get("paths", {}).get("run_dir", ""))
    if old_run:
        config = _redirect(config, old_run, str(out))
    cfg = OmegaConf.create(config)
    OmegaConf.set_struct(cfg, True)
    for o in parsed:
        if any(o is g for g in groups + whole):
            continue
        key = o.key_or_group
        if o.is_delete():
            raise ValueError(f"~{key}: deleting keys is not supported here; set the key to null instead")
        if not o.is_add() and OmegaConf.select(cfg, key, default="__missing__") == "__missing__":
            raise ValueError(f"{key}: not a key of the run config stored in {saved.path} (use +{key}=... to add one)")
        value = o.value()
        OmegaConf.update(cfg, key, OmegaConf.to_container(value) if isinstance(value, (DictConfig, ListConfig))
                         else value, merge=True, force_add=o.is_add())
    with open_dict(cfg):
        cfg.paths.run_dir = str(out)
        if "pretrained" in cfg.task:
            cfg.task.pretrained = None  # the weights come from the file, not from the training run's hand-off
        cfg.pretrained = None
        cfg.finetune = None
    diffs = model_config_diff(stored, OmegaConf.to_container(cfg, resolve=True))
    if diffs:
        raise ValueError(f"ckpt={saved.path}: the overrides change the model it was trained with ({'; '.join(diffs)})")
    with open_dict(cfg):
        _no_backbone_init(cfg)
        cfg.allow_frozen_random_init = True  # frozen stages come from the checkpoint, not from an init file
    return cfg


def _no_backbone_init(node: DictConfig) -> None:
    """Rebuild image backbones without their initialisation file (``encoder.init=file|stage``): every weight comes
    from the checkpoint, and the training run's init file may have moved since. Its frozen stages are loaded too."""
    if str(node.get("_target_", "")).endswith("camera_convnext.ConvNeXt") and node.get("init", "random") != "random":
        node.init, node.weights = "random", None
    for _, value in node.items_ex(resolve=False):  # not resolving: a '???' value is check_config's to name
        if isinstance(value, DictConfig):
            _no_backbone_init(value)


def uncovered_keys(task: nn.Module, parts: dict[str, nn.Module]) -> list[str]:
    """Weights training changes (parameters, normalisation statistics) that no part of ``parts`` holds.

    Constant buffers built from the config (image mean / std, class weights of the loss) are not weights.
    """
    covered = {id(t) for m in parts.values() for t in [*m.parameters(), *m.buffers()]}
    named = dict(task.named_parameters())
    for mod_name, module in task.named_modules():
        if isinstance(module, nn.modules.batchnorm._NormBase):
            named.update({f"{mod_name}.{k}": b for k, b in module.named_buffers(recurse=False)})
    return sorted(k for k, t in named.items() if id(t) not in covered)


def load_weights(task: nn.Module, saved: SavedModel) -> list[str]:
    """Load every weight of ``saved`` into ``task`` (strict: missing, unexpected and mis-shaped keys fail).

    Returns the loaded part names (``["task"]`` for a Lightning checkpoint).
    """
    def failed(what: str, e: Exception) -> ValueError:
        first = str(e).strip().splitlines()
        return ValueError(f"ckpt={saved.path}: {what} does not fit this model ({' '.join(first[:2])[:300]})")

    if saved.kind == "checkpoint":
        try:
            task.load_state_dict(saved.weights, strict=True)
        except RuntimeError as e:
            raise failed("the checkpoint's state_dict", e) from None
        return ["task"]
    modules = task.export_modules()
    extra = sorted(set(saved.weights) - set(modules))
    if extra:
        raise ValueError(f"ckpt={saved.path}: part(s) {extra} are not in this model ({sorted(modules)})")
    absent = sorted(set(modules) - set(saved.weights))
    if absent:
        raise ValueError(f"ckpt={saved.path}: holds parts {sorted(saved.weights)}; the model's {absent} would stay at "
                         "their random initial weights (an export of an older unipad?); evaluate a .ckpt instead")
    for name, module in modules.items():
        try:
            module.load_state_dict(saved.weights[name], strict=True)
        except RuntimeError as e:
            raise failed(f"part '{name}'", e) from None
    left = uncovered_keys(task, modules)
    if left:
        raise ValueError(f"ckpt={saved.path}: the export holds no value for {len(left)} model key(s), e.g. {left[:3]}")
    return sorted(modules)


@dataclass
class Loaded:
    """A saved model rebuilt: its config (writing into ``out``), the task with every weight loaded, the data."""

    saved: SavedModel
    cfg: DictConfig
    task: Any
    datamodule: Any
    out: Path


def load_saved(ckpt: str | os.PathLike, overrides: Sequence[str] = (), out: str | os.PathLike | None = None,
               compose_fn: ComposeFn | None = None, what: str = "eval") -> Loaded:
    """Read ``ckpt``, build its config with ``overrides``, the data module and the task; load the weights."""
    saved = read_saved(ckpt)
    out_dir = Path(out) if out is not None else default_out_dir(saved, what)
    check_writable_folder("out", str(out_dir))  # a file there, or a read-only place: one line, before any work
    cfg = saved_run_config(saved, overrides, out_dir, compose_fn)
    check_config(cfg)
    datamodule = instantiate(cfg.data)
    task = instantiate(cfg.task)
    task.run_config = OmegaConf.to_container(cfg, resolve=True)
    parts = load_weights(task, saved)
    log.info("loaded %s (%s, step %s): %s", saved.path, saved.kind, saved.step, ", ".join(parts))
    return Loaded(saved, cfg, task, datamodule, out_dir)


def evaluate(ckpt: str | os.PathLike, overrides: Sequence[str] = (), out: str | os.PathLike | None = None,
             compose_fn: ComposeFn | None = None) -> dict[str, float]:
    """Validate the saved model on its (or the overridden) validation data; writes ``<out>/metrics.json``."""
    import lightning as L

    loaded = load_saved(ckpt, overrides, out, compose_fn, "eval")
    cfg, out_dir = loaded.cfg, loaded.out
    out_dir.mkdir(parents=True, exist_ok=True)
    write_run_config(out_dir, cfg)
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    trainer = instantiate(cfg.trainer, callbacks=[], logger=False, enable_checkpointing=False,
                          enable_progress_bar=False, enable_model_summary=False)
    results = trainer.validate(loaded.task, datamodule=loaded.datamodule, verbose=False)
    metrics = {k: float(v) for k, v in (results[0] if results else {}).items()}
    write_json(out_dir / "metrics.json", {"ckpt": str(loaded.saved.path), "kind": loaded.saved.kind,
                                          "step": loaded.saved.step, "metrics": metrics})
    width = max((len(k) for k in metrics), default=0)
    log.info("evaluation of %s:\n%s", loaded.saved.path, "\n".join(f"  {k:<{width}}  {v:.4f}"
                                                                   for k, v in sorted(metrics.items())))
    log.info("wrote %s", out_dir / "metrics.json")
    return metrics


# the table's columns after the run's optimized_metric, where the task logs them (checkpoints.json has them all)
HEADLINE_METRICS = ("val/NDS", "val/mAP", "val/miou_devkit", "val/miou", "val/depth_abs_rel", "val/depth_l1",
                    "val/rgb_psnr", "val/loss")


def checkpoints_in(folder: str | os.PathLike) -> list[tuple[Path, int | None, dict]]:
    """The Lightning checkpoints of ``folder`` (``*.ckpt``; no temp or hidden files) as (file, step, stored run
    config), in step order, then by name; a file whose step cannot be read (corrupt) comes last.

    The step and config are read without loading the weights. Raises ``ValueError`` (naming ``ckpt=``) when the
    folder holds no checkpoint.
    """
    folder = Path(folder)
    files = sorted(p for p in folder.glob("*.ckpt") if p.is_file() and not p.name.startswith("."))
    if not files:
        raise ValueError(f"ckpt={folder}: no checkpoint (*.ckpt) in the folder; expected a run's checkpoints/ "
                         "folder or one file")
    rows = []
    for path in files:
        peeked = peek_checkpoint(str(path))
        step = peeked.get("global_step")
        config = peeked.get("unipad_config")
        rows.append((path, None if step is None else int(step), config if isinstance(config, dict) else {}))
    return sorted(rows, key=lambda r: (r[1] is None, r[1] or 0, r[0].name))


def collated_table(rows: Sequence[dict], first: str | None = None) -> str:
    """A Markdown table of ``rows`` (:func:`evaluate_all`'s): file, step, then ``first`` and the
    ``HEADLINE_METRICS`` any row has (4 decimals; a failed row shows its error)."""
    present = {k for r in rows for k in r.get("metrics", {})}
    columns = [k for k in dict.fromkeys([first, *HEADLINE_METRICS]) if k in present]
    lines = ["| file | step | " + " | ".join(columns) + " |", "|---|---:|" + "---:|" * len(columns)]
    for r in rows:
        step = "-" if r.get("step") is None else str(r["step"])
        cells = ([f"{r['metrics'][k]:.4f}" if k in r["metrics"] else "-" for k in columns] if "metrics" in r
                 else [f"error: {r['error']}"] + [""] * max(0, len(columns) - 1))
        lines.append(f"| {r['file']} | {step} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def evaluate_all(folder: str | os.PathLike, overrides: Sequence[str] = (), out: str | os.PathLike | None = None,
                 compose_fn: ComposeFn | None = None) -> list[dict]:
    """:func:`evaluate` every checkpoint of ``folder`` (:func:`checkpoints_in`) into ``<out>/<file stem>/``, then
    write the collated ``<out>/checkpoints.json`` and ``<out>/checkpoints.md`` (module docstring).

    A checkpoint that cannot be scored (bad input: corrupt, another model) becomes a row with its one-line error and
    the others are scored; then one ``ValueError`` says how many failed. Returns the rows in step order.
    """
    from unipad.app.bad_input import bad_input_types, one_line_error

    folder = Path(folder)
    found = checkpoints_in(folder)
    run_dir = folder.resolve().parent if folder.resolve().name == "checkpoints" else folder.resolve()
    out_dir = Path(out) if out is not None else run_dir / "eval_checkpoints"
    log.info("scoring %d checkpoint(s) of %s in step order: %s", len(found), folder,
             ", ".join(f"{p.name} (step {s})" for p, s, _ in found))
    rows: list[dict] = []
    for path, step, _ in found:
        try:
            metrics = evaluate(path, overrides, out_dir / path.stem, compose_fn)
            rows.append({"file": path.name, "step": step, "metrics": metrics})
        except bad_input_types() as e:
            log.error("%s: %s", path, one_line_error(e))
            rows.append({"file": path.name, "step": step, "error": one_line_error(e)})
    first = next((c.get("optimized_metric") for _, _, c in found if c.get("optimized_metric")), None)
    table = collated_table(rows, first)
    write_json(out_dir / "checkpoints.json", {"folder": str(folder), "rows": rows})
    with atomic_path(out_dir / "checkpoints.md") as tmp:
        tmp.write_text(table)
    log.info("checkpoints of %s:\n%s", folder, table.rstrip())
    log.info("wrote %s and %s", out_dir / "checkpoints.json", out_dir / "checkpoints.md")
    failed = [r for r in rows if "error" in r]
    if failed:
        raise ValueError(f"ckpt={folder}: {len(failed)} of {len(rows)} checkpoint(s) could not be scored (first: "
                         f"{failed[0]['file']}: {failed[0]['error']}); the rest are in {out_dir / 'checkpoints.json'}")
    return rows


__all__ = ["checkpoints_in", "collated_table", "default_out_dir", "evaluate", "evaluate_all", "load_saved",
           "load_weights", "saved_run_config", "uncovered_keys"]
