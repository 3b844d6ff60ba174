"""Whether a place on disk can take the files a run or a tool will write, checked before anything is created
(a run folder before Hydra makes it, a tool's output folder before a frame is rendered)."""
from __future__ import annotations

import os
import uuid
from pathlib import Path

__all__ = ["check_writable_folder"]


def check_writable_folder(key: str, value: str) -> None:
    """``ValueError`` naming ``key=value`` when the folder cannot be made or written: a file on its path, a
    read-only file system or folder, or a place that refuses new folders although ``os.access`` says writable
    (root on a pseudo file system such as ``/sys``: ``mkdir`` answers EPERM). Nothing is left behind: the last
    check makes a uniquely named folder in the nearest existing ancestor and removes it."""
    path = Path(value).expanduser().absolute()
    here = path
    while not here.exists():  # the nearest existing ancestor is the one that must take the new folders
        here = here.parent
    if not here.is_dir():
        raise ValueError(f"{key}={value}: {here} is a file, not a folder; expected a writable folder")
    if not os.access(here, os.W_OK | os.X_OK):  # also answers a read-only mount (EROFS), for root too
        why = "a read-only file system" if _read_only_mount(here) else "not writable by this user"
        raise ValueError(f"{key}={value}: {here} is {why}; expected a writable folder")
    _probe_mkdir(key, value, here)


def _probe_mkdir(key: str, value: str, here: Path) -> None:
    """Make and remove a folder in ``here`` (a name no other process uses, so a concurrent run is not disturbed)."""
    probe = here / f".unipad-probe-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        os.mkdir(probe)
    except OSError as e:
        raise ValueError(f"{key}={value}: {here} refuses new folders ({e.strerror or e}); expected a writable "
                         "folder") from None
    try:
        os.rmdir(probe)
    except OSError:  # (gone already or not empty: not this check's business)
        pass


def _read_only_mount(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False
