"""The stability certificate on hand-built models with known stability properties."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from seds_opt.certify import StabilityCertificate, certify, symmetric_part_eigenvalues

STABLE = np.array([[-1.0, -2.0], [2.0, -1.0]])  # sym part -I
UNSTABLE = np.array([[0.5, 0.0], [0.0, -1.0]])  # sym part has eigenvalue +0.5
ATTRACTOR = np.array([1.0, -0.5])


def test_symmetric_part_eigenvalues():
    A = np.stack([STABLE, UNSTABLE, np.array([[-1.0, 10.0], [0.0, -1.0]])])
    eig = symmetric_part_eigenvalues(A)
    np.testing.assert_allclose(eig[0], [-1.0, -1.0])
    np.testing.assert_allclose(eig[1], [-1.0, 0.5])
    np.testing.assert_allclose(eig[2], [-6.0, 4.0])


def test_stable_model_passes_with_rollouts(ds_model):
    model = ds_model([STABLE, -np.diag([0.5, 2.0])], [[2.0, 1.0], [-1.0, -2.0]], ATTRACTOR)
    starts = ATTRACTOR + np.array([[5.0, 0.0], [-3.0, 4.0], [0.1, 0.1], [-8.0, -8.0]])
    cert = certify(model, starts)
    assert isinstance(cert, StabilityCertificate)
    assert cert.passed and cert.reasons == () and cert.failing_components == ()
    np.testing.assert_allclose(cert.max_sym_eigenvalues, [-1.0, -0.5], atol=1e-10)
    assert cert.worst_eigenvalue == pytest.approx(-0.5, abs=1e-10)
    assert np.all(cert.b_residuals <= 1e-12)
    assert cert.rollouts_converged.shape == (4,) and cert.rollouts_converged.all()
    # Default tolerance: 1e-3 of the farthest start.
    assert cert.rollout_tolerance == pytest.approx(1e-3 * np.max(np.linalg.norm(starts - ATTRACTOR, axis=1)))
    assert np.all(cert.rollout_final_distance <= cert.rollout_tolerance * (1 + 1e-6))
    # V = |x - x*|^2 decays at least at rate 2 * 0.5, so |x - x*| <= r0 e^{-0.5 t}.
    r0 = np.linalg.norm(starts - ATTRACTOR, axis=1)
    bound = np.log(r0 / cert.rollout_tolerance) / 0.5
    assert np.all(cert.rollout_time_to_converge <= bound * (1 + 1e-3))
    summary = cert.to_dict()
    json.dumps(summary, allow_nan=False)
    assert summary["passed"] is True and summary["rollouts_converged"] == 4


def test_single_linear_component_converges_at_the_analytic_time(ds_model):
    # One component: f(x) = A (x - x*) everywhere; with sym(A) = -I plus rotation, |x - x*| = r0 e^{-t}.
    model = ds_model([STABLE], [[0.0, 0.0]], ATTRACTOR)
    starts = ATTRACTOR + np.array([[3.0, 4.0], [-1.0, 0.0]])
    cert = certify(model, starts, tol=1e-4)
    assert cert.passed
    np.testing.assert_allclose(cert.rollout_time_to_converge, np.log(np.array([5.0, 1.0]) / 1e-4), rtol=0,
                               atol=5e-3)  # atol = 1e-3 tol: time good to ~0.5 % of a decay time


def test_unstable_component_is_flagged(ds_model):
    model = ds_model([STABLE, UNSTABLE], [[2.0, 1.0], [-1.0, -2.0]], ATTRACTOR)
    cert = certify(model)
    assert not cert.passed
    assert cert.failing_components == (1,)
    np.testing.assert_allclose(cert.max_sym_eigenvalues, [-1.0, 0.5], atol=1e-10)
    assert len(cert.reasons) == 1
    assert "component 1" in cert.reasons[0] and "max eig" in cert.reasons[0]
    assert "0.5" in cert.reasons[0]
    # Without starts there are no rollouts, and the eigenvalue alone fails it.
    assert cert.rollouts_converged.size == 0
    json.dumps(cert.to_dict())


def test_unstable_single_component_rollouts_diverge(ds_model):
    model = ds_model([UNSTABLE], [[0.0, 0.0]], [0.0, 0.0])
    starts = np.array([[1.0, 0.0], [0.0, 1.0]])  # the first lies on the unstable axis
    cert = certify(model, starts, t_max=20.0)
    assert not cert.passed
    assert cert.failing_components == (0,)
    np.testing.assert_array_equal(cert.rollouts_converged, [False, True])
    assert any("1 of 2 rollouts did not reach the attractor" in r for r in cert.reasons)
    assert any("component 0" in r for r in cert.reasons)


def test_hurwitz_but_not_contracting_is_flagged(ds_model):
    # A is Hurwitz (both eigenvalues -1), so trajectories converge, but its symmetric part is
    # indefinite: the SEDS Lyapunov condition does not hold and the certificate must say so.
    A = np.array([[-1.0, 10.0], [0.0, -1.0]])
    model = ds_model([A], [[0.0, 0.0]], [0.0, 0.0])
    cert = certify(model, [[1.0, 1.0], [-2.0, 0.5]], t_max=50.0)
    assert cert.rollouts_converged.all()
    assert not cert.passed
    assert cert.failing_components == (0,)
    assert cert.max_sym_eigenvalues[0] == pytest.approx(4.0)


def test_offset_that_moves_the_equilibrium_is_flagged(ds_model):
    offsets = np.array([[0.0, 0.0], [0.3, -0.4]])  # ||b_1 + A_1 x*|| = 0.5
    model = ds_model([STABLE, -np.eye(2)], [[2.0, 1.0], [-1.0, -2.0]], ATTRACTOR, offsets=offsets)
    np.testing.assert_allclose(model.b + np.einsum("kij,j->ki", model.A, ATTRACTOR), offsets, atol=1e-12)
    cert = certify(model)
    assert not cert.passed
    assert cert.failing_components == (1,)
    np.testing.assert_allclose(cert.b_residuals, [0.0, 0.5], atol=1e-12)
    assert np.all(cert.max_sym_eigenvalues < 0)  # it is the b condition, not the eigenvalue one
    assert len(cert.reasons) == 1 and "component 1" in cert.reasons[0] and "||b + A xi*||" in cert.reasons[0]


def test_tiny_offset_within_tolerance_passes_and_b_tol_is_respected(ds_model):
    offsets = np.array([[1e-12, 0.0]])
    model = ds_model([STABLE], [[2.0, 1.0]], ATTRACTOR, offsets=offsets)
    assert certify(model).passed
    strict = certify(model, b_tol=1e-14)
    assert not strict.passed and strict.failing_components == (0,)
    assert strict.b_tolerance == 1e-14


def test_margin(ds_model):
    # Eigen margin of this model: max eig(sym(A_k)) = -0.3 (component 1).
    model = ds_model([STABLE, np.array([[-0.3, 1.0], [-1.0, -0.8]])], [[2.0, 1.0], [-1.0, -2.0]], ATTRACTOR)
    worst = certify(model).worst_eigenvalue
    assert worst == pytest.approx(-0.3, abs=1e-10)
    assert certify(model, margin=0.0).passed
    assert certify(model, margin=0.29).passed
    cert = certify(model, margin=0.31)
    assert not cert.passed
    assert cert.margin == 0.31
    assert cert.failing_components == (1,)
    assert "-margin = -0.31" in cert.reasons[0]
    # A margin larger than both components' eigen margins flags both.
    assert certify(model, margin=1.5).failing_components == (0, 1)


def test_zero_eigenvalue_fails_even_with_zero_margin(ds_model):
    # Marginal stability (pure rotation) is not asymptotic stability.
    model = ds_model([np.array([[0.0, -1.0], [1.0, 0.0]])], [[1.0, 0.0]], [0.0, 0.0])
    cert = certify(model, margin=0.0)
    assert not cert.passed and cert.failing_components == (0,)


def test_rollout_horizon_follows_the_lyapunov_bound(ds_model):
    # Default t_max = 1.5 ln(r0 / tol) / rate; a start needing longer than that must fail.
    model = ds_model([-0.5 * np.eye(2)], [[0.0, 0.0]], [0.0, 0.0])
    starts = np.array([[10.0, 0.0]])
    cert = certify(model, starts, tol=1e-2)
    assert cert.passed
    assert cert.rollout_time_to_converge[0] == pytest.approx(math.log(1e3) / 0.5, abs=1e-2)
    short = certify(model, starts, tol=1e-2, t_max=1.0)
    assert not short.passed and not short.rollouts_converged[0]


def test_certify_argument_errors(ds_model):
    model = ds_model([STABLE], [[2.0, 1.0]], ATTRACTOR)
    with pytest.raises(TypeError, match="model must be a DSModel"):
        certify("model")
    with pytest.raises(ValueError, match="margin must be finite and >= 0"):
        certify(model, margin=-0.1)
    with pytest.raises(ValueError, match="starts must have 2 columns"):
        certify(model, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="tol must be finite and > 0"):
        certify(model, [[1.0, 1.0]], tol=0.0)


def test_rollout_field_is_the_models_gmr(ds_model):
    """The batch field the certificate integrates is ``model.predict``, also far from the data."""
    from seds_opt.certify import _batch_field

    model = ds_model([STABLE, -np.diag([0.5, 2.0]), UNSTABLE], [[2.0, 1.0], [-1.0, -2.0], [0.0, 3.0]], ATTRACTOR)
    f = _batch_field(model)
    rng = np.random.default_rng(0)
    X = np.vstack([rng.normal(scale=3.0, size=(20, 2)), [[1e4, -1e4], [1e8, 1e8]]])
    for x in X:  # one state at a time, as the stacked rollouts call it with one start left
        np.testing.assert_allclose(f(x[None]), model.predict(x[None]), rtol=1e-12,
                                   atol=1e-12 * np.linalg.norm(x))
    near = X[:20]  # and as one batch (the far rows above set a scale of 1e8 for any atol)
    np.testing.assert_allclose(f(near), model.predict(near), rtol=1e-12, atol=1e-11)
    with pytest.raises(ValueError):
        f(np.array([[np.nan, 0.0]]))


def _needle(condition: float) -> np.ndarray:
    """An input covariance with the given condition number, its long axis at 30 degrees."""
    c, s = math.cos(math.pi / 6), math.sin(math.pi / 6)
    R = np.array([[c, -s], [s, c]])
    return R @ np.diag([1.0, 1.0 / condition]) @ R.T


def test_a_collapsed_input_covariance_fails_the_certificate_on_every_host(ds_model):
    # cond(Sigma_x) beyond MAX_INPUT_CONDITION: A_k read back from the covariances is host round-off
    from seds_opt.certify import MAX_INPUT_CONDITION

    ok = ds_model([STABLE, -np.eye(2)], [[2.0, 1.0], [-1.0, -2.0]], ATTRACTOR,
                  Sxs=[np.eye(2), _needle(1e8)])
    assert certify(ok).passed
    bad = ds_model([STABLE, -np.eye(2)], [[2.0, 1.0], [-1.0, -2.0]], ATTRACTOR,
                   Sxs=[np.eye(2), _needle(1e13)])
    cert = certify(bad)
    assert not cert.passed and cert.failing_components == (1,)
    assert "component 1: its input covariance has condition number" in cert.reasons[0]
    assert cert.input_conditions[1] > MAX_INPUT_CONDITION > cert.input_conditions[0]
    assert cert.to_dict()["max_input_condition"] == pytest.approx(cert.input_conditions[1])


def test_the_b_tolerance_allows_the_round_off_of_reading_the_gains_back(ds_model):
    # an offset just inside and just outside the allowance for cond(Sigma_x) = 1e9
    model = ds_model([STABLE], [[2.0, 1.0]], ATTRACTOR, Sxs=[_needle(1e9)])
    cert = certify(model)
    allowance = cert.b_tolerances[0] - cert.b_tolerance
    expected = 16 * np.finfo(float).eps * cert.input_conditions[0] * np.linalg.norm(model.A[0], 2) * (
        np.linalg.norm(model.gmm.means[0, :2]) + np.linalg.norm(ATTRACTOR))
    assert allowance == pytest.approx(expected, rel=1e-12) and allowance > 10 * cert.b_tolerance
    direction = np.array([1.0, 0.0])
    for factor, passes in ((0.5, True), (2.0, False)):
        shifted = ds_model([STABLE], [[2.0, 1.0]], ATTRACTOR, Sxs=[_needle(1e9)],
                           offsets=[factor * cert.b_tolerances[0] * direction])
        assert certify(shifted).passed is passes
    # a tolerance the caller gives is taken as it is, without the allowance
    np.testing.assert_array_equal(certify(model, b_tol=1e-3).b_tolerances, [1e-3])
