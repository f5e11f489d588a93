"""The one ``json.dumps`` default of the package: numpy scalars and arrays, complex numbers, paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np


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
