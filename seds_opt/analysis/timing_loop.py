r"""The lambda timing loop as a discrete-time feedback system: gains, stability region, margins.

**Loop model.** Every controller period the law (eq. 11) reads ``T_hat_k = t_k + R(xi_k, lambda_k)``
and sets ``lambda_{k+1}``; the reference then moves one period at ``lambda_{k+1}``. The path in state
space does not depend on ``lambda``, so after the move ``R`` has dropped by exactly one period and

.. math::

    \hat T_{k+1} - \hat T_k = R(\xi_k, \lambda_{k+1}) - R(\xi_k, \lambda_k)
    \approx -g_k (\lambda_{k+1} - \lambda_k),\qquad
    g_k = -\partial R / \partial \lambda \approx R_k / \lambda_k.

Linearised, the plant is the static gain ``-g`` (in increments) and the controller
``C(z) = ((k_P + k_D) z - k_D) / (z (z - 1))``; the loop ``L(z) = g C(z)`` closes through negative
feedback and the closed-loop polynomial is

.. math::

    z^2 + (g (k_P + k_D) - 1) z - g k_D.

It depends on ``g k_P`` and ``g k_D`` only. By Jury's test it is stable iff ``k_P > 0``,
``g k_D > -1`` and ``g (k_P + 2 k_D) < 2``.

**Operating point.** ``g ~ s* / lambda^2`` depends on ``lambda`` itself, so the linearisation must be
taken where the loop stays, its equilibrium ``lambda*`` with ``R(xi, lambda*) = T - t``
(:func:`operating_point`), not at ``lambda_0 = 1`` where it only starts: the two gains differ by about
``lambda*^2`` (a target earlier than the unmodified catch has ``g* < g(1)``). With ``lambda*`` held the
path is the same, so ``lambda*`` stays put and ``g*(t) ~ (T - t) / lambda*`` shrinks to zero at the
catch; the stable region is a triangle through the origin of ``(g k_P, g k_D)``, so a pair is stable
over the whole catch iff it is stable at ``g*`` of the first state, and a pair outside re-enters the
region at a time the analysis gives (:func:`unstable_until`). Under the ``lambda`` bounds an unstable
equilibrium gives a bounded oscillation, not growth: the simulation checks measure the small-signal
growth rate near an equilibrium (:func:`small_signal_gain_pair`) and, on a full catch, whether and
when the error settles (:func:`simulate_gain_pair`).

This module holds the loop mathematics: the polynomial, poles, margins (python-control), the stable
region, the critical gain, the operating point and when an unstable pair re-enters the region.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, fields

import numpy as np

from .._json import strict_json
from .._validation import check_positive
from ..exceptions import InvalidValueError

__all__ = [
    "LoopMargins",
    "CriticalGain",
    "OperatingPoint",
    "closed_loop_polynomial",
    "closed_loop_poles",
    "loop_transfer",
    "control_poles",
    "loop_margins",
    "stable_region",
    "critical_gain",
    "operating_point",
    "unstable_until",
]


@dataclass(frozen=True)
class LoopMargins:
    """Stability margins of the open loop ``L(z)`` (:func:`loop_margins`).

    Attributes
    ----------
    gain_margin : float
        Factor by which the loop gain can grow before instability (``inf`` if never).
    phase_margin_deg : float
        Phase margin [deg].
    stability_margin : float
        Smallest distance of the Nyquist curve from ``-1``.
    phase_crossover_rad_s, gain_crossover_rad_s : float
        Frequencies of the two margins [rad/s].
    """

    gain_margin: float
    phase_margin_deg: float
    stability_margin: float
    phase_crossover_rad_s: float
    gain_crossover_rad_s: float

    def to_dict(self) -> dict:
        """JSON-ready dict of the fields (non-finite values as ``None``)."""
        return strict_json({f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(frozen=True)
class CriticalGain:
    """Largest stable ``kP`` along a ray ``kD = r kP`` (:func:`critical_gain`).

    Attributes
    ----------
    analytic : float
        Jury's bound ``2 / (g (1 + 2 r))`` (``nan`` for ``r < 0``).
    root_locus : float
        Largest gain of the root-locus grid with all poles inside the unit circle (``nan`` if none
        leaves it).
    resolution : float
        Spacing of that grid.
    """

    analytic: float
    root_locus: float
    resolution: float

    def to_dict(self) -> dict:
        """JSON-ready dict of the fields (non-finite values as ``None``)."""
        return strict_json({f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(frozen=True)
class OperatingPoint:
    """The equilibrium of the lambda loop at one state (:func:`operating_point`).

    Attributes
    ----------
    lambda_star : float
        Where ``R(xi, lambda*) = T - t``, clipped to the bounds when the target is infeasible.
    g_star : float
        Plant gain ``-dR/dlambda`` at ``lambda_star`` [s].
    g_start : float
        Plant gain at ``lambda = 1``, where the loop starts [s].
    remaining : float
        ``R`` at ``lambda_star`` [s].
    saturated : bool
        ``lambda_star`` is a bound (the target is infeasible).
    """

    lambda_star: float
    g_star: float
    g_start: float
    remaining: float
    saturated: bool

    def to_dict(self) -> dict:
        """JSON-ready dict of the fields."""
        return strict_json({f.name: getattr(self, f.name) for f in fields(self)})


def closed_loop_polynomial(g: float, kp: float, kd: float) -> np.ndarray:
    """Coefficients ``[1, g (kP + kD) - 1, -g kD]`` of the closed-loop characteristic polynomial."""
    return np.array([1.0, g * (kp + kd) - 1.0, -g * kd])


def closed_loop_poles(g: float, kp: float, kd: float) -> np.ndarray:
    """The two closed-loop poles (complex), from the polynomial."""
    return np.roots(closed_loop_polynomial(g, kp, kd)).astype(complex)


def loop_transfer(g: float, kp: float, kd: float, period: float = 0.01):
    """python-control transfer function of the open loop ``L(z) = g ((kP + kD) z - kD) / (z^2 - z)``.

    Parameters
    ----------
    g : float
        Plant gain ``-dR/dlambda`` [s] at the operating point.
    kp, kd : float
        Gains of eq. (11).
    period : float
        Controller period [s] (the sampling time of the discrete system).
    """
    import control as ct

    check_positive(period, "period")
    return ct.tf([g * (kp + kd), -g * kd], [1.0, -1.0, 0.0], period)


def control_poles(g: float, kp: float, kd: float, period: float = 0.01) -> np.ndarray:
    """Closed-loop poles of ``feedback(L, 1)`` computed by python-control."""
    import control as ct

    return np.asarray(ct.feedback(loop_transfer(g, kp, kd, period), 1).poles(), dtype=complex)


def loop_margins(g: float, kp: float, kd: float, period: float = 0.01) -> LoopMargins:
    """Gain margin (ratio), phase margin [deg] and stability margin of ``L`` (``control.stability_margins``).

    This loop's phase crossover is at the Nyquist frequency (``z = -1``, where ``L`` is real), which
    ``control.stability_margins`` (0.10.2) does not report (it returns ``gm = inf``); the gain margin
    there, ``-1 / L(-1)`` when ``L(-1) < 0``, is evaluated directly and the smaller one is kept.
    """
    import control as ct

    L = loop_transfer(g, kp, kd, period)
    with warnings.catch_warnings():
        # discrete systems: python-control notes that it falls back to a frequency-response method;
        # L's pole at z = 1 makes numpy divide by zero at DC
        warnings.simplefilter("ignore", UserWarning)
        warnings.simplefilter("ignore", RuntimeWarning)
        gm, pm, sm, wpc, wgc, _ = ct.stability_margins(L)
    at_nyquist = float(np.real(L(-1.0)))
    if at_nyquist < 0 and -1.0 / at_nyquist < gm:
        gm, wpc = -1.0 / at_nyquist, np.pi / period
    return LoopMargins(gain_margin=float(gm), phase_margin_deg=float(pm), stability_margin=float(sm),
                       phase_crossover_rad_s=float(wpc), gain_crossover_rad_s=float(wgc))


def stable_region(g: float, kp_grid, kd_grid) -> np.ndarray:
    """Spectral radius of the closed loop on a (kd, kp) grid, shape (len(kd_grid), len(kp_grid)).

    Stable where it is below one. Vectorised quadratic formula (checked against python-control in
    the tests).
    """
    KP, KD = np.meshgrid(np.asarray(kp_grid, float), np.asarray(kd_grid, float))
    b = g * (KP + KD) - 1.0
    c = -g * KD
    disc = np.sqrt((b * b - 4 * c).astype(complex))
    return np.maximum(np.abs((-b + disc) / 2), np.abs((-b - disc) / 2))


def critical_gain(g: float, kd_ratio: float = 0.0, period: float = 0.01, k_max: float | None = None
                  ) -> CriticalGain:
    """Largest stable ``kP`` along the ray ``kD = kd_ratio kP``, analytically and from the root locus.

    Analytic (Jury): ``kP < 2 / (g (1 + 2 r))`` for ``r >= 0`` (the pole leaves through ``z = -1``).
    The root locus of ``g ((1 + r) z - r) / (z^2 - z)`` (python-control ``root_locus_map``) over
    ``kP`` gives the same crossing numerically.
    """
    import control as ct

    analytic = 2.0 / (g * (1.0 + 2.0 * kd_ratio)) if kd_ratio >= 0 else float("nan")
    k_max = k_max or 3.0 * (analytic if np.isfinite(analytic) else 2.0 / g)
    gains = np.linspace(0.0, k_max, 3001)[1:]
    L = ct.tf([g * (1 + kd_ratio), -g * kd_ratio], [1.0, -1.0, 0.0], period)
    rl = ct.root_locus_map(L, gains=gains)
    radius = np.max(np.abs(rl.loci), axis=1)
    out = np.flatnonzero(radius >= 1.0)
    numeric = float(gains[out[0] - 1]) if out.size and out[0] > 0 else float("nan")
    return CriticalGain(analytic=analytic, root_locus=numeric, resolution=float(gains[1] - gains[0]))


def operating_point(predictor, xi, t: float, target: float, lambda_bounds=None, *,
                    state_scaling: float = 1.0) -> OperatingPoint:
    """The equilibrium of the lambda loop at ``(t, xi)`` and the plant gain there.

    The loop settles where the prediction meets the target, ``R(xi, lambda*) = T - t``; that, not the
    start ``lambda_0 = 1``, is where it must be linearised to predict convergence or oscillation.
    Along a catch that holds ``lambda*`` the path is the same, so ``lambda*`` stays put and the
    equilibrium gain ``g* = -dR/dlambda(lambda*) ~ (T - t) / lambda*`` only shrinks: the stable
    region (a triangle through the origin in ``(g kP, g kD)``) at ``g*`` of the first state covers the
    whole catch.

    A second-order model's catcher warps time exactly (its model state is held when ``lambda``
    changes, :class:`~seds_opt.catching.control.ConsistentCatcher`), so every ``lambda`` is
    evaluated from the same model state, the one reached at ``state_scaling``; the equilibrium and
    its gain are then those of the first-order analysis.

    Parameters
    ----------
    predictor : seds_opt.timing.DurationPredictor
    xi : array-like of shape (2 d,)
        Reference state (a second-order model: the observed relative state).
    t : float
        Elapsed time [s].
    target : float
        Desired catch time [s].
    lambda_bounds : (float, float), optional
        Default: :data:`seds_opt.timing.DEFAULT_LAMBDA_BOUNDS`.
    state_scaling : float
        The ``lambda`` the state ``xi`` was reached at (1 at a catch's start; ignored by first-order
        models).

    Returns
    -------
    OperatingPoint
    """
    from scipy.optimize import brentq

    from ..timing import DEFAULT_LAMBDA_BOUNDS

    if lambda_bounds is None:
        lambda_bounds = DEFAULT_LAMBDA_BOUNDS
    lo, hi = float(lambda_bounds[0]), float(lambda_bounds[1])
    if not 0 < lo <= hi:
        raise InvalidValueError(f"lambda_bounds must satisfy 0 < min <= max, got {lambda_bounds!r}")
    need = float(target) - float(t)
    held = {"state_scaling": check_positive(state_scaling, "state_scaling")}
    if need >= predictor.remaining_time(xi, lo, **held):
        lam, saturated = lo, True
    elif need <= predictor.remaining_time(xi, hi, **held):
        lam, saturated = hi, True
    else:  # R decreases with lambda (about s*/lambda): one sign change on [lo, hi]
        lam = float(np.exp(brentq(lambda u: predictor.remaining_time(xi, float(np.exp(u)), **held) - need,
                                  np.log(lo), np.log(hi), xtol=1e-10)))
        saturated = False
    return OperatingPoint(lambda_star=lam, g_star=predictor.plant_gain(xi, lam, **held),
                          g_start=predictor.plant_gain(xi, 1.0, **held),
                          remaining=predictor.remaining_time(xi, lam, **held), saturated=saturated)


def unstable_until(g_star: float, kp: float, kd: float, target_time: float, t: float = 0.0) -> float:
    """Time until which the equilibrium of a catch is linearly unstable, as ``g*`` shrinks along it.

    ``g*(t') = g*(t) (T - t') / (T - t)`` (``g* ~ (T - t') / lambda*`` with ``lambda*`` held), and the
    stable region is a triangle through the origin of ``(g kP, g kD)``, so the pair ``c (a, b)``,
    ``(a, b) = g*(t) (kP, kD)``, is stable for ``c`` below ``c_max = min(2 / (a + 2 b), -1 / b)``
    (terms that apply). Returns ``t`` for a pair stable at ``t``, ``T - (T - t) c_max`` otherwise,
    and ``T`` (no shrinking helps) for ``kP <= 0``.
    """
    a, b = g_star * kp, g_star * kd
    if a <= 0:
        return float(target_time)
    c_max = np.inf
    if a + 2 * b > 0:
        c_max = min(c_max, 2.0 / (a + 2 * b))
    if b < 0:
        c_max = min(c_max, -1.0 / b)
    if c_max > 1.0:
        return float(t)
    return float(target_time - (target_time - t) * c_max)
