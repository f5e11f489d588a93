"""The catcher's loop pieces (seds_opt.catching.control), each against an oracle, and a new law run unchanged."""

from __future__ import annotations

from importlib.resources import files

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seds_opt import load_model
from seds_opt.catching.control import (
    Controller,
    InterceptBaseline,
    LearnedCatcher,
    ObjectObserver,
    Observation,
    Setpoint,
    compensate_latency,
    point_tracking_acceleration,
    steady_state_kalman,
)
from seds_opt.catching.simulation import CatcherConfig, simulate_catch
from seds_opt.rollout import rk4_step


@pytest.fixture(scope="module")
def model():
    return load_model(files("seds_opt") / "resources" / "catching_2d.json")


def _obs(t, o, v, a=(0.0, 0.0), c=(0.0, 0.0), vc=(0.0, 0.0)):
    return Observation(t, *(np.asarray(x, dtype=float) for x in (o, v, a, c, vc)))


def test_both_laws_are_controllers(model):
    assert isinstance(LearnedCatcher(model, 0.01), Controller)
    assert isinstance(InterceptBaseline(0.01), Controller)
    assert not isinstance(model, Controller)


def test_learned_catcher_reference_is_rk4_of_the_model(model):
    dt = 0.01
    ctrl = LearnedCatcher(model, dt)
    o, v, a = np.array([0.1, 0.5]), np.array([0.15, 0.05]), np.array([0.02, -0.01])
    f = lambda xi: model.predict(xi[None])[0]  # noqa: E731 - the oracle is the public predict
    xi = np.r_[o, v]  # catcher at rest at the origin
    for k in range(30):
        sp = ctrl.command(_obs(k * dt, o, v, a))
        xi_next = rk4_step(f, xi, dt)
        np.testing.assert_allclose(sp.reference, xi, atol=1e-12)
        np.testing.assert_allclose(sp.position, o - xi[:2], atol=1e-12)
        np.testing.assert_allclose(sp.velocity, v - f(xi)[:2], atol=1e-12)
        np.testing.assert_allclose(sp.acceleration, a - (f(xi_next)[:2] - f(xi)[:2]) / dt, atol=1e-9)
        xi = xi_next
    # reset starts a new reference from the next observation
    ctrl.reset()
    sp = ctrl.command(_obs(0.0, [0.3, 0.0], [0.0, 0.0]))
    np.testing.assert_array_equal(sp.reference, [0.3, 0.0, 0.0, 0.0])


def test_learned_catcher_rejects_odd_models():
    from seds_opt.gmm import GMM
    from seds_opt.model import DSModel

    gmm = GMM(priors=[1.0], means=np.zeros((1, 6)), covariances=np.eye(6)[None])
    odd = DSModel(gmm=gmm, attractor=np.zeros(3))
    with pytest.raises(ValueError, match="even dimension"):
        LearnedCatcher(odd, 0.01)
    with pytest.raises(TypeError, match="DSModel"):
        LearnedCatcher("model", 0.01)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-2, 2), min_size=6, max_size=6), st.floats(0.0, 0.1))
def test_latency_compensation_is_exact_at_constant_acceleration(values, tau):
    p, v, a = (np.array(values[i:i + 2]) for i in (0, 2, 4))
    p1, v1 = compensate_latency(p, v, a, tau)
    np.testing.assert_allclose(p1, p + v * tau + 0.5 * a * tau**2, atol=1e-12)
    np.testing.assert_allclose(v1, v + a * tau, atol=1e-12)


def test_observer_recovers_a_constant_acceleration_and_removes_the_latency():
    dt, latency, a = 0.01, 0.05, np.array([0.3, -0.2])
    obs = ObjectObserver(dt, latency=latency, accel_window=0.2)
    p0, v0 = np.array([0.1, 0.2]), np.array([0.4, 0.0])
    for k in range(60):
        t = k * dt
        p, v = p0 + v0 * t + 0.5 * a * t**2, v0 + a * t
        est_p, est_v, est_a = obs.update(p, v)
    # the delayed sample brought forward at the estimated (exact) acceleration is the present state
    np.testing.assert_allclose(est_a, a, atol=1e-9)
    np.testing.assert_allclose(est_v, v, atol=1e-9)
    np.testing.assert_allclose(est_p, p, atol=1e-9)


def test_observer_noise_has_the_configured_spread():
    obs = ObjectObserver(0.01, noise_position=0.002, noise_velocity=0.01, rng=np.random.default_rng(1))
    samples = np.array([obs.update(np.zeros(2), np.zeros(2))[0] for _ in range(4000)])
    assert samples.std() == pytest.approx(0.002, rel=0.05)


def _kalman(**kw):
    return ObjectObserver(0.01, latency=0.02, noise_position=0.002, noise_velocity=0.01, estimator="kalman",
                          process_noise=0.001, rng=np.random.default_rng(kw.pop("seed", 0)), **kw)


def test_kalman_observer_settles_to_the_riccati_solution_and_its_errors_have_that_spread():
    obs = _kalman()
    p0, v = np.array([0.1, 0.3]), np.array([0.2, -0.1])
    errors = []
    for k in range(6000):
        p = p0 + v * k * 0.01
        est_p, est_v, est_a = obs.update(p, v)
        if k > 1000:  # the estimate at the delayed time, before latency compensation: its error is eps
            errors.append(np.r_[obs._state[0] - (p - 0.02 * v), obs._state[1] - v])
    _, P = steady_state_kalman(0.01, 0.002, 0.01, 0.001)
    np.testing.assert_allclose(obs.covariance, P, rtol=1e-9)
    errors = np.array(errors)
    # a consistent filter: the errors' spread is the covariance it reports (the samples are correlated
    # over the filter's memory, hence 15 %); far below the measurement's own 2 mm and 1 cm/s
    assert errors[:, :2].std() == pytest.approx(np.sqrt(P[0, 0]), rel=0.15)
    assert errors[:, 2:].std() == pytest.approx(np.sqrt(P[1, 1]), rel=0.15)
    assert np.sqrt(P[0, 0]) < 0.5e-3 and np.sqrt(P[1, 1]) < 0.3e-2
    assert obs.n_restarts == 0  # no false alarm in 6000 samples


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=6, max_size=6), st.sampled_from([0.0, 0.01, 0.05]))
def test_kalman_observer_is_exact_without_noise_at_constant_acceleration(values, latency):
    p0, v0, a = (np.array(values[i:i + 2]) for i in (0, 2, 4))
    obs = ObjectObserver(0.01, latency=latency, estimator="kalman", process_noise=0.001)
    for k in range(300):
        t = k * 0.01
        p, v = p0 + v0 * t + 0.5 * a * t**2, v0 + a * t
        est_p, est_v, est_a = obs.update(p, v)
    np.testing.assert_allclose(est_a, a, atol=1e-3)
    np.testing.assert_allclose(est_v, v, atol=1e-5)
    np.testing.assert_allclose(est_p, p, atol=1e-5)


@pytest.mark.parametrize("speed", [0.15, 0.6])
def test_kalman_observer_follows_a_sudden_turn_within_steps(speed):
    obs = _kalman(seed=2)
    p, v = np.zeros(2), np.array([speed, 0.0])
    for k in range(400):
        if k == 200:
            v = np.array([0.0, speed])  # 90 degrees at once
        est_p, est_v, _ = obs.update(p, v)
        if k == 200 + 2 + 3:  # the turn reaches the filter after the 2-sample latency; then 3 samples
            assert np.linalg.norm(est_v - v) < 0.03
        p = p + v * 0.01
    assert obs.n_restarts == 1
    assert np.linalg.norm(est_v - v) < 0.01


def test_observer_rejects_bad_settings():
    with pytest.raises(ValueError, match="estimator"):
        ObjectObserver(0.01, estimator="ekf")
    with pytest.raises(ValueError, match="process_noise"):
        ObjectObserver(0.01, estimator="kalman", process_noise=0.0)
    with pytest.raises(ValueError, match="manoeuvre_chi2"):
        ObjectObserver(0.01, estimator="kalman", manoeuvre_chi2=-1.0)
    with pytest.raises(TypeError, match="rng"):
        ObjectObserver(0.01, rng=np.random.RandomState(0))
    with pytest.raises(ValueError, match="estimator"):
        CatcherConfig(estimator="particle")
    with pytest.raises(ValueError, match="process_noise"):
        CatcherConfig(process_noise=-1.0)


def test_the_auto_estimator_is_the_kalman_filter_for_a_second_order_model_only():
    from seds_opt.catching.control import ConsistentCatcher, LearnedCatcher
    from seds_opt.catching.grid import default_catching_model

    second, first = default_catching_model(2), default_catching_model(2, "first_order")
    auto = CatcherConfig(noise_position=0.002, noise_velocity=0.01, latency=0.02, t_max=1.0)
    assert auto.estimator == "auto"
    assert auto.for_model(second).estimator == "kalman"
    assert auto.for_model(ConsistentCatcher(second, auto.dt)).estimator == "kalman"
    assert auto.for_model(LearnedCatcher(second, auto.dt)).estimator == "kalman"
    assert auto.for_model(first).estimator == auto.for_model(None).estimator == "window"
    explicit = CatcherConfig(estimator="window")
    assert explicit.for_model(second) is explicit
    # a run with "auto" is the run with what it resolves to, sample for sample
    for model, resolved in ((second, "kalman"), (first, "window")):
        a = simulate_catch(model, [0.0, 0.4], [0.2, 0.0], config=auto)
        b = simulate_catch(model, [0.0, 0.4], [0.2, 0.0], config=CatcherConfig(**{**auto.__dict__,
                                                                                  "estimator": resolved}))
        np.testing.assert_array_equal(a.catcher, b.catcher)


def test_point_tracking_limits_the_norm_and_keeps_the_direction():
    sp = Setpoint(np.array([1.0, 0.0]), np.zeros(2), np.array([0.0, 3.0]))
    u = point_tracking_acceleration(sp, np.zeros(2), np.zeros(2), kp=25.0, kv=10.0, max_accel=5.0)
    assert np.linalg.norm(u) == pytest.approx(5.0)
    np.testing.assert_allclose(u / np.linalg.norm(u), np.array([25.0, 3.0]) / np.hypot(25.0, 3.0))
    # a pure acceleration command (the setpoint is the catcher's own state) passes through exactly
    c, vc, a = np.array([0.2, -0.1]), np.array([0.3, 0.4]), np.array([1.0, -2.0])
    u = point_tracking_acceleration(Setpoint(c, vc, a), c, vc, kp=25.0, kv=10.0, max_accel=20.0)
    np.testing.assert_array_equal(u, a)


@pytest.mark.parametrize("speed", [0.0, 0.2])
def test_baseline_meets_the_object_at_rest_at_its_planned_time(speed):
    r = simulate_catch(None, [0.3, 0.2], [0.0, speed], config=CatcherConfig(t_max=4.0))
    ctrl = InterceptBaseline(0.01, speed_limit=1.0)
    ctrl.command(_obs(0.0, [0.3, 0.2], [0.0, speed]))
    k = int(round(ctrl.intercept_time / 0.01))
    # the earliest feasible time of the minimum-jerk speed rule
    dist = np.linalg.norm(np.array([0.3, 0.2 + speed * ctrl.intercept_time]))
    assert 1.875 * dist <= 1.0 * ctrl.intercept_time < 1.875 * dist + 0.011
    # at the planned time the catcher is at the object and nearly at rest (against the move's peak speed)
    speed_c = np.linalg.norm(np.diff(r.catcher, axis=0) / 0.01, axis=1)
    assert np.linalg.norm(r.object[k] - r.catcher[k]) < 2e-3
    assert speed_c[k] < 0.1 * speed_c.max() and speed_c.max() <= 1.0


def test_after_its_intercept_the_baseline_follows_a_late_object_or_stands_where_it_planned():
    # The object is measured at 0.2 m/s along y at first, then stops short: it is late.
    def observed(t):
        y = 0.2 + 0.2 * min(t, 0.5)
        return _obs(t, [0.3, y], [0.0, 0.2 if t < 0.5 else 0.0])
    follow, stand = InterceptBaseline(0.01, speed_limit=1.0), InterceptBaseline(0.01, speed_limit=1.0,
                                                                               after_intercept="stand")
    setpoints = {"follow": [], "stand": []}
    for k in range(300):
        for name, ctrl in (("follow", follow), ("stand", stand)):
            setpoints[name].append(ctrl.command(observed(k * 0.01)))
    t_i = stand.intercept_time
    assert t_i == follow.intercept_time and 0.5 < t_i < 2.9
    late = [k for k in range(300) if k * 0.01 > t_i]
    planned = np.array([0.3, 0.3])  # where the object was at 0.5 s, and stays
    for k in late:
        np.testing.assert_allclose(setpoints["follow"][k].position, observed(k * 0.01).object_position)
        assert not np.any(setpoints["stand"][k].velocity) and not np.any(setpoints["follow"][k].velocity)
    # standing: the point predicted hold_steps before t_i, for good (the object had stopped by then)
    stood = np.array([setpoints["stand"][k].position for k in late])
    assert np.ptp(stood, axis=0).max() == 0.0
    np.testing.assert_allclose(stood[0], planned, atol=1e-12)
    # an object that keeps moving: "follow" pursues it, "stand" does not move
    moving = [InterceptBaseline(0.01, speed_limit=1.0, after_intercept=a) for a in ("follow", "stand")]
    last = [None, None]
    for k in range(300):
        obs = _obs(k * 0.01, [0.3, 0.2 + 0.1 * k * 0.01], [0.0, 0.1])
        for i, ctrl in enumerate(moving):
            last[i] = ctrl.command(obs).position
    assert last[0][1] == pytest.approx(0.2 + 0.1 * 2.99)
    assert last[1][1] == pytest.approx(0.2 + 0.1 * moving[1].intercept_time, abs=0.002)
    with pytest.raises(ValueError, match="after_intercept"):
        InterceptBaseline(0.01, after_intercept="chase")


def test_baseline_respects_the_workspace_bound_and_acceleration_limit():
    ctrl = InterceptBaseline(0.01, accel_limit=2.0, lower_bound=(0.5, -np.inf))
    ctrl.command(_obs(0.0, [0.2, 0.0], [0.1, 0.0]))
    t_i = ctrl.intercept_time
    point = 0.2 + 0.1 * t_i
    assert point >= 0.5 - 1e-12 and 5.77 * point <= 2.0 * t_i**2
    with pytest.raises(ValueError, match="intercept_times"):
        InterceptBaseline(0.01, intercept_times=[1.0, 0.5])
    with pytest.raises(ValueError, match="speed_limit"):
        InterceptBaseline(0.01, speed_limit=-1.0)
    with pytest.raises(ValueError, match="accel_limit must be a positive number or inf"):
        InterceptBaseline(0.01, accel_limit=True)


class _ChaseObject:
    """A new catching law, written once: a PD chase of the observed object (no model)."""

    def __init__(self):
        self.calls = 0

    def reset(self):
        self.calls = 0

    def command(self, observation):
        self.calls += 1
        return Setpoint(observation.object_position, observation.object_velocity, observation.object_acceleration)


def test_a_new_controller_runs_in_the_point_world_unchanged():
    ctrl = _ChaseObject()
    r = simulate_catch(ctrl, [0.3, 0.2], [0.1, 0.0], config=CatcherConfig(t_max=3.0))
    assert ctrl.calls == r.t.size and r.rendezvous
    assert r.final_position_error < 1e-3
    with pytest.raises(ValueError, match="timing needs a DSModel"):
        from seds_opt.timing import TimingConfig

        simulate_catch(ctrl, [0.3, 0.2], [0.1, 0.0], timing=TimingConfig(target_time=2.0))
