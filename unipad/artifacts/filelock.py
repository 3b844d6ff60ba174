"""An exclusive lock file shared between processes.

``exclusive_lock(path)`` holds an ``flock`` on ``path`` (created if absent, its content = the holder's PID) for
the block. The kernel drops the lock of a process that dies, so a lock file left behind never blocks anyone;
the lock is per open file, so one process must not nest two locks on the same path (it would wait on itself).
Used by the caches (the nuScenes info cache while it is built); ``unipad.artifacts.run_folder.lock_run_dir`` is the run
folder's non-blocking twin.
"""
from __future__ import annotations

import contextlib
import fcntl
import logging
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO

__all__ = ["exclusive_lock"]

log = logging.getLogger("unipad")


@contextlib.contextmanager
def exclusive_lock(path: str | os.PathLike, what: str = "") -> Iterator[IO[str]]:
    """Hold an exclusive lock on the file ``path`` for the block (waits while another process holds it).

    Args:
        path: the lock file (its folder is created).
        what: what the lock guards, for the one log line printed while waiting (e.g. "info cache X").
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            log.info("%s: waiting for PID %s, which holds %s", what or path, f.read().strip() or "?", path)
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        yield f  # closing the file releases the lock
