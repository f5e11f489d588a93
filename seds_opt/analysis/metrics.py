"""Evaluation metrics for learned dynamical systems on LASA-style data.

The definitions follow the evaluation code of the stable-DS literature exactly (see
``lasa_and_metrics.md``, section 3), so numbers are comparable with published ones when
the same protocol (data split, subsampling, rollout settings) is used:

* :func:`velocity_rmse` -- the LPV-DS / ds-opt velocity RMSE, an RMS over the dimensions
  *at each point* followed by the mean over the points. (The ESDS variant, an RMS over the
  points of each demonstration, differs by about 1.8x on LASA; it is not implemented here.)
* :func:`direction_error` -- the LPV-DS velocity-direction error ``e_dot``.
* :func:`direction_cosines` -- its per-sample cosines between model and demonstration.
* :func:`direction_error_floor` -- the smallest ``e_dot`` that any model decreasing
  ``V = (xi - xi*)^T P (xi - xi*)`` can reach on given data (SEDS: ``P = I``).
* :func:`dtw_distance` -- classic, unnormalised dynamic time warping distance (DTWD).
* :func:`swept_error_area` -- the CLF-DM swept error area (SEA), 2-D only.
* :func:`final_distance` -- distance of a trajectory's last point to the attractor.

All functions validate their inputs and raise :class:`~seds_opt.exceptions.DimensionError`
for wrong shapes and ``ValueError`` for non-finite values, naming the argument.
"""

from __future__ import annotations

import numpy as np

from .._validation import as_1d_float, as_2d_float
from ..exceptions import DimensionError, InvalidValueError

__all__ = [
    "velocity_rmse",
    "direction_cosines",
    "direction_error",
    "direction_error_floor",
    "dtw_distance",
    "swept_error_area",
    "final_distance",
]


def _paired(predicted, measured) -> tuple[np.ndarray, np.ndarray]:
    """Validate two (M, D) arrays of equal shape."""
    predicted = as_2d_float(predicted, "predicted")
    measured = as_2d_float(measured, "measured")
    if predicted.shape != measured.shape:
        raise DimensionError(
            "predicted and measured must have the same shape (M, D), "
            f"got {predicted.shape} and {measured.shape}"
        )
    if predicted.shape[1] == 0:
        raise DimensionError("predicted and measured must have at least one column, got shape "
                             f"{predicted.shape}")
    return predicted, measured


def _unit_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows scaled to unit norm (zero rows stay zero) and a mask of the non-zero rows.

    Each row is first divided by its largest entry, so that the norm neither underflows
    (1e-170) nor overflows (1e160): a cosine does not depend on the scale.
    """
    peak = np.max(np.abs(a), axis=1, keepdims=True)
    nonzero = peak[:, 0] > 0.0
    scaled = np.divide(a, peak, out=np.zeros_like(a), where=peak > 0.0)
    norm = np.linalg.norm(scaled, axis=1, keepdims=True)
    return np.divide(scaled, norm, out=np.zeros_like(a), where=norm > 0.0), nonzero


def velocity_rmse(predicted, measured) -> float:
    """Velocity RMSE as defined by LPV-DS / ds-opt (``rmse_error.m``).

    .. math::

        \\mathrm{RMSE} = \\frac{1}{M} \\sum_{i=1}^{M}
            \\sqrt{\\frac{1}{D} \\lVert f(\\xi_i) - \\dot\\xi_i \\rVert^2}

    i.e. the root-mean-square over the ``D`` dimensions at each point, then the mean over
    the ``M`` points. In 2-D this equals ``mean ||e|| / sqrt(2)``.

    Parameters
    ----------
    predicted : array-like of shape (M, D)
        Model velocities ``f(xi_i)``.
    measured : array-like of shape (M, D)
        Demonstrated velocities ``xi_dot_i``.

    Returns
    -------
    rmse : float
        Non-negative, in the velocity unit of the data.

    Raises
    ------
    DimensionError
        If either input is not 2-D or their shapes differ.
    ValueError
        If either input holds non-finite values.
    """
    predicted, measured = _paired(predicted, measured)
    err = predicted - measured
    per_point = np.sqrt(np.sum(err * err, axis=1) / err.shape[1])
    return float(np.mean(per_point))


def direction_error(predicted, measured) -> float:
    """Velocity-direction error ``e_dot`` as defined by LPV-DS (``edot_error.m``).

    .. math::

        \\dot e = \\frac{1}{M} \\sum_{i=1}^{M}
            \\left| 1 - \\frac{f(\\xi_i)^\\top \\dot\\xi_i}
                             {\\lVert f(\\xi_i) \\rVert \\, \\lVert \\dot\\xi_i \\rVert} \\right|

    A point where either velocity has zero norm has an undefined (NaN) cosine; such a term
    counts as 0 but the point is still counted in ``M`` (the reference code replaces the
    NaN by 0 before averaging). The last sample of a LASA demonstration, whose velocity
    is exactly 0, is such a point.

    Parameters
    ----------
    predicted : array-like of shape (M, D)
        Model velocities ``f(xi_i)``.
    measured : array-like of shape (M, D)
        Demonstrated velocities ``xi_dot_i``.

    Returns
    -------
    e_dot : float
        In ``[0, 2]`` (up to rounding); 0 for parallel velocities, 1 for orthogonal ones and
        2 for opposite ones. No unit.

    Raises
    ------
    DimensionError
        If either input is not 2-D or their shapes differ.
    ValueError
        If either input holds non-finite values.
    """
    cosines = direction_cosines(predicted, measured)
    defined = ~np.isnan(cosines)  # exactly where the reference's dot / denom is not 0/0 = NaN
    terms = np.zeros(cosines.shape[0])
    terms[defined] = np.abs(1.0 - cosines[defined])
    return float(np.mean(terms))


def direction_cosines(predicted, measured) -> np.ndarray:
    """Per-sample cosine between model and demonstrated velocity, the terms of :func:`direction_error`.

    Parameters
    ----------
    predicted, measured : array-like of shape (M, D)
        As for :func:`direction_error`.

    Returns
    -------
    cosines : ndarray of shape (M,)
        ``f(xi_i)^T xi_dot_i / (|f(xi_i)| |xi_dot_i|)``; NaN where either velocity is zero.

    Raises
    ------
    DimensionError, ValueError
        As :func:`direction_error`.
    """
    predicted, measured = _paired(predicted, measured)
    p_hat, p_ok = _unit_rows(predicted)
    m_hat, m_ok = _unit_rows(measured)
    defined = p_ok & m_ok
    cosines = np.full(predicted.shape[0], np.nan)
    cosines[defined] = np.sum(p_hat[defined] * m_hat[defined], axis=1)
    return cosines


def direction_error_floor(X, measured, attractor=None, P=None) -> float:
    """Smallest ``e_dot`` reachable on ``(X, measured)`` by a DS that decreases a quadratic ``V``.

    A model for which ``V(xi) = (xi - xi*)^T P (xi - xi*)`` decreases along every trajectory has
    ``n(xi)^T f(xi) < 0`` with ``n = P (xi - xi*)``: its velocity lies in the open half-space
    facing the attractor. Where a demonstration moves away (``c = cos(n, xi_dot) > 0``), the
    closest such direction lies on the half-space's boundary, at a cosine of ``sqrt(1 - c^2)``
    to the demonstration, so that point's term of :func:`direction_error` is at least
    ``1 - sqrt(1 - c^2)``; elsewhere it can be 0. Every SEDS model decreases ``V`` with
    ``P = I``. The floor says how much of a shape's ``e_dot`` no SEDS model can remove.

    Parameters
    ----------
    X : array-like of shape (M, D)
        Demonstrated positions.
    measured : array-like of shape (M, D)
        Demonstrated velocities.
    attractor : array-like of shape (D,), optional
        ``xi*`` (default: the origin).
    P : array-like of shape (D, D), optional
        Symmetric positive-definite matrix of ``V`` (default: the identity, the SEDS case).

    Returns
    -------
    floor : float
        In ``[0, 1]``; points with a zero velocity or at the attractor count as 0, as in
        :func:`direction_error`.

    Raises
    ------
    DimensionError
        If the shapes do not match.
    ValueError
        If an input holds non-finite values or ``P`` is not symmetric positive definite.
    """
    X = as_2d_float(X, "X")
    measured = as_2d_float(measured, "measured")
    if X.shape != measured.shape:
        raise DimensionError(f"X and measured must have the same shape (M, D), got {X.shape} and {measured.shape}")
    D = X.shape[1]
    if D == 0:
        raise DimensionError(f"X and measured must have at least one column, got shape {X.shape}")
    attractor = np.zeros(D) if attractor is None else as_1d_float(attractor, "attractor", length=D)
    if P is None:
        P = np.eye(D)
    else:
        P = as_2d_float(P, "P")
        if P.shape != (D, D):
            raise DimensionError(f"P must have shape ({D}, {D}), got {P.shape}")
        if not np.allclose(P, P.T, rtol=1e-10, atol=1e-12 * np.abs(P).max()) or np.linalg.eigvalsh(P)[0] <= 0:
            raise InvalidValueError("P must be symmetric positive definite")
    offset = X - attractor
    # positive rescalings of the offsets and of P keep every normal's direction and avoid
    # under/overflow in the product
    offset = offset / max(float(np.abs(offset).max()), np.finfo(float).tiny)
    n_hat, n_ok = _unit_rows(offset @ (P / np.abs(P).max()))
    m_hat, m_ok = _unit_rows(measured)
    defined = n_ok & m_ok
    cos = np.zeros(X.shape[0])
    cos[defined] = np.sum(n_hat[defined] * m_hat[defined], axis=1)
    away = np.clip(cos, 0.0, 1.0)
    return float(np.mean(1.0 - np.sqrt(1.0 - away**2)))


def dtw_distance(a, b) -> float:
    """Classic dynamic time warping distance (DTWD) between two curves.

    The cumulative cost is

    .. math::

        D(i, j) = \\lVert a_i - b_j \\rVert
                  + \\min\\big(D(i-1, j),\\; D(i, j-1),\\; D(i-1, j-1)\\big),
        \\qquad D(1, 1) = \\lVert a_1 - b_1 \\rVert,

    and the distance is ``D(n_a, n_b)``: the unnormalised sum of Euclidean point distances
    along the optimal warping path, with no window constraint. This is the value of the
    ``dtw.m`` used by ds-opt, computed here with ``dtw-python`` and the ``symmetric1`` step
    pattern (its default ``symmetric2`` weights diagonal steps by 2 and gives a larger,
    different value). DTWD grows with the number of samples, so it is only comparable
    between results obtained with the same sampling protocol.

    Parameters
    ----------
    a : array-like of shape (n_a, D)
    b : array-like of shape (n_b, D)

    Returns
    -------
    distance : float
        Non-negative, in the length unit of the data; 0 for identical curves.

    Raises
    ------
    DimensionError
        If either input is not 2-D, or they have different numbers of columns.
    ValueError
        If either input holds non-finite values.
    """
    a = as_2d_float(a, "a")
    b = as_2d_float(b, "b")
    if a.shape[1] != b.shape[1]:
        raise DimensionError(
            f"a and b must have the same number of columns D, got shapes {a.shape} and {b.shape}"
        )
    import dtw  # dtw-python; imported here to keep ``import seds_opt.analysis.metrics`` light

    result = dtw.dtw(a, b, dist_method="euclidean", step_pattern="symmetric1", distance_only=True)
    return float(result.distance)


def _resample_by_arc_length(points: np.ndarray, n_points: int) -> np.ndarray:
    """Resample a polyline at ``n_points`` points equally spaced in arc length.

    Zero-length segments (repeated points, e.g. a converged rollout repeating its last
    state) are dropped first so that arc length is strictly increasing along the kept
    points. A polyline of zero total length resamples to copies of its first point.
    """
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate(([True], seg > 0.0))
    pts = points[keep]
    if pts.shape[0] == 1:
        return np.repeat(pts, n_points, axis=0)
    s = np.concatenate(([0.0], np.cumsum(seg[seg > 0.0])))
    s_new = np.linspace(0.0, s[-1], n_points)
    return np.column_stack([np.interp(s_new, s, pts[:, k]) for k in range(pts.shape[1])])


def swept_error_area(demo, reproduction) -> float:
    """Swept error area (SEA) between a demonstration and its reproduction (CLF-DM).

    .. math::

        \\mathrm{SEA} = \\sum_{t=1}^{T-1}
            A\\big(\\xi^t, \\xi^{t+1}, \\hat\\xi^{t+1}, \\hat\\xi^t\\big)

    where ``xi^t`` are the ``T`` demonstration points, ``xi_hat^t`` the reproduction
    **resampled equidistantly by arc length** to ``T`` points, and ``A`` the area of the
    quadrilateral with the vertices in that order.

    Choices made here (implementations in the literature differ):

    * ``A`` is the absolute value of the shoelace formula on the ordered vertices
      ``(demo_t, demo_{t+1}, repro_{t+1}, repro_t)``. Where the two curves cross inside a
      step the quadrilateral is a "bow-tie" and the shoelace gives the difference of its
      two lobes, not their sum; ESDS uses the convex hull of the four points instead,
      which is never smaller.
    * Before resampling, zero-length segments of the reproduction are dropped (a
      converged rollout repeats its last state); a reproduction of zero length is treated
      as ``T`` copies of its point. No penalty value is substituted (ESDS returns 1e6 when
      the arc length is not strictly increasing).
    * The demonstration itself is used as given, not resampled.

    The reproduction is expected to start from the demonstration's first point (the
    CLF-DM protocol); this is not checked. Sum over demonstrations to get the
    dataset-level SEA.

    Parameters
    ----------
    demo : array-like of shape (T, 2)
        Demonstrated positions, ``T >= 2``.
    reproduction : array-like of shape (n_r, 2)
        Reproduced positions (any number of points ``n_r >= 1``).

    Returns
    -------
    sea : float
        Non-negative, in length units squared.

    Raises
    ------
    DimensionError
        If either input is not of shape (n, 2) (SEA is only defined in the plane), or the
        demonstration has fewer than 2 points.
    ValueError
        If either input holds non-finite values.
    """
    demo = as_2d_float(demo, "demo", min_rows=2)
    reproduction = as_2d_float(reproduction, "reproduction")
    for name, arr in (("demo", demo), ("reproduction", reproduction)):
        if arr.shape[1] != 2:
            raise DimensionError(
                f"swept_error_area is defined for 2-D curves only: {name} must have shape (n, 2), "
                f"got {arr.shape}"
            )
    repro = _resample_by_arc_length(reproduction, demo.shape[0])
    # Vertices of every quadrilateral, shape (T-1, 4, 2), in order p_t, p_{t+1}, r_{t+1}, r_t.
    quad = np.stack([demo[:-1], demo[1:], repro[1:], repro[:-1]], axis=1)
    x, y = quad[..., 0], quad[..., 1]
    signed = 0.5 * np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1)
    return float(np.sum(np.abs(signed)))


def final_distance(trajectory, attractor) -> float:
    """Euclidean distance of a trajectory's last point to the attractor.

    Parameters
    ----------
    trajectory : array-like of shape (T, D)
        States of one rollout; only the last row is used.
    attractor : array-like of shape (D,)
        The target ``xi*``.

    Returns
    -------
    distance : float
        ``||trajectory[-1] - attractor||``.

    Raises
    ------
    DimensionError
        If ``trajectory`` is not 2-D or ``attractor`` does not have length D.
    ValueError
        If either input holds non-finite values.
    """
    trajectory = as_2d_float(trajectory, "trajectory")
    attractor = as_1d_float(attractor, "attractor", length=trajectory.shape[1])
    return float(np.linalg.norm(trajectory[-1] - attractor))
