"""The SEDS solver options that change how the NLP is solved, not what it solves.

``hessian="gauss-newton"`` and ``"limited-memory"`` replace the exact Hessian of the Lagrangian;
``stability_constraint="minors"`` writes the stability condition as leading principal minors
instead of a Cholesky slack. Each must end at the same optimum as the default, certified.
"""

from __future__ import annotations

import numpy as np
import pytest

from seds_opt import SEDS
from seds_opt.exceptions import InvalidValueError

STARTS = np.array([[1.0, 0.5], [-0.8, 1.0], [0.5, -1.0]])
GROUPS = np.repeat(np.arange(3), 80)


@pytest.fixture(scope="module")
def noisy_demos(linear_demos):
    # noise makes the MSE residual non-zero at the optimum, so the Gauss-Newton Hessian (2 J^T J)
    # really differs from the exact one there; K = 2 with the joint gating makes the model nonlinear
    X, V, _ = linear_demos(np.array([[-1.0, 0.5], [-0.5, -1.5]]), STARTS, dt=0.05, T=80)
    return X, V + 0.05 * np.random.default_rng(0).normal(size=V.shape)


@pytest.fixture(scope="module")
def exact_fit(noisy_demos):
    X, V = noisy_demos
    return SEDS(2).fit(X, V, starts=STARTS, groups=GROUPS)


@pytest.mark.parametrize("hessian", ["gauss-newton", "limited-memory"])
def test_hessian_approximations_reach_the_exact_hessian_optimum(noisy_demos, exact_fit, hessian, assert_certified):
    X, V = noisy_demos
    est = SEDS(2, hessian=hessian).fit(X, V, starts=STARTS, groups=GROUPS)
    assert_certified(est)
    assert est.result_.success
    assert est.result_.objective == pytest.approx(exact_fit.result_.objective, rel=1e-6)
    np.testing.assert_allclose(est.predict(X), exact_fit.predict(X), atol=1e-3 * np.abs(V).max())
    # the option reached IPOPT: neither approximation follows the exact Newton path, and L-BFGS,
    # with no curvature but what it gathers, needs many more iterations
    assert est.result_.n_iter != exact_fit.result_.n_iter
    if hessian == "limited-memory":
        assert est.result_.n_iter > 2 * exact_fit.result_.n_iter


def test_gauss_newton_needs_the_least_squares_objective(noisy_demos):
    X, V = noisy_demos
    with pytest.raises(InvalidValueError, match="hessian='gauss-newton' needs the least-squares objective"):
        SEDS(2, objective="likelihood", hessian="gauss-newton").fit(X, V, starts=STARTS, groups=GROUPS)


def test_leading_minors_give_the_cholesky_optimum_where_the_constraint_binds(linear_demos, assert_certified):
    # (A + A^T)/2 has the eigenvalue +0.5: the demonstrated system is stable but SEDS's condition
    # cannot hold for it, so the stability constraint is active at the optimum
    A = np.array([[-1.0, 3.0], [0.0, -1.0]])
    assert np.linalg.eigvalsh(0.5 * (A + A.T))[-1] > 0
    X, V, _ = linear_demos(A, STARTS, dt=0.05, T=80)
    cholesky = SEDS(2).fit(X, V, starts=STARTS, groups=GROUPS)
    minors = SEDS(2, stability_constraint="minors").fit(X, V, starts=STARTS, groups=GROUPS)
    assert_certified(minors)
    assert minors.result_.objective == pytest.approx(cholesky.result_.objective, rel=1e-5)
    # active: the largest eigenvalue of the symmetric part sits on the NLP's bound (which asks 5 % more
    # than the certified margin), where the Cholesky fit puts it too
    top = np.max(minors.certificate_.max_sym_eigenvalues)
    assert top == pytest.approx(np.max(cholesky.certificate_.max_sym_eigenvalues), rel=1e-3)
    assert -1.1 * minors.certificate_.margin <= top <= -minors.certificate_.margin
