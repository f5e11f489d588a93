"""Argument checks: the short float vectors' shortcut decides as the full checks do."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from seds_opt._validation import as_1d_float
from seds_opt.exceptions import DimensionError, InvalidTypeError, InvalidValueError


def _outcome(value, length):
    try:
        return as_1d_float(value, "v", length=length)
    except (DimensionError, InvalidValueError, InvalidTypeError) as exc:
        return type(exc)


@settings(max_examples=300, deadline=None)
@given(hnp.arrays(np.float64, st.integers(0, 20), elements=st.floats(allow_nan=True, allow_infinity=True)),
       st.one_of(st.none(), st.integers(0, 20)))
def test_float_vector_shortcut_agrees_with_the_full_checks(arr, length):
    """A float64 ndarray (the shortcut's case) against the same numbers as a list (the full checks)."""
    fast, full = _outcome(arr, length), _outcome(arr.tolist(), length)
    if isinstance(full, type):
        assert fast is full
    else:
        np.testing.assert_array_equal(fast, full)
        assert fast.dtype == np.float64


def test_shortcut_returns_the_vector_itself_and_names_the_argument():
    v = np.array([0.1, 0.2, 0.3])
    assert as_1d_float(v, "v", length=3) is v
    with pytest.raises(InvalidValueError, match="predicted holds non-finite"):
        as_1d_float(np.array([0.0, np.nan, 1.0]), "predicted", length=3)
    with pytest.raises(DimensionError, match="predicted must have length 3"):
        as_1d_float(np.zeros(4), "predicted", length=3)
    with pytest.raises(DimensionError, match="must be a vector"):
        as_1d_float(np.zeros((3, 1)), "predicted")
    assert as_1d_float(np.zeros(3, dtype=">f8"), "v").dtype == np.float64  # another byte order: converted
