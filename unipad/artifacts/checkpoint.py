"""Atomic writes and the pre-training -> fine-tuning hand-off file (``pretrained.pt``).

Format (``format_version`` 1)::

    {"format_version": 1, "parts": {name: state_dict}, "config": resolved run config (dict),
     "metrics": {...}, "unipad_version": str}

Part names: ``lidar_encoder`` (sparse backbone + multi-scale neck), ``projection`` (the
pre-training projection convs), later ``camera_encoder`` / ``fpn`` / ``view_transform``.
"""
from __future__ import annotations

import contextlib
import os
import pickle
import re
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

import unipad
from unipad.errors import reason
from unipad.artifacts.filelock import follow_umask

FORMAT_VERSION = 1


# Temp files of the atomic writers: ".<target name>.<writer pid>.<random>.tmp[<suffix>]" beside the target
# (older unipad versions wrote ".<target name>.<random>.tmp", without the pid).
_TEMP = re.compile(r"^\.(?P<target>.+?)\.(?:(?P<pid>\d+)\.)?[a-z0-9_]+\.tmp(\.[^.]+)?$")


def _temp_prefix(path: Path) -> str:
    """mkstemp prefix of a temp file for ``path``: names the writing process, so a later run can tell a dead
    writer's leftover from a file being written right now."""
    return f".{path.name}.{os.getpid()}."


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale_temps(folder: str | os.PathLike, target: str | None = None) -> list[Path]:
    """Remove the atomic writers' temp files in ``folder`` (of ``target`` only, if given) whose writer is gone.

    A temp file is left by a process killed (or out of disk space) mid-write; one whose writing process (the
    pid in its name, on this machine) still runs is kept. Names without a pid (older unipad versions) count
    as stale. Returns the removed paths.
    """
    folder = Path(folder)
    removed: list[Path] = []
    for p in sorted(folder.glob(".*.tmp*")) if folder.is_dir() else ():
        m = _TEMP.match(p.name)
        if m is None or (target is not None and m["target"] != target) or not p.is_file():
            continue
        if m["pid"] is not None and _alive(int(m["pid"])):
            continue
        p.unlink(missing_ok=True)
        removed.append(p)
    return removed


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temp path beside ``path`` (same suffix) for the block to write; renamed over ``path`` when the block
    succeeds, removed when it raises. Readers see the old file or the whole new one, never a partial one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path), suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        follow_umask(tmp)  # mkstemp makes 0600; the file gets the mode any other file of the user would
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to a temp file in the same folder, fsync, then rename over ``path``.

    A crash at any moment leaves either the old file or the new one, never a partial one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path), suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        follow_umask(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_user_file(path: Path, name: str) -> Any:
    """``torch.load`` of a checkpoint the user named: tensors only first, the full pickle when the file also
    pickles metadata (mmcv / timm / SparK files: argparse namespaces, numpy, config objects), since the user chose
    it. A file neither can read is one ValueError ``"<name>: cannot read as a torch file (Type: message)"``."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, AttributeError, ModuleNotFoundError):
        try:
            return torch.load(path, map_location="cpu", weights_only=False)
        except Exception as e:
            raise ValueError(f"{name}: cannot read as a torch file ({reason(e)})") from e


def non_finite_tensors(state: dict[str, torch.Tensor]) -> list[str]:
    """Names of floating tensors in a state dict that hold NaN or Inf."""
    return [k for k, v in state.items() if torch.is_tensor(v) and v.is_floating_point() and not torch.isfinite(v).all()]


def check_not_an_input(out: str | os.PathLike, inputs: list[str | os.PathLike], name: str = "out") -> None:
    """One ValueError when the output path ``out`` is one of the ``inputs`` (the same path, a symlink to it or
    a hard link of it): writing it would replace that input. ``name`` is the argument as the user wrote it."""
    o = Path(out)
    for i in map(Path, inputs):
        if o.resolve() == i.resolve() or (o.exists() and i.exists() and os.path.samefile(o, i)):
            raise ValueError(f"{name}={out}: the same file as the input {i}; expected another path (writing it "
                             "would replace the input)")


def first_keys(keys: list[str], n: int = 3) -> str:
    """``['a', 'b', 'c'] and 4 more``: the first ``n`` of ``keys`` for a one-line message."""
    return f"{keys[:n]}" + (f" and {len(keys) - n} more" if len(keys) > n else "")


def check_finite(state: dict[str, torch.Tensor], where: str) -> None:
    """What every reader of weights does: one ValueError naming ``where`` (the file, the part) and the first
    keys when a floating tensor of ``state`` holds NaN or Inf (a file no unipad writer would have written)."""
    bad = non_finite_tensors(state)
    if bad:
        raise ValueError(f"{where}: non-finite weights (NaN/Inf) in {first_keys(bad)}; refusing to load them")


def export_pretrained(path: str | os.PathLike, modules: dict[str, nn.Module], config: dict | None, metrics: dict | None = None) -> Path:
    """Write the hand-off file atomically; refuses weights with NaN/Inf."""
    parts = {name: {k: v.detach().cpu() for k, v in m.state_dict().items()} for name, m in modules.items()}
    for name, sd in parts.items():
        bad = non_finite_tensors(sd)
        if bad:
            raise ValueError(f"export {path}: part '{name}' has non-finite weights in {bad[:3]}; refusing to export")
    payload = {
        "format_version": FORMAT_VERSION,
        "unipad_version": unipad.__version__,
        "parts": parts,
        "config": config,
        "metrics": metrics or {},
    }
    atomic_torch_save(payload, path)
    return Path(path)


@dataclass
class LoadReport:
    """What a hand-off load did, per part: missing and unexpected keys, shape mismatches, and the keys
    that are new at fine-tuning (``fresh``: missing but named optional by the module, kept at their init)."""

    loaded: list[str] = field(default_factory=list)
    missing: dict[str, list[str]] = field(default_factory=dict)
    fresh: dict[str, list[str]] = field(default_factory=dict)
    unexpected: dict[str, list[str]] = field(default_factory=dict)
    mismatched: dict[str, list[str]] = field(default_factory=dict)

    def summary(self) -> str:
        lines = [f"loaded parts: {', '.join(self.loaded) or 'none'}"]
        for title, d in (("missing", self.missing), ("new at fine-tuning (kept at init)", self.fresh),
                         ("unexpected", self.unexpected), ("shape mismatch", self.mismatched)):
            for part, keys in d.items():
                if keys:
                    lines.append(f"  {part}: {len(keys)} {title} key(s), e.g. {keys[:3]}")
        return "\n".join(lines)


def read_pretrained(path: str | os.PathLike, key: str = "pretrained") -> dict:
    """Load and validate a hand-off file: one-line errors naming ``<key>=<file>`` (a missing, truncated or
    foreign file; a part with NaN/Inf weights, with its first keys)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{key}={path}: file not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # truncated / not a torch file
        size = path.stat().st_size
        raise ValueError(f"{key}={path}: truncated or corrupt file of {size} bytes, not a readable torch export "
                         f"({reason(e)})") from e
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION or "parts" not in payload:
        raise ValueError(f"{key}={path}: not a unipad export (expected format_version {FORMAT_VERSION} with 'parts')")
    for name, sd in payload["parts"].items():
        check_finite(sd, f"{key}={path}: part '{name}'")
    return payload


def load_pretrained(
    path: str | os.PathLike, modules: dict[str, nn.Module], parts: list[str] | None = None, strict: bool = True
) -> LoadReport:
    """Load selected parts of a hand-off file into ``modules`` (name -> module).

    A module may name key prefixes that exist only at fine-tuning (``handoff_optional_prefixes``, e.g. the
    view transforms' volume convs: ``("convs.",)``); such keys are reported as ``fresh``, never as missing.

    Args:
        parts: part names to load (default: every name in ``modules``).
        strict: fail on missing keys or shape mismatches (unexpected keys are reported only).
    """
    payload = read_pretrained(path)
    report = LoadReport()
    for name in parts if parts is not None else list(modules):
        if name not in modules:
            raise ValueError(f"pretrained.parts: unknown part '{name}'; this model has {sorted(modules)}")
        if name not in payload["parts"]:
            raise ValueError(f"pretrained={path}: has no part '{name}' (it has {sorted(payload['parts'])})")
        src, module = payload["parts"][name], modules[name]
        own = module.state_dict()
        optional = tuple(getattr(module, "handoff_optional_prefixes", ()))
        absent = sorted(set(own) - set(src))
        report.fresh[name] = [k for k in absent if optional and k.startswith(optional)]
        report.missing[name] = [k for k in absent if not (optional and k.startswith(optional))]
        report.unexpected[name] = sorted(set(src) - set(own))
        report.mismatched[name] = sorted(k for k in set(own) & set(src) if own[k].shape != src[k].shape)
        if strict and (report.missing[name] or report.mismatched[name]):
            raise ValueError(
                f"pretrained={path}: part '{name}' has {len(report.missing[name])} missing and "
                f"{len(report.mismatched[name])} shape-mismatched keys (e.g. "
                f"{(report.missing[name] + report.mismatched[name])[:3]}); set pretrained_strict=false to load anyway"
            )
        usable = {k: v for k, v in src.items() if k in own and own[k].shape == v.shape}
        module.load_state_dict(usable, strict=False)
        report.loaded.append(name)
    return report
