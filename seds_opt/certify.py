"""The stability certificate every fitted model must pass.

SEDS' sufficient condition for global asymptotic stability of ``xi*`` with the Lyapunov
function ``V = (xi - xi*)^T (xi - xi*)`` is, for every component k,

* ``b_k + A_k xi* = 0`` (every local model vanishes at the attractor), and
* ``(A_k + A_k^T)/2`` negative definite; we require its largest eigenvalue ``<= -margin``.

The certificate recomputes ``A_k`` and ``b_k`` from the stored GMM (so it applies equally to
loaded or imported models) and adds numerical evidence: rollouts from given starts must
reach the attractor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._validation import as_2d_float, check_positive
from .exceptions import InvalidTypeError, InvalidValueError
from .model import DSModel
from .rollout import converge_adaptive

__all__ = ["StabilityCertificate", "certify", "symmetric_part_eigenvalues"]


def symmetric_part_eigenvalues(A: np.ndarray) -> np.ndarray:
    """Eigenvalues of ``(A_k + A_k^T)/2`` for each k, ascending; shape (K, d)."""
    A = np.asarray(A, dtype=float)
    return np.linalg.eigvalsh(0.5 * (A + np.swapaxes(A, -1, -2)))


@dataclass(frozen=True)
class StabilityCertificate:
    """Outcome of :func:`certify`.

    Attributes
    ----------
    passed : bool
        Every check holds.
    margin : float
        Required bound: ``max eig((A_k + A_k^T)/2) <= -margin`` (units of 1/time).
    max_sym_eigenvalues : ndarray of shape (K,)
        Largest eigenvalue of the symmetric part of each ``A_k``.
    b_residuals : ndarray of shape (K,)
        ``||b_k + A_k xi*||`` (units of velocity).
    b_tolerance : float
    failing_components : tuple of int
        Components that violate the eigenvalue or the b condition.
    rollouts_converged : ndarray of bool, shape (n_starts,)
    rollout_final_distance : ndarray of shape (n_starts,)
    rollout_tolerance : float
        Distance to the attractor a rollout had to reach.
    rollout_time_to_converge : ndarray of shape (n_starts,)
        First time each rollout met the tolerance (``inf`` if never).
    reasons : tuple of str
        Human-readable list of what failed (empty if passed).
    """

    passed: bool
    margin: float
    max_sym_eigenvalues: np.ndarray
    b_residuals: np.ndarray
    b_tolerance: float
    failing_components: tuple
    rollouts_converged: np.ndarray
    rollout_final_distance: np.ndarray
    rollout_tolerance: float
    rollout_time_to_converge: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reasons: tuple = field(default=())

    @property
    def worst_eigenvalue(self) -> float:
        """The largest symmetric-part eigenvalue over all components."""
        return float(np.max(self.max_sym_eigenvalues))

    def summary(self) -> dict:
        """JSON-ready summary."""
        return {
            "passed": self.passed,
            "margin": self.margin,
            "max_sym_eigenvalue": self.worst_eigenvalue,
            "max_sym_eigenvalues": self.max_sym_eigenvalues.tolist(),
            "max_b_residual": float(np.max(self.b_residuals)),
            "failing_components": list(self.failing_components),
            "rollouts": int(self.rollouts_converged.size),
            "rollouts_converged": int(np.sum(self.rollouts_converged)),
            "max_rollout_final_distance": float(np.max(self.rollout_final_distance, initial=0.0)),
            "rollout_tolerance": self.rollout_tolerance,
            "max_time_to_converge": float(np.max(self.rollout_time_to_converge, initial=0.0)),
            "reasons": list(self.reasons),
        }


def _single_state_field(model: DSModel):
    """``model.predict`` for one state at a time, as the adaptive rollouts call it.

    The same GMR (log-sum-exp gates, local linear models from the model's own terms) without the
    batch machinery and input validation, which cost more than the arithmetic for a single state:
    ~20 us instead of ~45 us per call, ~1200 calls per certificate on LASA. A non-finite state
    raises ValueError like ``predict`` does (the rollout counts it as not converged).
    """
    terms = model._terms
    K, d = terms.mean_in.shape
    whiten = terms.whiten.reshape(K * d, d)
    shift = np.einsum("kij,kj->ki", terms.whiten, terms.mean_in).reshape(K * d)
    gain = terms.gain.reshape(-1, d)
    m = terms.gain.shape[1]
    offset = terms.offset.reshape(K * m)
    log_weight = terms.log_weight

    def f(x):
        x = np.asarray(x, dtype=float).reshape(d)
        if not np.all(np.isfinite(x)):
            raise InvalidValueError("non-finite state in a rollout")
        z = (whiten @ x - shift).reshape(K, d)
        gates = log_weight - 0.5 * np.einsum("ki,ki->k", z, z)
        gates = np.exp(np.maximum(gates - gates.max(), -700.0))  # see gmm.gmr_predict
        local = (gain @ x + offset).reshape(K, m)
        return (gates @ local / gates.sum())[None]

    return f


def certify(
    model: DSModel,
    starts=None,
    *,
    margin: float = 0.0,
    tol: float | None = None,
    b_tol: float | None = None,
    t_max: float | None = None,
) -> StabilityCertificate:
    """Check the SEDS stability condition of ``model`` and, if ``starts`` are given, its rollouts.

    Parameters
    ----------
    model : DSModel
    starts : array-like of shape (n_starts, d), optional
        Initial states (e.g. the demonstration starts) whose rollouts must reach the attractor.
    margin : float
        Required ``max eig((A_k + A_k^T)/2) <= -margin``; 0 checks plain negative definiteness
        (the eigenvalue must then be strictly negative).
    tol : float, optional
        Distance to the attractor that counts as converged; default ``1e-3`` times the largest
        distance of a start to the attractor.
    b_tol : float, optional
        Tolerance on ``||b_k + A_k xi*||``; default ``1e-8`` times a velocity scale of the model.
    t_max : float, optional
        Integration horizon of the rollouts (adaptive LSODA). Default: 1.5 times the time the
        Lyapunov bound guarantees, ``ln(r0 / tol) / rate`` with the guaranteed decay rate
        ``rate = max(margin, -max_k max eig((A_k + A_k^T)/2))`` of ``||xi - xi*||``.

    Returns
    -------
    StabilityCertificate
    """
    if not isinstance(model, DSModel):
        raise InvalidTypeError(f"model must be a DSModel, got {type(model).__name__}")
    margin = check_positive(margin, "margin", allow_zero=True)
    A, b, xs = model.A, model.b, model.attractor
    max_eig = symmetric_part_eigenvalues(A)[:, -1]
    b_res = np.linalg.norm(b + np.einsum("kij,j->ki", A, xs), axis=1)
    norm_A = float(np.max(np.linalg.norm(A, ord=2, axis=(1, 2))))
    spread = float(np.max(np.linalg.norm(model.gmm.means[:, : model.n_dims] - xs, axis=1), initial=0.0))
    if b_tol is None:
        b_tol = 1e-8 * max(1.0, norm_A * (spread + float(np.linalg.norm(xs))))
    else:
        b_tol = check_positive(b_tol, "b_tol", allow_zero=True)  # finite: inf or NaN would pass any b
    reasons = []
    bad_eig = max_eig > -margin if margin > 0 else max_eig >= 0
    bad_b = b_res > b_tol
    failing = tuple(int(k) for k in np.flatnonzero(bad_eig | bad_b))
    for k in np.flatnonzero(bad_eig):
        reasons.append(f"component {k}: max eig((A+A^T)/2) = {max_eig[k]:.6g} > -margin = {-margin:.6g}")
    for k in np.flatnonzero(bad_b):
        reasons.append(f"component {k}: ||b + A xi*|| = {b_res[k]:.3g} > {b_tol:.3g}")

    if starts is None:
        converged = np.zeros(0, dtype=bool)
        final = np.zeros(0)
        t_conv = np.zeros(0)
        tol_used = float("nan") if tol is None else float(tol)
    else:
        starts = as_2d_float(starts, "starts", n_cols=model.n_dims)
        reach = float(np.max(np.linalg.norm(starts - xs, axis=1)))
        tol_used = check_positive(tol, "tol") if tol is not None else max(1e-3 * reach, 1e-12)
        rate = max(margin, -float(np.max(max_eig)))
        if t_max is None:
            t_max = 1.5 * np.log(max(reach, tol_used * 1.0001) / tol_used) / rate if rate > 0 else 1e3
        converged, final, t_conv = converge_adaptive(_single_state_field(model), starts, attractor=xs,
                                                     tol=tol_used, t_max=float(t_max))
        n_bad = int(np.sum(~converged))
        if n_bad:
            reasons.append(
                f"{n_bad} of {converged.size} rollouts did not reach the attractor within {tol_used:.3g} "
                f"by t = {t_max:.4g} (worst final distance {float(np.max(final)):.3g})"
            )
    return StabilityCertificate(
        passed=not reasons,
        margin=margin,
        max_sym_eigenvalues=max_eig,
        b_residuals=b_res,
        b_tolerance=float(b_tol),
        failing_components=failing,
        rollouts_converged=converged,
        rollout_final_distance=final,
        rollout_tolerance=tol_used,
        rollout_time_to_converge=t_conv,
        reasons=tuple(reasons),
    )
