"""Argument checks shared by the data sources: one-line ValueErrors that name the argument."""
from __future__ import annotations

from typing import Any

import numpy as np


def check_int(name: str, value: Any, lo: int) -> int:
    """``value`` as an int; a ValueError naming ``name`` unless it is an integer >= ``lo`` (a bool is not)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"{name}={value!r}: expected an integer >= {lo}")
    return int(value)


__all__ = ["check_int"]
