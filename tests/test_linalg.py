"""The numpy factorisations of the fit path against scipy.linalg (the oracle)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seds_opt._linalg import generalized_eigvalsh, lower_triangular_inverse
from seds_opt.em import fit_gaussian_mixture
from seds_opt.exceptions import InvalidValueError


def _spd(rng, K, D, condition):
    Q = np.linalg.qr(rng.normal(size=(K, D, D)))[0]
    eig = np.exp(rng.uniform(0.0, np.log(condition), size=(K, D)))
    return np.einsum("kij,kj,klj->kil", Q, eig, Q)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), K=st.integers(1, 6), D=st.integers(1, 12),
       condition=st.sampled_from([1.0, 1e3, 1e8]))
def test_lower_triangular_inverse_matches_scipy(seed, K, D, condition):
    from scipy.linalg import solve_triangular

    L = np.linalg.cholesky(_spd(np.random.default_rng(seed), K, D, condition))
    ours = lower_triangular_inverse(L)
    for k in range(K):
        theirs = solve_triangular(L[k], np.eye(D), lower=True)
        np.testing.assert_allclose(ours[k], theirs, rtol=1e-10, atol=1e-12 * np.abs(theirs).max())
        assert np.all(np.triu(ours[k], 1) == 0.0)  # exactly triangular


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), K=st.integers(1, 6), d=st.integers(1, 8),
       condition=st.sampled_from([1.0, 1e2, 1e6]))
def test_generalized_eigenvalues_match_scipy(seed, K, d, condition):
    from scipy.linalg import eigh

    rng = np.random.default_rng(seed)
    P = _spd(rng, 1, d, condition)[0]
    M = rng.normal(size=(K, d, d))
    M = M + np.swapaxes(M, 1, 2)
    ours = generalized_eigvalsh(M, P)
    theirs = np.stack([eigh(m, P, eigvals_only=True) for m in M])
    np.testing.assert_allclose(ours, theirs, rtol=1e-8, atol=1e-10 * np.abs(theirs).max())


def test_generalized_eigenvalues_with_a_hand_computed_pair():
    # M = diag(2, -3), P = diag(4, 1): M v = lambda P v gives 2/4 and -3/1
    np.testing.assert_allclose(generalized_eigvalsh(np.diag([2.0, -3.0])[None], np.diag([4.0, 1.0])),
                               [[-3.0, 0.5]])


def test_em_names_the_component_whose_covariance_collapsed():
    # component 1 owns only copies of one point: with no covariance floor its covariance is zero
    rng = np.random.default_rng(0)
    Z = np.vstack([rng.normal(size=(40, 2)), np.tile([50.0, 50.0], (10, 1))])
    with pytest.raises(InvalidValueError, match="covariance of component 1 is not positive definite"):
        fit_gaussian_mixture(Z, [0.8, 0.2], [[0.0, 0.0], [50.0, 50.0]], np.array([np.eye(2)] * 2),
                             reg_covar=0.0)
