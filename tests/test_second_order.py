"""SEDS(structure="second_order"): kinematically consistent models over [x, x_dot], with a learned P."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from seds_opt import SEDS, load_model
from seds_opt.catching.control import ConsistentCatcher
from seds_opt.catching.simulation import CatcherConfig, simulate_catch
from seds_opt.certify import certify
from seds_opt.exceptions import ModelFileError
from seds_opt.model import DSModel

# a damped oscillator per axis, different on each axis and coupled, in the relative state [x, x_dot]
K_TRUE = np.array([[-4.0, 0.5], [0.0, -2.0]])
D_TRUE = np.array([[-3.0, 0.0], [0.3, -2.5]])
A_TRUE = np.block([[np.zeros((2, 2)), np.eye(2)], [K_TRUE, D_TRUE]])


def _demos(A, starts, t_end=5.0, n=200):
    X, V, g = [], [], []
    for i, x0 in enumerate(starts):
        t = np.linspace(0.0, t_end, n)
        sol = solve_ivp(lambda _, x: A @ x, (0.0, t_end), x0, t_eval=t, rtol=1e-10, atol=1e-12)
        X.append(sol.y.T)
        V.append(sol.y.T @ A.T)
        g.append(np.full(n, i))
    return np.vstack(X), np.vstack(V), np.concatenate(g)


@pytest.fixture(scope="module")
def oscillator():
    starts = [(0.4, 0.1, 0.0, 0.0), (-0.3, 0.2, 0.2, -0.1), (0.1, -0.4, -0.3, 0.2), (-0.2, -0.2, 0.1, 0.3)]
    X, V, g = _demos(A_TRUE, starts)
    est = SEDS(1, lyapunov="learned", structure="second_order").fit(X, V, groups=g)
    return est, X, V


def test_a_known_linear_second_order_system_is_recovered_with_a_certifying_p(oscillator):
    est, X, V = oscillator
    np.testing.assert_allclose(est.A_[0], A_TRUE, atol=1e-3)
    P = est.model_.lyapunov
    assert np.linalg.eigvalsh(P).min() > 0 and est.certificate_.passed
    # the learned P certifies the true system too (it is the same system)
    assert np.linalg.eigvalsh(A_TRUE.T @ P + P @ A_TRUE).max() < 0
    np.testing.assert_allclose(est.predict(X), V, atol=1e-3 * np.abs(V).max())
    assert est.model_.structure == "second_order" and est.model_.metadata["structure"] == "second_order"


def test_the_position_half_is_x_dot_on_random_states(oscillator):
    est, _, _ = oscillator
    S = np.random.default_rng(3).normal(scale=2.0, size=(5000, 4))
    F = est.predict(S)
    np.testing.assert_allclose(F[:, :2], S[:, 2:], rtol=0, atol=1e-12 * np.abs(S).max())
    cert = est.certificate_
    assert cert.structure == "second_order" and cert.consistency_residual <= 1e-12
    assert cert.to_dict()["consistency_residual"] == cert.consistency_residual


def test_a_multi_component_fit_is_consistent_and_certified():
    # stiff far away, soft near the target: a nonlinear field, two components, one common P
    def field(x):
        return np.array([x[1], -(1.0 + 3.0 * x[0] ** 2 / (x[0] ** 2 + 0.04)) * x[0] - 2.0 * x[1]])

    X, V, g = [], [], []
    for i, x0 in enumerate([(0.5, 0.0), (-0.4, 0.2), (0.3, -0.5)]):
        t = np.linspace(0.0, 6.0, 150)
        sol = solve_ivp(lambda _, x: field(x), (0.0, 6.0), x0, t_eval=t, rtol=1e-10, atol=1e-12)
        X.append(sol.y.T)
        V.append(np.array([field(x) for x in sol.y.T]))
        g.append(np.full(t.size, i))
    est = SEDS(2, lyapunov="learned", structure="second_order").fit(np.vstack(X), np.vstack(V),
                                                                     groups=np.concatenate(g))
    assert est.certificate_.passed and est.certificate_.consistency_residual <= 1e-12
    S = np.random.default_rng(0).normal(size=(1000, 2))
    np.testing.assert_allclose(est.predict(S)[:, 0], S[:, 1], rtol=0, atol=1e-12 * np.abs(S).max())
    P = est.model_.lyapunov
    for A in est.A_:
        assert np.linalg.eigvalsh(A.T @ P + P @ A).max() < 0


def test_the_model_file_records_the_structure_and_old_files_stay_first_order(oscillator, tmp_path):
    est, _, _ = oscillator
    path = est.save(tmp_path / "so.json")
    data = json.loads(path.read_text())
    assert data["format_version"] == 3 and data["structure"] == "second_order"
    loaded = load_model(path)
    assert loaded.structure == "second_order"
    S = np.random.default_rng(1).normal(size=(200, 4))
    np.testing.assert_array_equal(loaded.predict(S), est.predict(S))
    # a first-order model is written as before (version 2, no structure field)
    first = DSModel(loaded.gmm, loaded.attractor, lyapunov=loaded.lyapunov)
    assert first.to_dict()["format_version"] == 2 and "structure" not in first.to_dict()
    assert first.structure == "first_order"


def test_a_file_whose_structure_does_not_match_its_gains_is_refused(oscillator, tmp_path):
    est, _, _ = oscillator
    # a valid joint GMM whose gain's position rows are not [0, I] (x' = 1.05 x_dot + 0.1 x)
    from seds_opt.gmm import GMM

    A = A_TRUE.copy()
    A[:2] = [[0.1, 0.0, 1.05, 0.0], [0.0, 0.0, 0.0, 1.0]]
    Sx = est.model_.gmm.covariances[0, :4, :4]
    mu = est.model_.gmm.means[0, :4]
    cov = np.block([[Sx, Sx @ A.T], [A @ Sx, A @ Sx @ A.T + 1e-4 * np.eye(4)]])
    data = DSModel(GMM([1.0], np.r_[mu, A @ mu][None], cov[None]), np.zeros(4),
                   lyapunov=est.model_.lyapunov).to_dict()
    data["format_version"], data["structure"] = 3, "second_order"
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ModelFileError, match="does not match the gains"):
        load_model(path)
    data = est.model_.to_dict()
    data["format_version"] = 2
    path.write_text(json.dumps(data))
    with pytest.raises(ModelFileError, match="'structure' needs format_version 3"):
        load_model(path)
    data["format_version"], data["structure"] = 3, "third_order"
    path.write_text(json.dumps(data))
    with pytest.raises(ModelFileError, match="'structure' must be one of"):
        load_model(path)


def test_bad_arguments_say_why(oscillator):
    _, X, V = oscillator
    with pytest.raises(ValueError, match="even dimension"):
        SEDS(1, lyapunov="learned", structure="second_order").fit(X[:, :3], V[:, :3])
    with pytest.raises(ValueError, match="needs lyapunov='learned'.*zero diagonal block"):
        SEDS(1, structure="second_order").fit(X, V)
    with pytest.raises(ValueError, match="structure must be one of"):
        SEDS(1, lyapunov="learned", structure="third").fit(X, V)
    bad = V.copy()
    bad[:, :2] *= 1.5  # velocities that are not the states' velocities
    with pytest.raises(ValueError, match="X_dot\\[:, :2\\] must be the velocity half"):
        SEDS(1, lyapunov="learned", structure="second_order").fit(X, bad)
    with pytest.raises(ValueError, match="attractor at rest"):
        SEDS(1, lyapunov="learned", structure="second_order", attractor=[0, 0, 0.1, 0]).fit(X, V)


def test_the_consistent_catcher_closes_the_loop_through_the_model(oscillator):
    """The plant driven by the model's acceleration is the certified system: 50 noisy starts converge."""
    est, _, _ = oscillator
    rng = np.random.default_rng(7)
    cfg_base = dict(t_max=8.0, noise_position=0.002, noise_velocity=0.01, latency=0.02)
    finals = []
    for i in range(50):
        o0, v0 = rng.uniform(-0.5, 0.5, 2), rng.uniform(-0.3, 0.3, 2)
        r = simulate_catch(ConsistentCatcher(est.model_, 0.01), o0, v0, config=CatcherConfig(seed=i, **cfg_base))
        finals.append(r.final_position_error)
    # noise-limited: within a few noise standard deviations of the object
    assert np.max(finals) < 0.01
    with pytest.raises(ValueError, match="structure='second_order'"):
        ConsistentCatcher(DSModel(est.model_.gmm, est.model_.attractor), 0.01)


def test_the_noise_free_consistent_loop_is_the_learned_system(oscillator):
    est, _, _ = oscillator
    o0, v0 = np.array([0.3, -0.2]), np.array([0.1, 0.05])
    r = simulate_catch(ConsistentCatcher(est.model_, 0.001), o0, v0, config=CatcherConfig(dt=0.001, t_max=2.0))
    # the physical relative state follows xi' = f(xi) from xi_0 = [o0, v0] (catcher at rest at the origin)
    sol = solve_ivp(lambda _, x: est.predict(x[None])[0], (0.0, 2.0), np.r_[o0, v0], t_eval=r.t, rtol=1e-9,
                    atol=1e-12)
    x_rel = r.object - r.catcher
    assert np.max(np.abs(x_rel - sol.y[:2].T)) < 1e-3 * np.max(np.abs(o0))
    assert certify(est.model_).passed


def test_consistent_time_scaling_is_the_time_stretched_original(oscillator):
    """x~(t) = x(lam t): the scaled second-order field's path is [x(lam t), lam x'(lam t)], to 1e-9."""
    from scipy.linalg import expm

    from seds_opt.timing import time_scaled_field

    est, _, _ = oscillator
    f = lambda xi: est.predict(xi[None])[0]  # noqa: E731 - the model's public field
    xi0 = np.array([0.3, -0.2, 0.1, 0.05])
    A = est.A_[0]
    for lam in (0.6, 1.0, 1.7):
        g = time_scaled_field(f, lam, second_order=True)
        t = np.linspace(0.0, 3.0, 31)
        sol = solve_ivp(lambda _, x, g=g: g(x), (0.0, 3.0), xi0, t_eval=t, rtol=1e-12, atol=1e-14)
        # the unscaled linear model from [x0, v0 / lam], evaluated at lam t, velocity times lam
        start = np.r_[xi0[:2], xi0[2:] / lam]
        expected = np.array([expm(A * lam * tk) @ start for tk in t])
        expected[:, 2:] *= lam
        np.testing.assert_allclose(sol.y.T, expected, rtol=0, atol=1e-9)
        # its first half is its own velocity: the scaling kept the model consistent
        np.testing.assert_allclose(g(sol.y[:, 5])[:2], sol.y[2:, 5], atol=1e-15)
    # the first-order scaling of the same field would not be consistent
    h = time_scaled_field(f, 1.7, second_order=False)
    assert not np.allclose(h(xi0)[:2], xi0[2:])


def test_the_duration_predictor_scales_a_second_order_model_consistently(oscillator):
    from seds_opt.timing import DurationPredictor

    est, _, _ = oscillator
    pred = DurationPredictor(est.model_, method="numpy", step=0.005, position_threshold=0.01,
                             velocity_threshold=0.02)
    xi0 = np.array([0.3, -0.2, 0.1, 0.05])
    for lam in (0.7, 1.4):
        # the scaled path from xi0 reaches the thresholds when the unscaled one from [x0, v0/lam] does
        # (|x| < p and lam |x_dot| < v), lam times sooner
        x, v = xi0[:2], xi0[2:] / lam
        t, dt = 0.0, 1e-4
        xi = np.r_[x, v]
        while not (np.linalg.norm(xi[:2]) < 0.01 and lam * np.linalg.norm(xi[2:]) < 0.02):
            xi = xi + dt * (est.A_[0] @ xi)
            t += dt
        assert pred.remaining_time(xi0, lam) == pytest.approx(t / lam, abs=5e-3)


def test_the_consistent_catcher_meets_a_catch_time_with_timing(oscillator):
    from seds_opt.timing import TimingConfig

    est, _, _ = oscillator
    cfg = CatcherConfig(dt=0.001, t_max=6.0)
    free = simulate_catch(est.model_, (0.3, -0.2), (0.05, 0.0), config=cfg)
    for target in (free.catch_time - 0.4, free.catch_time + 0.6):
        r = simulate_catch(est.model_, (0.3, -0.2), (0.05, 0.0), config=cfg, timing=TimingConfig(target_time=target))
        assert r.rendezvous and abs(r.catch_time - target) <= 0.01, (target, r.catch_time)
        assert (r.timing.lam > 1.0) == (target < free.catch_time)


@pytest.mark.parametrize("estimator", ["window", "kalman"])
def test_the_consistent_loop_analysis_predicts_the_simulated_noise_floor(oscillator, estimator):
    """Linearised loop + exact noise model (delay, latency compensation, the estimator) vs simulation."""
    from seds_opt.catching.loop_analysis import consistent_loop_analysis

    est, _, _ = oscillator
    cfg = CatcherConfig(noise_position=0.002, noise_velocity=0.01, latency=0.02, t_max=40.0, estimator=estimator)
    an = consistent_loop_analysis(est.model_, cfg)
    assert an.stable
    np.testing.assert_allclose(np.sort_complex(an.model_poles), np.sort_complex(np.linalg.eigvals(est.A_[0])),
                               atol=1e-8)
    errs = []
    for seed in range(3):
        r = simulate_catch(est.model_, (0.0, 0.0), (0.0, 0.0), config=CatcherConfig(**{**cfg.__dict__, "seed": seed}))
        errs.append((r.object - r.catcher)[500:])
    simulated = float(np.sqrt(np.mean(np.sum(np.vstack(errs) ** 2, axis=1))))
    assert an.stationary_position_rms == pytest.approx(simulated, rel=0.1)
    assert np.abs(np.vstack(errs)).max() < an.position_error_bound
    # without noise there is no floor; a first-order model is refused
    assert consistent_loop_analysis(est.model_, CatcherConfig()).stationary_position_rms == 0.0
    with pytest.raises(ValueError, match="structure='second_order'"):
        consistent_loop_analysis(DSModel(est.model_.gmm, est.model_.attractor), cfg)
    json.dumps(an.to_dict(), allow_nan=False)


def test_the_stability_analysis_reports_the_structure_and_measures_consistency(oscillator):
    from seds_opt.analysis.stability import analyze_model, render_report

    est, _, _ = oscillator
    report = analyze_model(est.model_, n_samples=400, n_rollouts=16)
    summary = report.to_dict()
    assert report.stable and summary["structure"] == "second_order"
    assert 0.0 <= summary["consistency_residual"] <= 1e-12
    assert summary["position_gain_deviation"] == est.model_.position_gain_deviation
    text = render_report(report, est.model_, title="oscillator")["report.md"].decode()
    assert "Structure: second-order, A_k = [[0, I], [K_k, D_k]]" in text


def test_a_first_order_analysis_says_first_order_and_no_consistency():
    from seds_opt.analysis.stability import analyze_model, render_report

    X, V, g = _demos(A_TRUE, [(0.4, 0.1, 0.0, 0.0), (-0.3, 0.2, 0.2, -0.1)])
    est = SEDS(1, lyapunov="learned").fit(X, V, groups=g)
    report = analyze_model(est.model_, n_samples=400, n_rollouts=16)
    summary = report.to_dict()
    assert summary["structure"] == "first_order" and "consistency_residual" not in summary
    assert "Structure:" not in render_report(report, est.model_)["report.md"].decode()


def test_the_warped_clock_keeps_the_model_state_on_the_unscaled_path(oscillator):
    """With timing the physical state is x(s(t)), s' = lam(t): the model's own state never leaves its path.

    The catcher ramps each new lambda over one timing period; the applied lambda is rebuilt from the
    controller's (recorded per sample) and ``s`` integrated from it. A constant-lambda scaling of the
    field (no ``(lam' / lam) x_dot`` term) would move the model state at every change of lambda.
    """
    from seds_opt.timing import TimingConfig

    est, _, _ = oscillator
    dt, period = 0.001, 0.01
    cfg = CatcherConfig(dt=dt, t_max=6.0)
    o0, v0 = np.array([0.3, -0.2]), np.array([0.05, 0.0])
    free = simulate_catch(est.model_, o0, v0, config=cfg)
    r = simulate_catch(est.model_, o0, v0, config=cfg,
                       timing=TimingConfig(target_time=free.catch_time - 0.4, period=period))
    per = int(round(period / dt))
    controller_lam = np.r_[1.0, r.lam]  # lambda in force before each sample's command
    applied = np.empty(len(r.lam))
    for k in range(len(r.lam)):
        start = k - k % per
        before = controller_lam[start - per + 1] if start >= per else 1.0
        applied[k] = before + (r.lam[start] - before) * (k % per) / per
    assert applied.max() > 1.1  # the test is about a lambda that changes
    s = np.r_[0.0, np.cumsum(applied * dt)][: len(r.t)]
    sol = solve_ivp(lambda _, x: est.predict(x[None])[0], (0.0, s[-1] + 0.1), np.r_[o0, v0], dense_output=True,
                    rtol=1e-10, atol=1e-12)
    x_rel = r.object - r.catcher
    err = np.abs(x_rel - sol.sol(s)[:2].T).max()
    assert err < 2e-3 * np.abs(o0).max(), err


@pytest.mark.parametrize("offset", [-0.8, -0.6, -0.4, -0.2, 0.3, 0.6, 1.0])
def test_timed_consistent_catches_meet_their_target_to_the_simulation_step(oscillator, offset):
    """Noise-free, every target from 0.8 s early to 1 s late is met to one 1 ms step.

    Early targets need the end-phase freeze: once only the velocity test is left, a faster lambda
    is a faster relative velocity with further to fall, and eq. (11) would push lambda the wrong
    way (measured without the freeze: the 0.4 s early target missed by 22 ms, the 0.6 s one by 5 ms).
    """
    from seds_opt.timing import TimingConfig

    est, _, _ = oscillator
    cfg = CatcherConfig(dt=0.001, t_max=6.0)
    free = simulate_catch(est.model_, (0.3, -0.2), (0.05, 0.0), config=cfg)
    target = free.catch_time + offset
    r = simulate_catch(est.model_, (0.3, -0.2), (0.05, 0.0), config=cfg, timing=TimingConfig(target_time=target))
    assert r.rendezvous and abs(r.catch_time - target) <= 1.5e-3, (target, r.catch_time)


def test_the_prediction_holds_the_model_state_given_and_steps_by_structure(oscillator):
    from seds_opt.exceptions import InvalidTypeError
    from seds_opt.timing import DurationPredictor, prediction_step

    est, _, _ = oscillator
    pred = DurationPredictor(est.model_, method="numpy")
    assert pred.h == prediction_step(est.model_) == 0.01
    assert prediction_step(DSModel(est.model_.gmm, est.model_.attractor)) == 0.02
    with pytest.raises(InvalidTypeError, match="model must be a DSModel"):
        prediction_step("model")
    xi = np.array([0.3, -0.2, 0.1, 0.05])
    for lam in (0.7, 1.5):
        assert pred.remaining_time(xi, lam) == pred.remaining_time(xi, lam, state_scaling=lam)
        # state held at 1: the unscaled path from xi itself, run lam times faster; the velocity test
        # lam |x_dot| < v then decides how far along it
        s = pred.model_time(xi, lam, state_scaling=1.0)
        assert pred.remaining_time(xi, lam, state_scaling=1.0) == pytest.approx(s / lam)
        # the default holds the state reached at lam: the model state [x, v / lam]
        model_state = np.r_[xi[:2], xi[2:] / lam]
        assert pred.model_time(xi, lam) == pred.model_time(model_state, lam, state_scaling=1.0)
    # and the held state matters (7.6 ms here; at 0.7 the position test decides and it is 0.2 ms)
    assert abs(pred.model_time(xi, 1.5, state_scaling=1.0) - pred.model_time(xi, 1.5)) > 5e-3
    with pytest.raises(ValueError, match="state_scaling"):
        pred.remaining_time(xi, 1.0, state_scaling=-1.0)
