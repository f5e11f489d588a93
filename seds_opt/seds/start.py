"""Where a SEDS fit starts: the EM mixture, and gains (and a P) strictly inside the feasible set.

The estimator (:mod:`seds_opt.seds.estimator`) runs EM here (the deterministic time-split start in
numpy, or scikit-learn's k-means start), projects the EM or least-squares gains onto the stability
constraint with margin (first order, :func:`_project_gain`), or, for a second-order model, finds one
linear model of the data with its Lyapunov P and pulls every component's gains towards it until that P
certifies them (:func:`_second_order_start`).
"""

from __future__ import annotations

import numpy as np

from .._validation import as_2d_float, check_int
from ..certify import lyapunov_rate_eigenvalues
from ..exceptions import DemonstrationError, DimensionError, InvalidValueError, SolverError

__all__ = ["demonstration_phase", "select_n_components", "SECOND_ORDER_DATA_TOLERANCE"]


def demonstration_phase(groups) -> np.ndarray:
    """Position of every sample within its demonstration, in ``[0, 1)``.

    Parameters
    ----------
    groups : array-like of shape (n_samples,)
        Demonstration index of each sample; the samples of one demonstration are in time order
        (they need not be contiguous).

    Returns
    -------
    phase : ndarray of shape (n_samples,)
        ``i / L`` for the ``i``-th of the ``L`` samples of a demonstration.
    """
    groups = np.asarray(groups)
    if groups.ndim != 1:
        raise DimensionError(f"groups must be 1-D, got shape {groups.shape}")
    if groups.dtype.kind in "fc" and not np.all(np.isfinite(groups)):
        raise InvalidValueError(f"groups holds a non-finite value at index "
                                f"{int(np.flatnonzero(~np.isfinite(groups))[0])}")
    phase = np.empty(groups.shape[0])
    for g in np.unique(groups):
        idx = np.flatnonzero(groups == g)
        phase[idx] = np.arange(idx.size) / idx.size
    return phase


def _time_split_start(Z: np.ndarray, phase: np.ndarray, n_components: int):
    """Weights, means and precisions of K consecutive, equally long pieces of every demonstration."""
    seg = np.minimum((phase * n_components).astype(int), n_components - 1)
    D = Z.shape[1]
    weights, means, precisions = [], [], []
    for j in range(n_components):
        Zj = Z[seg == j]
        if Zj.shape[0] == 0:
            raise DemonstrationError(
                f"init='time' needs a demonstration with at least n_components = {n_components} samples; "
                f"piece {j} of every demonstration is empty")
        mean = Zj.mean(axis=0)
        r = Zj - mean
        # the floor (data are scaled to unit RMS) keeps a short or straight piece's covariance invertible
        cov = r.T @ r / Zj.shape[0] + 1e-3 * np.eye(D)
        weights.append(Zj.shape[0])
        means.append(mean)
        precisions.append(np.linalg.inv(cov))
    weights = np.asarray(weights, dtype=float)
    return weights / weights.sum(), np.asarray(means), np.asarray(precisions)


#: EM's covariance regularisation when none is given (scikit-learn's default; the data are scaled to unit RMS)
EM_REG_COVAR = 1e-6


def _fit_em(Z: np.ndarray, n_components: int, random_state, phase=None, reg_covar: float = EM_REG_COVAR):
    """EM joint GMM from k-means (``phase=None``) or from a split of every demonstration in time.

    The split start runs our numpy EM (:mod:`seds_opt.em`, scikit-learn's algorithm step for step)
    and so does not import scikit-learn, whose import was most of a cold fit; k-means is
    scikit-learn's.
    """
    if phase is not None:
        from ..em import fit_gaussian_mixture

        w, m, p = _time_split_start(Z, phase, n_components)
        return fit_gaussian_mixture(Z, w, m, p, reg_covar=reg_covar, max_iter=500)
    return _sklearn_mixture(Z, n_components, random_state, reg_covar=reg_covar).fit(Z)


def _sklearn_mixture(Z: np.ndarray, n_components: int, random_state, phase=None, reg_covar: float = EM_REG_COVAR):
    """scikit-learn's GaussianMixture with SEDS's settings (k-means start, or the split in time)."""
    from sklearn.mixture import GaussianMixture

    start = {}
    if phase is not None:
        w, m, p = _time_split_start(Z, phase, n_components)
        start = {"weights_init": w, "means_init": m, "precisions_init": p}
    return GaussianMixture(
        n_components=n_components,
        covariance_type="full",
        reg_covar=reg_covar,
        max_iter=500,
        n_init=1,
        init_params="kmeans",
        random_state=random_state,
        **start,
    )


def select_n_components(Z, max_components: int = 15, *, random_state=0, phase=None,
                        reg_covar: float = EM_REG_COVAR) -> tuple[int, list[float]]:
    """Choose K by the Bayesian information criterion of an EM-fitted joint GMM.

    Parameters
    ----------
    Z : array-like of shape (n_samples, n_features)
        Joint (scaled) data ``[xi, xi_dot]``.
    max_components : int
        Largest K tried (smaller if the data cannot support it).
    random_state : int or None
        Seed of the k-means start of EM.
    phase : array-like of shape (n_samples,), optional
        Each sample's position in its demonstration (:func:`demonstration_phase`): EM then starts
        from a split of the demonstrations in time instead of k-means.
    reg_covar : float
        EM's covariance regularisation (the one the fit's own EM uses).

    Returns
    -------
    k_best : int
    bic : list of float
        BIC for K = 1 .. len(bic).
    """
    from ..parallel import current_runner

    Z = as_2d_float(Z, "Z")
    n, D = Z.shape
    per_component = D + D * (D + 1) // 2 + 1
    k_max = max(1, min(check_int(max_components, "max_components"), n // (2 * per_component)))
    tasks = [(Z, k, random_state, phase, reg_covar) for k in range(1, k_max + 1)]
    runner = current_runner()
    if runner is None:
        bic = [_bic_task(task) for task in tasks]
    else:  # one EM fit per task (seds_opt.parallel.use_runner)
        bic = runner.map(_bic_task, tasks, label="K selection (BIC)", unit="K", quiet=True)
    return int(np.argmin(bic)) + 1, bic


def _bic_task(task) -> float:
    """The BIC of one K: ``(Z, K, random_state, phase, reg_covar)`` -> float (a top-level function, to run as a
    task)."""
    Z, k, random_state, phase, reg_covar = task
    return float(_sklearn_mixture(Z, k, random_state, phase, reg_covar=reg_covar).fit(Z).bic(Z))


def _project_gain(A: np.ndarray, eps: float) -> np.ndarray:
    """Nearest (Frobenius) matrix whose symmetric part is <= -eps I; keeps the skew part."""
    S = 0.5 * (A + A.T)
    W = 0.5 * (A - A.T)
    lam, Q = np.linalg.eigh(S)
    return (Q * np.minimum(lam, -eps)) @ Q.T + W


#: Largest relative RMS mismatch between ``X_dot[:, :m]`` and ``X[:, m:]`` a second-order fit accepts.
SECOND_ORDER_DATA_TOLERANCE = 0.05


def _check_second_order_data(X: np.ndarray, X_dot: np.ndarray, attractor: np.ndarray) -> None:
    """A second-order model outputs x_dot as d/dt x: the data's first half of X_dot must be that."""
    m = X.shape[1] // 2
    if np.max(np.abs(attractor[m:])) > 0:
        raise InvalidValueError(f"structure='second_order' needs an attractor at rest (its velocity half 0), got "
                                f"attractor[{m}:] = {attractor[m:].tolist()}")
    scale = float(np.sqrt(np.mean(X[:, m:] ** 2)))
    mismatch = float(np.sqrt(np.mean((X_dot[:, :m] - X[:, m:]) ** 2))) / max(scale, 1e-300)
    if not mismatch <= SECOND_ORDER_DATA_TOLERANCE:
        raise InvalidValueError(
            f"structure='second_order' models d/dt x = x_dot exactly, so X_dot[:, :{m}] must be the velocity half "
            f"X[:, {m}:] of the states; their relative RMS mismatch is {mismatch:.3g} > "
            f"{SECOND_ORDER_DATA_TOLERANCE} (pass the states' own velocities, e.g. relative_states())")


def _lyapunov_margin(A: np.ndarray, P: np.ndarray) -> float:
    """Decay rate of ``sqrt(V)``: ``-max eig(P^-1/2 (A^T P + P A)/2 P^-1/2)``."""
    return -float(lyapunov_rate_eigenvalues(A[None], P)[0, -1])


def _second_order_start(candidates, fixed_gains, Xn, Vn, weight, eps: float, kappa: float):
    """Feasible second-order starts: gains with the fixed position rows and one P that certifies them all.

    A single gain ``A_g = [[0, r I], [-a I, -b I]]`` (``a, b > 0`` by weighted least squares on all
    samples, clamped, and sped up until ``sqrt(V)`` decays at 3 eps) gets ``P`` from the Lyapunov
    equation with the ``Q = diag(q I, I)`` of smallest condition number (python-control's ``lyap``).
    Each candidate's gains (position rows fixed) are then pulled towards ``A_g`` just enough,
    ``A_g + alpha (A_k - A_g)`` with the largest ``alpha`` in 1, 1/2, ..., 0, that this P certifies
    every component at margin 2 eps.

    Returns
    -------
    candidates : list of lists of (d, d) arrays
    P : ndarray of shape (d, d)
        det 1, condition number below ``kappa``.
    """
    import control

    d = Xn.shape[1]
    m = d // 2
    r = float(fixed_gains[0, m])
    # ddot x_n ~ -a x_n - b x_dot_n, one (a, b) for every axis
    w = np.sqrt(weight)[:, None]
    F = np.column_stack([Xn[:, :m].ravel(), Xn[:, m:].ravel()]) * np.repeat(w, m, axis=0)
    y = (Vn[:, m:] * w).ravel()
    coef = np.linalg.lstsq(F, y, rcond=None)[0]
    a, b = max(-float(coef[0]), 0.05 / r), max(-float(coef[1]), 0.1)
    I, Z = np.eye(m), np.zeros((m, m))
    best = None
    for _ in range(12):
        A_g = np.block([[Z, r * I], [-a * I, -b * I]])
        for q in np.geomspace(1e-3, 1e3, 25):
            P = np.asarray(control.lyap(A_g.T, np.block([[q * I, Z], [Z, I]])))
            P = 0.5 * (P + P.T)
            lam = np.linalg.eigvalsh(P)
            if lam[0] <= 0:
                continue
            P = P / np.prod(lam) ** (1.0 / d)
            cond = float(lam[-1] / lam[0])
            if cond < 0.5 * kappa and _lyapunov_margin(A_g, P) >= 3 * eps and (best is None or cond < best[0]):
                best = (cond, P, A_g)
        if best is not None:
            break
        a, b = 4 * a, 2 * b  # twice as fast (time scaling by 2): the margin doubles, P's shape is kept
    if best is None:
        raise SolverError(f"no second-order start: no P with condition number below {0.5 * kappa:g} certifies a "
                          f"linear model of the data at margin {3 * eps:g} (raise max_condition?)")
    _, P, A_g = best
    starts = []
    for gains in candidates:
        fixed = [np.where(np.isfinite(fixed_gains), fixed_gains, A) for A in gains]
        for alpha in [1.0 / 2**i for i in range(11)] + [0.0]:
            pulled = [A_g + alpha * (A - A_g) for A in fixed]
            if min(_lyapunov_margin(A, P) for A in pulled) >= 2 * eps:
                break
        starts.append(pulled)
    return starts, P
