"""The stability certificate every fitted model must pass.

The sufficient condition for global asymptotic stability of ``xi*`` with the Lyapunov function
``V = (xi - xi*)^T P (xi - xi*)`` (``P`` the model's own, the identity for classic SEDS) is, for
every component k,

* ``b_k + A_k xi* = 0`` (every local model vanishes at the attractor), and
* ``(A_k^T P + P A_k)/2`` negative definite relative to ``P``: we require the largest eigenvalue of
  ``P^-1/2 (A_k^T P + P A_k)/2 P^-1/2`` to be ``<= -margin``. It is the slowest decay rate of
  ``sqrt(V)`` under component k alone; with ``P = I`` it is the largest eigenvalue of
  ``(A_k + A_k^T)/2``, SEDS' condition. Since V is a common Lyapunov function of every local model,
  it decreases along the GMR mixture too (the responsibilities are non-negative and sum to 1).

The certificate recomputes ``A_k`` and ``b_k`` from the stored GMM (so it applies equally to
loaded or imported models) and adds numerical evidence: rollouts from given starts must
reach the attractor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._linalg import generalized_eigvalsh
from ._validation import as_2d_float, check_positive
from .exceptions import InvalidTypeError, InvalidValueError
from .model import STRUCTURE_TOLERANCE, DSModel
from .rollout import converge_adaptive

__all__ = ["StabilityCertificate", "certify", "symmetric_part_eigenvalues", "lyapunov_rate_eigenvalues",
           "consistency_residual"]


def symmetric_part_eigenvalues(A: np.ndarray) -> np.ndarray:
    """Eigenvalues of ``(A_k + A_k^T)/2`` for each k, ascending; shape (K, d)."""
    A = np.asarray(A, dtype=float)
    return np.linalg.eigvalsh(0.5 * (A + np.swapaxes(A, -1, -2)))


def lyapunov_rate_eigenvalues(A: np.ndarray, P=None) -> np.ndarray:
    """Eigenvalues of ``P^-1/2 (A_k^T P + P A_k)/2 P^-1/2`` for each k, ascending; shape (K, d).

    Computed as the generalised symmetric eigenproblem ``(A^T P + P A)/2 v = lambda P v``. With
    ``P`` None or the identity these are exactly the eigenvalues of ``(A_k + A_k^T)/2``.
    """
    A = np.asarray(A, dtype=float)
    if P is None or np.array_equal(P, np.eye(A.shape[-1])):
        return symmetric_part_eigenvalues(A)
    P = np.asarray(P, dtype=float)
    M = 0.5 * (np.swapaxes(A, -1, -2) @ P + P @ A)
    return generalized_eigvalsh(0.5 * (M + np.swapaxes(M, -1, -2)), P)


@dataclass(frozen=True)
class StabilityCertificate:
    """Outcome of :func:`certify`.

    Attributes
    ----------
    passed : bool
        Every check holds.
    margin : float
        Required bound: ``max eig(P^-1/2 (A_k^T P + P A_k)/2 P^-1/2) <= -margin`` (units of 1/time).
    max_sym_eigenvalues : ndarray of shape (K,)
        That largest eigenvalue for each ``A_k`` (with ``P = I``: of the symmetric part of ``A_k``).
    b_residuals : ndarray of shape (K,)
        ``||b_k + A_k xi*||`` (units of velocity).
    b_tolerance : float
        The base tolerance on ``||b_k + A_k xi*||``; component k is allowed that plus the round-off of
        reading ``A_k`` back from its covariances (``b_tolerances``).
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
    lyapunov: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    """``P`` of the certified ``V = (xi - xi*)^T P (xi - xi*)``."""
    lyapunov_is_identity: bool = True
    lyapunov_condition: float = 1.0
    """Condition number of ``P``."""
    structure: str = "first_order"
    """The model's structure (:data:`seds_opt.model.STRUCTURES`)."""
    consistency_residual: float = float("nan")
    """Second order: ``max |f(xi)[:m] - (x_dot - x_dot*)| / max(1, |x_dot|)`` over the checked states
    (the rollout starts and the GMM's means, each with velocity-perturbed copies); NaN for first order."""
    position_gain_deviation: float = float("nan")
    """Second order: deviation of the stored gains' position rows from ``[0, I]`` (relative)."""
    b_tolerances: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Per component, shape (K,): ``b_tolerance`` plus ``16 eps cond(Sigma_x^k) ||A_k|| (||mu_x^k|| +
    ||xi*||)``, the round-off of ``A_k = Sigma_xdot_x Sigma_x^-1`` carried into the residual."""
    input_conditions: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Condition number of each component's input covariance ``Sigma_x^k``, shape (K,)."""

    @property
    def worst_eigenvalue(self) -> float:
        """The largest symmetric-part eigenvalue over all components."""
        return float(np.max(self.max_sym_eigenvalues))

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {
            "passed": self.passed,
            "margin": self.margin,
            "max_sym_eigenvalue": self.worst_eigenvalue,
            "max_sym_eigenvalues": self.max_sym_eigenvalues.tolist(),
            "max_b_residual": float(np.max(self.b_residuals)),
            "max_input_condition": float(np.max(self.input_conditions, initial=0.0)),
            "failing_components": list(self.failing_components),
            "rollouts": int(self.rollouts_converged.size),
            "rollouts_converged": int(np.sum(self.rollouts_converged)),
            "max_rollout_final_distance": float(np.max(self.rollout_final_distance, initial=0.0)),
            "rollout_tolerance": self.rollout_tolerance,
            "max_time_to_converge": float(np.max(self.rollout_time_to_converge, initial=0.0)),
            "lyapunov": "identity" if self.lyapunov_is_identity else self.lyapunov.tolist(),
            "lyapunov_condition": self.lyapunov_condition,
            "structure": self.structure,
            **({"consistency_residual": self.consistency_residual,
                "position_gain_deviation": self.position_gain_deviation} if self.structure == "second_order" else {}),
            "reasons": list(self.reasons),
        }


def _batch_field(model: DSModel):
    """``model.predict`` for the stacked rollouts (``converge_adaptive(..., vectorized=True)``).

    One small-batch GMR (:func:`seds_opt.gmm.gmr_single_state` on a batch) for all starts still on
    their way: about the cost of one single-state call, instead of one per start. A non-finite
    state or velocity raises ValueError (the rollout counts it as not converged).
    """
    from .gmm import gmr_single_state

    field = gmr_single_state(model.terms)

    def f(X):
        if not np.all(np.isfinite(X)):
            raise InvalidValueError("non-finite state in a rollout")
        Y = field(X)
        if not np.all(np.isfinite(Y)):
            raise InvalidValueError("non-finite velocity in a rollout")
        return Y

    return f


#: Largest condition number of a component's input covariance ``Sigma_x^k`` a certified model may have.
#: GMR reads ``A_k`` back from the stored covariances as ``Sigma_xdot_x Sigma_x^-1``, which loses ~eps
#: cond(Sigma_x) of relative accuracy, differently with each LAPACK's rounding: at 1e10 that is ~2e-6,
#: far inside the eigenvalue margins; beyond it the checks on A_k say more about the host than the
#: model. LASA Saeghe (identity, K = 6) had a dead component (prior at its bound) whose Sigma_x
#: collapsed to cond 8.9e13: its b_k check passed on one host and failed on another. SEDS fits floor
#: Sigma_x at a tenth of this bound (:data:`FIT_INPUT_CONDITION`, room for the round-off of cond
#: itself); of the 511 components of the other committed models none exceeds 1.4e8.
MAX_INPUT_CONDITION = 1e10

#: The condition number SEDS fits floor every component's ``Sigma_x`` at (see above).
FIT_INPUT_CONDITION = MAX_INPUT_CONDITION / 10

#: Largest relative ``|f[:m] - x_dot|`` a second-order model may show (round-off of the GMR sum).
CONSISTENCY_TOLERANCE = 1e-12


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
        Required ``max eig(P^-1/2 (A_k^T P + P A_k)/2 P^-1/2) <= -margin`` with the model's ``P``
        (``model.lyapunov``); 0 checks plain negative definiteness (strictly negative eigenvalue).
    tol : float, optional
        Distance to the attractor that counts as converged; default ``1e-3`` times the largest
        distance of a start to the attractor.
    b_tol : float, optional
        Tolerance on ``||b_k + A_k xi*||``; default ``1e-8`` times a velocity scale of the model.
    t_max : float, optional
        Integration horizon of the rollouts (adaptive Runge-Kutta). Default: 1.5 times the time the
        Lyapunov bound guarantees, ``ln(sqrt(cond P) r0 / tol) / rate`` with the guaranteed decay
        rate ``rate = max(margin, -max_k max eig(...))`` of ``sqrt(V)`` (``||xi - xi*|| <=
        sqrt(cond P) ||xi_0 - xi*|| exp(-rate t)``).

    Returns
    -------
    StabilityCertificate
    """
    if not isinstance(model, DSModel):
        raise InvalidTypeError(f"model must be a DSModel, got {type(model).__name__}")
    margin = check_positive(margin, "margin", allow_zero=True)
    A, b, xs = model.A, model.b, model.attractor
    P = np.asarray(model.lyapunov)
    identity = model.lyapunov_is_identity
    max_eig = lyapunov_rate_eigenvalues(A, P)[:, -1]
    p_eigs = np.linalg.eigvalsh(P)
    cond = float(p_eigs[-1] / p_eigs[0])
    b_res = np.linalg.norm(b + np.einsum("kij,j->ki", A, xs), axis=1)
    norm_A = float(np.max(np.linalg.norm(A, ord=2, axis=(1, 2))))
    spread = float(np.max(np.linalg.norm(model.gmm.means[:, : model.n_dims] - xs, axis=1), initial=0.0))
    d = model.n_dims
    input_cond = np.linalg.cond(model.gmm.covariances[:, :d, :d])
    if b_tol is None:
        b_tol = 1e-8 * max(1.0, norm_A * (spread + float(np.linalg.norm(xs))))
        # reading A_k back from the covariances loses ~eps cond(Sigma_x) of relative accuracy, with
        # the rounding of the LAPACK at hand: a residual within that is all a stored model can show
        roundoff = 16 * np.finfo(float).eps * input_cond * np.linalg.norm(A, ord=2, axis=(1, 2)) * (
            np.linalg.norm(model.gmm.means[:, :d], axis=1) + float(np.linalg.norm(xs)))
        b_tols = b_tol + roundoff
    else:
        b_tol = check_positive(b_tol, "b_tol", allow_zero=True)  # finite: inf or NaN would pass any b
        b_tols = np.full(A.shape[0], b_tol)
    reasons = []
    bad_eig = max_eig > -margin if margin > 0 else max_eig >= 0
    bad_b = b_res > b_tols
    bad_cond = ~(input_cond <= MAX_INPUT_CONDITION)
    failing = tuple(int(k) for k in np.flatnonzero(bad_eig | bad_b | bad_cond))
    what = "max eig((A+A^T)/2)" if identity else "max eig(P^-1/2 (A^T P + P A)/2 P^-1/2)"
    for k in np.flatnonzero(bad_eig):
        reasons.append(f"component {k}: {what} = {max_eig[k]:.6g} > -margin = {-margin:.6g}")
    for k in np.flatnonzero(bad_b):
        reasons.append(f"component {k}: ||b + A xi*|| = {b_res[k]:.3g} > {b_tols[k]:.3g}")
    for k in np.flatnonzero(bad_cond):
        reasons.append(f"component {k}: its input covariance has condition number {input_cond[k]:.3g} > "
                       f"{MAX_INPUT_CONDITION:g}, so A_k cannot be read back from it accurately enough to "
                       "certify (refit: fits floor it)")

    consistency, deviation = float("nan"), float("nan")
    if model.structure == "second_order":
        consistency, deviation = _consistency(model, starts)
        if not consistency <= CONSISTENCY_TOLERANCE:
            reasons.append(f"second-order model: its position outputs differ from x_dot by {consistency:.3g} "
                           f"(relative) > {CONSISTENCY_TOLERANCE:g}")
        if not deviation <= STRUCTURE_TOLERANCE:
            reasons.append(f"second-order model: the stored gains' position rows differ from [0, I] by "
                           f"{deviation:.3g} > {STRUCTURE_TOLERANCE:g}")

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
            # ||x(t)|| <= sqrt(cond P) ||x0|| exp(-rate t): the bound's time to reach tol, and half again
            overshoot = np.sqrt(cond)
            t_max = 1.5 * np.log(max(overshoot * reach, tol_used * 1.0001) / tol_used) / rate if rate > 0 else 1e3
        converged, final, t_conv = converge_adaptive(_batch_field(model), starts, attractor=xs,
                                                     tol=tol_used, t_max=float(t_max), vectorized=True)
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
        lyapunov=P.copy(),
        lyapunov_is_identity=identity,
        lyapunov_condition=cond,
        structure=model.structure,
        consistency_residual=consistency,
        position_gain_deviation=deviation,
        b_tolerances=b_tols,
        input_conditions=input_cond,
    )


def _consistency(model: DSModel, starts) -> tuple[float, float]:
    """Kinematic consistency of a second-order model, measured on states rather than assumed.

    Evaluates ``predict`` (the kernel every user of the model calls) on the rollout starts and the
    GMM's means, each also with its velocity half replaced by random velocities of the data's
    scale, and returns the largest ``|f[:m] - (x_dot - x_dot*)| / max(1, |x_dot|)`` and the stored
    gains' deviation from ``[0, I]``.
    """
    d = model.n_dims
    m = d // 2
    states = [model.gmm.means[:, :d]]
    if starts is not None:
        states.append(as_2d_float(starts, "starts", n_cols=d))
    S = np.vstack(states)
    rng = np.random.default_rng(0)
    scale = max(float(np.max(np.abs(S[:, m:]))), 1e-3)
    perturbed = S.copy()
    perturbed[:, m:] = rng.normal(0.0, scale, size=(S.shape[0], m))
    S = np.vstack([S, perturbed])
    return consistency_residual(model, S, model.predict(S)), model.position_gain_deviation


def consistency_residual(model: DSModel, states: np.ndarray, field: np.ndarray) -> float:
    """Largest ``|f[:m] - (x_dot - x_dot*)| / max(1, |x_dot - x_dot*|)`` of a second-order model on ``states``.

    Parameters
    ----------
    model : DSModel
        Over ``xi = [x, x_dot]`` (``d = 2 m``).
    states : ndarray of shape (n, d)
    field : ndarray of shape (n, d)
        ``model.predict(states)``.
    """
    m = model.n_dims // 2
    velocity = states[:, m:] - model.attractor[m:]
    residual = np.max(np.abs(field[:, :m] - velocity), axis=1) / np.maximum(1.0, np.max(np.abs(velocity), axis=1))
    return float(np.max(residual))
