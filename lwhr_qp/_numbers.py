"""Numbers read from files: a float that may overflow, and a value shortened for an error message
(a leaf module: the course, formulation, robot, gain and run file loaders share it)."""

from __future__ import annotations

import math


def as_float(v) -> float:
    """``float(v)``, with an integer too large for a float as ``inf``."""
    try:
        return float(v)
    except OverflowError:
        return math.inf


def short(v):
    """An integer with thousands of digits, shortened for the message."""
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) > 10**30:
        return f"<integer with {len(str(abs(v)))} digits>"
    return v
