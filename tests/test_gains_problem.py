"""The gains-only NLP of a fit with the gating fixed (``gating="em"``): the full NLP's objective and
constraints as a quadratic form computed once from the data, and the same optimum."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seds_opt import SEDS
from seds_opt.exceptions import SolverError
from seds_opt.gmm import gmr_predict, gmr_single_state, gmr_terms, responsibilities_from_cholesky
from seds_opt.seds import estimator as estimator_module
from seds_opt.seds.problem import (
    GainsProblem,
    ProblemKey,
    SEDSProblem,
    bucket_size,
    cholesky_parameters,
    gram_parameters,
    lower_triangular,
)


def _random_spd(rng, d, scale=1.0):
    M = rng.normal(size=(d, d))
    return scale * (M @ M.T + 0.3 * np.eye(d))


def _case(seed, lyapunov):
    """Data, a gating, stable gains (for a random P when learned) and the two NLPs' vectors."""
    rng = np.random.default_rng(seed)
    d, K, n = int(rng.integers(2, 4)), int(rng.integers(1, 4)), int(rng.integers(20, 120))
    X, V = rng.normal(size=(n, d)), rng.normal(size=(n, d))
    w = rng.uniform(0.1, 1.0, n)
    w /= w.sum()
    priors = rng.uniform(0.2, 1.0, K)
    priors /= priors.sum()
    means = rng.normal(size=(K, d))
    chol = [cholesky_parameters(_random_spd(rng, d, 0.5), np.log(1e-4), np.log(1e2)) for _ in range(K)]
    kappa, P = 100.0, None
    if lyapunov == "learned":
        P = _random_spd(rng, d)
        P /= np.linalg.det(P) ** (1 / d)
    gains = []
    for _ in range(K):  # sym(P A) = -Q < 0: stable for V = x^T P x (P = I: the identity condition)
        S = rng.normal(size=(d, d))
        PA = -_random_spd(rng, d) + (S - S.T)
        gains.append(PA if P is None else np.linalg.solve(P, PA))
    eps, gating_weight = 1e-3, 0.05
    key = ProblemKey(d, K, "mse", bucket_size(n), "exact", "cholesky", (), lyapunov,
                     kappa if lyapunov == "learned" else 0.0)
    full = SEDSProblem(key)
    reduced = GainsProblem(ProblemKey(d, K, "mse", 0, "exact", "cholesky", (), lyapunov, key.max_condition))
    w_full = full.pack(priors, means, chol, gains, eps, lyapunov=P)
    w_red = reduced.pack(priors, means, chol, gains, eps, lyapunov=P)
    h, log_px = responsibilities_from_cholesky(X, priors, means, [lower_triangular(*c, d) for c in chol],
                                               return_log_density=True)
    M, B, c = gram_parameters(X, V, w, h)
    p_red = reduced.pack_params(M, B, c - gating_weight * float(w @ log_px), eps)
    p_full = full.pack_params(X, V, w, eps, gating_weight)
    return full, reduced, w_full, w_red, p_full, p_red


@settings(max_examples=6, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from(["identity", "learned"]))
def test_the_gains_problem_has_the_full_nlps_objective_and_stability_rows(seed, lyapunov):
    full, reduced, w_full, w_red, p_full, p_red = _case(seed, lyapunov)
    # CasADi full NLP (a pass over the data, gating and density term included) against the quadratic form
    assert reduced.objective(w_red, p_red) == pytest.approx(full.objective(w_full, p_full), rel=1e-10, abs=1e-12)
    g_full = np.asarray(full._constraint_fn(w_full, p_full)).ravel()
    g_red = np.asarray(reduced._constraint_fn(w_red, p_red)).ravel()
    np.testing.assert_allclose(g_red, g_full[1:], rtol=0, atol=1e-12)  # all but the priors' sum
    # away from the packed (feasible) point too: perturbed gains, slacks and P
    step = np.random.default_rng(seed).normal(scale=0.1, size=w_red.size)
    w_full2 = w_full.copy()
    for key, sl in reduced.layout.offsets.items():
        w_full2[full.layout.offsets[key]] += step[sl]
    assert reduced.objective(w_red + step, p_red) == pytest.approx(full.objective(w_full2, p_full), rel=1e-10)
    g_full2 = np.asarray(full._constraint_fn(w_full2, p_full)).ravel()
    np.testing.assert_allclose(np.asarray(reduced._constraint_fn(w_red + step, p_red)).ravel(), g_full2[1:],
                               rtol=1e-12, atol=1e-12)


@pytest.fixture(scope="module")
def sine():
    from seds_opt.data.lasa import lasa_demonstrations

    return lasa_demonstrations("Sine", [0, 1, 2, 3], subsample=2)


def test_a_fit_with_the_em_gating_reaches_the_full_nlps_optimum_in_one_stage(sine, monkeypatch, assert_certified):
    fast = SEDS(6, lyapunov="learned").fit(sine.X, sine.X_dot, starts=sine.starts, groups=sine.groups)
    assert [st["stage"] for st in fast.result_.extra["stages"]] == ["gains"]
    assert_certified(fast)
    monkeypatch.setattr(estimator_module.SEDS, "_uses_gains_problem", lambda self: False)
    slow = SEDS(6, lyapunov="learned").fit(sine.X, sine.X_dot, starts=sine.starts, groups=sine.groups)
    assert [st["stage"] for st in slow.result_.extra["stages"]] == ["coarse", "full"]
    assert fast.result_.objective == pytest.approx(slow.result_.objective, rel=1e-7)
    assert fast.result_.initial_objective == pytest.approx(slow.result_.initial_objective, rel=1e-10)
    scale = np.abs(sine.X_dot).max()
    np.testing.assert_allclose(fast.predict(sine.X), slow.predict(sine.X), atol=1e-4 * scale)
    np.testing.assert_allclose(fast.model_.lyapunov, slow.model_.lyapunov, atol=1e-3)


def test_a_failed_gains_solve_is_an_error_not_a_model(sine):
    est = SEDS(6, lyapunov="learned", ipopt_options={"max_iter": 2})
    with pytest.raises(SolverError, match="IPOPT returned Maximum_Iterations_Exceeded"):
        est.fit(sine.X, sine.X_dot, starts=sine.starts, groups=sine.groups)
    assert not est.result_.success and not hasattr(est, "model_")
    assert [st["stage"] for st in est.result_.extra["stages"]] == ["gains", "gains retry"]


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 8))
def test_the_single_state_gmr_takes_a_small_batch_row_by_row(seed, n):
    from conftest import make_ds_model

    rng = np.random.default_rng(seed)
    d, K = int(rng.integers(1, 4)), int(rng.integers(1, 5))
    model = make_ds_model([-np.eye(d) * rng.uniform(0.5, 2.0) for _ in range(K)], rng.normal(size=(K, d)),
                          np.zeros(d))
    terms = gmr_terms(model.gmm, d)
    f = gmr_single_state(terms)
    X = rng.normal(scale=3.0, size=(n, d))
    np.testing.assert_allclose(f(X), gmr_predict(terms, X), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f(X), np.array([f(x) for x in X]), rtol=1e-13, atol=1e-14)


def test_cv_selection_scores_each_k_by_the_mean_over_leaving_out_each_demonstration(monkeypatch):
    from conftest import make_linear_demos

    A = np.array([[-1.0, 2.0], [-2.0, -1.0]])
    X, V, starts = make_linear_demos(A, np.array([[1.0, 0.5], [-0.8, 1.0], [0.5, -1.0]]), dt=0.05, T=80)
    groups = np.repeat(np.arange(3), 80)
    seen = []
    real = estimator_module._validation_score

    def spy(task):
        seen.append((task[1], len(task[5])))  # K, held-out samples
        return real(task)

    monkeypatch.setattr(estimator_module, "_validation_score", spy)
    est = SEDS("auto", max_components=3, selection="cv", lyapunov="learned").fit(X, V, starts=starts, groups=groups)
    assert sorted(seen) == sorted((k, 80) for k in (1, 2, 3) for _ in range(3))  # 3 folds x 3 K
    scores = est.result_.extra["selection_scores"]
    assert len(scores) == 3 and est.result_.extra["selection"] == "cv"
    best = min(scores)
    assert est.n_components_ == next(k for k, s in enumerate(scores, start=1) if s <= 1.02 * best)
    with pytest.raises(ValueError, match="selection must be one of"):
        SEDS("auto", selection="loo").fit(X, V, groups=groups)


def test_reg_covar_regularises_the_em_gating_and_defaults_by_gating(monkeypatch):
    from conftest import make_linear_demos

    from seds_opt.seds.estimator import DEFAULT_REG_COVAR

    A = np.array([[-1.0, 2.0], [-2.0, -1.0]])
    X, V, starts = make_linear_demos(A, np.array([[1.0, 0.5], [-0.8, 1.0], [0.5, -1.0]]), dt=0.05, T=80)
    groups = np.repeat(np.arange(3), 80)
    assert SEDS(3, lyapunov="learned")._reg_covar() == DEFAULT_REG_COVAR["em"] == 1e-3
    assert SEDS(3)._reg_covar() == DEFAULT_REG_COVAR["joint"] == 1e-6  # the identity learner as before
    assert SEDS(3, lyapunov="learned", gating="joint")._reg_covar() == 1e-6
    smallest = {}
    for reg in (1e-6, 0.05):
        est = SEDS(3, lyapunov="learned", reg_covar=reg).fit(X, V, starts=starts, groups=groups)
        assert est.certificate_.passed
        s_x = est.result_.extra["scaling"][0]
        d = X.shape[1]
        # the EM gating is held fixed: its input covariances (unit-RMS frame) carry the regularisation
        smallest[reg] = min(np.linalg.eigvalsh(C[:d, :d] / s_x**2)[0] for C in est.covariances_)
        assert smallest[reg] >= reg * (1 - 1e-9)
    assert smallest[1e-6] < 0.05  # so the bound at 0.05 is the regularisation's doing
    # BIC selection scores the mixtures the fit's own EM would fit
    from seds_opt.seds.start import select_n_components

    Z = np.hstack([X / np.sqrt(np.mean(X**2)), V / np.sqrt(np.mean(V**2))])
    assert select_n_components(Z, 3, reg_covar=0.05)[1] != select_n_components(Z, 3)[1]
    seen = []
    real_select = estimator_module.select_n_components
    monkeypatch.setattr(estimator_module, "select_n_components",
                        lambda *a, **k: seen.append(k["reg_covar"]) or real_select(*a, **k))
    SEDS("auto", selection="bic", max_components=2, lyapunov="learned", reg_covar=0.05).fit(X, V, starts=starts)
    assert seen == [0.05]
    for bad in (-1e-3, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="reg_covar must be finite and >= 0"):
            SEDS(3, reg_covar=bad).fit(X, V, groups=groups)
