"""Timing loop (paper §3.2): update law, duration prediction, loop analysis vs simulation, Fig. 4 targets."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seds_opt.analysis.timing_gains import (
    SETTLE_TOLERANCE,
    closed_loop_poles,
    control_poles,
    critical_gain,
    loop_margins,
    simulate_gain_pair,
    small_signal_gain_pair,
    stable_region,
)
from seds_opt.catching.grid import default_catching_model
from seds_opt.catching.simulation import CatcherConfig, simulate_catch
from seds_opt.timing import (
    DurationPredictor,
    TimingConfig,
    TimingController,
    choose_catch_point,
    lambda_update,
    object_arrival_time,
)

START, VELOCITY = (0.0, 0.4), (0.2, 0.0)
FINE = CatcherConfig(dt=0.001, t_max=4.2)


@pytest.fixture(scope="module")
def model():
    return default_catching_model(2)


@pytest.fixture(scope="module")
def predictor(model):
    return DurationPredictor(model)


@pytest.fixture(scope="module")
def xi0():
    return np.r_[START, VELOCITY]


# ------------------------------------------------------------------------------- update law


def test_update_law_known_values_and_bounds():
    # 1 + 0.2 (3.0 - 2.5) + 0.5 (3.0 - 3.2) = 1.0
    assert lambda_update(1.0, 3.0, 3.2, 2.5, 0.2, 0.5) == pytest.approx(1.0, abs=1e-15)
    assert lambda_update(1.0, 3.0, 3.0, 2.0, 0.3, 0.0) == pytest.approx(1.3)
    assert lambda_update(1.0, 30.0, 3.0, 2.0, 1.0, 1.0, 0.25, 3.0) == 3.0
    assert lambda_update(1.0, 0.0, 3.0, 2.0, 1.0, 1.0, 0.25, 3.0) == 0.25


class _LinearPlant:
    """Remaining time linear in lambda, R = a - g lambda: the linearised loop exactly."""

    def __init__(self, a, g):
        self.a, self.g = a, g

    def remaining_time(self, xi, lam):
        return self.a - self.g * lam


def test_controller_on_linear_plant_follows_the_closed_loop_poles():
    g, kp = 2.0, 0.3
    ctrl = TimingController(_LinearPlant(5.0, g), TimingConfig(target_time=2.0, kp=kp, kd=0.0, lambda_max=10.0))
    for _ in range(12):
        ctrl.update(0.0, None, 2.0)
    e = np.array(ctrl.history["t_hat"]) - 2.0
    # P only: e_k = (1 - g kP)^k e_0 exactly
    np.testing.assert_allclose(e, e[0] * (1 - g * kp) ** np.arange(e.size), rtol=1e-12, atol=1e-14)
    # with D: the error decays at the spectral radius of the closed loop (python-control poles)
    kd = 0.2
    ctrl = TimingController(_LinearPlant(5.0, g), TimingConfig(target_time=2.0, kp=kp, kd=kd, lambda_max=10.0))
    for _ in range(60):
        ctrl.update(0.0, None, 2.0)
    e = np.abs(np.array(ctrl.history["t_hat"]) - 2.0)
    rho = np.max(np.abs(control_poles(g, kp, kd)))
    assert (e[50] / e[40]) ** 0.1 == pytest.approx(rho, rel=1e-3)


# ------------------------------------------------------------------------------- prediction


def test_prediction_backends_agree_with_a_fine_reference(model, predictor):
    from seds_opt.analysis.timing_bench import REFERENCE_STEP
    from seds_opt.timing import PREDICTION_METHODS, rk4_model_time

    rng = np.random.default_rng(1)
    states = np.hstack([rng.uniform(-0.3, 0.3, (6, 2)) + [0.0, 0.4], rng.uniform(-0.3, 0.3, (6, 2))])
    backends = [DurationPredictor(model, method=m) for m in PREDICTION_METHODS]
    assert predictor.method == "c"  # a compiler works here: auto is the kernel
    for s in states:
        ref = rk4_model_time(predictor.rhs, s, lam=1.0, step=REFERENCE_STEP, horizon=30.0, p=0.01, v=0.02)
        times = [b.model_time(s) for b in backends]
        np.testing.assert_allclose(times, times[0], atol=1e-9)  # same RK4 steps, four back-ends
        assert times[0] == pytest.approx(ref, abs=5e-3)  # 10 ms steps + interpolation vs 1 ms steps
    # already inside the thresholds: nothing left
    assert predictor.remaining_time(np.zeros(4)) == 0.0


def test_casadis_compiled_chunk_is_its_function_to_round_off_and_keeps_no_state(model):
    # the ctypes call of the generated C against the same chunk in CasADi's virtual machine; the C is
    # compiled for this CPU, whose fused multiply-adds round once where the VM rounds twice
    c, vm = DurationPredictor(model, method="casadi_c"), DurationPredictor(model, method="casadi")
    rng = np.random.default_rng(3)
    states = np.hstack([rng.uniform(-0.3, 0.3, (5, 2)) + [0.0, 0.4], rng.uniform(-0.3, 0.3, (5, 2))])
    for s in states:
        X_c, N_c = (np.array(a) for a in c._fn(s))
        X_vm, N_vm = (np.array(a) for a in vm._fn(s))
        np.testing.assert_allclose(X_c, X_vm, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(N_c, N_vm, rtol=1e-12, atol=1e-15)
    # one predictor reused (its buffers overwritten each call) answers as a fresh one per state
    for method in ("casadi_c", "c"):
        reused_predictor = DurationPredictor(model, method=method)
        reused = [reused_predictor.model_time(s, lam) for s in states for lam in (0.6, 1.0, 2.0)]
        fresh = [DurationPredictor(model, method=method).model_time(s, lam) for s in states for lam in (0.6, 1.0, 2.0)]
        assert reused == fresh, method


def _random_model(rng, half: int, n_components: int, second_order: bool):
    """A mixture over [x, v] (2 half dims) with random local models; second order: A_k = [[0, I], [K_k, D_k]]."""
    from seds_opt.gmm import GMM
    from seds_opt.model import DSModel

    d = 2 * half
    means, covs = [], []
    for _ in range(n_components):
        root = rng.normal(size=(d, d))
        s_x = 0.02 * (root @ root.T / d + 0.2 * np.eye(d))
        if second_order:
            gain = np.block([[np.zeros((half, half)), np.eye(half)],
                             [-rng.uniform(0.5, 6.0) * np.eye(half) + 0.3 * rng.normal(size=(half, half)),
                              -rng.uniform(0.5, 4.0) * np.eye(half)]])
        else:
            gain = -rng.uniform(0.5, 3.0) * np.eye(d) + 0.3 * rng.normal(size=(d, d))
        mean_x = rng.normal(scale=0.2, size=d)
        if second_order:
            mean_x[half:] *= 0.2
        joint = np.block([[s_x, s_x @ gain.T], [gain @ s_x, gain @ s_x @ gain.T + 1e-4 * np.eye(d)]])
        means.append(np.r_[mean_x, gain @ mean_x])  # b_k = 0: every local model points at the origin
        covs.append(joint)
    gmm = GMM(rng.dirichlet(np.ones(n_components)), np.array(means), np.array(covs))
    return DSModel(gmm, np.zeros(d), structure="second_order" if second_order else "first_order")


@settings(max_examples=12, deadline=None)
@given(half=st.integers(1, 3), n_components=st.integers(1, 6), second_order=st.booleans(),
       seed=st.integers(0, 2**32 - 1), lam=st.floats(0.3, 3.0))
def test_the_c_kernel_is_the_numpy_loop_to_round_off_for_any_shape(half, n_components, second_order, seed, lam):
    # the kernel is compiled per (dimension, components, structure) and left out components whose
    # responsibility is below e^-50 of the largest: the same model time as the numpy reference loop
    rng = np.random.default_rng(seed)
    model = _random_model(rng, half, n_components, second_order)
    kernel, reference = (DurationPredictor(model, method=m, step=0.02, horizon=6.0) for m in ("c", "numpy"))
    states = rng.normal(scale=0.3, size=(8, 2 * half))
    states[0] = 0.0  # inside the thresholds: zero
    states[1] *= 1e4  # far out: diverges or takes the whole horizon in both
    for s in states:
        assert kernel.model_time(s, lam) == pytest.approx(reference.model_time(s, lam), rel=1e-12, abs=1e-12)
    assert kernel.model_time(states[0], lam) == 0.0


def test_remaining_time_scales_with_lambda_and_gain_is_its_slope(predictor, xi0):
    r1 = predictor.remaining_time(xi0, 1.0)
    for lam in (0.5, 2.0):
        # same path, lam times faster (a second-order model's own state held: the state reached at
        # lambda = 1); only the lambda-dependent velocity test moves the crossing
        assert predictor.remaining_time(xi0, lam, state_scaling=1.0) * lam == pytest.approx(r1, rel=0.15)
    g = predictor.plant_gain(xi0, 1.0)
    assert 0.5 * r1 < g <= 1.05 * r1
    with pytest.raises(ValueError, match="lam must be"):
        predictor.remaining_time(xi0, 0.0)


def test_object_arrival_known_answers():
    tau, miss = object_arrival_time([0.0, 0.4], [0.2, 0.0], [0.6, 0.4])
    assert tau == pytest.approx(3.0, abs=1e-9) and miss == pytest.approx(0.0, abs=1e-9)
    tau, miss = object_arrival_time([0.0, 0.4], [0.2, 0.0], [0.6, 0.5])
    assert tau == pytest.approx(3.0, abs=1e-9) and miss == pytest.approx(0.1, abs=1e-9)
    # braking: 0.75 = t - t^2/4  ->  t = 1
    tau, miss = object_arrival_time([0.0], [1.0], [0.75], acceleration=[-0.5])
    assert tau == pytest.approx(1.0, abs=1e-9) and miss < 1e-9


def test_choose_catch_point_is_earliest_reachable_inside_workspace(predictor, xi0):
    out = choose_catch_point(predictor, xi0, START, VELOCITY, workspace_radius=0.8, lambda_bounds=(0.25, 1.5))
    lo, hi = out.feasible_window
    assert out.feasible and lo <= out.catch_time <= lo + 0.011
    assert np.linalg.norm(out.catch_position) <= 0.8 and out.time_left > 0
    none = choose_catch_point(predictor, xi0, START, VELOCITY, workspace_radius=0.1)
    assert not none.feasible


# ------------------------------------------------------------------------------- loop analysis


def test_python_control_matches_the_analytic_loop():
    g = 2.7
    for kp, kd in ((0.3, 0.1), (1.0, -0.2), (0.9, 0.0)):
        np.testing.assert_allclose(np.sort_complex(control_poles(g, kp, kd)),
                                   np.sort_complex(closed_loop_poles(g, kp, kd)), atol=1e-9)
    # P only at g kP = 1: L = 1/(z - 1) has gain margin 2 (|L(-1)| = 1/2) and phase margin 60 deg
    m = loop_margins(g, 1.0 / g, 0.0)
    assert m.gain_margin == pytest.approx(2.0, rel=1e-3)
    assert m.phase_margin_deg == pytest.approx(60.0, abs=0.5)
    assert m.stability_margin == pytest.approx(0.5, abs=1e-3)  # min |1 + L| = 1 - 1/2 at z = -1
    crit = critical_gain(g, 0.0)
    assert crit.analytic == pytest.approx(2.0 / g)
    assert abs(crit.root_locus - crit.analytic) <= 2 * crit.resolution
    rho = stable_region(g, [0.5 / g, 2.5 / g], [0.0])
    assert rho[0, 0] < 1 < rho[0, 1]


@pytest.mark.parametrize("norm_kp,norm_kd,known_rho", [(0.6, 0.3, 0.6), (1.8, 0.0, 0.8), (3.2, 0.0, 2.2),
                                                      (0.5, -1.8, np.sqrt(1.8))])
def test_small_signal_growth_matches_the_linear_poles(model, norm_kp, norm_kd, known_rho):
    # z^2 + (a + b - 1) z - b with (a, b) = g* (kP, kD): roots 0.6 / -0.5, -0.8, -2.2, and |z|^2 = 1.8 (complex)
    out = small_signal_gain_pair(model, norm_kp, norm_kd)
    assert out.rho_linear == pytest.approx(known_rho, rel=1e-9)
    assert len(out.linear_run) >= 4  # enough periods in the linear range to measure a rate
    # g* shrinks along the catch (R / lambda with R falling by 10 ms a period: 5 % over 15 periods
    # of a 3 s catch), so the measured rate is that of the loop at the run's own g*
    assert out.rho_linear_run == pytest.approx(known_rho, rel=0.1)
    assert out.rho_sim == pytest.approx(out.rho_linear_run, rel=0.05), (out.rho_sim, out.rho_linear_run)


def test_the_prediction_drift_is_the_floor_of_the_measured_error(model):
    from seds_opt.analysis.timing_experiments import PREDICTION_JITTER, prediction_drift

    # along the unscaled catch the prediction t + R hardly moves: below the fixed jitter floor
    drift = prediction_drift(model, 0.3)
    assert 0.0 <= drift < PREDICTION_JITTER
    out = small_signal_gain_pair(model, 0.6, 0.3, n_periods=12)
    assert out.noise_floor == pytest.approx(max(PREDICTION_JITTER, 10 * prediction_drift(model, 0.12)))
    with pytest.raises(ValueError, match="window"):
        prediction_drift(model, 0.0)


@pytest.mark.parametrize("norm_kp,norm_kd,stable", [(1.0, 0.0, True), (0.6, 0.3, True), (3.2, 0.0, False),
                                                    (0.8, 1.3, False)])
def test_analysis_matches_simulation(model, norm_kp, norm_kd, stable):
    # a catch at T = 3 s from lambda_0 = 1, gains normalised by g* at the loop's equilibrium
    out = simulate_gain_pair(model, norm_kp, norm_kd, 3.0, normalised=True, window=1.0)
    assert out.stable_linear is stable  # Jury: g kP > 0, g kD > -1, g (kP + 2 kD) < 2
    if stable:
        assert out.settled and out.rho_sim < 1.0
        assert out.rho_sim == pytest.approx(out.rho_linear_run, abs=0.1)
    else:  # g* does not shrink back into the region within the window: lambda keeps swinging
        assert out.unstable_until > out.window
        # far outside the settle band at the window's end (first order: > 1 s; second order: 26-48 ms)
        assert not out.settled and out.residual > 10 * SETTLE_TOLERANCE
        assert out.lambda_sign_changes_first_second >= 2 and out.hit_bounds


def test_gain_pair_outside_at_the_start_settles_only_after_reentering(model):
    # g* kP = 2.3 at t = 0: unstable until g* has shrunk by 2 / 2.3, at t = 3 (1 - 2 / 2.3) = 0.39 s
    out = simulate_gain_pair(model, 2.3, 0.0, 3.0, normalised=True)
    assert out.unstable_until == pytest.approx(3.0 * (1 - 2 / 2.3))
    assert out.settled and out.settle_time >= out.unstable_until


def test_linearising_at_the_start_is_not_predictive(model, predictor, xi0):
    # a target that needs lambda* = 1.6 (from the model): g* ~ g(lambda = 1) / 1.6^2
    target = predictor.remaining_time(xi0, 1.6, state_scaling=1.0)
    g1 = predictor.plant_gain(xi0, 1.0)
    out = simulate_gain_pair(model, 3.2 / g1, 0.0, target, window=1.0)
    assert out.lambda_star == pytest.approx(1.6, rel=1e-3)
    assert not out.stable_linear_start  # 1 - g(1) kP = -2.2
    assert out.stable_linear and out.settled  # 1 - g* kP ~ -0.25: what happens


# ------------------------------------------------------------------------------- closed-loop catches


def test_catch_at_target_times_within_10ms(model, predictor, xi0):
    unmodified = simulate_catch(model, START, VELOCITY, config=FINE)
    assert unmodified.lam is None and unmodified.timing is None
    # from the start state (a second-order model's state is the one reached at lambda = 1)
    lo, hi = (predictor.remaining_time(xi0, lam, state_scaling=1.0) for lam in (3.0, 0.25))
    for T in (2.5, 3.0, 3.5):  # the paper's Fig. 4 targets
        assert lo < T < hi
        r = simulate_catch(model, START, VELOCITY, config=FINE, timing=TimingConfig(target_time=T))
        assert r.rendezvous and abs(r.catch_time - T) <= 0.010, (T, r.catch_time)
        assert r.timing.feasible and not r.timing.saturated
        assert 0.25 <= r.lam.min() and r.lam.max() <= 3.0
        assert r.to_dict()["lambda"] == r.timing.lam
        if abs(T - unmodified.catch_time) > 0.05:  # slower than unmodified means lambda < 1 and vice versa
            assert (r.timing.lam < 1.0) == (T > unmodified.catch_time)


def test_with_noise_the_reference_stays_on_target_and_the_physical_catch_near_it(model):
    from seds_opt.analysis.timing_experiments import fig4_with_noise, reference_catch

    rows = fig4_with_noise(model, targets=(3.0,), seeds=(0, 1))
    for r in rows:
        assert abs(r.error_ms) <= 80.0
        if model.structure == "second_order":  # the model drives the catcher: no reference to report
            assert np.isnan(r.reference_catch_time) and np.isnan(r.reference_error_ms)
            continue
        assert abs(r.reference_error_ms) <= 10.0
        # the closing phase enters the 1 cm ball at a few mm/s: 0.3 mm of tracking offset is ~70 ms
        assert 1e-3 < r.reference_speed < 0.02
    clean = simulate_catch(model, START, VELOCITY, config=FINE, timing=TimingConfig(target_time=3.0))
    t_ref, _ = reference_catch(clean, FINE)
    assert abs(t_ref - clean.catch_time) <= 0.005


def test_braking_object_caught_at_the_point_with_noise(model):
    from seds_opt.analysis.timing_experiments import braking_catch_point

    rows = braking_catch_point(model, seeds=(0, 1))
    assert rows[0].seed is None and abs(rows[0].catch_time_error_ms) <= 5 and rows[0].position_error_mm < 1
    for r in rows[1:]:
        # with the per-step average of velocity differences this was 0.44 s early and ~10 cm off; now
        # within the catch ball of the point (measured, seeds 0-1: first order with the window 1 / 5 ms,
        # 0.3 / 0.9 mm; the K 12 model with the Kalman filter 7 / 40 ms, 1.3 / 8.4 mm)
        assert abs(r.catch_time_error_ms) <= 50 and r.position_error_mm <= 10
    with pytest.raises(ValueError, match="stops before the target"):
        braking_catch_point(model, speed=0.1, seeds=())


def test_accel_window_is_validated():
    with pytest.raises(ValueError, match="accel_window must be finite and > 0"):
        CatcherConfig(accel_window=0.0)
    assert CatcherConfig(accel_window=None).accel_window is None


def test_catch_time_and_point_in_3d():
    model3 = default_catching_model(3)
    start, velocity = (0.0, 0.4, 0.1), (0.2, 0.0, -0.05)
    for T in (2.5, 3.5):
        r = simulate_catch(model3, start, velocity, config=FINE, timing=TimingConfig(target_time=T))
        assert r.rendezvous and abs(r.catch_time - T) <= 0.010, (T, r.catch_time)
        assert r.timing.feasible and not r.timing.saturated
    target = np.array([0.6, 0.4, -0.05])  # on the object's path, reached at t = 3 s
    r = simulate_catch(model3, start, velocity, config=FINE, timing=TimingConfig(target_position=target))
    assert r.rendezvous and abs(r.catch_time - 3.0) <= 0.010
    assert np.linalg.norm(r.catch_position - target) <= 0.010 * np.linalg.norm(velocity) + 1e-3


def test_catch_point(model):
    for speed in (0.2, 0.3):
        r = simulate_catch(model, START, (speed, 0.0), config=FINE, timing=TimingConfig(target_position=(0.6, 0.4)))
        assert r.rendezvous
        # the object reaches the point at 0.6 / speed; 10 ms of timing error is 2-3 mm here
        assert abs(r.catch_time - 0.6 / speed) <= 0.010
        assert np.linalg.norm(r.catch_position - [0.6, 0.4]) <= 0.010 * speed + 1e-3


def test_infeasible_targets_saturate_without_divergence(model, predictor, xi0):
    # horizons and targets from the model: the fastest and slowest allowed catches R(lambda_max), R(lambda_min)
    # from the start state (a second-order model's state is the one reached at lambda = 1)
    fastest = predictor.remaining_time(xi0, 3.0, state_scaling=1.0)
    unmodified = predictor.remaining_time(xi0, 1.0)
    cfg = CatcherConfig(dt=0.01, t_max=unmodified + 1.0)
    early = simulate_catch(model, START, VELOCITY, config=cfg, timing=TimingConfig(target_time=0.5 * fastest))
    assert early.rendezvous and early.timing.lam == 3.0 and early.timing.saturated
    assert not early.timing.feasible and early.catch_time < unmodified
    slowest = predictor.remaining_time(xi0, 0.5, state_scaling=1.0)
    late = simulate_catch(model, START, VELOCITY, config=CatcherConfig(dt=0.01, t_max=slowest + 1.0),
                          timing=TimingConfig(target_time=2.0 * slowest, lambda_min=0.5))
    assert late.rendezvous and late.timing.lam == 0.5 and not late.timing.feasible
    # caught at the bound's time (the tracker lags the reference by a few steps at most)
    assert late.timing.predicted_catch_time == pytest.approx(slowest, abs=0.01)
    assert slowest - 0.01 <= late.catch_time <= slowest + 0.05 and np.all(np.isfinite(late.catcher))


def test_unstable_gains_stay_bounded(model, predictor, xi0):
    # even at lambda_min all along
    cfg = CatcherConfig(dt=0.01, t_max=predictor.remaining_time(xi0, 0.25, state_scaling=1.0) + 1.0)
    r = simulate_catch(model, START, VELOCITY, config=cfg, timing=TimingConfig(target_time=3.0, kp=20.0, kd=0.0))
    assert r.lam.min() == 0.25 and r.lam.max() == 3.0  # bang-bang between the bounds, not divergence
    assert r.rendezvous and np.all(np.isfinite(r.catcher))
    # once caught it stays caught: the relative state keeps within the rendezvous thresholds to the end
    i = int(np.flatnonzero(r.t >= r.catch_time)[0])
    assert np.all(np.linalg.norm(r.object[i:] - r.catcher[i:], axis=1) < cfg.position_threshold)
    rel_speed = np.linalg.norm(np.diff(r.object[i:] - r.catcher[i:], axis=0), axis=1) / cfg.dt
    assert np.all(rel_speed < cfg.velocity_threshold)
    assert r.final_position_error < cfg.position_threshold and r.final_velocity_error < cfg.velocity_threshold


def test_bad_timing_arguments(model):
    with pytest.raises(ValueError, match="exactly one of target_time and target_position"):
        TimingConfig()
    with pytest.raises(ValueError, match="lambda_min <= 1 <= lambda_max"):
        TimingConfig(target_time=1.0, lambda_min=1.5)
    with pytest.raises(ValueError, match="timing needs a DSModel"):
        simulate_catch(None, START, VELOCITY, timing=TimingConfig(target_time=2.0))
    with pytest.raises(TypeError, match="TimingConfig"):
        simulate_catch(model, START, VELOCITY, timing={"target_time": 2.0})
    with pytest.raises(ValueError, match="whole multiple"):
        simulate_catch(model, START, VELOCITY, config=CatcherConfig(dt=0.003), timing=TimingConfig(target_time=2.0))
    with pytest.raises(ValueError, match="method must be one of"):
        DurationPredictor(model, method="fortran")


def test_cli_catch_reports_catch_position_and_lambda(tmp_path):
    from seds_opt.cli import main

    out = tmp_path / "catch.json"
    assert main(["catch", "--target-position", "0.6,0.4", "--t-max", "3.5", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["catch_position"] == pytest.approx([0.6, 0.4], abs=3e-3)
    assert 0.25 <= data["lambda"] <= 3.0 and data["timing"]["dt"] == 0.001
    assert main(["catch", "--baseline", "--target-time", "2.0"]) == 2
    braking = tmp_path / "brake.json"
    assert main(["catch", "--law", "brake", "--object-velocity", "0.4,0", "--target-position", "0.6,0.4",
                 "--predict-acceleration", "--noise-position", "0.002", "--noise-velocity", "0.01", "--latency", "0.02",
                 "--t-max", "3.0", "--json", str(braking)]) == 0
    data = json.loads(braking.read_text())
    assert data["rendezvous"] and data["timing"]["catch_position_error"] < 0.01
    assert main(["catch", "--predict-acceleration"]) == 2


def test_without_a_c_compiler_auto_falls_back_to_casadi_and_c_says_why(model, monkeypatch):
    import seds_opt.timing as timing

    monkeypatch.setattr(timing, "_compiler", lambda: None)
    fallback = DurationPredictor(model)
    assert fallback.method == "casadi"
    xi = np.r_[START, VELOCITY]
    assert fallback.model_time(xi) == pytest.approx(DurationPredictor(model, method="numpy").model_time(xi), abs=1e-9)
    for method in ("c", "casadi_c"):
        with pytest.raises(RuntimeError, match="no C compiler"):
            DurationPredictor(model, method=method)

