"""Atomic writes, the torch-file reader, and the Lightning checkpoint (``*.ckpt``) as a file.

Writers: :func:`atomic_path` (any file: the block writes a temp path, renamed over the target), :func:`atomic_torch_save`
(``torch.save`` + fsync) and :func:`write_json`; :func:`remove_stale_temps` removes what a killed writer left. The files
get the mode a plain ``open(path, "w")`` would give (:func:`follow_umask`: ``0o666 & ~umask``), not mkstemp's 0600.

Readers: :func:`read_torch_file` is the one ``torch.load`` of a file unipad wrote (CPU, full pickle: the files hold the
resolved run config), with the one-line errors naming the key that gave the path; :func:`read_checkpoint` (a whole
Lightning checkpoint, validated) and :func:`peek_checkpoint` (its entries, memory-mapped, for the step and the stored
config) use it. :func:`load_user_file` reads a foreign file the user named (ImageNet / mmcv checkpoints).

``torch`` is imported inside the functions that use it: the file helpers load without it, so the sweep collator
(``sweeps/collate.py``) starts in about a second instead of the several that importing torch takes.

A Lightning checkpoint is the dict Lightning saves, with unipad's ``unipad_config`` (the resolved run config) beside
``state_dict``, ``global_step``, the loops and the callback states (``unipad.callbacks.checkpointing`` writes it).
"""
from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import pickle
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from unipad.errors import STORAGE_ERRNOS, reason

if TYPE_CHECKING:
    import torch

log = logging.getLogger("unipad")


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


def current_umask() -> int:
    """The process umask, read from ``/proc/self/status`` (no change of the umask, which is process-wide and
    would race with other threads creating files); elsewhere set and restored at once."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def follow_umask(path: str | os.PathLike) -> None:
    """chmod ``path`` to ``0o666 & ~umask`` (call on a temp file before renaming it into place)."""
    os.chmod(path, 0o666 & ~current_umask())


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


def _temp_file(path: Path, suffix: str) -> tuple[int, str]:
    """``mkstemp`` beside ``path`` for its atomic write (a full or read-only disk raises naming ``path``)."""
    try:
        return tempfile.mkstemp(prefix=_temp_prefix(path), suffix=suffix, dir=path.parent)
    except OSError as e:
        _raise_naming(e, path, e.filename)
        raise


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temp path beside ``path`` (same suffix) for the block to write; renamed over ``path`` when the block
    succeeds, removed when it raises. Readers see the old file or the whole new one, never a partial one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _temp_file(path, f".tmp{path.suffix}")
    os.close(fd)
    try:
        yield Path(tmp)
        follow_umask(tmp)  # mkstemp makes 0600; the file gets the mode any other file of the user would
        os.replace(tmp, path)
    except BaseException as e:
        Path(tmp).unlink(missing_ok=True)
        _raise_naming(e, path, tmp)
        raise


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to a temp file in the same folder, fsync, then rename over ``path``.

    A crash at any moment leaves either the old file or the new one, never a partial one.
    """
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _temp_file(path, ".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        follow_umask(tmp)
        os.replace(tmp, path)
    except BaseException as e:
        full = isinstance(e, RuntimeError) and _nearly_full(path.parent)  # torch's writer hides the errno
        if os.path.exists(tmp):
            os.unlink(tmp)
        if full:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path)) from e
        _raise_naming(e, path, tmp)
        raise


def _raise_naming(e: BaseException, path: Path, tmp: str | os.PathLike | None) -> None:
    """A full / read-only disk while ``tmp`` was written: raise it again naming ``path``, the file the user knows
    (``write()``, ``flush()`` and ``fsync()`` errors name no file; ``open()``'s names the removed temp file)."""
    if isinstance(e, OSError) and e.errno in STORAGE_ERRNOS and (e.filename is None or str(e.filename) == str(tmp)):
        raise OSError(e.errno, e.strerror or os.strerror(e.errno), str(path)) from e


def _nearly_full(folder: Path, margin: int = 1 << 20) -> bool:
    """Less than ``margin`` bytes free where ``folder`` lives (a torch.save that failed there ran out of space)."""
    try:
        return shutil.disk_usage(folder).free < margin
    except OSError:
        return False


def write_json(path: str | os.PathLike, obj: Any, indent: int = 2) -> None:
    """``obj`` as JSON at ``path``, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=indent))


def _first_sentence(e: BaseException) -> str:
    """``"TypeName: the first sentence of its message"`` (160 characters at most)."""
    return f"{type(e).__name__}: {(str(e).strip().splitlines() or [''])[0].split('. ')[0][:160]}"


def read_torch_file(path: str | os.PathLike, key: str, missing: str = "file not found",
                    corrupt: str = "truncated or corrupt file of {size} bytes ({reason})", **load: Any) -> Any:
    """``torch.load`` of a file unipad wrote (an export, a checkpoint): on the CPU, the full pickle (the files hold
    the resolved run config), ``load`` passed on (``mmap=True``, ``map_location``, ``weights_only``).

    ``key`` is how the user named the file (``ckpt``, ``pretrained``, ``ckpt_path``): a missing file is a
    ``FileNotFoundError`` ``"<key>=<path>: <missing>"``, an unreadable one (truncated, not a torch file) a ValueError
    ``"<key>=<path>: <corrupt>"``, ``corrupt`` formatted with ``size`` (bytes), ``reason`` (``Type: first line``) and
    ``sentence`` (``Type: first sentence``).
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{key}={path}: {missing}")
    load = {"map_location": "cpu", "weights_only": False, **load}
    try:
        return torch.load(path, **load)
    except Exception as e:  # truncated zip, not a torch file, unpickling error
        raise ValueError(f"{key}={path}: " + corrupt.format(size=path.stat().st_size, reason=reason(e),
                                                            sentence=_first_sentence(e))) from e


def read_checkpoint(path: str | os.PathLike, key: str = "ckpt_path", **load: Any) -> dict[str, Any]:
    """A whole Lightning checkpoint, validated: one-line errors naming ``<key>=<path>`` for a missing file
    (``FileNotFoundError``), an unreadable one, one without ``state_dict`` and NaN/Inf weights (``ValueError``)."""
    path = Path(path)
    checkpoint = read_torch_file(path, key, "checkpoint file not found", "cannot read the checkpoint ({sentence})",
                                 **load)
    if not isinstance(checkpoint, dict) or "state_dict" not in checkpoint:
        raise ValueError(f"{key}={path}: not a Lightning checkpoint (no 'state_dict')")
    check_finite(checkpoint["state_dict"], f"{key}={path}")
    return checkpoint


def peek_checkpoint(path: str | os.PathLike) -> dict:
    """A checkpoint's entries, memory-mapped (no weight is read): ``global_step``, ``unipad_config``, ...; ``{}`` when
    it is unreadable here (:func:`read_checkpoint` reports that with its reason when the run loads it)."""
    try:
        obj = read_torch_file(path, "ckpt", mmap=True)
    except (OSError, ValueError) as e:
        log.debug("%s unreadable here: %s", path, e)
        return {}
    return obj if isinstance(obj, dict) else {}


def load_user_file(path: Path, name: str) -> Any:
    """``torch.load`` of a checkpoint the user named: tensors only first, the full pickle when the file also
    pickles metadata (mmcv / timm / SparK files: argparse namespaces, numpy, config objects), since the user chose
    it. A file neither can read is one ValueError ``"<name>: cannot read as a torch file (Type: message)"``."""
    import torch

    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, AttributeError, ModuleNotFoundError):
        try:
            return torch.load(path, map_location="cpu", weights_only=False)
        except Exception as e:
            raise ValueError(f"{name}: cannot read as a torch file ({reason(e)})") from e


def non_finite_tensors(state: dict[str, torch.Tensor]) -> list[str]:
    """Names of floating tensors in a state dict that hold NaN or Inf."""
    import torch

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
