"""Fixed-step batched rollouts and the adaptive convergence check, against analytic solutions."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seds_opt.exceptions import DimensionError
from seds_opt.rollout import converge_adaptive, rollout


def decay(x):
    return -x


def grow(x):
    return x


def random_starts(seed, n=6, d=3, r_min=2.0, r_max=10.0):
    rng = np.random.default_rng(seed)
    dirs = rng.normal(size=(n, d))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    return dirs * rng.uniform(r_min, r_max, size=(n, 1))


# ---------------------------------------------------------------------------- rk4 / euler accuracy
def test_rk4_matches_exponential_decay():
    starts = random_starts(0)
    dt, tol = 0.01, 1e-2
    res = rollout(decay, starts, dt=dt, pos_tol=tol, max_steps=5000)
    assert res.all_converged
    assert res.trajectories.shape == (6, res.times.size, 3)
    np.testing.assert_allclose(res.times, dt * np.arange(res.times.size))
    for i, x0 in enumerate(starts):
        traj = res.trajectory(i)
        assert traj.shape == (res.n_steps[i] + 1, 3)
        exact = x0[None, :] * np.exp(-res.times[: traj.shape[0]])[:, None]
        # Global RK4 error for x' = -x: ~ t e^-t dt^4 / 120 per unit |x0|, i.e. ~1e-11 here.
        assert np.max(np.abs(traj - exact)) <= 1e-10 * np.linalg.norm(x0)
        # A converged trajectory repeats its last state on the rest of the common grid.
        np.testing.assert_array_equal(res.trajectories[i, res.n_steps[i]:], np.broadcast_to(traj[-1], (
            res.times.size - res.n_steps[i], 3)))


def test_rk4_step_is_the_fourth_order_taylor_polynomial():
    # For a linear system one RK4 step multiplies by sum_{j<=4} (-dt)^j / j!.
    dt = 0.1
    res = rollout(decay, [[1.0, -2.0]], dt=dt, max_steps=1, pos_tol=1e-9)
    factor = sum((-dt) ** j / math.factorial(j) for j in range(5))
    np.testing.assert_allclose(res.trajectories[0, 1], factor * np.array([1.0, -2.0]), rtol=1e-15)


@settings(max_examples=30, deadline=None)
@given(r0=st.floats(1.0, 1e3), tol=st.floats(1e-4, 0.5), dt=st.sampled_from([0.005, 0.01, 0.05]))
def test_n_steps_matches_analytic_time(r0, tol, dt):
    res = rollout(decay, [[r0, 0.0]], dt=dt, pos_tol=tol, max_steps=100_000)
    assert res.converged[0]
    expected = math.log(r0 / tol) / dt
    assert abs(res.n_steps[0] - math.ceil(expected)) <= 1
    assert res.final_distance[0] <= tol
    assert res.final_distance[0] > tol * math.exp(-2 * dt)  # it stopped at the first step inside
    assert res.final_speed[0] == pytest.approx(res.final_distance[0])


def test_euler_is_exact_geometric_sequence():
    starts = random_starts(1, n=4, d=2)
    dt = 0.02
    res = rollout(decay, starts, dt=dt, pos_tol=1e-1, method="euler", max_steps=10_000)
    assert res.all_converged
    for i, x0 in enumerate(starts):
        n = np.arange(res.n_steps[i] + 1)
        np.testing.assert_allclose(res.trajectory(i), x0 * (1 - dt) ** n[:, None], rtol=1e-12)
        # First n with |x0| (1 - dt)^n <= tol.
        expected = math.ceil(math.log(0.1 / np.linalg.norm(x0)) / math.log(1 - dt))
        assert abs(res.n_steps[i] - expected) <= 1


def test_attractor_and_velocity_criterion():
    a = np.array([3.0, -1.0])

    def f(x):
        return -2.0 * (x - a)

    starts = a + random_starts(2, n=5, d=2)
    res = rollout(f, starts, attractor=a, pos_tol=None, vel_tol=1e-3, dt=0.01)
    assert res.all_converged
    assert np.all(res.final_speed <= 1e-3)
    np.testing.assert_allclose(res.final_speed, 2.0 * res.final_distance, rtol=1e-12)
    # |v| = 2 r0 e^{-2t} <= 1e-3  <=>  t >= ln(2 r0 / 1e-3) / 2
    r0 = np.linalg.norm(starts - a, axis=1)
    expected = np.ceil(np.log(2 * r0 / 1e-3) / 2 / 0.01)
    assert np.all(np.abs(res.n_steps - expected) <= 1)


def test_both_criteria_must_hold():
    # Position test passes immediately, velocity test does not: x' = -x + c has its rest
    # point at c, away from the origin.
    c = np.array([0.5, 0.0])
    res = rollout(lambda x: -x + c, [[0.2, 0.0]], pos_tol=1.0, vel_tol=1e-6, max_steps=50)
    assert not res.converged[0]
    assert res.n_steps[0] == 50


def test_start_already_converged_takes_no_step():
    res = rollout(decay, [[0.1, 0.0], [5.0, 0.0]], pos_tol=0.5)
    assert res.n_steps[0] == 0
    assert res.converged.all()
    np.testing.assert_array_equal(res.trajectory(0), [[0.1, 0.0]])


def test_step_cap_reports_not_converged():
    res = rollout(lambda x: -0.01 * x, [[10.0, 0.0]], pos_tol=1e-3, max_steps=20)
    assert not res.converged[0] and not res.all_converged
    assert res.n_steps[0] == 20
    assert res.times.size == 21
    assert res.final_distance[0] == pytest.approx(10.0 * math.exp(-0.01 * 0.2), rel=1e-10)


# ---------------------------------------------------------------------------- divergence
@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_divergence_is_caught(method):
    starts = np.array([[1.0, 0.0], [0.0, -2.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = rollout(grow, starts, pos_tol=1e-3, divergence_radius=1e6, max_steps=100_000, method=method)
    assert not res.converged.any()
    assert np.all(np.isfinite(res.trajectories))
    assert np.all(res.final_distance <= 1e6)
    # Growth by a factor g per step passes the radius after ln(1e6 / r0) / ln(g) steps (long before
    # the cap); the step that would cross it is rejected, so the state stays inside.
    log_g = math.log1p(0.01) if method == "euler" else math.log(sum(0.01**j / math.factorial(j) for j in range(5)))
    r0 = np.linalg.norm(starts, axis=1)
    np.testing.assert_array_equal(res.n_steps, np.ceil(np.log(1e6 / r0) / log_g).astype(int))


def test_finite_time_blow_up_gives_no_overflow_warnings():
    # x' = x^3 blows up at t = 1 / (2 x0^2); with a huge radius the states overflow to inf.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = rollout(lambda x: x**3, [[3.0], [-2.0], [0.0]], pos_tol=1e-6, divergence_radius=1e300,
                      dt=0.01, max_steps=10_000)
    np.testing.assert_array_equal(res.converged, [False, False, True])
    assert np.all(np.isfinite(res.trajectories))
    assert np.all(res.n_steps[:2] < 10_000)


def test_mixed_batch_stable_starts_still_converge():
    # x' = x (|x| - 1) ... per axis: inside the unit ball trajectories decay, outside they grow.
    def f(x):
        return x * (np.linalg.norm(x, axis=1, keepdims=True) - 1.0)

    res = rollout(f, [[0.5, 0.0], [2.0, 0.0]], pos_tol=1e-3, divergence_radius=1e4, max_steps=100_000)
    np.testing.assert_array_equal(res.converged, [True, False])


# ---------------------------------------------------------------------------- arguments
@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"dt": 0.0}, ValueError, "dt must be finite and > 0"),
        ({"dt": -0.1}, ValueError, "dt must be finite and > 0"),
        ({"dt": float("nan")}, ValueError, "dt must be finite and > 0"),
        ({"max_steps": 0}, ValueError, "max_steps must be >= 1"),
        ({"max_steps": 1.5}, TypeError, "max_steps must be an integer"),
        ({"method": "rk45"}, ValueError, "method must be one of"),
        ({"pos_tol": None, "vel_tol": None}, ValueError, "at least one of pos_tol and vel_tol"),
        ({"pos_tol": -1.0}, ValueError, "pos_tol must be finite and > 0"),
        ({"vel_tol": 0.0}, ValueError, "vel_tol must be finite and > 0"),
        ({"attractor": [0.0, 0.0, 0.0]}, DimensionError, "attractor must have length 2"),
    ],
)
def test_bad_arguments(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        rollout(decay, [[1.0, 0.0]], **kwargs)


def test_bad_starts():
    with pytest.raises(DimensionError, match="starts must be a 2-D array"):
        rollout(decay, [1.0, 0.0])
    with pytest.raises(ValueError, match="starts holds a non-finite value"):
        rollout(decay, [[1.0, np.nan]])


# ---------------------------------------------------------------------------- adaptive
@pytest.mark.parametrize("vectorized", [False, True])
def test_converge_adaptive_time_matches_analytic(vectorized):
    # x' = A x with sym(A) = -I and a rotation: |x(t)| = |x0| e^{-t} exactly.
    A = np.array([[-1.0, -2.0], [2.0, -1.0]])
    starts = random_starts(3, n=5, d=2, r_min=1.0, r_max=20.0)
    tol = 1e-3
    converged, final, t_conv = converge_adaptive(lambda x: x @ A.T, starts, tol=tol, t_max=50.0,
                                                 vectorized=vectorized)
    assert converged.all()
    np.testing.assert_allclose(final, tol, rtol=1e-3)
    # atol = 1e-3 tol locates the arrival to a small fraction of the decay time 1.
    np.testing.assert_allclose(t_conv, np.log(np.linalg.norm(starts, axis=1) / tol), rtol=0, atol=5e-3)


@pytest.mark.parametrize("vectorized", [False, True])
def test_converge_adaptive_with_attractor_and_trivial_start(vectorized):
    a = np.array([1.0, 2.0, 3.0])
    starts = np.vstack([a + [0.0, 0.0, 1e-5], a + [4.0, 0.0, 0.0]])
    converged, final, t_conv = converge_adaptive(lambda x: -3.0 * (x - a), starts, attractor=a, tol=1e-3,
                                                 t_max=10.0, vectorized=vectorized)
    assert converged.all()
    assert t_conv[0] == 0.0 and final[0] == pytest.approx(1e-5)
    assert t_conv[1] == pytest.approx(math.log(4.0 / 1e-3) / 3.0, abs=2e-3)


@pytest.mark.parametrize("vectorized", [False, True])
def test_converge_adaptive_reports_failure(vectorized):
    converged, final, t_conv = converge_adaptive(grow, [[1.0, 0.0]], tol=1e-2, t_max=2.0, vectorized=vectorized)
    assert not converged[0]
    assert np.isinf(t_conv[0])
    assert final[0] == pytest.approx(math.exp(2.0), rel=1e-4)
    # Too short a horizon for a stable system also fails, honestly.
    converged, _, t_conv = converge_adaptive(decay, [[10.0, 0.0]], tol=1e-3, t_max=1.0, vectorized=vectorized)
    assert not converged[0] and np.isinf(t_conv[0])


def test_converge_adaptive_bad_arguments():
    with pytest.raises(ValueError, match="tol must be finite and > 0"):
        converge_adaptive(decay, [[1.0]], tol=0.0, t_max=1.0)
    with pytest.raises(ValueError, match="t_max must be finite and > 0"):
        converge_adaptive(decay, [[1.0]], tol=1e-3, t_max=-1.0)
    with pytest.raises(DimensionError, match="attractor must have length 1"):
        converge_adaptive(decay, [[1.0]], tol=1e-3, t_max=1.0, attractor=[0.0, 0.0])


@pytest.mark.parametrize("vectorized", [False, True])
def test_converge_adaptive_gives_up_on_a_limit_cycle_within_its_budget(vectorized):
    # a pure rotation never approaches the origin: the evaluation budget must end it quickly
    def rotation(X):
        return np.column_stack([-X[:, 1], X[:, 0]])

    conv, final, t_conv = converge_adaptive(rotation, np.array([[1.0, 0.0]]), tol=1e-3, t_max=1e6,
                                            max_evaluations=2_000, vectorized=vectorized)
    assert not conv[0] and np.isinf(t_conv[0])


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000))
def test_stacked_rollouts_give_each_start_the_outcome_and_time_of_its_own_integration(seed):
    rng = np.random.default_rng(seed)
    rate = rng.uniform(0.3, 3.0)  # |x| decays as exp(-rate t)
    A = np.array([[-1.0, -3.0], [3.0, -1.0]]) * rate
    starts = rng.uniform(-4.0, 4.0, size=(int(rng.integers(1, 7)), 2))
    starts = np.vstack([starts, [[9.0, 1.0]]])  # escapes
    alone = converge_adaptive(lambda X: np.where(np.atleast_2d(X)[:, :1] < 5.0, np.atleast_2d(X) @ A.T,
                                                 np.atleast_2d(X)), starts, tol=1e-3, t_max=60.0)
    stacked = converge_adaptive(lambda X: np.where(X[:, :1] < 5.0, X @ A.T, X), starts, tol=1e-3, t_max=60.0,
                                vectorized=True)
    np.testing.assert_array_equal(stacked[0], alone[0])
    assert stacked[0][:-1].all() and not stacked[0][-1]
    # the reached starts: the event's distance, and its time to 5e-3 of the decay time 1 / rate (the
    # integrator's tolerance is relative: a slow system locates its event to a proportionally longer time)
    np.testing.assert_allclose(stacked[1][:-1], alone[1][:-1], rtol=1e-3)
    np.testing.assert_allclose(rate * stacked[2][:-1], rate * alone[2][:-1], rtol=0, atol=5e-3)


def test_a_non_finite_velocity_fails_only_the_start_that_meets_it():
    def bad(X):
        Y = -X.copy()
        Y[X[:, 1] > 2.5] = np.nan
        return Y

    def checked(X):
        Y = bad(X)
        if not np.isfinite(Y).all():
            raise ValueError("non-finite")
        return Y

    for f, vectorized in ((checked, True), (bad, True), (checked, False)):
        conv, final, t_conv = converge_adaptive(f, [[2.0, 0.0], [0.0, 3.0]], tol=1e-3, t_max=50.0,
                                                vectorized=vectorized)
        assert conv.tolist() == [True, False]
        assert np.isinf(final[1]) and np.isinf(t_conv[1])
        assert t_conv[0] == pytest.approx(math.log(2.0 / 1e-3), abs=5e-3)


def test_the_evaluation_budget_is_per_start():
    # a start on a limit cycle runs out of its budget; a decaying one beside it still converges
    def field(X):
        X = np.atleast_2d(X)
        on_cycle = np.linalg.norm(X, axis=1, keepdims=True) > 0.5  # a pure rotation out there
        return np.where(on_cycle, np.column_stack([-X[:, 1], X[:, 0]]), -X)

    conv, final, t_conv = converge_adaptive(field, [[1.0, 0.0], [0.3, 0.0]], tol=1e-3, t_max=1e6,
                                            max_evaluations=2_000, vectorized=True)
    assert conv.tolist() == [False, True]
    assert np.isnan(final[0]) and np.isinf(t_conv[0])


def test_an_arrival_inside_one_step_is_seen():
    # a circle around c that passes through the tolerance ball (within tol / 2 of the origin) and
    # leaves it again within one step; the exact entry time comes from the circle itself
    c = np.array([1.0 - 0.025, 0.0])
    tol, omega = 0.05, 2.0

    def rotate(X):
        E = np.atleast_2d(X) - c
        return omega * np.column_stack([-E[:, 1], E[:, 0]])

    start = c + np.array([0.0, 1.0])  # angle pi/2; the circle is nearest the origin at angle pi
    conv, final, t_conv = converge_adaptive(rotate, [start], tol=tol, t_max=10.0, vectorized=True)
    phi = np.linspace(np.pi / 2, np.pi, 2_000_001)
    dist = np.hypot(c[0] + np.cos(phi), c[1] + np.sin(phi))
    t_entry = (phi[np.argmax(dist <= tol)] - np.pi / 2) / omega
    assert conv[0] and final[0] == pytest.approx(tol, rel=1e-6)
    assert t_conv[0] == pytest.approx(t_entry, abs=1e-3)  # the interpolant is cubic: ~1e-4 here


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 10_000))
def test_matches_scipy_on_a_nonlinear_system(seed):
    # scipy's integrators are the oracle: x' = -(1 + |x|^2) x + a rotation whose speed varies in space
    from scipy.integrate import solve_ivp

    rng = np.random.default_rng(seed)
    w = rng.uniform(0.5, 4.0)

    def f(X):
        X = np.atleast_2d(X)
        r2 = np.sum(X**2, axis=1, keepdims=True)
        rot = w * np.column_stack([-X[:, 1], X[:, 0]]) * np.exp(-0.1 * r2)
        return -(1.0 + 0.2 * r2) * X + rot

    starts = rng.uniform(-3.0, 3.0, size=(int(rng.integers(1, 6)), 2))
    starts = starts[np.linalg.norm(starts, axis=1) > 1e-2]
    tol = 1e-3
    conv, final, t_conv = converge_adaptive(f, starts, tol=tol, t_max=40.0, vectorized=True)
    for i, s in enumerate(starts):
        def event(_t, x):
            return float(np.linalg.norm(x)) - tol

        event.terminal, event.direction = True, -1
        ref = solve_ivp(lambda _t, x: f(x)[0], (0.0, 40.0), s, method="DOP853", events=event, rtol=1e-11,
                        atol=1e-14)
        assert conv[i] and ref.t_events[0].size
        # 5e-3 of the decay time 1, as for the linear systems above (2.3e-3 was the worst of 400 seeds)
        assert t_conv[i] == pytest.approx(ref.t_events[0][0], abs=5e-3)
        assert final[i] == pytest.approx(tol, rel=1e-6)


def test_stacked_rollouts_count_starts_that_arrive_at_the_same_instant():
    # symmetric starts of a linear system reach the tolerance at one instant: one terminal event for both
    A = np.array([[-1.0, 8.0], [0.0, -1.0]])
    starts = np.array([[0.0, 1.0], [0.0, -1.0], [2.0, 0.0], [-2.0, 0.0]])
    conv, final, t_conv = converge_adaptive(lambda X: X @ A.T, starts, tol=1e-3, t_max=100.0, vectorized=True)
    assert conv.all()
    assert t_conv[0] == pytest.approx(t_conv[1], abs=1e-9) and t_conv[2] == pytest.approx(t_conv[3], abs=1e-9)
    np.testing.assert_allclose(final, 1e-3, rtol=1e-6)


def test_a_start_stiff_for_the_explicit_method_is_integrated_with_lsoda():
    # x1 slides into a switching surface of width 1e-7 (tanh), then x2 decays at rate 1: an explicit
    # method needs ~1e7 steps for that, LSODA's BDF a few hundred
    from seds_opt.rollout import EXPLICIT_BUDGET

    calls = [0]

    def sliding(X):
        X = np.atleast_2d(X)
        calls[0] += X.shape[0]
        return np.column_stack([-np.tanh(X[:, 0] / 1e-7), -X[:, 1]])

    conv, final, t_conv = converge_adaptive(sliding, [[0.5, 2.0]], tol=1e-3, t_max=50.0, vectorized=True)
    assert conv[0] and final[0] == pytest.approx(1e-3, rel=1e-3)
    # x1 reaches 0 at t = 0.5; x2 = 2 e^{-t} reaches 1e-3 (x1 ~ 0 by then) at ln(2000)
    assert t_conv[0] == pytest.approx(math.log(2000.0), abs=5e-3)
    assert calls[0] > EXPLICIT_BUDGET  # the explicit attempt was spent before LSODA took over
    # with no budget beyond the explicit one, the start is reported as out of budget instead
    conv, final, _ = converge_adaptive(sliding, [[0.5, 2.0]], tol=1e-3, t_max=50.0, vectorized=True,
                                       max_evaluations=EXPLICIT_BUDGET)
    assert not conv[0] and np.isnan(final[0])
