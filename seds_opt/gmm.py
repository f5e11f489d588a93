"""Gaussian mixture models and Gaussian mixture regression (GMR).

The maths is written twice: in numpy (batched, used for prediction) and as a
CasADi symbolic twin (used inside the SEDS optimisation problem). Both compute
the responsibilities with a log-sum-exp, so states far from every Gaussian give
the prediction of the nearest component (in Mahalanobis distance) instead of
``0/0 = NaN``.

For a joint GMM over ``[x, y]`` (``x`` the first ``n_in`` dimensions), GMR is
eqs. (3)-(8) of the catching paper:

.. math::

    h_k(x) = \\frac{\\pi_k \\mathcal{N}(x; \\mu_x^k, \\Sigma_x^k)}
                  {\\sum_j \\pi_j \\mathcal{N}(x; \\mu_x^j, \\Sigma_x^j)},\\qquad
    E[y \\mid x] = \\sum_k h_k(x) \\left(\\mu_y^k + \\Sigma_{yx}^k (\\Sigma_x^k)^{-1}(x - \\mu_x^k)\\right).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import casadi as ca
import numpy as np

from ._validation import as_2d_float, check_int
from .exceptions import DimensionError, InvalidValueError

__all__ = [
    "GMM",
    "GMRTerms",
    "gmr_terms",
    "gmr_predict",
    "log_responsibilities",
    "responsibilities_from_cholesky",
    "gmr_single_state",
    "casadi_gmr_of_terms",
    "logsumexp",
    "casadi_log_gaussian",
    "casadi_gmr",
    "gmr_function",
]

LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True, eq=False)
class GMM:
    """A Gaussian mixture model: a value type with validated parameters.

    Parameters
    ----------
    priors : array-like of shape (n_components,)
        Mixing weights, non-negative and summing to one.
    means : array-like of shape (n_components, n_features)
        Component means.
    covariances : array-like of shape (n_components, n_features, n_features)
        Symmetric positive-definite component covariances.

    Raises
    ------
    DimensionError
        If the shapes disagree.
    ValueError
        If the priors are not on the simplex, or a covariance is not symmetric
        positive definite.
    """

    priors: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    _chol: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        priors = np.array(self.priors, dtype=float).reshape(-1)
        means = np.array(self.means, dtype=float)
        covs = np.array(self.covariances, dtype=float)
        if means.ndim != 2:
            raise DimensionError(f"means must have shape (n_components, n_features), got {means.shape}")
        n_components, n_features = means.shape
        if priors.shape != (n_components,):
            raise DimensionError(f"priors must have shape ({n_components},), got {priors.shape}")
        if covs.shape != (n_components, n_features, n_features):
            raise DimensionError(
                f"covariances must have shape ({n_components}, {n_features}, {n_features}), got {covs.shape}"
            )
        for name, arr in (("priors", priors), ("means", means), ("covariances", covs)):
            if not np.all(np.isfinite(arr)):
                raise InvalidValueError(f"{name} holds non-finite values")
        if np.any(priors < 0) or abs(priors.sum() - 1.0) > 1e-8:
            raise InvalidValueError(f"priors must be non-negative and sum to 1, got {priors} (sum {priors.sum()})")
        chol = np.empty_like(covs)
        for k in range(n_components):
            scale = max(1.0, float(np.max(np.abs(covs[k]))))
            asym = float(np.max(np.abs(covs[k] - covs[k].T)))
            if asym > 1e-9 * scale:
                raise InvalidValueError(f"covariance of component {k} is not symmetric (max asymmetry {asym:.3g})")
            try:
                chol[k] = np.linalg.cholesky(0.5 * (covs[k] + covs[k].T))
            except np.linalg.LinAlgError:
                eig = np.linalg.eigvalsh(0.5 * (covs[k] + covs[k].T)).min()
                raise InvalidValueError(
                    f"covariance of component {k} is not positive definite (smallest eigenvalue {eig:.3g})"
                ) from None
        for arr in (priors, means, covs, chol):
            arr.setflags(write=False)
        object.__setattr__(self, "priors", priors)
        object.__setattr__(self, "means", means)
        object.__setattr__(self, "covariances", covs)
        object.__setattr__(self, "_chol", chol)

    @property
    def n_components(self) -> int:
        """Number of Gaussian components."""
        return self.means.shape[0]

    @property
    def n_features(self) -> int:
        """Dimension of the joint space."""
        return self.means.shape[1]

    def log_likelihood(self, X) -> np.ndarray:
        """Log-density of the joint mixture at each row of ``X``.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)

        Returns
        -------
        log_p : ndarray of shape (n_samples,)
        """
        X = as_2d_float(X, "X", n_cols=self.n_features)
        log_comp = _log_gaussians(X, self.means, self._chol) + np.log(np.maximum(self.priors, 1e-300))
        return logsumexp(log_comp, axis=1)

    def marginal(self, dims) -> GMM:
        """The mixture marginalised onto the dimensions ``dims``."""
        dims = np.asarray(dims, dtype=int)
        return GMM(self.priors, self.means[:, dims], self.covariances[:, dims][:, :, dims])


def _log_gaussians(X: np.ndarray, means: np.ndarray, chol: np.ndarray) -> np.ndarray:
    """log N(x_n; mu_k, L_k L_k^T) for every sample n and component k, shape (N, K)."""
    n_dims = means.shape[1]
    out = np.empty((X.shape[0], means.shape[0]))
    for k in range(means.shape[0]):
        z = np.linalg.solve(chol[k], (X - means[k]).T)  # whitened residual, (d, N)
        log_det = 2.0 * np.sum(np.log(np.diag(chol[k])))
        out[:, k] = -0.5 * (np.sum(z * z, axis=0) + log_det + n_dims * LOG_2PI)
    return out


class GMRTerms(NamedTuple):
    """Precomputed constants of GMR for one mixture, so prediction is a few matmuls.

    Attributes
    ----------
    log_weight : ndarray of shape (n_components,)
        ``log pi_k - log det L_k - n_in/2 log 2 pi``.
    whiten : ndarray of shape (n_components, n_in, n_in)
        ``L_k^{-1}``, the inverse Cholesky factor of the input covariance.
    mean_in : ndarray of shape (n_components, n_in)
    gain : ndarray of shape (n_components, n_out, n_in)
        ``A_k = Sigma_yx Sigma_x^{-1}``.
    offset : ndarray of shape (n_components, n_out)
        ``mu_y - A_k mu_x``, so the local model is ``A_k x + offset_k``.
    """

    log_weight: np.ndarray
    whiten: np.ndarray
    mean_in: np.ndarray
    gain: np.ndarray
    offset: np.ndarray


def gmr_terms(gmm: GMM, n_in: int) -> GMRTerms:
    """Precompute the constants of GMR predicting dimensions ``n_in:`` from ``:n_in``.

    Parameters
    ----------
    gmm : GMM
        Joint mixture over ``[x, y]``.
    n_in : int
        Number of input dimensions ``x`` (the leading ones).
    """
    n_in = check_int(n_in, "n_in")
    if n_in >= gmm.n_features:
        raise DimensionError(f"n_in must be smaller than the GMM dimension {gmm.n_features}, got {n_in}")
    K = gmm.n_components
    cov = gmm.covariances
    whiten = np.empty((K, n_in, n_in))
    gain = np.empty((K, gmm.n_features - n_in, n_in))
    log_weight = np.empty(K)
    for k in range(K):
        L = np.linalg.cholesky(cov[k, :n_in, :n_in])
        whiten[k] = np.linalg.solve(L, np.eye(n_in))
        # A = S_yx S_x^-1, solved rather than inverted: S_x A^T = S_xy.
        gain[k] = np.linalg.solve(cov[k, :n_in, :n_in], cov[k, :n_in, n_in:]).T
        log_weight[k] = (
            np.log(max(gmm.priors[k], 1e-300)) - np.sum(np.log(np.diag(L))) - 0.5 * n_in * LOG_2PI
        )
    mean_in = gmm.means[:, :n_in].copy()
    offset = gmm.means[:, n_in:] - np.einsum("koi,ki->ko", gain, mean_in)
    return GMRTerms(log_weight, whiten, mean_in, gain, offset)


def _log_gates_t(terms: GMRTerms, XT: np.ndarray) -> np.ndarray:
    """Unnormalised log gates log pi_k + log N(x; mu_k, S_k), shape (n_components, n_samples).

    Samples run along the last axis (``XT`` is (n_in, n_samples)); the whitening of all K
    components is one stacked matmul, so the cost is a few passes over K x d x N numbers.
    """
    K, d = terms.mean_in.shape
    W = terms.whiten.reshape(K * d, d)
    shift = np.einsum("kij,kj->ki", terms.whiten, terms.mean_in).reshape(K * d, 1)
    Z = (W @ XT - shift).reshape(K, d, XT.shape[1])
    return terms.log_weight[:, None] - 0.5 * np.einsum("kin,kin->kn", Z, Z)


def logsumexp(a, axis=None, keepdims: bool = False) -> np.ndarray:
    """``log(sum(exp(a), axis))`` without overflow: scipy.special.logsumexp for real arrays.

    Written here because importing ``scipy.special`` was about 60 % of ``import seds_opt``; tested
    against scipy's. Rows of all ``-inf`` give ``-inf``, a ``+inf`` gives ``+inf``, NaN propagates.

    Parameters
    ----------
    a : array-like
    axis : int or None
    keepdims : bool

    Returns
    -------
    ndarray (a float when ``axis`` is None and ``keepdims`` is False)
    """
    a = np.asarray(a, dtype=float)
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)  # all -inf, or a +inf: shift by 0, exp/log give the limit
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return out if keepdims else (np.squeeze(out, axis=axis) if axis is not None else out.reshape(()))[()]


def log_responsibilities(terms: GMRTerms, X: np.ndarray) -> np.ndarray:
    """Log of the GMR responsibilities h_k(x), shape (n_samples, n_components).

    Computed as a log-sum-exp so that far-away states never give NaN.
    """
    log_comp = _log_gates_t(terms, np.ascontiguousarray(X.T))
    return (log_comp - logsumexp(log_comp, axis=0, keepdims=True)).T


def responsibilities_from_cholesky(X: np.ndarray, priors, means, chols, *, return_log_density: bool = False):
    """GMR responsibilities h_k(x) of a mixture given by priors, input means and Cholesky factors.

    The form the SEDS estimator needs (its decision variables are Cholesky factors); the same
    responsibilities as :func:`log_responsibilities` (tested).

    Parameters
    ----------
    X : ndarray of shape (n_samples, d)
    priors : sequence of K floats
    means : sequence of K arrays of shape (d,)
    chols : sequence of K lower-triangular arrays of shape (d, d), ``L_k L_k^T = Sigma_k``
    return_log_density : bool
        Also return the mixture's log density ``log p(x_n)``.

    Returns
    -------
    h : ndarray of shape (n_samples, K)
    log_density : ndarray of shape (n_samples,)
        Only with ``return_log_density``.
    """
    K = len(priors)
    logp = np.empty((X.shape[0], K))
    for k in range(K):
        L = chols[k]
        z = np.linalg.solve(L, (X - means[k]).T)
        logp[:, k] = np.log(priors[k]) - 0.5 * np.sum(z * z, 0) - np.sum(np.log(np.diag(L)))
    top = logp.max(1, keepdims=True)
    logp -= top
    h = np.exp(logp)
    total = h.sum(1, keepdims=True)
    h /= total
    if return_log_density:
        return h, (top + np.log(total)).ravel() - 0.5 * X.shape[1] * LOG_2PI
    return h


def single_state_arrays(terms: GMRTerms) -> tuple[np.ndarray, ...]:
    """The constants of :func:`gmr_single_state`, stacked over the components.

    Returns
    -------
    whiten : ndarray of shape (K n_in, n_in)
        The components' whitening matrices one above the other.
    shift : ndarray of shape (K n_in,)
        ``whiten_k mean_k``, stacked: component k's whitened input is ``whiten_k x - shift_k``.
    log_weight : ndarray of shape (K,)
    gain : ndarray of shape (K n_out, n_in)
    offset : ndarray of shape (K n_out,)
    """
    K, d = terms.mean_in.shape
    m = terms.gain.shape[1]
    return (terms.whiten.reshape(K * d, d), np.einsum("kij,kj->ki", terms.whiten, terms.mean_in).reshape(K * d),
            terms.log_weight, terms.gain.reshape(K * m, d), terms.offset.reshape(K * m))


def gmr_single_state(terms: GMRTerms):
    """GMR of one state at a time, every constant precomputed: ``f(x)`` of shape (n_out,) for x (n_in,).

    ``f(X)`` of shape (n, n_out) for a small batch X (n, n_in) too, with the same arithmetic per row.

    For integrators that call the field once per state (adaptive rollouts, the timing predictor):
    no batch machinery and no input checks, which cost more than the arithmetic for one state. The
    same log-sum-exp gates (clipped at e^-700 as in :func:`gmr_predict`) and local models; it agrees
    with :func:`gmr_predict` to round-off (tested).
    """
    K, d = terms.mean_in.shape
    m = terms.gain.shape[1]
    whiten, shift, log_weight, gain, offset = single_state_arrays(terms)

    def f(x: np.ndarray) -> np.ndarray:
        if x.ndim == 2:  # a small batch (n, n_in), as the stacked rollouts of the certificate pass
            n = x.shape[0]
            Z = (x @ whiten.T - shift).reshape(n, K, d)
            Q = log_weight - 0.5 * np.einsum("nki,nki->nk", Z, Z)
            H = np.exp(np.maximum(Q - Q.max(axis=1, keepdims=True), -700.0))
            H /= H.sum(axis=1, keepdims=True)
            return np.einsum("nk,nkm->nm", H, (x @ gain.T + offset).reshape(n, K, m))
        z = (whiten @ x - shift).reshape(K, d)
        q = log_weight - 0.5 * np.einsum("ki,ki->k", z, z)
        h = np.exp(np.maximum(q - q.max(), -700.0))
        return (h / h.sum()) @ (gain @ x + offset).reshape(K, m)

    return f


def gmr_predict(terms: GMRTerms, X) -> np.ndarray:
    """GMR: E[y | x] for a batch of inputs.

    Parameters
    ----------
    terms : GMRTerms
        From :func:`gmr_terms`.
    X : array-like of shape (n_samples, n_in)

    Returns
    -------
    Y : ndarray of shape (n_samples, n_out)
    """
    X = as_2d_float(X, "X", n_cols=terms.mean_in.shape[1])
    XT = np.ascontiguousarray(X.T)
    with np.errstate(over="ignore", invalid="ignore"):  # far states overflow here; handled just below
        gates = _log_gates_t(terms, XT)
    top = gates.max(axis=0)
    far = ~np.isfinite(top)
    if far.any():
        # the squared Mahalanobis distances overflowed (|x| beyond ~1e154): gate on the same
        # direction at 1e150, where the quadratic terms alone already decide the responsibilities
        Xf = XT[:, far]
        gates[:, far] = _log_gates_t(terms, Xf * (1e150 / np.max(np.abs(Xf), axis=0)))
        top = gates.max(axis=0)
    gates -= top  # log-sum-exp shift: the largest gate becomes exp(0) = 1, never 0/0
    # exp() of very negative numbers takes a slow (subnormal) path, 7x slower far from the data;
    # gates below e^-700 relative to the largest contribute nothing in double precision anyway
    np.maximum(gates, -700.0, out=gates)
    np.exp(gates, out=gates)
    gates /= gates.sum(axis=0)
    K, m, d = terms.gain.shape
    # Far from the data A_k x overflows where a gate is exactly 0, and 0 * inf is NaN. The local
    # models are affine, so evaluate them on x / s (s = max(1, max|x|)) and scale the mixture back:
    # the result is exact up to rounding, NaN never appears, and it overflows only where the true
    # velocity is beyond the float64 range.
    scale = np.maximum(1.0, np.max(np.abs(XT), axis=0)) if XT.size else np.ones(XT.shape[1])
    scaled = scale > 1e150
    if scaled.any():
        Y = np.empty((m, XT.shape[1]))
        for cols, s in ((~scaled, None), (scaled, scale[scaled])):
            if not cols.any():
                continue
            Xc = XT[:, cols] if s is None else XT[:, cols] / s
            off = terms.offset.reshape(K * m, 1) if s is None else terms.offset.reshape(K * m, 1) / s
            local = (terms.gain.reshape(K * m, d) @ Xc + off).reshape(K, m, Xc.shape[1])
            Yc = np.einsum("kn,kmn->mn", gates[:, cols], local)
            with np.errstate(over="ignore"):
                Y[:, cols] = Yc if s is None else Yc * s
        return Y.T
    local = (terms.gain.reshape(K * m, d) @ XT + terms.offset.reshape(K * m, 1)).reshape(K, m, XT.shape[1])
    Y = np.einsum("kn,kmn->mn", gates, local)
    return Y.T


# ----------------------------------------------------------------------------------------------
# CasADi twin. Inputs are d x N matrices (one column per sample): every operation is a 1 x N row
# operation, which is what makes an MX graph of the SEDS objective small and fast (see the NLP
# structure notes in seds_opt.seds.problem).
# ----------------------------------------------------------------------------------------------


def casadi_log_gaussian(X, mean, chol_rows):
    """Row of log N(x_n; mean, L L^T) for the columns x_n of ``X``.

    Parameters
    ----------
    X : casadi matrix of shape (d, N)
    mean : sequence of d casadi scalars
    chol_rows : sequence of d sequences
        ``chol_rows[i][j]`` for ``j <= i`` is the lower-triangular Cholesky factor entry L_ij.

    Returns
    -------
    log_p : casadi row of shape (1, N)
    """
    d = len(mean)
    z = []
    for i in range(d):
        acc = X[i, :] - mean[i]
        for j in range(i):
            acc = acc - chol_rows[i][j] * z[j]
        z.append(acc / chol_rows[i][i])
    sq = z[0] * z[0]
    for i in range(1, d):
        sq = sq + z[i] * z[i]
    log_det = 0
    for i in range(d):
        log_det = log_det + ca.log(chol_rows[i][i])
    return -0.5 * sq - log_det - 0.5 * d * LOG_2PI


def casadi_logsumexp_rows(rows):
    """Column-wise log-sum-exp of a list of 1 x N rows, and the normalised exponentials.

    Returns
    -------
    lse : casadi row (1, N)
    weights : list of rows, ``exp(row_k - lse)``
    """
    m = rows[0]
    for r in rows[1:]:
        m = ca.fmax(m, r)
    exps = [ca.exp(r - m) for r in rows]
    total = exps[0]
    for e in exps[1:]:
        total = total + e
    lse = m + ca.log(total)
    return lse, [e / total for e in exps]


def casadi_gmr(X, log_priors, means_in, chols_in, gains, offsets=None):
    """Symbolic GMR of a mixture given by its input blocks and local linear models.

    Parameters
    ----------
    X : casadi matrix of shape (d, N)
    log_priors : sequence of K casadi scalars
    means_in : sequence of K sequences of d scalars
    chols_in : sequence of K lower-triangular Cholesky factors given as row lists (see
        :func:`casadi_log_gaussian`)
    gains : sequence of K casadi matrices of shape (m, d)
    offsets : sequence of K casadi column vectors of length m, optional (default zero)

    Returns
    -------
    Y : casadi matrix of shape (m, N)
    h : list of K rows of responsibilities
    """
    K = len(log_priors)
    rows = [log_priors[k] + casadi_log_gaussian(X, means_in[k], chols_in[k]) for k in range(K)]
    _, h = casadi_logsumexp_rows(rows)
    n_cols = X.shape[1]
    Y = 0
    for k in range(K):
        local = ca.mtimes(gains[k], X)
        if offsets is not None:
            local = local + ca.repmat(offsets[k], 1, n_cols)
        Y = Y + ca.repmat(h[k], local.shape[0], 1) * local
    return Y, h


def casadi_gmr_of_terms(terms: GMRTerms, x):
    """Symbolic GMR of one state ``x`` (casadi column of length n_in) from numeric :class:`GMRTerms`.

    The CasADi twin of :func:`gmr_single_state` (tested against it): the numbers are constants of
    the graph, so CasADi can expand it into a small SX function.
    """
    K = terms.mean_in.shape[0]
    rows = []
    for k in range(K):
        z = ca.mtimes(ca.DM(terms.whiten[k]), x - ca.DM(terms.mean_in[k]))
        rows.append(float(terms.log_weight[k]) - 0.5 * ca.sumsqr(z))
    _, weights = casadi_logsumexp_rows(rows)  # the log-sum-exp shift, so far states never give 0/0
    y = 0
    for k in range(K):
        y = y + weights[k] * (ca.mtimes(ca.DM(terms.gain[k]), x) + ca.DM(terms.offset[k]))
    return y


def gmr_function(gmm: GMM, n_in: int, n_points: int = 1) -> ca.Function:
    """A CasADi Function ``Y = f(X)`` evaluating GMR of ``gmm`` on ``n_points`` columns.

    Parameters
    ----------
    gmm : GMM
    n_in : int
        Number of input dimensions.
    n_points : int
        Number of columns of the input (samples are columns, as in CasADi).

    Returns
    -------
    f : casadi.Function mapping a (n_in, n_points) matrix to (n_out, n_points)
    """
    terms = gmr_terms(gmm, n_in)
    X = ca.MX.sym("X", n_in, n_points)
    K = gmm.n_components
    chols = []
    for k in range(K):
        L = np.linalg.cholesky(gmm.covariances[k, :n_in, :n_in])
        chols.append([[ca.DM(L[i, j]) for j in range(i + 1)] for i in range(n_in)])
    Y, _ = casadi_gmr(
        X,
        [ca.DM(np.log(max(p, 1e-300))) for p in gmm.priors],
        [[ca.DM(v) for v in terms.mean_in[k]] for k in range(K)],
        chols,
        [ca.DM(terms.gain[k]) for k in range(K)],
        [ca.DM(terms.offset[k]) for k in range(K)],
    )
    return ca.Function("gmr", [X], [Y], ["X"], ["Y"])
