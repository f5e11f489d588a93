"""Our numpy EM from a given start against scikit-learn's GaussianMixture (the oracle)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seds_opt.em import fit_gaussian_mixture
from seds_opt.exceptions import DimensionError, InvalidValueError
from seds_opt.seds.start import _fit_em, _sklearn_mixture, demonstration_phase


def _blobs(seed, n, D, K):
    rng = np.random.default_rng(seed)
    centers = rng.normal(scale=4.0, size=(K, D))
    labels = rng.integers(0, K, size=n)
    A = rng.normal(size=(K, D, D)) * 0.5 + np.eye(D)
    return np.einsum("nij,nj->ni", A[labels], rng.normal(size=(n, D))) + centers[labels]


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), D=st.integers(1, 4), K=st.integers(1, 5))
def test_matches_sklearn_from_the_same_start(seed, D, K):
    from sklearn.mixture import GaussianMixture

    Z = _blobs(seed, 300, D, K)
    rng = np.random.default_rng(seed + 1)
    w = rng.uniform(0.5, 1.5, size=K)
    w /= w.sum()
    m = Z[rng.choice(Z.shape[0], K, replace=False)]
    p = np.array([np.eye(D) * rng.uniform(0.2, 2.0) for _ in range(K)])
    ours = fit_gaussian_mixture(Z, w, m, p, reg_covar=1e-6, max_iter=200, tol=1e-3)
    theirs = GaussianMixture(K, covariance_type="full", reg_covar=1e-6, max_iter=200, tol=1e-3,
                             weights_init=w, means_init=m, precisions_init=p, random_state=0).fit(Z)
    assert ours.n_iter_ == theirs.n_iter_ and ours.converged_ == theirs.converged_
    # the same operations in the same order; numpy's factorisations instead of scipy's: round-off
    np.testing.assert_allclose(ours.weights_, theirs.weights_, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(ours.means_, theirs.means_, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours.covariances_, theirs.covariances_, rtol=1e-9, atol=1e-12)
    # the bound sums 300 log-densities: parameters equal to ~1e-12 give it a few 1e-12 apart (seed 212, D 3, K 5)
    assert ours.lower_bound_ == pytest.approx(theirs.lower_bound_, rel=1e-9, abs=1e-12)


def test_the_seds_start_is_sklearns_on_lasa():
    from seds_opt.data.lasa import lasa_demonstrations

    d = lasa_demonstrations("GShape", [0, 1, 2, 3], subsample=2)
    groups = d.groups
    Z = np.hstack([d.X / np.sqrt(np.mean(d.X**2)), d.X_dot / np.sqrt(np.mean(d.X_dot**2))])
    phase = demonstration_phase(groups)
    ours = _fit_em(Z, 6, 0, phase)
    theirs = _sklearn_mixture(Z, 6, 0, phase).fit(Z)
    assert ours.n_iter_ == theirs.n_iter_
    np.testing.assert_allclose(ours.means_, theirs.means_, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours.covariances_, theirs.covariances_, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours.weights_, theirs.weights_, rtol=1e-9, atol=1e-14)


def test_bad_starts_are_refused():
    Z = _blobs(0, 50, 2, 2)
    w, m, p = np.array([0.5, 0.5]), Z[:2], np.array([np.eye(2)] * 2)
    with pytest.raises(DimensionError, match="EM start"):
        fit_gaussian_mixture(Z, w, Z[:3], p)
    with pytest.raises(InvalidValueError, match="weights must be positive"):
        fit_gaussian_mixture(Z, np.array([0.7, 0.7]), m, p)
    with pytest.raises(InvalidValueError, match="positive definite"):
        fit_gaussian_mixture(Z, w, m, np.array([np.eye(2), -np.eye(2)]))
