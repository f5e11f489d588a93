"""The package's JSON writing: numpy scalars and arrays, complex numbers and paths, strict RFC 8259.

``json.dumps`` writes ``NaN`` and ``Infinity`` for non-finite floats, which is not JSON (jq,
JavaScript and strict parsers reject it); :func:`dumps` writes ``null`` instead.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["json_default", "strict_json", "dumps"]


def json_default(obj):
    """``default=`` for :func:`json.dumps`: numpy values as Python lists/numbers, complex as ``[re, im]``."""
    if isinstance(obj, np.ndarray):
        if np.iscomplexobj(obj):
            return [[float(v.real), float(v.imag)] for v in obj.ravel()]
        return obj.tolist()
    if isinstance(obj, np.generic | complex):
        value = obj.item() if isinstance(obj, np.generic) else obj
        return [value.real, value.imag] if isinstance(value, complex) else value
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def strict_json(obj):
    """``obj`` as plain JSON values: numpy and complex converted, non-finite floats as ``None``."""
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict_json(v) for v in obj]
    if isinstance(obj, bool) or obj is None or isinstance(obj, str | int):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.ndarray | np.generic | complex | Path):
        return strict_json(json_default(obj))
    return obj  # anything else: json.dumps decides (and raises through json_default if it cannot)


def dumps(obj, **kwargs) -> str:
    """:func:`json.dumps` of :func:`strict_json` ``(obj)``: valid JSON, ``null`` for NaN and infinities."""
    return json.dumps(strict_json(obj), allow_nan=False, default=json_default, **kwargs)
