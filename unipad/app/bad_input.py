"""Which exceptions are the user's input, and how one reads as a single ``error:`` line (exit ``EXIT_BAD_INPUT``).

Light on purpose (Hydra is imported inside the functions): the command-line tools import it before torch and
Lightning, so ``--help`` and a malformed argument answer at once.
"""
from __future__ import annotations

import re

__all__ = ["EXIT_BAD_INPUT", "bad_input_types", "one_line_error"]

EXIT_BAD_INPUT = 2        # a bad config value or input file: one ``error:`` line on stderr


def one_line_error(e: BaseException) -> str:
    """The message of a bad-input exception as one line (config key first where Hydra knows it).

    Unwraps Hydra's ``InstantiationException`` (prefixing its ``full_key``) and the re-raised
    exception of a DataLoader worker (keeping the original message, dropping the traceback).
    """
    from hydra.errors import InstantiationException

    key = None
    while isinstance(e, InstantiationException) and e.__cause__ is not None:
        m = re.search(r"full_key: (\S+)", str(e))
        key = key or (m.group(1).split(".run_config")[0] if m else None)  # kwargs merged by train() add a tail
        e = e.__cause__
    msg = str(e)
    if "Original Traceback (most recent call last)" in msg:  # re-raised from a DataLoader worker
        last = [ln for ln in msg.strip().splitlines() if ln.strip()][-1]
        msg = last.split(": ", 1)[1] if re.match(r"^[\w.]+(Error|Exception): ", last) else last
    msg = " ".join(part.strip() for part in msg.strip().splitlines() if part.strip())
    if key and not msg.startswith((f"{key}.", f"{key}=", f"{key}:")):
        # "batch_size=0: ..." from the data module -> "data.batch_size=0: ..."
        msg = f"{key}.{msg}" if re.match(r"^[A-Za-z_][\w.]*=", msg) else f"{key}: {msg}"
    return msg


def bad_input_types() -> tuple[type[BaseException], ...]:
    """What the tools report as bad input (one ``error:`` line, exit ``EXIT_BAD_INPUT``) rather than as a bug."""
    from hydra.errors import InstantiationException

    return (ValueError, FileNotFoundError, IsADirectoryError, PermissionError, InstantiationException)
