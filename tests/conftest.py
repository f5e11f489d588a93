"""Shared helpers of the test suite: exact linear demonstrations and the certificate check."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.linalg import expm  # noqa: E402


def make_linear_demos(A, starts, dt: float, T: int):
    """Demonstrations of ``x_dot = A x`` sampled exactly (matrix exponential) from several starts.

    Parameters
    ----------
    A : array-like of shape (d, d)
    starts : array-like of shape (n_starts, d)
    dt : float
        Sampling step.
    T : int
        Samples per demonstration (the first one is the start).

    Returns
    -------
    X : ndarray of shape (n_starts * T, d)
        ``x_i(t_j) = expm(A t_j) x_i(0)``, demo after demo.
    X_dot : ndarray of shape (n_starts * T, d)
        The exact velocities ``A x``.
    starts : ndarray of shape (n_starts, d)
    """
    A = np.asarray(A, dtype=float)
    starts = np.atleast_2d(np.asarray(starts, dtype=float))
    times = dt * np.arange(T)
    # expm of every sample time (not powers of expm(A dt)), so no round-off accumulates.
    flows = np.stack([expm(A * t) for t in times])  # (T, d, d)
    X = np.concatenate([flows @ s for s in starts], axis=0)
    return X, X @ A.T, starts


def make_ds_model(As, mus, attractor, *, Sxs=None, Cs=None, priors=None, offsets=None):
    """A DSModel with prescribed local models ``A_k (x - x*) + offsets_k``.

    The joint GMM of component k is ``mean = [mu_k, A_k (mu_k - x*) + offsets_k]`` and
    ``cov = [[Sx, Sx A^T], [A Sx, A Sx A^T + C]]``, so GMR reproduces exactly that local model.
    """
    from seds_opt.gmm import GMM
    from seds_opt.model import DSModel

    As = np.asarray(As, dtype=float)
    K, d, _ = As.shape
    mus = np.asarray(mus, dtype=float).reshape(K, d)
    xs = np.asarray(attractor, dtype=float).reshape(d)
    Sxs = np.stack([np.eye(d)] * K) if Sxs is None else np.asarray(Sxs, dtype=float)
    Cs = np.stack([0.1 * np.eye(d)] * K) if Cs is None else np.asarray(Cs, dtype=float)
    offsets = np.zeros((K, d)) if offsets is None else np.asarray(offsets, dtype=float)
    priors = np.full(K, 1.0 / K) if priors is None else np.asarray(priors, dtype=float)
    means = np.empty((K, 2 * d))
    covs = np.empty((K, 2 * d, 2 * d))
    for k in range(K):
        A, Sx = As[k], Sxs[k]
        means[k] = np.r_[mus[k], A @ (mus[k] - xs) + offsets[k]]
        covs[k] = np.block([[Sx, Sx @ A.T], [A @ Sx, A @ Sx @ A.T + Cs[k]]])
    covs = 0.5 * (covs + np.swapaxes(covs, 1, 2))
    return DSModel(GMM(priors, means, covs), xs)


def check_certified(est) -> None:
    """Assert that a fitted SEDS estimator carries a passed, complete stability certificate."""
    cert = est.certificate_
    assert cert.passed, cert.reasons
    assert cert.reasons == ()
    assert cert.failing_components == ()
    assert cert.margin > 0
    assert cert.margin == pytest.approx(est.result_.margin)
    eig = np.asarray(cert.max_sym_eigenvalues)
    assert eig.shape == (est.model_.n_components,)
    assert np.all(eig <= -cert.margin), (eig, cert.margin)
    # The certificate recomputes the eigenvalues from the stored GMM: they must be those of A_ with the
    # model's P, i.e. of L^-1 (A^T P + P A)/2 L^-T for P = L L^T (of (A + A^T)/2 when P = I).
    A = est.model_.A
    L = np.linalg.cholesky(est.model_.lyapunov)
    Li = np.linalg.inv(L)
    M = 0.5 * (np.swapaxes(A, 1, 2) @ est.model_.lyapunov + est.model_.lyapunov @ A)
    by_hand = np.linalg.eigvalsh(Li @ M @ Li.T)[:, -1]
    np.testing.assert_allclose(eig, by_hand, atol=1e-12)
    P = est.model_.lyapunov
    assert abs(np.linalg.det(P) - 1.0) < 1e-6  # the gauge (P = I for the identity learner)
    p_eig = np.linalg.eigvalsh(P)
    assert p_eig[-1] / p_eig[0] <= getattr(est, "max_condition", 100.0) * (1 + 1e-6)
    # b_k = -A_k xi* up to round-off of the joint-covariance algebra.
    xs = est.model_.attractor
    spread = float(np.max(np.linalg.norm(est.model_.gmm.means[:, : est.model_.n_dims] - xs, axis=1)))
    scale = max(1.0, float(np.max(np.linalg.norm(A, ord=2, axis=(1, 2)))) * (spread + float(np.linalg.norm(xs))))
    assert np.all(cert.b_residuals <= cert.b_tolerance)
    assert np.all(cert.b_residuals <= 1e-9 * scale), cert.b_residuals
    # Rollouts: there must be some, and all of them must have reached the attractor.
    assert cert.rollouts_converged.size > 0
    assert np.all(cert.rollouts_converged)
    assert np.all(cert.rollout_final_distance <= cert.rollout_tolerance * (1 + 1e-6))
    assert np.all(np.isfinite(cert.rollout_time_to_converge))


@pytest.fixture(scope="session")
def linear_demos():
    """Factory ``linear_demos(A, starts, dt, T) -> (X, X_dot, starts)``; see :func:`make_linear_demos`."""
    return make_linear_demos


@pytest.fixture(scope="session")
def ds_model():
    """Factory of hand-built DSModels; see :func:`make_ds_model`."""
    return make_ds_model


@pytest.fixture(scope="session")
def assert_certified():
    """Helper ``assert_certified(est)``; see :func:`check_certified`."""
    return check_certified
