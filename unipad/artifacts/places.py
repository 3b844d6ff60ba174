"""Whether a place on disk can take the files a run or a tool will write, checked before anything is created
(a run folder before Hydra makes it, a tool's output folder before a frame is rendered)."""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["check_writable_folder"]


def check_writable_folder(key: str, value: str) -> None:
    """``ValueError`` naming ``key=value`` when the folder cannot be made or written: a file on its path, a
    read-only file system or folder. Nothing is created."""
    path = Path(value).expanduser().absolute()
    here = path
    while not here.exists():  # the nearest existing ancestor is the one that must take the new folders
        here = here.parent
    if not here.is_dir():
        raise ValueError(f"{key}={value}: {here} is a file, not a folder; expected a writable folder")
    if not os.access(here, os.W_OK | os.X_OK):  # also answers a read-only mount (EROFS), for root too
        why = "a read-only file system" if _read_only_mount(here) else "not writable by this user"
        raise ValueError(f"{key}={value}: {here} is {why}; expected a writable folder")


def _read_only_mount(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False
