"""GMM value type and GMR: numpy and CasADi implementations against independent oracles."""

from __future__ import annotations

import gmr
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from seds_opt.exceptions import DimensionError
from seds_opt.gmm import GMM, gmr_function, gmr_predict, gmr_terms, log_responsibilities

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------------------- helpers
def random_spd(rng, n, *, cond_floor=0.1):
    B = rng.normal(size=(n, n))
    return B @ B.T + cond_floor * np.eye(n)


def random_gmm(seed, K, n_features):
    rng = np.random.default_rng(seed)
    priors = rng.dirichlet(np.ones(K)) + 0.05
    priors /= priors.sum()
    means = 2.0 * rng.normal(size=(K, n_features))
    covs = np.stack([random_spd(rng, n_features) for _ in range(K)])
    return GMM(priors, means, covs)


@st.composite
def gmm_problems(draw):
    """A random GMM over n_in + n_out dimensions and a batch of query points near its means."""
    K = draw(st.integers(1, 5))
    n_in = draw(st.integers(1, 3))
    n_out = draw(st.integers(1, 3))
    seed = draw(st.integers(0, 2**32 - 1))
    gmm = random_gmm(seed, K, n_in + n_out)
    rng = np.random.default_rng(seed + 1)
    n_points = draw(st.integers(1, 6))
    centers = gmm.means[rng.integers(0, K, size=n_points), :n_in]
    X = centers + rng.normal(size=(n_points, n_in))
    return gmm, n_in, X


def gmr_reference(gmm: GMM, n_in: int, X: np.ndarray) -> np.ndarray:
    """Eqs. (3)-(8) of the paper, point by point, with scipy densities and explicit inverses."""
    out = []
    for x in X:
        dens = np.array(
            [
                gmm.priors[k]
                * multivariate_normal(gmm.means[k, :n_in], gmm.covariances[k, :n_in, :n_in]).pdf(x)
                for k in range(gmm.n_components)
            ]
        )
        h = dens / dens.sum()
        y = np.zeros(gmm.n_features - n_in)
        for k in range(gmm.n_components):
            S = gmm.covariances[k]
            mu_x, mu_y = gmm.means[k, :n_in], gmm.means[k, n_in:]
            y += h[k] * (mu_y + S[n_in:, :n_in] @ np.linalg.inv(S[:n_in, :n_in]) @ (x - mu_x))
        out.append(y)
    return np.array(out)


def casadi_predict(gmm: GMM, n_in: int, X: np.ndarray) -> np.ndarray:
    f = gmr_function(gmm, n_in, n_points=X.shape[0])
    return np.asarray(f(X.T)).reshape(gmm.n_features - n_in, X.shape[0]).T


def scale_of(Y):
    return max(1.0, float(np.max(np.abs(Y))))


# ---------------------------------------------------------------------------- GMR agreement
@SETTINGS
@given(gmm_problems())
def test_casadi_twin_matches_numpy(problem):
    gmm, n_in, X = problem
    Y_np = gmr_predict(gmr_terms(gmm, n_in), X)
    Y_ca = casadi_predict(gmm, n_in, X)
    assert Y_np.shape == Y_ca.shape == (X.shape[0], gmm.n_features - n_in)
    np.testing.assert_allclose(Y_ca, Y_np, rtol=1e-10, atol=1e-10 * scale_of(Y_np))


@SETTINGS
@given(gmm_problems())
def test_gmr_matches_direct_evaluation_of_the_equations(problem):
    """Every form of the one GMR kernel (batch, single state, CasADi batch, CasADi single state) against
    the paper's equations evaluated point by point."""
    import casadi as ca

    from seds_opt.gmm import casadi_gmr_of_terms, gmr_single_state

    gmm, n_in, X = problem
    Y_ref = gmr_reference(gmm, n_in, X)
    tol = 1e-10 * scale_of(Y_ref)
    terms = gmr_terms(gmm, n_in)
    np.testing.assert_allclose(gmr_predict(terms, X), Y_ref, rtol=1e-9, atol=tol)
    np.testing.assert_allclose(casadi_predict(gmm, n_in, X), Y_ref, rtol=1e-9, atol=tol)
    single = gmr_single_state(terms)
    np.testing.assert_allclose(np.array([single(x) for x in X]), Y_ref, rtol=1e-9, atol=tol)
    xs = ca.SX.sym("x", n_in)
    f = ca.Function("f", [xs], [casadi_gmr_of_terms(terms, xs)])
    np.testing.assert_allclose(np.array([np.asarray(f(x)).ravel() for x in X]), Y_ref, rtol=1e-9, atol=tol)


@SETTINGS
@given(gmm_problems())
def test_responsibilities_from_cholesky_factors_are_the_kernels(problem):
    from seds_opt.gmm import responsibilities_from_cholesky

    gmm, n_in, X = problem
    chols = [np.linalg.cholesky(gmm.covariances[k, :n_in, :n_in]) for k in range(gmm.n_components)]
    h = responsibilities_from_cholesky(X, gmm.priors, gmm.means[:, :n_in], chols)
    np.testing.assert_allclose(h, np.exp(log_responsibilities(gmr_terms(gmm, n_in), X)), rtol=1e-10, atol=1e-12)


@SETTINGS
@given(gmm_problems())
def test_gmr_matches_the_gmr_package(problem):
    gmm, n_in, X = problem
    ref = gmr.GMM(
        n_components=gmm.n_components,
        priors=np.array(gmm.priors),
        means=np.array(gmm.means),
        covariances=np.array(gmm.covariances),
    ).predict(np.arange(n_in), X)
    np.testing.assert_allclose(gmr_predict(gmr_terms(gmm, n_in), X), ref, rtol=1e-8, atol=1e-9 * scale_of(ref))


@SETTINGS
@given(gmm_problems())
def test_responsibilities_are_normalised_and_match_scipy(problem):
    gmm, n_in, X = problem
    log_h = log_responsibilities(gmr_terms(gmm, n_in), X)
    assert log_h.shape == (X.shape[0], gmm.n_components)
    np.testing.assert_allclose(logsumexp(log_h, axis=1), 0.0, atol=1e-12)
    log_comp = np.stack(
        [
            np.log(gmm.priors[k])
            + multivariate_normal(gmm.means[k, :n_in], gmm.covariances[k, :n_in, :n_in]).logpdf(X).reshape(-1)
            for k in range(gmm.n_components)
        ],
        axis=1,
    )
    np.testing.assert_allclose(log_h, log_comp - logsumexp(log_comp, axis=1, keepdims=True), atol=1e-9)


@SETTINGS
@given(gmm_problems())
def test_gmr_terms_are_the_local_linear_models(problem):
    gmm, n_in, _ = problem
    terms = gmr_terms(gmm, n_in)
    for k in range(gmm.n_components):
        S = gmm.covariances[k]
        A = S[n_in:, :n_in] @ np.linalg.inv(S[:n_in, :n_in])
        np.testing.assert_allclose(terms.gain[k], A, rtol=1e-9, atol=1e-9 * scale_of(A))
        b = gmm.means[k, n_in:] - A @ gmm.means[k, :n_in]
        np.testing.assert_allclose(terms.offset[k], b, rtol=1e-9, atol=1e-9 * scale_of(b))
        L = np.linalg.cholesky(S[:n_in, :n_in])
        np.testing.assert_allclose(terms.whiten[k] @ L, np.eye(n_in), atol=1e-10)


def test_single_component_gmr_is_its_local_model():
    gmm = random_gmm(7, 1, 4)
    terms = gmr_terms(gmm, 2)
    X = np.random.default_rng(0).normal(size=(10, 2)) * 5
    np.testing.assert_allclose(gmr_predict(terms, X), X @ terms.gain[0].T + terms.offset[0], rtol=1e-13, atol=1e-13)


# ---------------------------------------------------------------------------- far-away states
@settings(max_examples=60, deadline=None)
@given(
    K=st.integers(2, 5),
    n_in=st.integers(1, 3),
    n_out=st.integers(1, 3),
    seed=st.integers(0, 2**32 - 1),
    distance=st.sampled_from([1e6, 1e12]),
)
def test_far_away_states_follow_the_nearest_component(K, n_in, n_out, seed, distance):
    gmm = random_gmm(seed, K, n_in + n_out)
    rng = np.random.default_rng(seed + 2)
    direction = rng.normal(size=n_in)
    x = distance * direction / np.linalg.norm(direction)
    maha = np.array(
        [
            (x - gmm.means[k, :n_in]) @ np.linalg.solve(gmm.covariances[k, :n_in, :n_in], x - gmm.means[k, :n_in])
            for k in range(K)
        ]
    )
    order = np.argsort(maha)
    # Far away the quadratic term dominates: the runner-up must be clearly behind (priors and
    # log-determinants are O(10) here, so a gap of 200 in 0.5 * maha^2 makes it unambiguous).
    assume(0.5 * (maha[order[1]] - maha[order[0]]) > 200.0)
    nearest = order[0]
    terms = gmr_terms(gmm, n_in)
    expected = terms.gain[nearest] @ x + terms.offset[nearest]
    X = x[None, :]
    with np.errstate(over="raise", invalid="raise", divide="raise"):  # underflow of exp(-huge) is fine
        y_np = gmr_predict(terms, X)[0]
    y_ca = casadi_predict(gmm, n_in, X)[0]
    assert np.all(np.isfinite(y_np)) and np.all(np.isfinite(y_ca))
    np.testing.assert_allclose(y_np, expected, rtol=1e-9, atol=1e-9 * scale_of(expected))
    np.testing.assert_allclose(y_ca, expected, rtol=1e-9, atol=1e-9 * scale_of(expected))
    h = np.exp(log_responsibilities(terms, X))[0]
    assert h[nearest] == pytest.approx(1.0, abs=1e-12)


def test_far_away_state_of_a_hand_built_mixture():
    # Two 1-D-input components; the wide one (variance 100) wins far away on either side.
    means = np.array([[0.0, 0.0], [1.0, 5.0]])
    covs = np.array([[[1.0, -1.0], [-1.0, 2.0]], [[100.0, 50.0], [50.0, 30.0]]])
    gmm = GMM([0.9, 0.1], means, covs)
    terms = gmr_terms(gmm, 1)
    for x in (1e6, -1e6, 1e12, -1e12):
        y = gmr_predict(terms, [[x]])[0, 0]
        assert y == pytest.approx(5.0 + 0.5 * (x - 1.0), rel=1e-12)
        assert float(casadi_predict(gmm, 1, np.array([[x]]))[0, 0]) == pytest.approx(y, rel=1e-12)
    # beyond ~1e154 the squared distances overflow; the numpy GMR still follows the wide component
    for x in (1e155, -1e200, 1e300):
        y = gmr_predict(terms, [[x]])[0, 0]
        assert np.isfinite(y) and y == pytest.approx(0.5 * x, rel=1e-12)


# ---------------------------------------------------------------------------- log-likelihood
@SETTINGS
@given(K=st.integers(1, 5), D=st.integers(1, 5), seed=st.integers(0, 2**32 - 1))
def test_log_likelihood_matches_scipy(K, D, seed):
    gmm = random_gmm(seed, K, D)
    X = np.random.default_rng(seed + 3).normal(size=(8, D)) * 3
    ref = logsumexp(
        np.stack(
            [
                np.log(gmm.priors[k]) + multivariate_normal(gmm.means[k], gmm.covariances[k]).logpdf(X).reshape(-1)
                for k in range(K)
            ],
            axis=1,
        ),
        axis=1,
    )
    np.testing.assert_allclose(gmm.log_likelihood(X), ref, rtol=1e-10, atol=1e-10)


def test_log_likelihood_far_away_is_finite():
    gmm = random_gmm(0, 3, 2)
    ll = gmm.log_likelihood([[1e8, -1e8]])
    assert np.isfinite(ll[0]) and ll[0] < -1e10


def test_marginal_matches_scipy():
    gmm = random_gmm(1, 3, 4)
    dims = [0, 2]
    marg = gmm.marginal(dims)
    assert (marg.n_components, marg.n_features) == (3, 2)
    X = np.random.default_rng(5).normal(size=(6, 2))
    ref = logsumexp(
        np.stack(
            [
                np.log(gmm.priors[k])
                + multivariate_normal(gmm.means[k, dims], gmm.covariances[k][np.ix_(dims, dims)]).logpdf(X)
                for k in range(3)
            ],
            axis=1,
        ),
        axis=1,
    )
    np.testing.assert_allclose(marg.log_likelihood(X), ref, rtol=1e-10)


def test_log_likelihood_checks_columns():
    with pytest.raises(DimensionError, match="X must have 3 columns"):
        random_gmm(0, 2, 3).log_likelihood(np.zeros((4, 2)))


# ---------------------------------------------------------------------------- validation
def valid_params():
    priors = np.array([0.3, 0.7])
    means = np.zeros((2, 2))
    covs = np.stack([np.eye(2), np.array([[2.0, 0.5], [0.5, 1.0]])])
    return priors, means, covs


def test_valid_gmm_properties_and_immutability():
    priors, means, covs = valid_params()
    gmm = GMM(priors, means, covs)
    assert (gmm.n_components, gmm.n_features) == (2, 2)
    # The GMM holds read-only copies: mutating the inputs does not change it.
    covs[0, 0, 0] = 50.0
    assert gmm.covariances[0, 0, 0] == 1.0
    with pytest.raises(ValueError, match="read-only"):
        gmm.means[0, 0] = 1.0


@pytest.mark.parametrize(
    ("mutate", "exc", "match"),
    [
        (lambda p, m, c: (p, m, c.copy() * np.array([1.0, -1.0])[:, None, None]), ValueError,
         "covariance of component 1 is not positive definite"),
        (lambda p, m, c: (p, m, np.stack([c[0], np.array([[1.0, 2.0], [2.0, 1.0]])])), ValueError,
         "covariance of component 1 is not positive definite"),
        (lambda p, m, c: (p, m, np.stack([np.array([[1.0, 0.1], [0.0, 1.0]]), c[1]])), ValueError,
         "covariance of component 0 is not symmetric"),
        (lambda p, m, c: (np.array([0.3, 0.6]), m, c), ValueError, "priors must be non-negative and sum to 1"),
        (lambda p, m, c: (np.array([1.2, -0.2]), m, c), ValueError, "priors must be non-negative and sum to 1"),
        (lambda p, m, c: (np.array([0.2, 0.3, 0.5]), m, c), DimensionError, r"priors must have shape \(2,\)"),
        (lambda p, m, c: (p, m[0], c), DimensionError, "means must have shape"),
        (lambda p, m, c: (p, m, c[:, :1, :1]), DimensionError, r"covariances must have shape \(2, 2, 2\)"),
        (lambda p, m, c: (p, m, c[:1]), DimensionError, r"covariances must have shape \(2, 2, 2\)"),
        (lambda p, m, c: (p, np.array([[0.0, np.nan], [0.0, 0.0]]), c), ValueError, "means holds non-finite"),
        (lambda p, m, c: (p, m, c + np.inf), ValueError, "covariances holds non-finite"),
    ],
    ids=["negative-definite", "indefinite", "asymmetric", "priors-sum", "negative-prior", "priors-shape",
         "means-1d", "cov-shape", "cov-count", "nan-mean", "inf-cov"],
)
def test_gmm_validation_errors(mutate, exc, match):
    with pytest.raises(exc, match=match):
        GMM(*mutate(*valid_params()))


def test_tiny_asymmetry_is_tolerated():
    priors, means, covs = valid_params()
    covs = covs.copy()
    covs[1, 0, 1] += 1e-12
    gmm = GMM(priors, means, covs)
    assert gmm.n_components == 2


def test_gmr_terms_rejects_bad_n_in():
    gmm = random_gmm(0, 2, 3)
    with pytest.raises(DimensionError, match="n_in must be smaller than the GMM dimension 3"):
        gmr_terms(gmm, 3)
    with pytest.raises(ValueError, match="n_in must be >= 1"):
        gmr_terms(gmm, 0)
    with pytest.raises(TypeError, match="n_in must be an integer"):
        gmr_terms(gmm, 1.5)


def test_gmr_predict_rejects_wrong_input_width():
    terms = gmr_terms(random_gmm(0, 2, 4), 2)
    with pytest.raises(DimensionError, match="X must have 2 columns"):
        gmr_predict(terms, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        gmr_predict(terms, [[0.0, np.nan]])


# ------------------------------------------------------------------ logsumexp, against scipy's
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_logsumexp_matches_scipy(data):
    from scipy.special import logsumexp as scipy_logsumexp

    from seds_opt.gmm import logsumexp

    shape = data.draw(st.tuples(st.integers(1, 5), st.integers(1, 5)))
    values = st.one_of(st.floats(-800, 800), st.just(-np.inf))
    a = np.array(data.draw(st.lists(values, min_size=shape[0] * shape[1], max_size=shape[0] * shape[1]))).reshape(shape)
    axis = data.draw(st.sampled_from([None, 0, 1]))
    keepdims = data.draw(st.booleans())
    with np.errstate(all="ignore"):
        expected = scipy_logsumexp(a, axis=axis, keepdims=keepdims)
    got = logsumexp(a, axis=axis, keepdims=keepdims)
    assert np.shape(got) == np.shape(expected)
    np.testing.assert_allclose(got, expected, rtol=1e-13, atol=1e-12)


def test_logsumexp_limits():
    from seds_opt.gmm import logsumexp

    assert logsumexp([-np.inf, -np.inf]) == -np.inf
    assert logsumexp([1.0, np.inf]) == np.inf
    assert np.isnan(logsumexp([1.0, np.nan]))
    np.testing.assert_allclose(logsumexp([[1000.0, 1000.0]], axis=1), [1000.0 + np.log(2.0)])
