"""The SEDS estimator on problems with known optima (linear systems), and its failure modes.

Every successful fit is checked with ``assert_certified``.

A note on the data: the likelihood objective is unbounded on noise-free demonstrations of a
linear system (the conditional velocity covariance can shrink to zero, stopped only by its box
bound), which makes IPOPT creep or fail; the likelihood fits therefore use velocities with a
little Gaussian noise, for which the K = 1 optimum is known in closed form (least squares).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from seds_opt.certify import certify
from seds_opt.exceptions import (
    DemonstrationError,
    DimensionError,
    InvalidTypeError,
    InvalidValueError,
    NotFittedError,
    SolverError,
    StabilityCertificateError,
)
from seds_opt.model import load_model
from seds_opt.seds import SEDS
from seds_opt.seds.estimator import demonstration_phase

OBJECTIVES = ["mse", "likelihood"]

A2 = np.array([[-1.0, -2.0], [2.0, -1.0]])
A3 = np.array([[-1.0, 0.5, 0.0], [-0.5, -0.8, 0.3], [0.0, -0.3, -1.2]])  # sym part: -0.8, -1, -1.2
A4 = np.block([[A2, np.zeros((2, 2))], [np.zeros((2, 2)), np.array([[-0.5, 1.0], [-1.0, -0.7]])]])
STARTS2 = np.array([[3.0, 1.0], [-2.0, 2.5], [1.0, -3.0]])
DT, T = 0.03, 120
NOISE = 1e-4


def ols(X, V, w=None):
    """Weighted least-squares gain: argmin_A sum_n w_n ||A x_n - v_n||^2."""
    w = np.ones(X.shape[0]) if w is None else np.asarray(w, dtype=float)
    s = np.sqrt(w)[:, None]
    return np.linalg.lstsq(X * s, V * s, rcond=None)[0].T


def rel_err(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


def noisy(V, seed=0, scale=NOISE):
    return V + scale * np.random.default_rng(seed).normal(size=V.shape)


@pytest.fixture(scope="module")
def demos2(linear_demos):
    return linear_demos(A2, STARTS2, DT, T)


@pytest.fixture(scope="module")
def demos3(linear_demos):
    starts = np.array([[2.0, -1.0, 1.5], [-1.5, 2.0, 0.5], [0.5, 1.0, -2.5]])
    return linear_demos(A3, starts, DT, T)


@pytest.fixture(scope="module")
def demos4(linear_demos):
    starts = np.array([[2.0, -1.0, 1.5, 0.5], [-1.5, 2.0, 0.5, -2.0], [0.5, 1.0, -2.5, 1.0]])
    return linear_demos(A4, starts, DT, T)


# ---------------------------------------------------------------------------- known optima
@pytest.mark.parametrize("objective", OBJECTIVES)
@pytest.mark.parametrize("dims", [2, 3])
def test_single_component_recovers_the_linear_system(objective, dims, demos2, demos3, assert_certified):
    X, V, starts = demos2 if dims == 2 else demos3
    A_true = A2 if dims == 2 else A3
    Vn = noisy(V)
    est = SEDS(1, objective=objective).fit(X, Vn, starts=starts)
    assert_certified(est)
    assert est.A_.shape == (1, dims, dims)
    # K = 1: both objectives' optimum in A is the least-squares gain (the stability constraint is
    # inactive), which itself is within the noise of the true A.
    assert rel_err(est.A_[0], ols(X, Vn)) < 1e-6
    assert rel_err(est.A_[0], A_true) < 1e-3
    Xq = np.random.default_rng(1).normal(size=(50, dims)) * 2
    assert rel_err(est.predict(Xq), Xq @ A_true.T) < 1e-3
    np.testing.assert_allclose(est.model_.b, 0.0, atol=1e-10)
    np.testing.assert_allclose(
        est.certificate_.max_sym_eigenvalues, [np.linalg.eigvalsh(0.5 * (A_true + A_true.T))[-1]], atol=1e-3
    )


def test_mse_exact_data_recovers_a_to_solver_precision(demos2, assert_certified):
    X, V, starts = demos2
    est = SEDS(1, objective="mse").fit(X, V, starts=starts)
    assert_certified(est)
    assert rel_err(est.A_[0], A2) < 1e-6
    assert est.result_.success and est.result_.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert est.result_.constraint_violation < 1e-8


@pytest.mark.parametrize("objective", OBJECTIVES)
def test_two_components_fit_a_linear_system(objective, demos2, assert_certified):
    X, V, starts = demos2
    Vfit = V if objective == "mse" else noisy(V)
    est = SEDS(2, objective=objective).fit(X, Vfit, starts=starts)
    assert_certified(est)
    assert est.n_components_ == 2 and est.priors_.shape == (2,)
    assert est.priors_.sum() == pytest.approx(1.0)
    assert rel_err(est.predict(X), V) < 1e-3
    # Inside the data's region (where the components' supports are) the field is the true one.
    rng = np.random.default_rng(2)
    Xq = X[rng.integers(0, X.shape[0], 40)] + 0.05 * rng.normal(size=(40, 2))
    assert rel_err(est.predict(Xq), Xq @ A2.T) < 1e-2


@pytest.mark.parametrize(("objective", "K"), [("mse", 1), ("likelihood", 1), ("mse", 2)])
def test_four_dimensional_state(objective, K, demos4, assert_certified):
    X, V, starts = demos4
    Vn = noisy(V, seed=4)
    est = SEDS(K, objective=objective).fit(X, Vn, starts=starts)
    assert_certified(est)
    assert est.model_.n_dims == 4 and est.A_.shape == (K, 4, 4)
    if K == 1:
        assert rel_err(est.A_[0], ols(X, Vn)) < 1e-6
        assert rel_err(est.A_[0], A4) < 1e-3
    assert rel_err(est.predict(X), V) < 1e-3


@pytest.mark.parametrize("objective", OBJECTIVES)
def test_nonzero_attractor(objective, demos2, assert_certified):
    X, V, starts = demos2
    xs = np.array([1.5, -2.0])
    Vn = noisy(V, seed=5)
    est = SEDS(1, objective=objective, attractor=xs).fit(X + xs, Vn, starts=starts + xs)
    assert_certified(est)
    np.testing.assert_array_equal(est.attractor_, xs)
    np.testing.assert_array_equal(est.model_.attractor, xs)
    assert rel_err(est.A_[0], A2) < 1e-3
    assert rel_err(est.A_[0], ols(X, Vn)) < 1e-6  # the regression is on x - x*
    # b_k = -A_k x*: the local model vanishes at the attractor.
    np.testing.assert_allclose(est.model_.b[0], -est.A_[0] @ xs, atol=1e-10)
    np.testing.assert_allclose(est.predict(xs[None]), 0.0, atol=1e-10)
    np.testing.assert_allclose(est.predict(X + xs), (X @ A2.T), rtol=0, atol=1e-3 * np.abs(V).max())


def test_sample_weights_give_weighted_least_squares(demos2, assert_certified):
    X, V, starts = demos2
    Vn = noisy(V, seed=6, scale=0.05)
    w = np.random.default_rng(7).uniform(0.1, 3.0, size=X.shape[0])
    est = SEDS(1, objective="mse").fit(X, Vn, sample_weight=w, starts=starts)
    assert_certified(est)
    A_w, A_u = ols(X, Vn, w), ols(X, Vn)
    assert rel_err(A_w, A_u) > 1e-4  # the weights matter for this data ...
    assert rel_err(est.A_[0], A_w) < 1e-6  # ... and are the ones used


def test_zero_weight_samples_are_ignored(demos2, assert_certified):
    X, V, starts = demos2
    rng = np.random.default_rng(8)
    X_out = rng.uniform(-3, 3, size=(40, 2))
    V_out = rng.normal(size=(40, 2)) * 10  # garbage velocities
    w = np.r_[np.ones(X.shape[0]), np.zeros(40)]
    est = SEDS(1, objective="mse").fit(np.vstack([X, X_out]), np.vstack([V, V_out]), sample_weight=w,
                                       starts=starts)
    assert_certified(est)
    assert rel_err(est.A_[0], A2) < 1e-6


def constrained_ls(X, V, eps):
    """argmin_A sum ||A x - v||^2 s.t. sym(A) <= -eps I, via A = -(eps I + R R^T) + skew(W)."""
    d = X.shape[1]
    tril = np.tril_indices(d)
    triu = np.triu_indices(d, 1)

    def unpack(p):
        R = np.zeros((d, d))
        R[tril] = p[: len(tril[0])]
        W = np.zeros((d, d))
        W[triu] = p[len(tril[0]):]
        return -(eps * np.eye(d) + R @ R.T) + W - W.T

    def f(p):
        return float(np.sum((X @ unpack(p).T - V) ** 2)) / X.shape[0]

    n_par = len(tril[0]) + len(triu[0])
    best = None
    for seed in range(4):
        p0 = np.random.default_rng(seed).normal(size=n_par)
        res = minimize(f, p0, method="BFGS", options={"gtol": 1e-12, "maxiter": 10_000})
        if best is None or res.fun < best.fun:
            best = res
    return unpack(best.x), best.fun


@pytest.mark.parametrize("objective", OBJECTIVES)
def test_stability_constraint_is_enforced_and_active(objective, linear_demos, assert_certified):
    # A Hurwitz system whose symmetric part is indefinite: the data pull A outside the SEDS
    # feasible set, so the constraint sym(A) <= -eps I must be active at the optimum.
    A_bad = np.array([[-1.0, 3.0], [0.0, -1.0]])
    assert np.linalg.eigvalsh(0.5 * (A_bad + A_bad.T))[-1] > 0
    X, V, starts = linear_demos(A_bad, STARTS2, DT, T)
    Vn = noisy(V, seed=9, scale=1e-2)
    est = SEDS(1, objective=objective).fit(X, Vn, starts=starts)
    assert_certified(est)
    margin = est.result_.margin
    top = est.certificate_.max_sym_eigenvalues[0]
    assert -1.2 * margin <= top <= -margin  # active: on the boundary (NLP margin is 1.05 x)
    if objective == "mse":
        # Known optimum of the convex constrained least-squares problem.
        A_star, f_star = constrained_ls(X, Vn, 1.05 * margin)
        f_seds = float(np.mean(np.sum((X @ est.A_[0].T - Vn) ** 2, axis=1)))
        assert f_seds <= f_star * (1 + 1e-6)
        assert rel_err(est.A_[0], A_star) < 1e-3


# ---------------------------------------------------------------------------- K selection
def test_auto_components_by_bic(linear_demos, assert_certified):
    A_other = np.array([[-3.0, 0.0], [0.0, -0.4]])
    X1, V1, s1 = linear_demos(np.array([[-1.0, -3.0], [3.0, -1.0]]), [[4.0, 4.0], [5.0, 3.0], [3.0, 5.0]], DT, 100)
    X2, V2, s2 = linear_demos(A_other, [[-4.0, 4.0], [-5.0, 3.0], [-3.0, 5.0]], DT, 100)
    X, V = np.vstack([X1, X2]), np.vstack([V1, V2])
    est = SEDS("auto", objective="mse", max_components=4, selection="bic").fit(X, V, starts=np.vstack([s1, s2]))
    assert_certified(est)
    K = est.n_components_
    assert isinstance(K, int) and 1 <= K <= 4
    bic = est.result_.extra["selection_scores"]
    assert 1 <= len(bic) <= 4 and K == int(np.argmin(bic)) + 1
    assert est.model_.n_components == K == est.result_.n_components
    # One linear model cannot explain two regimes: BIC must prefer more than one component.
    assert K >= 2


def _two_regimes_in_four_demos(linear_demos):
    """Four demonstrations of 100 samples, two of each of two linear systems, and their ``groups``."""
    X1, V1, _ = linear_demos(np.array([[-1.0, -3.0], [3.0, -1.0]]), [[4.0, 4.0], [5.0, 3.0]], DT, 100)
    X2, V2, _ = linear_demos(np.array([[-3.0, 0.0], [0.0, -0.4]]), [[-4.0, 4.0], [-5.0, 3.0]], DT, 100)
    X = np.vstack([X1[:100], X2[:100], X1[100:], X2[100:]])
    V = np.vstack([V1[:100], V2[:100], V1[100:], V2[100:]])
    return X, V, np.repeat(np.arange(4), 100)


def test_auto_components_by_held_out_demo(linear_demos, assert_certified):
    X, V, groups = _two_regimes_in_four_demos(linear_demos)
    est = SEDS("auto", max_components=3).fit(X, V, groups=groups)
    assert_certified(est)
    scores = est.result_.extra["selection_scores"]
    assert len(scores) == 3 and est.result_.extra["selection"] == "validation"
    best = min(scores)
    assert np.isfinite(best)
    # the rule: the smallest K whose held-out RMSE is within 2 % of the best
    assert est.n_components_ == next(k for k, s in enumerate(scores, start=1) if s <= 1.02 * best)
    with pytest.raises(ValueError, match="needs groups="):
        SEDS("auto").fit(X, V)


def test_auto_components_by_held_out_rmse_and_direction(linear_demos, assert_certified):
    from seds_opt.analysis.metrics import direction_error

    X, V, groups = _two_regimes_in_four_demos(linear_demos)
    est = SEDS("auto", max_components=3, selection_score="rmse_edot").fit(X, V, groups=groups)
    assert_certified(est)
    extra = est.result_.extra
    assert extra["selection_score"] == "rmse_edot"
    rmse, edot = np.array(extra["selection_held_out"]["rmse"]), np.array(extra["selection_held_out"]["edot"])
    assert rmse.shape == edot.shape == (3,) and np.all(np.isfinite(rmse)) and np.all(edot >= 0)
    # the score: each metric relative to its best K, averaged (1.0 = best on both)
    np.testing.assert_allclose(extra["selection_scores"], 0.5 * (rmse / rmse.min() + edot / edot.min()), rtol=1e-12)
    best = min(extra["selection_scores"])
    assert est.n_components_ == next(k for k, s in enumerate(extra["selection_scores"], start=1) if s <= 1.02 * best)
    # the held-out e_dot is the benchmark's metric of a trial fit on the first three demonstrations
    trial = SEDS(est.n_components_, check_rollouts=False).fit(X[:300], V[:300], groups=groups[:300])
    assert edot[est.n_components_ - 1] == pytest.approx(direction_error(trial.predict(X[300:]), V[300:]), rel=1e-9)
    rmse_only = SEDS("auto", max_components=3).fit(X, V, groups=groups).result_.extra
    assert rmse_only["selection_held_out"] == extra["selection_held_out"]  # the same trial fits
    np.testing.assert_array_equal(rmse_only["selection_scores"], rmse)
    for K in ("auto", 2):  # checked with a fixed K too
        with pytest.raises(ValueError, match="selection_score must be one of"):
            SEDS(K, selection_score="edot").fit(X, V, groups=groups)
        with pytest.raises(ValueError, match="selection must be one of"):
            SEDS(K, selection="loo").fit(X, V, groups=groups)


# ---------------------------------------------------------------------------- EM start
@given(lengths=st.lists(st.integers(1, 40), min_size=1, max_size=6), seed=st.integers(0, 2**16))
@settings(max_examples=40, deadline=None)
def test_demonstration_phase_counts_samples_within_each_demo(lengths, seed):
    groups = np.repeat(np.arange(len(lengths)), lengths)
    order = np.random.default_rng(seed).permutation(groups.size)
    shuffled = groups[order]  # demos interleaved; each keeps its own sample order
    phase = demonstration_phase(shuffled)
    for g, L in enumerate(lengths):
        np.testing.assert_allclose(phase[shuffled == g], np.arange(L) / L)


def test_time_start_is_deterministic_and_follows_the_demos(demos2, assert_certified):
    X, V, starts = demos2
    groups = np.repeat(np.arange(len(starts)), T)
    fits = [SEDS(3, random_state=seed).fit(X, V, starts=starts, groups=groups) for seed in (0, 7)]
    for est in fits:
        assert_certified(est)
    # the time split does not use the seed: both fits are the same model
    np.testing.assert_array_equal(fits[0].means_, fits[1].means_)
    np.testing.assert_array_equal(fits[0].A_, fits[1].A_)
    # k-means with the same data is a different start (and init="auto" without groups is k-means)
    km = SEDS(3, init="kmeans").fit(X, V, starts=starts, groups=groups)
    auto = SEDS(3).fit(X, V, starts=starts)
    assert_certified(km)
    np.testing.assert_array_equal(km.means_, auto.means_)
    # demo samples shuffled among demos (each demo still in time order) give the same time start
    order = np.argsort(np.tile(np.arange(T), len(starts)), kind="stable")
    shuffled = SEDS(3).fit(X[order], V[order], starts=starts, groups=groups[order])
    np.testing.assert_allclose(shuffled.means_, fits[0].means_, rtol=1e-6, atol=1e-9)


def test_time_start_needs_demos_as_long_as_k(demos2):
    X, V, _ = demos2
    groups = np.repeat(np.arange(X.shape[0] // 2), 2)  # 180 "demos" of 2 samples
    with pytest.raises(DemonstrationError, match="init='time' needs a demonstration with at least n_components = 3"):
        SEDS(3).fit(X, V, groups=groups)
    with pytest.raises(DimensionError, match=r"groups must have shape \(360,\)"):
        SEDS(1).fit(X, V, groups=groups[:-1])
    with pytest.raises(ValueError, match="groups holds a non-finite value at index 4"):
        SEDS(1).fit(X, V, groups=np.where(np.arange(360) == 4, np.nan, 0.0))
    # any hashable labels work, e.g. demo names
    labels = np.repeat(np.array(["a", "b", "c"]), 120)
    np.testing.assert_allclose(demonstration_phase(labels)[118:122], [118 / 120, 119 / 120, 0.0, 1 / 120])


# ---------------------------------------------------------------------------- NLP reuse
def test_nlp_is_built_once_per_key(demos2, assert_certified):
    X, V, starts = demos2
    tol = 3.21e-7  # a tolerance no other test uses: a fresh cache key
    first = SEDS(1, objective="mse", tol=tol).fit(X, V, starts=starts)
    assert_certified(first)
    assert first.result_.build_time > 0
    second = SEDS(1, objective="mse", tol=tol).fit(X, V, starts=starts)
    assert_certified(second)
    assert second.result_.build_time == 0.0
    np.testing.assert_allclose(second.A_, first.A_, rtol=1e-10, atol=1e-12)
    # Fewer samples in the same bucket of data columns reuse the NLP too.
    third = SEDS(1, objective="mse", tol=tol).fit(X[:300], V[:300], starts=starts)
    assert_certified(third)
    assert third.result_.build_time == 0.0
    assert rel_err(third.A_[0], A2) < 1e-6
    # A different objective is a different NLP.
    other = SEDS(1, objective="likelihood", tol=tol).fit(X, noisy(V), starts=starts)
    assert_certified(other)
    assert other.result_.build_time > 0


# ---------------------------------------------------------------------------- failures
@pytest.mark.parametrize("objective", OBJECTIVES)
def test_failed_solve_is_not_returned(objective, demos2):
    X, V, starts = demos2
    est = SEDS(2, objective=objective, max_iter=1)
    with pytest.raises(SolverError, match="SEDS fit failed") as info:
        est.fit(X, noisy(V), starts=starts)
    result = info.value.result
    assert result is not None and result.success is False
    assert result.status == "Maximum_Iterations_Exceeded"
    assert est.result_ is result
    assert not hasattr(est, "model_")
    assert not hasattr(est, "certificate_")
    with pytest.raises(NotFittedError):
        est.predict(X[:3])
    json.dumps(result.to_dict())
    assert isinstance(info.value, RuntimeError)


def test_predict_before_fit():
    est = SEDS(2)
    with pytest.raises(NotFittedError, match="not fitted yet"):
        est.predict(np.zeros((3, 2)))
    with pytest.raises(NotFittedError, match="not fitted yet"):
        est.save("never-written.json")
    assert not hasattr(est, "model_")


BAD_INPUTS = [
    ("shape", {}, lambda X, V: (X, V[:-1]), DimensionError, r"X_dot must have the shape of X \(360, 2\)"),
    ("columns", {}, lambda X, V: (X, np.hstack([V, V[:, :1]])), DimensionError, "X_dot must have the shape of X"),
    ("1d", {}, lambda X, V: (X[:, 0], V[:, 0]), DimensionError, "X must be a 2-D array"),
    ("nan-x", {}, lambda X, V: (np.where(np.arange(360)[:, None] == 5, np.nan, X), V), ValueError,
     "X holds a non-finite value at row 5"),
    ("inf-v", {}, lambda X, V: (X, np.where(np.arange(360)[:, None] == 7, np.inf, V)), ValueError,
     "X_dot holds a non-finite value at row 7"),
    ("too-many-components", {"n_components": 4}, lambda X, V: (X[::18], V[::18]), DemonstrationError,
     r"20 samples cannot support n_components=4 in d=2"),
    ("objective", {"objective": "bogus"}, None, ValueError, r"objective must be one of \['likelihood', 'mse'\]"),
    ("margin", {"stability_margin": -0.1}, None, ValueError, "stability_margin must be finite and > 0"),
    ("margin-zero", {"stability_margin": 0.0}, None, ValueError, "stability_margin must be finite and > 0"),
    ("hessian", {"hessian": "newton"}, None, ValueError, "hessian must be one of"),
    ("n_components-str", {"n_components": "many"}, None, ValueError, r"n_components must be one of \['auto'\]"),
    ("n_components-zero", {"n_components": 0}, None, ValueError, "n_components must be >= 1"),
    ("n_components-float", {"n_components": 2.0}, None, TypeError, "n_components must be an integer"),
    ("prior_min", {"n_components": 3, "prior_min": 0.4}, None, ValueError, "prior_min \\* n_components must be < 1"),
    ("attractor", {"attractor": [0.0, 0.0, 0.0]}, None, DimensionError, "attractor must have length 2"),
    ("ipopt_options", {"ipopt_options": [("tol", 1)]}, None, TypeError, "ipopt_options must be a dict"),
    ("at-attractor", {}, lambda X, V: (0 * X, V), ValueError, "must not be identically zero"),
    ("init", {"init": "random"}, None, ValueError, r"init must be one of \['auto', 'kmeans', 'time'\]"),
    ("init-time-without-groups", {"init": "time"}, None, ValueError, "init='time' needs groups="),
]


@pytest.mark.parametrize(("params", "data", "exc", "match"), [c[1:] for c in BAD_INPUTS],
                         ids=[c[0] for c in BAD_INPUTS])
def test_bad_inputs(demos2, params, data, exc, match):
    X, V, _ = demos2
    if data is not None:
        X, V = data(X, V)
    est = SEDS(**{"n_components": 1, **params})
    with pytest.raises(exc, match=match):
        est.fit(X, V)
    assert not hasattr(est, "model_")


@pytest.mark.parametrize(
    ("weight", "exc", "match"),
    [
        (np.ones(359), DimensionError, "sample_weight must have length 360"),
        (np.ones((360, 1)), DimensionError, "sample_weight must be a vector"),
        (np.r_[-1.0, np.ones(359)], ValueError, "sample_weight must be non-negative with a positive sum"),
        (np.zeros(360), ValueError, "sample_weight must be non-negative with a positive sum"),
        (np.r_[np.nan, np.ones(359)], ValueError, "sample_weight holds non-finite values"),
    ],
    ids=["length", "2d", "negative", "all-zero", "nan"],
)
def test_bad_sample_weight(demos2, weight, exc, match):
    X, V, _ = demos2
    with pytest.raises(exc, match=match):
        SEDS(1).fit(X, V, sample_weight=weight)


def test_set_params_rejects_unknown_names():
    est = SEDS(2)
    assert est.set_params(objective="likelihood") is est and est.get_params()["objective"] == "likelihood"
    with pytest.raises(ValueError, match="unknown parameter 'n_gaussians'"):
        est.set_params(n_gaussians=3)


def test_exception_classes_are_builtin_compatible():
    assert issubclass(StabilityCertificateError, RuntimeError)
    assert issubclass(NotFittedError, AttributeError) and issubclass(NotFittedError, ValueError)


# ---------------------------------------------------------------------------- outputs
def test_summaries_are_json_and_model_round_trips(demos2, assert_certified, tmp_path):
    X, V, starts = demos2
    est = SEDS(2, objective="mse").fit(X, V, starts=starts)
    assert_certified(est)
    summary = est.result_.to_dict()
    text = json.dumps(summary, allow_nan=False)
    assert json.loads(text)["success"] is True
    assert summary["n_components"] == 2 and summary["objective_name"] == "mse" and summary["n_samples"] == 360
    assert summary["max_sym_eigenvalue"] <= -summary["margin"]
    json.dumps(est.certificate_.to_dict(), allow_nan=False)
    assert est.model_.metadata["fitted_by"] == "seds_opt.SEDS"
    path = est.save(tmp_path / "fit.json")
    loaded = load_model(path)
    np.testing.assert_array_equal(loaded.predict(X), est.predict(X))
    assert loaded.metadata == est.model_.metadata
    # The certificate recomputed from the file agrees.
    again = certify(loaded, starts, margin=est.certificate_.margin)
    assert again.passed
    np.testing.assert_allclose(again.max_sym_eigenvalues, est.certificate_.max_sym_eigenvalues, rtol=1e-12)


def test_failed_refit_does_not_keep_the_old_model(demos2, assert_certified):
    X, V, _ = demos2
    est = SEDS(2, random_state=0).fit(X, V)
    assert_certified(est)
    est.set_params(max_iter=1)
    with pytest.raises(SolverError):
        est.fit(X, V)
    assert not hasattr(est, "model_")
    with pytest.raises(NotFittedError):
        est.predict(X)


def test_public_api_exports_the_estimator_and_keeps_the_import_light():
    import subprocess
    import sys

    code = ("import sys, seds_opt; "
            "print(all(m not in sys.modules for m in ('matplotlib', 'sklearn', 'pybullet')), "
            "seds_opt.SEDS.__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["True", "SEDS"]


def test_likelihood_fit_on_lasa_keeps_b_exact_in_the_stored_model(assert_certified):
    # regression: the read-back gain S_xdot_x S_x^-1 of a narrow component differed from the
    # solution's A_k by ~1e-4 relative, so the stored model had b_k + A_k xi* = 1e-3 mm/s and
    # failed its certificate (JShape, likelihood, K = 6)
    from seds_opt.data.lasa import lasa_demonstrations

    demos = lasa_demonstrations("JShape", [0, 1, 2, 3])
    est = SEDS(6, objective="likelihood").fit(demos.X, demos.X_dot, starts=demos.starts)
    assert_certified(est)
    assert np.max(est.certificate_.b_residuals) < 1e-10


@pytest.mark.parametrize("d, K", [(1, 3), (2, 6), (3, 2), (4, 1)])
def test_structured_mse_hessian_equals_the_ad_hessian(d, K):
    """The hand-assembled Hessian of the Lagrangian is CasADi's AD Hessian, on a padded bucket."""
    from seds_opt.seds import ProblemKey, SEDSProblem

    structured = SEDSProblem(ProblemKey(d, K, "mse", 256, "exact"))
    ad = SEDSProblem(ProblemKey(d, K, "mse", 256, "exact-ad"))
    assert structured._hessian_callback is not None and ad._hessian_callback is None
    lay = ad.layout
    rng = np.random.default_rng(d * 10 + K)
    n = 241  # 15 zero-weight padding columns
    X, V = rng.normal(size=(n, d)), rng.normal(size=(n, d))
    weight = rng.uniform(0.1, 1.0, n)
    p = ad.pack_params(X, V, weight / weight.sum(), 0.01, 0.05)
    H_ad = ad.solver.get_function("nlp_hess_l")
    H_st = structured.solver.get_function("nlp_hess_l")
    for _ in range(3):
        w = 0.6 * rng.normal(size=lay.n_var)
        for k in range(K):
            w[lay.offsets[(k, "prior")]] = rng.uniform(0.05, 0.6)
        lam_f, lam_g = rng.uniform(0.5, 2.0), rng.normal(size=ad.n_constraints)
        a = np.asarray(H_ad(w, p, lam_f, lam_g).full())
        b = np.asarray(H_st(w, p, lam_f, lam_g).full())
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-10 * max(1.0, np.max(np.abs(a))))


def test_exact_ad_hessian_gives_the_same_fit(demos2, assert_certified):
    X, V, starts = demos2
    a = SEDS(2, random_state=0).fit(X, V, starts=starts)
    b = SEDS(2, random_state=0, hessian="exact-ad").fit(X, V, starts=starts)
    assert_certified(a)
    assert_certified(b)
    assert abs(a.result_.objective - b.result_.objective) <= 1e-6 * max(1.0, abs(b.result_.objective))


def test_a_stage_that_ends_without_an_accepted_status_is_retried_with_the_adaptive_barrier(monkeypatch):
    """A stalled coarse stage (LASA Spoon did, 1000 iterations at twice the optimum) gets one more solve."""
    import seds_opt.seds.problem as problem

    keys, original = [], problem.SEDSProblem.solve
    failed_once = []

    def solve(self, w0, p_num, **kwargs):
        from dataclasses import replace

        keys.append(dict(self.key.ipopt_options))
        sol = original(self, w0, p_num, **kwargs)
        if not kwargs.get("fix_gating") and not failed_once:  # the first coarse stage "stalls"
            failed_once.append(True)
            sol = replace(sol, status="Maximum_Iterations_Exceeded")
        return sol

    monkeypatch.setattr(problem.SEDSProblem, "solve", solve)
    from seds_opt.data.lasa import lasa_demonstrations

    d = lasa_demonstrations("Angle", [0, 1, 2, 3], subsample=2)
    est = SEDS(4).fit(d.X, d.X_dot, starts=d.starts, groups=d.groups)
    assert est.result_.success and est.certificate_.passed
    assert [k.get("mu_strategy") for k in keys[1:3]] == [None, "adaptive"]  # coarse stage, then its retry
    assert [st["stage"] for st in est.result_.extra["stages"]] == ["gains-only", "coarse", "coarse retry", "full"]
    assert est.result_.extra["stages"][1]["status"] == "Maximum_Iterations_Exceeded"
    assert est.result_.n_iter == sum(st["iterations"] for st in est.result_.extra["stages"])
    # a user's own barrier strategy is left alone: no retry, the failure is reported
    failed_once.clear()
    keys.clear()
    with pytest.raises(SolverError):
        SEDS(4, ipopt_options={"mu_strategy": "monotone"}, coarse_samples=None).fit(d.X, d.X_dot)
    # (without a coarse level the first solve after the gains stage is the final one: it "failed")
    assert all(k.get("mu_strategy") == "monotone" for k in keys)


# ------------------------------------------------------------------ the documented NLP switches
def test_minor_constraints_and_no_gains_first_stage_fit_certified_models_and_survive_k_selection(linear_demos,
                                                                                                 assert_certified):
    from seds_opt.seds import problem as problem_module

    A = np.array([[-1.0, 0.5], [-0.5, -1.5]])
    X, V, starts = linear_demos(A, np.array([[1.0, 0.5], [-0.8, 1.0], [0.5, -1.0]]), dt=0.05, T=80)
    groups = np.repeat(np.arange(3), 80)
    reference = SEDS(2).fit(X, V, starts=starts, groups=groups)
    for params in ({"stability_constraint": "minors"}, {"gains_first": False}):
        est = SEDS(2, **params).fit(X, V, starts=starts, groups=groups)
        assert_certified(est)
        # the same convex-enough problem: the same optimum within IPOPT's tolerance
        np.testing.assert_allclose(est.predict(X), reference.predict(X), atol=2e-3 * np.abs(V).max())
    # K selection passes the switch on to every trial fit (it was silently dropped when it was a hidden attribute)
    problem_module._CACHE.clear()
    SEDS("auto", max_components=2, stability_constraint="minors").fit(X, V, starts=starts, groups=groups)
    assert {key.constraint for _, key in problem_module._CACHE} == {"minors"}


def test_switches_are_validated():
    X = np.random.default_rng(0).normal(size=(60, 2))
    with pytest.raises(InvalidValueError, match="stability_constraint must be one of"):
        SEDS(1, stability_constraint="sdp").fit(X, -X)
    with pytest.raises(InvalidValueError, match="lyapunov='learned' needs stability_constraint='cholesky'"):
        SEDS(1, lyapunov="learned", stability_constraint="minors").fit(X, -X)
    with pytest.raises(InvalidTypeError, match="gains_first must be True or False"):
        SEDS(1, gains_first="no").fit(X, -X)


def test_pack_and_unpack_are_inverse_on_the_mixture_and_gains():
    """The problem module owns the layout: what pack writes, unpack reads back."""
    from seds_opt.seds.problem import ProblemKey, cholesky_parameters, get_problem

    rng = np.random.default_rng(3)
    for objective, lyapunov in (("mse", "identity"), ("likelihood", "identity"), ("mse", "learned")):
        key = ProblemKey(2, 3, objective, 64, "exact", "cholesky", (("print_level", 0),), lyapunov,
                         50.0 if lyapunov == "learned" else 0.0)
        prob, _ = get_problem(key)
        priors = np.array([0.2, 0.3, 0.5])
        means = rng.normal(size=(3, 2))
        covs = [np.eye(2) * s + 0.1 for s in (0.5, 1.0, 2.0)]
        chol = [cholesky_parameters(C, np.log(1e-4), np.log(1e2)) for C in covs]
        gains = [np.array([[-1.0, 0.3], [-0.2, -2.0]]) * s for s in (1.0, 0.5, 2.0)]
        vchol = None
        if objective == "likelihood":
            vchol = [cholesky_parameters(0.3 * np.eye(2), np.log(1e-3), np.log(1e2))] * 3
        params = prob.unpack(prob.pack(priors, means, chol, gains, 0.01, vchol=vchol))
        np.testing.assert_allclose(params.priors, priors)
        np.testing.assert_allclose(params.means, means)
        for k in range(3):
            np.testing.assert_allclose(params.chol[k] @ params.chol[k].T, covs[k], rtol=1e-12)
            np.testing.assert_array_equal(params.gains[k], gains[k])
        assert len(params.vchol) == (3 if objective == "likelihood" else 0)
        if lyapunov == "learned":
            np.testing.assert_allclose(params.lyapunov, np.eye(2))  # the start: P = I
        else:
            assert params.lyapunov is None


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), d=st.integers(1, 6), log_cond=st.floats(0.0, 16.0))
def test_input_covariances_are_floored_at_the_certifiable_condition(seed, d, log_cond):
    from seds_opt.certify import FIT_INPUT_CONDITION as MAX_INPUT_CONDITION
    from seds_opt.seds.estimator import _condition_floored

    rng = np.random.default_rng(seed)
    Q = np.linalg.qr(rng.normal(size=(d, d)))[0]
    w = np.geomspace(1.0, 10.0 ** -log_cond, d) * rng.uniform(0.1, 10.0)
    S = (Q * w) @ Q.T
    out, floored = _condition_floored(S, MAX_INPUT_CONDITION)
    if np.linalg.cond(S) > 1.01 * MAX_INPUT_CONDITION:
        assert floored
    elif np.linalg.cond(S) < 0.99 * MAX_INPUT_CONDITION:
        assert not floored
    assert np.linalg.cond(out) <= MAX_INPUT_CONDITION * (1 + 1e-6)
    if not floored:
        np.testing.assert_array_equal(out, 0.5 * (S + S.T))
    else:  # the large eigenvalues and every eigenvector stay
        np.testing.assert_allclose(np.linalg.eigvalsh(out)[-1], w.max(), rtol=1e-10)
        np.testing.assert_allclose(out @ Q[:, 0], w[0] * Q[:, 0], rtol=1e-8, atol=1e-12 * w[0])


def test_a_fit_whose_component_collapsed_is_stored_floored_and_certified(demos2):
    # the model built from a solution with a needle-shaped Sigma_x: floored, same gains, certified
    from seds_opt.certify import MAX_INPUT_CONDITION

    X, V, starts = demos2
    est = SEDS(2).fit(X, V, starts=starts)
    data = est._prepare(X, V, None, starts, None)
    from seds_opt.seds.problem import SEDSParameters

    gm_chol = [np.linalg.cholesky(est.model_.gmm.covariances[k, :2, :2]) / data.s_x for k in range(2)]
    c, s = np.cos(0.4), np.sin(0.4)
    R = np.array([[c, -s], [s, c]])
    gm_chol[1] = np.linalg.cholesky(R @ np.diag([1.0, 1e-14]) @ R.T)
    gains = [A * data.s_x / data.s_v for A in est.model_.A]
    means = [(m[:2] - data.attractor) / data.s_x for m in est.model_.gmm.means]
    params = SEDSParameters(list(est.model_.gmm.priors), means, gm_chol, gains, [], None)
    model = est._to_model(params, data.Xn, data.Vn, data.s_x, data.s_v, data.attractor)
    assert model.metadata["input_covariance_floored"] == [1]
    assert np.linalg.cond(model.gmm.covariances[1, :2, :2]) <= MAX_INPUT_CONDITION * (1 + 1e-6)
    np.testing.assert_allclose(model.A, est.model_.A, rtol=1e-6, atol=1e-9)
    cert = certify(model, starts)
    assert cert.passed, cert.reasons
