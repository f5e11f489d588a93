"""Numbers in the markdown reports: one formatter for values that may be missing."""

from __future__ import annotations

import math

__all__ = ["MISSING", "format_number"]

#: What a report prints for a value that does not exist (no catch, no contact, a failed fit)
MISSING = "-"


def format_number(value, spec: str = ".3f", *, scale: float = 1.0, missing: str = MISSING) -> str:
    """``format(value * scale, spec)``, or ``missing`` for None, NaN and infinities.

    >>> format_number(0.01234, ".1f", scale=1e3), format_number(None), format_number(float("nan"), "g")
    ('12.3', '-', '-')
    """
    if value is None:
        return missing
    v = float(value)
    return missing if not math.isfinite(v) else format(v * scale, spec)
