"""How an exception reads as the tail of a one-line error message."""
from __future__ import annotations

__all__ = ["reason"]


def reason(e: BaseException, limit: int = 120) -> str:
    """``"TypeName: first line of its message"``, the line cut to ``limit`` characters."""
    return f"{type(e).__name__}: {(str(e).strip().splitlines() or [''])[0][:limit]}"
