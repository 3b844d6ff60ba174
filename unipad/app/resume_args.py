"""``train.py resume=auto``: the run folder's own overrides recomposed, and checked, before Hydra starts.

``train.py`` stores each run's overrides in ``<run>/config.yaml`` as ``command_line``. A resume of that folder,

    python train.py resume=auto paths.run_dir=RUN hydra.run.dir=RUN [overrides]

runs ``python train.py <RUN's command line> <the given overrides>``: the given ones win key by key (``+key=`` of the
stored line stays an addition), and the stored ``paths.run_dir``, ``resume`` and ``ckpt_path`` are dropped (the
folder and the resume are the new command's). ``ckpt_path=last`` resumes the same way.

The recomposed run must build the model of the folder's checkpoint. That is checked here too, before Hydra starts
(Hydra rewrites ``RUN/.hydra/`` as it starts), so a refused resume leaves the folder as it was; the refusal names
the given overrides that change the model and the command line that resumes the run instead.

Not recomposed: multiruns (``-m``), another primary config (``-cn`` ...), ``--help``, and folders without a
``config.yaml`` or without a stored ``command_line`` (the model check still runs when there is a checkpoint).
"""
from __future__ import annotations

import os
import shlex
from collections.abc import Callable, Sequence
from pathlib import Path

from omegaconf import DictConfig

from unipad.artifacts.places import check_writable_folder

# compose(overrides) -> conf/train.yaml composed with them (no hydra node), as unipad.app.cli.compose_train makes
ComposeFn = Callable[[list[str]], DictConfig]

VALUE_FLAGS = ("-c", "--cfg", "-p", "--package")     # flags that print the config: kept, with their value
FLAGS = ("--resolve",)
RUN_KEYS = ("paths.run_dir", "hydra.run.dir")        # the folder: paths.run_dir first (the run writes there)
DROPPED = ("paths.run_dir", "resume", "ckpt_path")   # keys of the stored line the new command decides


def _parse(overrides: Sequence[str]):
    from hydra.core.override_parser.overrides_parser import OverridesParser

    return OverridesParser.create().parse_overrides(list(overrides))


def _ident(o) -> tuple[str, str | None]:
    return o.key_or_group, o.package


def split_argv(argv: Sequence[str]) -> tuple[list[str], list[str]] | None:
    """(Hydra flags kept as given, overrides), or None for a command line this module leaves alone (another flag)."""
    flags: list[str] = []
    overrides: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        a = args[i]
        if a in VALUE_FLAGS and i + 1 < len(args):
            flags += args[i:i + 2]
            i += 2
            continue
        if a in FLAGS or a.split("=", 1)[0] in ("--cfg", "--package"):
            flags.append(a)
        elif a.startswith("-") and not a.startswith("~"):
            return None  # -m, -cn, --help, ...: not a single run of conf/train.yaml
        else:
            overrides.append(a)
        i += 1
    return flags, overrides


def resumed_folder(overrides: Sequence[str]) -> Path | None:
    """The run folder a command line resumes (``resume=auto`` or ``ckpt_path=last`` with ``paths.run_dir`` or
    ``hydra.run.dir``), else None. Unparsable overrides give None (Hydra reports them)."""
    from hydra.errors import HydraException

    try:
        parsed = _parse(overrides)
    except HydraException:
        return None
    values = {o.key_or_group: o.value() for o in parsed if not o.is_delete() and not o.is_sweep_override()}
    if str(values.get("resume")) != "auto" and str(values.get("ckpt_path")) != "last":
        return None
    folder = next((values[k] for k in RUN_KEYS if values.get(k) not in (None, "")), None)
    return None if folder is None else Path(str(folder))


def merge_overrides(stored: Sequence[str], given: Sequence[str]) -> list[str]:
    """``stored`` without what ``given`` sets (and without ``DROPPED`` keys), then ``given``: the given ones win.

    A given ``key=value`` for a key the stored line added (``+key=...``) stays an addition (``+key=value``); a
    given ``~key`` of such a key drops both.
    """
    old, new = _parse(stored), _parse(given)
    mine = {_ident(o) for o in new}
    added = {_ident(o) for o in old if o.is_add()}
    kept = [o.input_line for o in old if _ident(o) not in mine and o.key_or_group not in DROPPED]
    out = []
    for o in new:
        if _ident(o) in added and o.is_delete():
            continue
        if _ident(o) in added and not o.is_add() and not o.is_force_add():
            out.append("+" + o.input_line)
        else:
            out.append(o.input_line)
    return kept + out


def _line(overrides: Sequence[str]) -> str:
    """Overrides as a shell would take them (``finetune=[task=segmentation]`` quoted)."""
    return " ".join(shlex.quote(o) for o in overrides)


def _for_compose(overrides: Sequence[str], run: Path) -> list[str]:
    """The task overrides (no ``hydra.*``) with the run folder set (``${hydra:...}`` is not resolvable here)."""
    keep = [o for o in overrides if not o.lstrip("+~").startswith(("hydra.", "hydra/", "paths.run_dir="))]
    return keep + [f"paths.run_dir={run}"]


def _composed(compose: ComposeFn, overrides: Sequence[str], run: Path) -> DictConfig | None:
    """The run config of ``overrides``, or None when they do not compose (Hydra names why when the run starts)."""
    try:
        return compose(_for_compose(overrides, run))
    except Exception:  # noqa: BLE001 - a bad override or group option: reported by Hydra itself
        return None


def _model_diffs(cfg: DictConfig | None, trained: dict) -> list[str] | None:
    """``model_config_diff`` of ``cfg`` against the checkpoint's config (None: no config, or one that does not
    resolve, which check_config names when the run starts)."""
    from omegaconf import OmegaConf

    from unipad.app.config_checks import model_config_diff

    if cfg is None:
        return None
    try:
        resolved = OmegaConf.to_container(cfg, resolve=True)
    except Exception:  # noqa: BLE001
        return None
    return model_config_diff(trained, resolved, limit=2)


def _checkpoint_config(cfg: DictConfig) -> tuple[Path, dict] | None:
    """(the checkpoint the run resumes, its stored run config), or None (no checkpoint, or one without a config)."""
    from omegaconf import OmegaConf

    from unipad.app.run import checkpoint_dir
    from unipad.artifacts.checkpoint import peek_checkpoint

    given = OmegaConf.select(cfg, "ckpt_path")
    ckpt = Path(str(given)) if given not in (None, "last") else checkpoint_dir(cfg) / "last.ckpt"
    if not ckpt.is_file():
        return None
    trained = peek_checkpoint(str(ckpt)).get("unipad_config")
    return (ckpt, trained) if isinstance(trained, dict) else None


def check_resumable(compose: ComposeFn, stored: Sequence[str], given: Sequence[str], merged: Sequence[str],
                    run: Path) -> None:
    """The recomposed run builds its checkpoint's model, or one ValueError naming the given overrides that change
    it and the command line that resumes the run."""
    cfg = _composed(compose, merged, run)
    found = None if cfg is None else _checkpoint_config(cfg)
    if found is None:
        return
    ckpt, trained = found
    diffs = _model_diffs(cfg, trained)
    if not diffs:
        return
    if not stored:
        raise ValueError(f"resume: the overrides change the model of {ckpt} ({'; '.join(diffs)}) and {run} stores no "
                         "command line to recompose it from; resume it with its own overrides, or start a new run "
                         "folder (paths.run_dir=...)")
    own = merge_overrides(stored, [])
    base = _model_diffs(_composed(compose, own, run), trained)
    if base:
        raise ValueError(f"resume: {ckpt} was trained with another model than its folder's command line ({_line(own)}) "
                         f"now composes ({'; '.join(base)}): the config files changed since it was trained; resume it "
                         "with the code it was trained with, or start a new run folder (paths.run_dir=...)")
    parsed = _parse(given)
    free = [o.input_line for o in parsed if o.key_or_group not in (*RUN_KEYS, *DROPPED)]
    culprits = [o for o in free if _model_diffs(_composed(compose, merge_overrides(stored, [o]), run), trained)] or free
    keep = [o for o in given if o not in culprits]
    raise ValueError(f"resume: {_line(culprits)} would change the model of {ckpt} ({'; '.join(diffs)}); resume the "
                     f"run with: python train.py {_line(keep)} (its own overrides come from "
                     f"{run / 'config.yaml'}), or train the changed model in a new folder (paths.run_dir=...)")


def run_dir_argv(argv: Sequence[str]) -> list[str]:
    """``paths.run_dir=X`` without ``hydra.run.dir``: add ``hydra.run.dir=X``, so that Hydra's ``train.log`` and
    ``.hydra/`` land in the run folder too (``paths.run_dir`` follows ``hydra.run.dir``, not the reverse). A
    multirun or another flag is left alone (its jobs' folders are Hydra's sweep folders)."""
    split = split_argv(argv)
    if split is None:
        return list(argv)
    _, overrides = split
    keys = {o.split("=", 1)[0].lstrip("+~"): o.split("=", 1)[1] for o in overrides if "=" in o}
    for key in ("hydra.run.dir", "paths.run_dir"):
        if key in keys and "${" not in keys[key]:
            check_writable_folder(key, keys[key])  # before Hydra creates it (its answer is a traceback)
    if "paths.run_dir" in keys and "hydra.run.dir" not in keys:
        return [*argv, f"hydra.run.dir={keys['paths.run_dir']}"]
    return list(argv)


def resume_argv(argv: Sequence[str], conf_dir: Path, compose: ComposeFn | None = None) -> list[str]:
    """``train.py``'s arguments with a resumed folder's stored overrides under the given ones (module docstring).

    ``compose``: how to compose ``conf/train.yaml`` for the model check (default: :func:`unipad.app.cli.compose_train`
    on ``conf_dir``). Returns ``argv`` unchanged when it resumes no folder with a stored command line.

    Raises:
        ValueError: the recomposed run would build another model than the folder's checkpoint, or the folder's
            ``config.yaml`` is unreadable.
    """
    split = split_argv(argv)
    if split is None:
        return list(argv)
    flags, given = split
    run = resumed_folder(given)
    if run is None:
        return list(argv)
    from unipad.artifacts.run_folder import stored_command_line  # (imports torch: only for a resume)

    stored = stored_command_line(run) or []
    merged = merge_overrides(stored, given) if stored else list(given)
    if compose is None:
        from unipad.app.cli import compose_train

        compose = compose_train(Path(conf_dir).resolve())
    check_resumable(compose, stored, given, merged, run)
    if stored and os.environ.get("LOCAL_RANK", "0") == "0":  # DDP ranks re-run the script: say it once
        print(f"resume: the run's own overrides from {run / 'config.yaml'}, yours on top: python train.py "
              f"{_line(merged)}", flush=True)
    return flags + merged


__all__ = ["check_resumable", "merge_overrides", "resume_argv", "resumed_folder", "run_dir_argv", "split_argv"]
