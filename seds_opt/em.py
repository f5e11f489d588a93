"""EM for a full-covariance Gaussian mixture from a given start, in numpy.

This is scikit-learn's ``GaussianMixture(covariance_type="full")`` EM for the case where the start
(weights, means, precisions) is given, step for step: the same E-step, M-step, covariance floor and
stopping rule, the same operation order and array layouts, so the two agree bit for bit
(``tests/test_em.py`` checks it against scikit-learn 1.9).
It exists because importing ``sklearn.mixture`` costs about 1 s (most of it ``scipy.stats``), which
was most of the cost of the first SEDS fit in a fresh process, i.e. of every ``seds-opt fit``; the
k-means start and BIC still use scikit-learn. For the same reason it uses numpy's Cholesky factor
and its own triangular inverse instead of ``scipy.linalg`` (whose first import cost ~0.3 s): the
results agree with scikit-learn's to round-off (``tests/test_em.py``), no longer bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._linalg import lower_triangular_inverse
from ._validation import as_2d_float, check_int, check_positive
from .exceptions import DimensionError, InvalidValueError

__all__ = ["GaussianMixtureFit", "fit_gaussian_mixture"]


@dataclass(frozen=True)
class GaussianMixtureFit:
    """A fitted mixture; the attribute names are scikit-learn's, so either can start a SEDS fit.

    Attributes
    ----------
    weights_ : ndarray of shape (K,)
    means_ : ndarray of shape (K, D)
    covariances_ : ndarray of shape (K, D, D)
    n_iter_ : int
        EM iterations run.
    converged_ : bool
        The mean log-likelihood changed by less than ``tol`` in the last iteration.
    lower_bound_ : float
        Mean log-likelihood of the data before the last M-step (scikit-learn's definition).
    """

    weights_: np.ndarray
    means_: np.ndarray
    covariances_: np.ndarray
    n_iter_: int
    converged_: bool
    lower_bound_: float


def _precision_cholesky(covariances: np.ndarray) -> np.ndarray:
    """Upper factors U_k with U_k U_k^T = inv(Sigma_k) (scikit-learn's ``precisions_cholesky_``)."""
    try:
        chol = np.linalg.cholesky(covariances)
    except np.linalg.LinAlgError:
        bad = next(k for k, cov in enumerate(covariances) if not _is_positive_definite(cov))
        raise InvalidValueError(f"EM: the covariance of component {bad} is not positive definite; increase "
                                "reg_covar or use fewer components") from None
    return np.swapaxes(lower_triangular_inverse(chol), 1, 2)


def _is_positive_definite(S: np.ndarray) -> bool:
    try:
        np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return False
    return True


def _logsumexp_rows(a: np.ndarray) -> np.ndarray:
    """Row-wise log-sum-exp, computed as scikit-learn's mixture code computes it, so EM agrees bit for bit.

    ``log1p(s / m) + log(m) + max``, with ``m`` the count of entries equal to the row maximum and
    ``s`` the sum of ``exp(a - max)`` over the others.
    """
    top = np.max(a, axis=1, keepdims=True)
    at_top = a == top
    rest = a.copy()
    rest[at_top] = -np.inf
    m = np.sum(at_top.astype(a.dtype), axis=1, keepdims=True, dtype=a.dtype)
    shift = np.where(np.isfinite(top), top, 0)
    total = np.sum(np.exp(rest - shift), axis=1, keepdims=True, dtype=a.dtype)
    total = np.where(total == 0, total, total / m)
    return np.squeeze(np.log1p(total) + np.log(m) + top, axis=1)


def _e_step(Z, log_weights, means, prec_chol):
    n, D = Z.shape
    log_prob = np.empty((n, means.shape[0]))
    for k in range(means.shape[0]):
        y = Z @ prec_chol[k] - means[k] @ prec_chol[k]
        log_prob[:, k] = np.sum(y**2, axis=1)
    log_det = np.sum(np.log(np.diagonal(prec_chol, axis1=1, axis2=2)), axis=1)
    weighted = -0.5 * (D * math.log(2 * math.pi) + log_prob) + log_det + log_weights
    norm = _logsumexp_rows(weighted)
    return float(np.mean(norm)), weighted - norm[:, None]


def _m_step(Z, log_resp, reg_covar):
    D = Z.shape[1]
    resp = np.exp(log_resp)
    nk = resp.sum(axis=0) + 10 * np.finfo(resp.dtype).eps
    means = resp.T @ Z / nk[:, None]
    covariances = np.empty((means.shape[0], D, D))
    for k in range(means.shape[0]):
        diff = Z - means[k]
        covariances[k] = (resp[:, k] * diff.T) @ diff / nk[k]
        covariances[k].flat[:: D + 1] += reg_covar
    return nk / np.sum(nk), means, covariances


def fit_gaussian_mixture(Z, weights, means, precisions, *, reg_covar: float = 1e-6, max_iter: int = 500,
                         tol: float = 1e-3) -> GaussianMixtureFit:
    """EM from the given start until the mean log-likelihood changes by less than ``tol``.

    Parameters
    ----------
    Z : array-like of shape (n_samples, D)
    weights : array-like of shape (K,)
        Start weights (positive, summing to 1).
    means : array-like of shape (K, D)
    precisions : array-like of shape (K, D, D)
        Start precision matrices (inverse covariances), symmetric positive definite.
    reg_covar : float
        Added to every covariance's diagonal in each M-step.
    max_iter : int
    tol : float

    Returns
    -------
    GaussianMixtureFit
    """
    Z = as_2d_float(Z, "Z")
    D = Z.shape[1]
    means = np.array(means, dtype=float)
    K = means.shape[0]
    weights = np.array(weights, dtype=float)
    precisions = np.array(precisions, dtype=float)
    if means.shape != (K, D) or weights.shape != (K,) or precisions.shape != (K, D, D):
        raise DimensionError(f"EM start: weights {weights.shape}, means {means.shape} and precisions "
                             f"{precisions.shape} must have shapes ({K},), ({K}, {D}) and ({K}, {D}, {D})")
    if np.any(weights <= 0) or abs(weights.sum() - 1) > 1e-8:
        raise InvalidValueError("EM start: weights must be positive and sum to 1")
    check_int(max_iter, "max_iter")
    check_positive(tol, "tol")
    check_positive(reg_covar, "reg_covar", allow_zero=True)
    try:
        # the upper factor U with U U^T = P that the M-step's precisions have too (scikit-learn's
        # flip-Cholesky-flip), not P's lower Cholesky factor: the same quadratic form
        prec_chol = np.linalg.cholesky(precisions[:, ::-1, ::-1])[:, ::-1, ::-1]
    except np.linalg.LinAlgError:
        raise InvalidValueError("EM start: every precision matrix must be positive definite") from None
    lower_bound, converged, n_iter = -np.inf, False, 0
    for it in range(1, max_iter + 1):  # max_iter >= 1: the loop sets weights, means and covariances
        n_iter = it
        previous = lower_bound
        lower_bound, log_resp = _e_step(Z, np.log(weights), means, prec_chol)
        weights, means, covariances = _m_step(Z, log_resp, reg_covar)
        prec_chol = _precision_cholesky(covariances)
        if abs(lower_bound - previous) < tol:
            converged = True
            break
    return GaussianMixtureFit(weights, means, covariances, n_iter, converged, float(lower_bound))
