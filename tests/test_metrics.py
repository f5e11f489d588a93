"""Tests of seds_opt.analysis.metrics against closed-form values and a reference DTW."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from seds_opt.analysis.metrics import (
    direction_error,
    direction_error_floor,
    dtw_distance,
    final_distance,
    swept_error_area,
    velocity_rmse,
)
from seds_opt.exceptions import DimensionError


class TestDirectionErrorFloor:
    @given(seed=st.integers(0, 2**32 - 1), d=st.integers(1, 4))
    @settings(max_examples=60, deadline=None)
    def test_no_model_that_decreases_v_goes_below_it(self, seed, d):
        rng = np.random.default_rng(seed)
        X, V = rng.normal(size=(50, d)), rng.normal(size=(50, d))
        # a random A with (A + A^T)/2 negative definite, and a random P with A^T P + P A < 0
        M = rng.normal(size=(d, d))
        A = M - M.T - (0.1 + rng.uniform()) * np.eye(d) - 0.5 * (M @ M.T)
        assert direction_error(X @ A.T, V) >= direction_error_floor(X, V) - 1e-12
        L = rng.normal(size=(d, d)) + 2 * np.eye(d)
        P = L @ L.T
        A_p = np.linalg.solve(P, A)  # A_p^T P + P A_p = A^T + A < 0
        assert direction_error(X @ A_p.T, V) >= direction_error_floor(X, V, P=P) - 1e-12

    @given(seed=st.integers(0, 2**32 - 1))
    @settings(max_examples=30, deadline=None)
    def test_is_reached_by_projecting_outward_velocities_on_the_boundary(self, seed):
        rng = np.random.default_rng(seed)
        X, V = rng.normal(size=(40, 3)), rng.normal(size=(40, 3))
        n = X / np.linalg.norm(X, axis=1, keepdims=True)
        out = np.sum(n * V, axis=1)
        best = V - np.maximum(out, 0)[:, None] * n
        assert direction_error(best, V) == pytest.approx(direction_error_floor(X, V), abs=1e-12)

    def test_closed_forms(self):
        X = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0], [0.0, 0.0], [3.0, 0.0]])
        V = np.array([[-1.0, 0.0], [0.0, 5.0], [0.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
        # inward 0; radially outward 1; 45 deg outward 1 - sqrt(1/2); at the attractor and at rest 0
        assert direction_error_floor(X, V) == pytest.approx((1.0 + 1.0 - np.sqrt(0.5)) / 5)
        # seen from an attractor at (0, 10) every point moves inward or sideways
        assert direction_error_floor(X, V, attractor=[0.0, 10.0]) == 0.0
        # a P that makes the third point's motion tangential to the level set
        assert direction_error_floor(X[2:3], V[2:3], P=np.diag([1.0, 1e-12])) == pytest.approx(0.0, abs=1e-6)

    @given(seed=st.integers(0, 2**32 - 1), exponent=st.sampled_from([-300, -170, -20, 0, 20, 160, 300]))
    @settings(max_examples=40, deadline=None)
    def test_direction_metrics_do_not_depend_on_the_scale(self, seed, exponent):
        rng = np.random.default_rng(seed)
        X, V, F = rng.normal(size=(3, 30, 2))
        s = 10.0**exponent
        assert direction_error(F * s, V * s) == pytest.approx(direction_error(F, V), abs=1e-12)
        assert direction_error_floor(X * s, V * s) == pytest.approx(direction_error_floor(X, V), abs=1e-12)
        assert direction_error_floor(X, V, P=s * np.eye(2)) == pytest.approx(direction_error_floor(X, V), abs=1e-12)

    def test_bad_input(self):
        X = np.ones((3, 2))
        with pytest.raises(DimensionError, match="at least one column"):
            direction_error(np.ones((3, 0)), np.ones((3, 0)))
        with pytest.raises(DimensionError, match=r"P must have shape \(2, 2\)"):
            direction_error_floor(X, X, P=np.eye(3))
        with pytest.raises(ValueError, match="P must be symmetric positive definite"):
            direction_error_floor(X, X, P=np.array([[1.0, 0.0], [0.0, -1.0]]))
        with pytest.raises(ValueError, match="P must be symmetric positive definite"):
            direction_error_floor(X, X, P=np.array([[1.0, 0.5], [0.0, 1.0]]))
        with pytest.raises(DimensionError, match="attractor must have length 2"):
            direction_error_floor(X, X, attractor=[0.0])
        with pytest.raises(DimensionError, match=r"X and measured must have the same shape \(M, D\)"):
            direction_error_floor(X, X[:2])
        with pytest.raises(ValueError, match="X holds a non-finite value"):
            direction_error_floor(np.full((3, 2), np.nan), X)


def _dtw_reference(a: np.ndarray, b: np.ndarray) -> float:
    """Test-only classic DTW: D(i,j) = ||a_i - b_j|| + min(D(i-1,j), D(i,j-1), D(i-1,j-1))."""
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    n, m = cost.shape
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            acc[i, j] = cost[i - 1, j - 1] + min(acc[i - 1, j], acc[i, j - 1], acc[i - 1, j - 1])
    return float(acc[n, m])


def _curve(t: np.ndarray) -> np.ndarray:
    return np.column_stack([10.0 * np.cos(np.pi * t), 5.0 * np.sin(2.0 * np.pi * t)])


finite = st.floats(
    min_value=-100.0, max_value=100.0, allow_nan=False, allow_infinity=False, allow_subnormal=False
)


def curves(n_cols: int = 2, max_rows: int = 12):
    return st.integers(1, max_rows).flatmap(lambda n: arrays(np.float64, (n, n_cols), elements=finite))


def paired(max_rows: int = 12):
    """Two arrays of the same (M, D) shape."""
    shapes = st.tuples(st.integers(1, max_rows), st.integers(1, 4))
    return shapes.flatmap(
        lambda s: st.tuples(arrays(np.float64, s, elements=finite), arrays(np.float64, s, elements=finite))
    )


# ------------------------------------------------------------------------------------ velocity RMSE
class TestVelocityRMSE:
    def test_identical_is_zero(self):
        v = np.random.default_rng(0).normal(size=(50, 2))
        assert velocity_rmse(v, v) == 0.0

    @pytest.mark.parametrize("offset", [[3.0, 4.0], [1.0, -2.0, 2.0], [0.5]])
    def test_constant_offset_closed_form(self, offset):
        offset = np.asarray(offset)
        measured = np.random.default_rng(1).normal(size=(40, offset.size))
        # every point has error ||c||, so RMSE = sqrt(||c||^2 / D)
        expected = np.linalg.norm(offset) / np.sqrt(offset.size)
        assert velocity_rmse(measured + offset, measured) == pytest.approx(expected, rel=1e-12)

    def test_is_mean_of_per_point_rms(self):
        # errors of norm 1 and 3 in 2-D: (1/sqrt2 + 3/sqrt2) / 2, not sqrt(mean ||e||^2 / 2)
        pred = np.array([[1.0, 0.0], [0.0, 3.0]])
        assert velocity_rmse(pred, np.zeros((2, 2))) == pytest.approx(2.0 / np.sqrt(2.0), rel=1e-12)

    def test_shape_mismatch(self):
        with pytest.raises(DimensionError, match="same shape"):
            velocity_rmse(np.zeros((5, 2)), np.zeros((4, 2)))

    def test_not_2d(self):
        with pytest.raises(DimensionError, match="predicted must be a 2-D array"):
            velocity_rmse(np.zeros(5), np.zeros((5, 1)))

    def test_non_finite(self):
        bad = np.zeros((3, 2))
        bad[1, 1] = np.nan
        with pytest.raises(ValueError, match="measured holds a non-finite value at row 1, column 1"):
            velocity_rmse(np.zeros((3, 2)), bad)

    @settings(max_examples=60, deadline=None)
    @given(paired(), st.floats(min_value=-50.0, max_value=50.0, allow_nan=False))
    def test_non_negative_and_scales_linearly(self, pm, c):
        p, m = pm
        r = velocity_rmse(p, m)
        assert r >= 0.0
        assert velocity_rmse(c * p, c * m) == pytest.approx(abs(c) * r, rel=1e-9, abs=1e-9)


# ------------------------------------------------------------------------------------ direction error
class TestDirectionError:
    def test_identical_is_zero(self):
        v = np.random.default_rng(2).normal(size=(30, 3))
        assert direction_error(v, v) == pytest.approx(0.0, abs=1e-12)

    def test_parallel_different_speed_is_zero(self):
        v = np.random.default_rng(3).normal(size=(30, 2))
        assert direction_error(2.5 * v, v) == pytest.approx(0.0, abs=1e-12)

    def test_orthogonal_is_one(self):
        pred = np.array([[1.0, 0.0], [0.0, 2.0], [-3.0, 0.0]])
        meas = np.array([[0.0, 5.0], [-1.0, 0.0], [0.0, -0.1]])
        assert direction_error(pred, meas) == pytest.approx(1.0, rel=1e-12)

    def test_opposite_is_two(self):
        v = np.random.default_rng(4).normal(size=(20, 2))
        assert direction_error(-0.3 * v, v) == pytest.approx(2.0, rel=1e-12)

    def test_zero_rows_count_as_zero_but_are_counted(self):
        pred = np.array([[1.0, 0.0], [0.0, 0.0], [1.0, 1.0], [-1.0, 0.0]])
        meas = np.array([[0.0, 1.0], [1.0, 1.0], [0.0, 0.0], [0.0, 0.0]])
        # terms: 1 (orthogonal), 0 (zero prediction), 0, 0 (zero measured) -> mean over M = 4
        assert direction_error(pred, meas) == pytest.approx(0.25, rel=1e-12)

    def test_shape_mismatch(self):
        with pytest.raises(DimensionError, match="same shape"):
            direction_error(np.ones((3, 2)), np.ones((3, 3)))

    @settings(max_examples=60, deadline=None)
    @given(paired(), st.floats(min_value=1e-3, max_value=1e3))
    def test_bounded_and_scale_invariant(self, pm, c):
        p, m = pm
        e = direction_error(p, m)
        assert -1e-12 <= e <= 2.0 + 1e-12
        # a positive scaling does not change a cosine (tiny norms that could underflow are skipped)
        norms = np.linalg.norm(np.vstack([p, m]), axis=1)
        if np.all((norms == 0.0) | (norms > 1e-100)):
            assert direction_error(c * p, m) == pytest.approx(e, abs=1e-9)


# ------------------------------------------------------------------------------------ DTW
class TestDTW:
    @pytest.mark.parametrize("seed", [0, 1, 2, 3])
    def test_matches_reference_recursion(self, seed):
        rng = np.random.default_rng(seed)
        a = np.cumsum(rng.normal(size=(rng.integers(5, 40), 2)), axis=0)
        b = np.cumsum(rng.normal(size=(rng.integers(5, 40), 2)), axis=0)
        assert dtw_distance(a, b) == pytest.approx(_dtw_reference(a, b), rel=1e-9, abs=1e-9)

    def test_matches_reference_in_3d_and_1d(self):
        rng = np.random.default_rng(7)
        for d in (1, 3):
            a, b = rng.normal(size=(17, d)), rng.normal(size=(23, d))
            assert dtw_distance(a, b) == pytest.approx(_dtw_reference(a, b), rel=1e-9)

    def test_is_not_symmetric2(self):
        # symmetric2 (the dtw-python default) weights diagonal steps by 2 and is larger
        import dtw

        rng = np.random.default_rng(5)
        a, b = rng.normal(size=(20, 2)), rng.normal(size=(25, 2))
        sym2 = dtw.dtw(a, b, dist_method="euclidean", distance_only=True).distance
        assert dtw_distance(a, b) < sym2

    def test_self_is_zero(self):
        a = _curve(np.linspace(0.0, 1.0, 60))
        assert dtw_distance(a, a) == 0.0

    def test_repeated_samples_is_zero(self):
        a = _curve(np.linspace(0.0, 1.0, 40))
        assert dtw_distance(a, np.repeat(a, 3, axis=0)) == pytest.approx(0.0, abs=1e-12)

    def test_time_stretched_copy_is_small(self):
        t = np.linspace(0.0, 1.0, 80)
        a, b = _curve(t), _curve(t**2)  # same path, different timing
        lockstep = float(np.sum(np.linalg.norm(a - b, axis=1)))
        shifted = dtw_distance(a, a + np.array([1.0, 0.0]))
        d = dtw_distance(a, b)
        assert d < 0.1 * lockstep
        assert d < shifted

    def test_single_points(self):
        assert dtw_distance([[0.0, 0.0]], [[3.0, 4.0]]) == pytest.approx(5.0)

    def test_column_mismatch(self):
        with pytest.raises(DimensionError, match="same number of columns"):
            dtw_distance(np.zeros((4, 2)), np.zeros((4, 3)))

    def test_bad_input(self):
        with pytest.raises(DimensionError, match="b must be a 2-D array"):
            dtw_distance(np.zeros((4, 2)), np.zeros(4))
        with pytest.raises(ValueError, match="a holds a non-finite value"):
            dtw_distance(np.array([[0.0, np.inf]]), np.zeros((2, 2)))

    @settings(max_examples=40, deadline=None)
    @given(curves(), curves())
    def test_symmetric_non_negative_and_exact(self, a, b):
        d_ab = dtw_distance(a, b)
        assert d_ab >= 0.0
        assert dtw_distance(b, a) == pytest.approx(d_ab, rel=1e-9, abs=1e-9)
        assert d_ab == pytest.approx(_dtw_reference(a, b), rel=1e-9, abs=1e-9)
        # the path always pairs the first points and the last points
        ends = max(np.linalg.norm(a[0] - b[0]), np.linalg.norm(a[-1] - b[-1]))
        assert d_ab >= ends - 1e-9


# ------------------------------------------------------------------------------------ SEA
class TestSweptErrorArea:
    def test_parallel_segments_give_rectangle(self):
        demo = np.column_stack([np.linspace(0.0, 10.0, 11), np.zeros(11)])
        # reproduction sampled unevenly and densely: resampling by arc length pairs it correctly
        s = np.linspace(0.0, 1.0, 37) ** 2
        repro = np.column_stack([10.0 * s, np.full(37, 2.0)])
        assert swept_error_area(demo, repro) == pytest.approx(20.0, rel=1e-12)

    def test_rectangle_with_converged_tail(self):
        demo = np.column_stack([np.linspace(0.0, 10.0, 21), np.zeros(21)])
        repro = np.column_stack([np.linspace(0.0, 10.0, 8), np.full(8, -3.0)])
        repro = np.vstack([repro, np.repeat(repro[-1:], 50, axis=0)])  # repeats its last state
        assert swept_error_area(demo, repro) == pytest.approx(30.0, rel=1e-12)

    def test_identical_equidistant_is_zero(self):
        demo = np.column_stack([np.linspace(0.0, 5.0, 30), np.linspace(1.0, -4.0, 30)])
        assert swept_error_area(demo, demo) == pytest.approx(0.0, abs=1e-12)

    def test_stationary_reproduction_is_a_fan_of_triangles(self):
        demo = np.column_stack([np.linspace(0.0, 10.0, 11), np.zeros(11)])
        repro = np.array([[0.0, 2.0], [0.0, 2.0]])
        # each quad degenerates to a triangle of base 1 and height 2
        assert swept_error_area(demo, repro) == pytest.approx(10.0, rel=1e-12)

    def test_only_2d(self):
        with pytest.raises(DimensionError, match="2-D curves only: demo must have shape"):
            swept_error_area(np.zeros((5, 3)), np.zeros((5, 3)))
        with pytest.raises(DimensionError, match="reproduction must have shape"):
            swept_error_area(np.zeros((5, 2)), np.zeros((5, 1)))

    def test_demo_too_short(self):
        with pytest.raises(DimensionError, match="demo must have at least 2 rows"):
            swept_error_area(np.zeros((1, 2)), np.zeros((5, 2)))

    @settings(max_examples=40, deadline=None)
    @given(curves(max_rows=10).filter(lambda c: c.shape[0] >= 2), curves(max_rows=10), finite, finite)
    def test_non_negative_and_translation_invariant(self, demo, repro, dx, dy):
        sea = swept_error_area(demo, repro)
        assert sea >= 0.0
        shift = np.array([dx, dy])
        scale = 1.0 + float(np.max(np.abs(np.vstack([demo, repro])))) + abs(dx) + abs(dy)
        assert swept_error_area(demo + shift, repro + shift) == pytest.approx(sea, abs=1e-9 * scale**2 * 10)


# ------------------------------------------------------------------------------------ final distance
class TestFinalDistance:
    def test_value(self):
        traj = np.array([[10.0, 10.0], [5.0, 5.0], [4.0, 6.0]])
        assert final_distance(traj, [1.0, 2.0]) == pytest.approx(5.0)

    def test_at_attractor(self):
        assert final_distance(np.zeros((3, 3)), np.zeros(3)) == 0.0

    def test_attractor_length(self):
        with pytest.raises(DimensionError, match="attractor must have length 2"):
            final_distance(np.zeros((3, 2)), np.zeros(3))

    def test_trajectory_shape(self):
        with pytest.raises(DimensionError, match="trajectory must be a 2-D array"):
            final_distance(np.zeros((2, 3, 2)), np.zeros(2))


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_direction_error_is_the_mean_of_one_minus_its_cosines(seed):
    from seds_opt.analysis.metrics import direction_cosines

    rng = np.random.default_rng(seed)
    f, v = rng.normal(size=(12, 3)), rng.normal(size=(12, 3))
    f[rng.random(12) < 0.2] = 0.0  # zero velocities: an undefined cosine, a zero term
    v[-1] = 0.0
    cosines = direction_cosines(f, v)
    assert np.isnan(cosines[-1]) and np.all(np.isnan(cosines) == ~np.any(f, axis=1) | ~np.any(v, axis=1))
    defined = ~np.isnan(cosines)
    np.testing.assert_allclose(cosines[defined], np.sum(f * v, axis=1)[defined]
                               / (np.linalg.norm(f, axis=1) * np.linalg.norm(v, axis=1))[defined], atol=1e-12)
    assert direction_error(f, v) == float(np.mean(np.nan_to_num(np.abs(1.0 - cosines))))
