"""How an exception reads as the tail of a one-line error message."""
from __future__ import annotations

import errno
import os

__all__ = ["reason", "storage_error"]

# what the place a file goes to can refuse: full, over quota, read-only, a file where a folder must be
STORAGE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.ENOTDIR)


def reason(e: BaseException, limit: int = 120) -> str:
    """``"TypeName: first line of its message"``, the line cut to ``limit`` characters."""
    return f"{type(e).__name__}: {(str(e).strip().splitlines() or [''])[0][:limit]}"


def storage_error(e: BaseException) -> str | None:
    """One line for a write the storage refused (``STORAGE_ERRNOS``), naming the file; None for any other error.
    Every unipad writer is atomic, so nothing it was writing is left half-written."""
    if not isinstance(e, OSError) or e.errno not in STORAGE_ERRNOS:
        return None
    where = f" writing {e.filename}" if e.filename else ""
    return f"{os.strerror(e.errno)}{where}: stopped; no file is half-written"
