"""The lambda timing loop as a discrete-time feedback system: gains, stability region, margins.

**Loop model.** Every controller period the law (eq. 11) reads ``T_hat_k = t_k + R(xi_k, lambda_k)``
and sets ``lambda_{k+1}``; the reference then moves one period at ``lambda_{k+1}``. The path in state
space does not depend on ``lambda``, so after the move ``R`` has dropped by exactly one period and

.. math::

    \\hat T_{k+1} - \\hat T_k = R(\\xi_k, \\lambda_{k+1}) - R(\\xi_k, \\lambda_k)
    \\approx -g_k (\\lambda_{k+1} - \\lambda_k),\\qquad
    g_k = -\\partial R / \\partial \\lambda \\approx R_k / \\lambda_k.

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

This module builds ``L`` in python-control, computes poles, margins, the stable region and root
loci, measures ``g`` along simulated catches, checks the region against closed-loop simulations,
reproduces the paper's Fig. 4, benchmarks the duration prediction, and writes the report
(``seds-opt timing-report``).
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np

from .._io import write_text
from .._json import dumps
from .._validation import check_positive
from ..exceptions import InvalidValueError

__all__ = [
    "closed_loop_polynomial",
    "closed_loop_poles",
    "loop_transfer",
    "control_poles",
    "loop_margins",
    "stable_region",
    "critical_gain",
    "operating_point",
    "operating_points",
    "unstable_until",
    "simulate_gain_pair",
    "small_signal_gain_pair",
    "bench_duration_prediction",
    "fig4_catch_time",
    "fig4_catch_point",
    "write_timing_report",
    "PAPER_FIG4",
]

#: paper Fig. 4(a)-(b): desired catch time -> catch time reported in the paper [s]
PAPER_FIG4 = {2.5: 2.47, 3.0: 3.00, 3.5: 3.47}

FIG4_START = (0.0, 0.4)
FIG4_VELOCITY = (0.2, 0.0)


# ----------------------------------------------------------------------------------------------
# the linear loop
# ----------------------------------------------------------------------------------------------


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


def loop_margins(g: float, kp: float, kd: float, period: float = 0.01) -> dict:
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
    return {"gain_margin": float(gm), "phase_margin_deg": float(pm), "stability_margin": float(sm),
            "phase_crossover_rad_s": float(wpc), "gain_crossover_rad_s": float(wgc)}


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


def critical_gain(g: float, kd_ratio: float = 0.0, period: float = 0.01, k_max: float | None = None) -> dict:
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
    return {"analytic": analytic, "root_locus": numeric, "resolution": float(gains[1] - gains[0])}


# ----------------------------------------------------------------------------------------------
# operating points and simulation checks
# ----------------------------------------------------------------------------------------------


def _sim(model, target_time=None, target_position=None, *, velocity=FIG4_VELOCITY, start=FIG4_START, kp=None,
         kd=None, t_max=None, dt=0.001, lambda_bounds=None):
    from ..catching.simulation import CatcherConfig, simulate_catch
    from ..timing import DEFAULT_LAMBDA_BOUNDS, TimingConfig

    lo, hi = DEFAULT_LAMBDA_BOUNDS if lambda_bounds is None else lambda_bounds
    timing = TimingConfig(target_time=target_time, target_position=target_position, kp=kp, kd=kd,
                          lambda_min=lo, lambda_max=hi)
    horizon = t_max or (max(6.0, (target_time or 0.0) + 2.0))
    return simulate_catch(model, start, velocity, config=CatcherConfig(dt=dt, t_max=horizon), timing=timing)


def operating_point(predictor, xi, t: float, target: float, lambda_bounds=None) -> dict:
    """The equilibrium of the lambda loop at ``(t, xi)`` and the plant gain there.

    The loop settles where the prediction meets the target, ``R(xi, lambda*) = T - t``; that, not the
    start ``lambda_0 = 1``, is where it must be linearised to predict convergence or oscillation.
    Along a catch that holds ``lambda*`` the path is the same, so ``lambda*`` stays put and the
    equilibrium gain ``g* = -dR/dlambda(lambda*) ~ (T - t) / lambda*`` only shrinks: the stable
    region (a triangle through the origin in ``(g kP, g kD)``) at ``g*`` of the first state covers the
    whole catch.

    Parameters
    ----------
    predictor : seds_opt.timing.DurationPredictor
    xi : array-like of shape (2 d,)
        Reference state.
    t : float
        Elapsed time [s].
    target : float
        Desired catch time [s].
    lambda_bounds : (float, float), optional
        Default: :data:`seds_opt.timing.DEFAULT_LAMBDA_BOUNDS`.

    Returns
    -------
    dict
        ``lambda_star`` (clipped to the bounds when the target is infeasible, then ``saturated``),
        ``g_star`` (the plant gain at ``lambda_star``), ``g_start`` (at ``lambda = 1``, where the loop
        starts) and ``remaining`` (``R`` at ``lambda_star``).
    """
    from scipy.optimize import brentq

    from ..timing import DEFAULT_LAMBDA_BOUNDS

    if lambda_bounds is None:
        lambda_bounds = DEFAULT_LAMBDA_BOUNDS
    lo, hi = float(lambda_bounds[0]), float(lambda_bounds[1])
    if not 0 < lo <= hi:
        raise InvalidValueError(f"lambda_bounds must satisfy 0 < min <= max, got {lambda_bounds!r}")
    need = float(target) - float(t)
    if need >= predictor.remaining_time(xi, lo):
        lam, saturated = lo, True
    elif need <= predictor.remaining_time(xi, hi):
        lam, saturated = hi, True
    else:  # R decreases with lambda (about s*/lambda): one sign change on [lo, hi]
        lam = float(np.exp(brentq(lambda u: predictor.remaining_time(xi, float(np.exp(u))) - need,
                                  np.log(lo), np.log(hi), xtol=1e-10)))
        saturated = False
    return {"lambda_star": lam, "g_star": predictor.plant_gain(xi, lam), "g_start": predictor.plant_gain(xi, 1.0),
            "remaining": predictor.remaining_time(xi, lam), "saturated": saturated}


def operating_points(model, target_time: float, *, every: int = 10, **sim_kwargs) -> dict:
    """Plant gain ``g`` along a controlled catch to ``target_time`` (default gains).

    Returns the time, remaining time ``R``, ``lambda`` and ``g = -dR/dlambda`` every ``every``
    controller periods, with the run's ``kp``, ``kd``, the gain ``g0`` they were designed for and the
    equilibrium gain ``g_star`` of the first state (:func:`operating_point`).
    """
    from ..timing import DurationPredictor

    res = _sim(model, target_time, **sim_kwargs)
    pred = DurationPredictor(model)
    idx = np.arange(0, res.t.size, int(round(res.timing["period"] / res.timing["dt"])) * every)
    rows = {"t": [], "R": [], "lambda": [], "g": []}
    for i in idx:
        lam = float(res.lam[i])
        R = pred.remaining_time(res.reference[i], lam)
        if R <= 0:
            break
        rows["t"].append(float(res.t[i]))
        rows["R"].append(R)
        rows["lambda"].append(lam)
        rows["g"].append(pred.plant_gain(res.reference[i], lam))
    op = operating_point(pred, res.reference[0], 0.0, target_time)
    return {**rows, "kp": res.timing["kp"], "kd": res.timing["kd"], "g0": res.timing["plant_gain0"],
            "g_star": op["g_star"], "lambda_star": op["lambda_star"], "g_start": op["g_start"],
            "catch_time": res.catch_time}


def _growth_rate(e: np.ndarray, ok: np.ndarray) -> tuple[float, list]:
    """Per-period growth of ``|e|`` over the longest run of consecutive samples where ``ok`` holds.

    A least-squares slope of ``log |e|`` over the run (3 samples or more), else the ratio of its
    two samples; ``nan`` without a run of two.
    """
    best, start = (0, 0), None
    for k, flag in enumerate(np.r_[ok, False]):
        if flag and start is None:
            start = k
        elif not flag and start is not None:
            if k - start > best[1] - best[0]:
                best = (start, k)
            start = None
    run = np.arange(*best)
    if run.size < 2:
        return float("nan"), run.tolist()
    y = np.log(np.abs(e[run]))
    if run.size == 2:
        return float(np.exp(y[1] - y[0])), run.tolist()
    return float(np.exp(np.polyfit(run, y, 1)[0])), run.tolist()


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


def simulate_gain_pair(model, kp: float, kd: float, target_time: float, *, normalised: bool = False,
                       window: float | None = None, settle_tolerance: float = 1e-3, hold: int = 20,
                       linear_band: float = 0.05, floor: float = 1e-2, noise: float = 1e-5, **sim_kwargs) -> dict:
    """Run a catch with fixed gains and compare the error ``T_hat_k - T`` with the linear loop.

    The linear verdict is taken at the loop's equilibrium (:func:`operating_point`): spectral radius
    ``rho_linear`` at ``g*``. ``rho_linear_start`` (at ``g(lambda = 1)``, the first state) is kept for
    comparison: it is not predictive, since the loop leaves ``lambda = 1`` at the first update and
    ``g`` changes as ``1 / lambda^2`` on the way to ``lambda*``.

    ``g*`` shrinks along the catch, so a pair outside the region at the start re-enters it at
    ``unstable_until`` (:func:`unstable_until`); before that the loop cannot settle.

    Two measurements come from the simulation, over the controller updates in the first ``window``
    seconds (default ``0.8 T``; before the reference reaches the thresholds):

    * ``rho_sim``: growth of ``|T_hat - T|`` per period while the loop is in its linear range, i.e.
      over the longest run of periods with ``|lambda_k / lambda* - 1| <= linear_band``, lambda off its
      bounds and ``|e|`` above both ``floor`` times its value at the start of the run and ``noise``
      (the prediction's own jitter along the 1 ms reference). ``nan`` when the loop never enters
      that range (it oscillates between the bounds). ``rho_linear_run`` is the linear loop's
      spectral radius at ``g*`` of the reference state in the middle of that run.
    * ``settled``: ``|T_hat - T| <= settle_tolerance`` over the last ``hold`` periods of the window
      (``settle_time``: from when on it stays there), against ``residual``, the largest error over
      those periods. An unstable equilibrium under the lambda bounds gives a bounded oscillation,
      not growth, so this is the large-signal verdict.

    Parameters
    ----------
    model : DSModel
    kp, kd : float
        Gains, or ``(g* kP, g* kD)`` with ``normalised=True``.
    target_time : float
    normalised : bool
        Interpret ``kp``, ``kd`` as normalised by the equilibrium gain of the first state.
    window : float, optional
        [s]; default ``0.8 target_time``.
    settle_tolerance : float
        [s].
    hold : int
        Periods.
    linear_band, floor : float
        Relative.
    noise : float
        [s].
    **sim_kwargs
        Passed to the simulation (``t_max``, ``start``, ``velocity``, ``dt``, ``lambda_bounds``).

    Returns
    -------
    dict
    """
    from ..timing import DEFAULT_LAMBDA_BOUNDS, DurationPredictor

    pred = DurationPredictor(model)
    bounds = sim_kwargs.get("lambda_bounds") or DEFAULT_LAMBDA_BOUNDS
    xi0 = np.r_[sim_kwargs.get("start", FIG4_START), sim_kwargs.get("velocity", FIG4_VELOCITY)]
    op = operating_point(pred, xi0, 0.0, target_time, bounds)
    g_star = op["g_star"]
    if normalised:
        kp, kd = kp / g_star, kd / g_star
    window = 0.8 * target_time if window is None else check_positive(window, "window")
    sim_kwargs.setdefault("t_max", window + 0.01)
    res = _sim(model, target_time, kp=kp, kd=kd, **sim_kwargs)
    if not np.allclose(res.reference[0], xi0):
        raise RuntimeError("the simulation's first reference state differs from the analysed one")
    per = int(round(res.timing["period"] / res.timing["dt"]))
    lam_after = res.lam[::per]
    lam_before = np.r_[1.0, lam_after[:-1]]
    n = min(lam_after.size, int(np.floor(window / res.timing["period"] + 1e-9)) + 1)
    e = []
    for k in range(n):  # T_hat_k as the controller saw it: reference at t_k, lambda before the update
        R = pred.remaining_time(res.reference[k * per], lam_before[k])
        if R <= 0:
            break
        e.append(res.t[k * per] + R - target_time)
    e = np.array(e)
    lam_k = lam_before[: e.size]
    at_bound = np.isclose(lam_k, bounds[0]) | np.isclose(lam_k, bounds[1])
    in_band = (np.abs(lam_k / op["lambda_star"] - 1.0) <= linear_band) & ~at_bound & (np.abs(e) > noise)
    # the floor is relative to the first sample of each in-band stretch
    ok = in_band.copy()
    ref = None
    for k in range(e.size):
        if not in_band[k]:
            ref = None
            continue
        ref = abs(e[k]) if ref is None else ref
        ok[k] = abs(e[k]) > floor * ref
        if not ok[k]:
            ref = None
    rho_sim, run = _growth_rate(e, ok)
    inside = np.abs(e) <= settle_tolerance
    tail = inside[-hold:] if e.size >= hold else np.array([False])
    outside_idx = np.flatnonzero(~inside)
    settle_k = 0 if outside_idx.size == 0 else int(outside_idx[-1]) + 1
    first_second = lam_after[: int(round(1.0 / res.timing["period"]))]
    dl = np.diff(first_second)
    # reversals of real moves only: once settled, lambda keeps correcting the prediction's jitter
    dl = dl[np.abs(dl) > 1e-2]
    sign_changes = int(np.sum(np.sign(dl[1:]) * np.sign(dl[:-1]) < 0))
    rho_lin = float(np.max(np.abs(closed_loop_poles(g_star, kp, kd))))
    rho_start = float(np.max(np.abs(closed_loop_poles(op["g_start"], kp, kd))))
    rho_run = float("nan")
    if run and np.isfinite(rho_sim):
        k_mid = run[len(run) // 2]
        g_run = pred.plant_gain(res.reference[k_mid * per], op["lambda_star"])
        rho_run = float(np.max(np.abs(closed_loop_poles(g_run, kp, kd))))
    return {
        "kp": kp, "kd": kd, "g_star": g_star, "lambda_star": op["lambda_star"], "g_start": op["g_start"],
        "normalised": (g_star * kp, g_star * kd),
        "rho_linear": rho_lin, "stable_linear": rho_lin < 1.0,
        "rho_linear_start": rho_start, "stable_linear_start": rho_start < 1.0,
        "unstable_until": unstable_until(g_star, kp, kd, target_time), "window": window,
        "rho_sim": rho_sim, "linear_run": run, "rho_linear_run": rho_run,
        "settled": bool(np.all(tail)), "settle_time": None if settle_k >= e.size else settle_k * res.timing["period"],
        "residual": float(np.max(np.abs(e[-hold:]))) if e.size else float("nan"),
        "lambda_sign_changes_first_second": sign_changes,
        "hit_bounds": bool(np.any(np.isclose(lam_after, bounds[0]) | np.isclose(lam_after, bounds[1]))),
        "catch_time": res.catch_time, "catch_time_error": res.catch_time - target_time,
        "error": e.tolist(), "lambda": lam_after.tolist(), "t": res.t[::per].tolist(),
    }


def small_signal_gain_pair(model, norm_kp: float, norm_kd: float, *, offset: float = 1e-3, n_periods: int = 30,
                           **sim_kwargs) -> dict:
    """:func:`simulate_gain_pair` in the linear regime: a target ``offset`` earlier than the unscaled prediction.

    With ``T = (1 - offset) T_hat(lambda = 1)`` the loop starts a fraction ``offset`` from its
    equilibrium ``lambda* ~ 1 + offset``, so ``rho_sim`` over the first periods is the growth of a
    small perturbation, to compare with ``rho_linear`` quantitatively. The gains are normalised by
    ``g*`` of that target.
    """
    from ..timing import DurationPredictor, TimingConfig

    check_positive(offset, "offset")
    xi0 = np.r_[sim_kwargs.get("start", FIG4_START), sim_kwargs.get("velocity", FIG4_VELOCITY)]
    target = (1.0 - offset) * DurationPredictor(model).remaining_time(xi0, 1.0)
    window = n_periods * TimingConfig.__dataclass_fields__["period"].default  # _sim's period
    out = simulate_gain_pair(model, norm_kp, norm_kd, target, normalised=True, window=window,
                             t_max=window + 0.01, hold=min(20, n_periods), **sim_kwargs)
    return {**out, "target_time": target, "offset": offset}


# ----------------------------------------------------------------------------------------------
# duration-prediction benchmark
# ----------------------------------------------------------------------------------------------


def _reference_model_time(rhs, xi, lam, p, v, h=0.001, horizon=30.0):
    """Accurate model time to the thresholds (RK4 at 1 ms with interpolation) for the error column."""
    from ..timing import rk4_model_time

    return rk4_model_time(rhs, xi, lam=lam, step=h, horizon=horizon, p=p, v=v)


def _cvodes_model_time(model, step: float, chunk: int):
    """Peer: CasADi's CVODES integrator on the same sample grid, chunk by chunk (no events in CasADi)."""
    import casadi as ca

    from ..gmm import gmr_function
    from ..timing import _first_crossing

    d = model.n_dims
    x = ca.MX.sym("x", d)
    f = gmr_function(model.gmm, d, 1)
    grid = step * np.arange(1, chunk + 1)
    integ = ca.integrator("pred", "cvodes", {"x": x, "ode": f(x)}, 0.0, grid, {"abstol": 1e-10, "reltol": 1e-8})
    half = d // 2

    def model_time(xi, lam=1.0, horizon=30.0):
        x0, prev = np.asarray(xi, float), None
        for c in range(int(np.ceil(horizon / (step * chunk)))):
            X = np.hstack([x0[:, None], np.asarray(integ(x0=x0)["xf"])])  # (d, chunk + 1)
            a = np.linalg.norm(X[:half, :-1], axis=0)
            b = np.linalg.norm(model.predict(X[:, :-1].T)[:, :half], axis=1)
            hit = _first_crossing(a, b, lam, 0.01, 0.02, prev)
            if hit is not None:
                j, theta = hit
                return ((c * chunk + j - 1) + theta) * step if (j or prev is not None) else 0.0
            prev, x0 = (a[-1], b[-1]), X[:, -1]
        return horizon

    return model_time


def bench_duration_prediction(model=None, *, n_states: int = 20, repeats: int = 3, seed: int = 0,
                              step: float = 0.02) -> dict:
    """Time one duration prediction per back-end on the same start states; JSON-ready.

    The states are the first relative states of catches from random object starts and velocities
    (the longest predictions of a catch). Back-ends: ``generic`` (RK4 calling ``DSModel.predict``
    per stage, the peer), ``casadi_cvodes`` (CasADi's CVODES integrator on the same sample grid,
    adaptive, a second peer), ``numpy`` (specialised single-state GMR), ``casadi`` (SX ``mapaccum``
    chunk on CasADi's virtual machine), ``c`` (the same chunk as compiled generated C) and ``c``
    with shorter and longer chunks. Each
    time is the best of ``repeats`` passes over all states, divided by the number of states; all
    run on one thread. Ratios are against the fastest back-end measured in the same run.

    Raises
    ------
    TypeError, ValueError
        Unless ``n_states`` and ``repeats`` are integers >= 1 and ``step`` is finite and > 0.
    """
    import subprocess

    from .._validation import check_int
    from ..catching.grid import default_catching_model
    from ..timing import DurationPredictor

    n_states = check_int(n_states, "n_states", minimum=1)
    repeats = check_int(repeats, "repeats", minimum=1)
    step = check_positive(step, "step")
    model = model or default_catching_model(2)
    rng = np.random.default_rng(seed)
    half = model.n_dims // 2
    starts = rng.uniform(-0.3, 0.3, size=(n_states, half)) + np.r_[0.0, 0.4][:half]
    vels = rng.uniform(-0.3, 0.3, size=(n_states, half))
    states = np.hstack([starts, vels])
    preds = {}
    build = {}
    for method in ("numpy", "casadi", "c"):
        t0 = time.perf_counter()
        try:
            preds[method] = DurationPredictor(model, method=method, step=step)
        except (RuntimeError, OSError, ImportError, subprocess.CalledProcessError) as exc:
            # no compiler (or CasADi cannot load the library): report and go on; input errors propagate
            build[method] = f"unavailable: {exc}"
            continue
        build[method] = time.perf_counter() - t0
    ref_rhs = preds["numpy"].rhs

    def generic(xi):
        from ..timing import rk4_model_time

        # the peer: RK4 through the public batch API, one state per stage
        return rk4_model_time(lambda x: model.predict(x[None])[0], xi, lam=1.0, step=step, horizon=30.0,
                              p=0.01, v=0.02)

    cvodes = _cvodes_model_time(model, step, preds["numpy"].chunk)
    variants = {}
    if "c" in preds:  # the chunk length trades wasted steps past the crossing against call overhead
        for chunk in (16, 48):
            variants[f"c_chunk{chunk}"] = DurationPredictor(model, method="c", step=step, chunk=chunk).model_time
    truth = np.array([_reference_model_time(ref_rhs, s, 1.0, 0.01, 0.02) for s in states])
    methods = {"generic": generic, "casadi_cvodes": cvodes, **{m: p.model_time for m, p in preds.items()}, **variants}
    rows = {}
    for name, fn in methods.items():
        sub = states if name not in ("generic", "casadi_cvodes") else states[: max(3, n_states // 4)]  # slow peers
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            vals = [fn(s) for s in sub]
            best = min(best, time.perf_counter() - t0)
        err = np.abs(np.array(vals) - truth[: len(sub)])
        rows[name] = {"ms_per_prediction": 1e3 * best / len(sub), "n_states": len(sub),
                      "max_abs_error_ms": 1e3 * float(err.max()), "median_abs_error_ms": 1e3 * float(np.median(err))}
    fastest = min(rows, key=lambda k: rows[k]["ms_per_prediction"])
    for row in rows.values():
        row["ratio_to_fastest"] = row["ms_per_prediction"] / rows[fastest]["ms_per_prediction"]
    chosen = DurationPredictor(model, step=step).method
    return {
        "model_dims": model.n_dims, "n_components": model.n_components, "step": step,
        "mean_predicted_time_s": float(truth.mean()), "max_predicted_time_s": float(truth.max()),
        "methods": rows, "build_s": build, "fastest": fastest, "auto_method": chosen,
        "auto_ms_per_prediction": rows[chosen]["ms_per_prediction"],
        "requirement_ms": 1.0, "meets_requirement": rows[chosen]["ms_per_prediction"] <= 1.0,
        "speedup_auto_vs_generic": rows["generic"]["ms_per_prediction"] / rows[chosen]["ms_per_prediction"],
        "timing": f"best of {repeats} passes, single thread",
    }


# ----------------------------------------------------------------------------------------------
# Fig. 4
# ----------------------------------------------------------------------------------------------


def fig4_catch_time(model, targets=(2.5, 3.0, 3.5)):
    """Fig. 4(a)-(b): the unmodified catch, then catches at the desired times (1 ms simulation step).

    The horizon covers the targets and the unmodified catch (predicted from the first state).
    """
    from ..catching.simulation import CatcherConfig, simulate_catch
    from ..timing import DurationPredictor

    unmodified = DurationPredictor(model).remaining_time(np.r_[FIG4_START, FIG4_VELOCITY], 1.0)
    t_max = max(max(targets), unmodified) + 1.5
    runs = [("unmodified", None, simulate_catch(model, FIG4_START, FIG4_VELOCITY,
                                                config=CatcherConfig(dt=0.001, t_max=t_max)))]
    for T in targets:
        runs.append((f"T = {T:g} s", T, _sim(model, T, t_max=max(targets) + 1.5)))
    return runs


def reference_catch(result, config) -> tuple[float, float]:
    """When the *reference* met the catch thresholds, and its relative speed then.

    Parameters
    ----------
    result : CatchResult
        A run of the learned catcher (its ``reference`` rows are ``[x, x_dot]``).
    config : CatcherConfig
        The run's configuration (thresholds).

    Returns
    -------
    t_catch : float
        First sample time with ``|x_r| < position_threshold`` and ``|x_dot_r| < velocity_threshold``
        (NaN if never).
    speed : float
        ``|x_dot_r|`` at that sample: a physical position offset ``delta`` moves the physical catch
        time by about ``delta / speed``.
    """
    R = np.asarray(result.reference)
    d = R.shape[1] // 2
    ok = (np.linalg.norm(R[:, :d], axis=1) < config.position_threshold) & \
         (np.linalg.norm(R[:, d:], axis=1) < config.velocity_threshold)
    if not ok.any():
        return float("nan"), float("nan")
    i = int(np.argmax(ok))
    return float(result.t[i]), float(np.linalg.norm(R[i, d:]))


def fig4_with_noise(model, targets=(2.5, 3.0, 3.5), seeds=range(5), noise_position=0.002, noise_velocity=0.01,
                    latency=0.02) -> list[dict]:
    """Fig. 4(a) with measurement noise and latency: physical and reference catch times per seed.

    Returns
    -------
    rows : list of dict
        ``target``, ``seed``, ``catch_time`` (physical), ``reference_catch_time``,
        ``reference_speed`` (m/s at the reference's catch) and the errors in ms.
    """
    from ..catching.simulation import CatcherConfig, simulate_catch
    from ..timing import TimingConfig

    rows = []
    for T in targets:
        for seed in seeds:
            cfg = CatcherConfig(dt=0.001, t_max=max(targets) + 1.5, noise_position=noise_position,
                                noise_velocity=noise_velocity, latency=latency, seed=seed)
            r = simulate_catch(model, FIG4_START, FIG4_VELOCITY, config=cfg, timing=TimingConfig(target_time=T))
            t_ref, speed = reference_catch(r, cfg)
            rows.append({"target": T, "seed": int(seed), "catch_time": r.catch_time, "reference_catch_time": t_ref,
                         "reference_speed": speed, "error_ms": 1e3 * (r.catch_time - T),
                         "reference_error_ms": 1e3 * (t_ref - T)})
    return rows


def braking_catch_point(model, target=(0.6, 0.4), speed=0.4, friction=0.01, seeds=range(4), noise_position=0.002,
                        noise_velocity=0.01, latency=0.02, accel_window=0.2) -> list[dict]:
    """Catch point for a braking object from the Fig. 4 start, noise-free and with noise per seed.

    The target time comes from the measured object state and its estimated acceleration
    (``TimingConfig(predict_acceleration=True)``). The object's true arrival at ``target`` is
    solved from its constant deceleration ``friction * g``. ``accel_window`` is
    :attr:`CatcherConfig.accel_window` (``None``: the earlier per-step estimate, for comparison).

    Returns
    -------
    rows : list of dict
        ``seed`` (None for the noise-free run), ``arrival`` (true, s), ``catch_time``,
        ``catch_time_error_ms`` and ``position_error_mm``.
    """
    from ..catching.simulation import CatcherConfig, G, ObjectLaw, simulate_catch
    from ..timing import TimingConfig

    dec = friction * G
    gap = float(np.linalg.norm(np.subtract(target, FIG4_START)))
    disc = speed**2 - 2.0 * dec * gap
    if disc <= 0:
        raise InvalidValueError(f"the braking object stops before the target "
                                f"(stopping distance {speed**2 / (2 * dec):.3f} m)")
    arrival = float((speed - np.sqrt(disc)) / dec)
    direction = np.subtract(target, FIG4_START) / gap
    rows = []
    for seed in [None, *seeds]:
        noisy = seed is not None
        cfg = CatcherConfig(dt=0.001, t_max=arrival + 2.0, noise_position=noise_position if noisy else 0.0,
                            noise_velocity=noise_velocity if noisy else 0.0, latency=latency if noisy else 0.0,
                            seed=seed or 0, accel_window=accel_window)
        r = simulate_catch(model, FIG4_START, speed * direction, law=ObjectLaw("brake", friction=friction), config=cfg,
                           timing=TimingConfig(target_position=tuple(target), predict_acceleration=True))
        err = r.timing["catch_position_error"]
        rows.append({"seed": seed, "arrival": arrival, "catch_time": r.catch_time,
                     "catch_time_error_ms": 1e3 * (r.catch_time - arrival),
                     "position_error_mm": None if err is None else 1e3 * err})
    return rows


def fig4_catch_point(model, target=(0.6, 0.4), speeds=(0.15, 0.2, 0.25, 0.3)):
    """Fig. 4(c)-(d): same start, several object speeds, caught at the desired position."""
    from ..timing import object_arrival_time

    runs = []
    for s in speeds:
        arrival = object_arrival_time(FIG4_START, (s, 0.0), target)[0]
        runs.append((s, _sim(model, target_position=tuple(target), velocity=(s, 0.0), t_max=max(6.0, arrival + 1.5))))
    return runs


# ----------------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------------


def write_timing_report(out_dir="results/timing", model=None, *, bench: bool = True, command: str | None = None
                        ) -> dict:
    """Write ``timing_report.md``, ``timing_report.json`` and the PNG figures into ``out_dir``.

    ``command`` is the command line named in the report as the one that made it (default:
    ``seds-opt timing-report --out OUT_DIR``).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import control as ct
    import matplotlib.pyplot as plt

    from ..catching.grid import default_catching_model
    from ..plotting import save_figure
    from ..timing import DEFAULT_NORMALISED_GAINS

    out = Path(out_dir)
    shipped_model = model is None
    model = model or default_catching_model(2)
    report = {}
    md = ["# Timing loop: catch-time and catch-point control (paper §3.2, Fig. 4)", "",
          f"Generated by `{command or f'seds-opt timing-report --out {out}'}`. Model: "
          f"{'the shipped 2-D catching model (`catching_2d.json`' if shipped_model else 'a given model ('}"
          f", K = {model.n_components}). Catch time = first sample of the 1 ms "
          "simulation at which the *physical* relative state has |Δx| < 1 cm and |Δẋ| < 2 cm/s "
          "(so it is quantised to 1 ms); the controller runs every 10 ms. Gains are chosen at run time "
          "(kP = 1/g0 from the first state, below), so nothing here is tuned to one model file.", "",
          "Regenerate: the same command (this report, its JSON and PNGs; the committed one with "
          "`--out analysis/timing`); benchmark alone: `seds-opt bench timing`; "
          "tests: `pytest tests/test_timing.py`.", ""]

    # --- Fig. 4(a)-(b)
    runs = fig4_catch_time(model)
    rows = []
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for label, T, r in runs:
        dist = np.linalg.norm(r.object - r.catcher, axis=1)
        axes[0].plot(r.t, dist, label=f"{label}: caught {r.catch_time:.3f} s")
        if T is not None:
            axes[1].plot(r.t, r.lam, label=label)
            axes[0].axvline(T, ls=":", c="grey", lw=0.8)
        rows.append({"case": label, "desired": T, "paper": PAPER_FIG4.get(T), "catch_time": r.catch_time,
                     "error_ms": None if T is None else 1e3 * (r.catch_time - T),
                     "lambda": None if r.timing is None else r.timing["lambda"],
                     "kp": None if r.timing is None else r.timing["kp"],
                     "contact_relative_speed": r.contact_relative_speed})
    axes[0].set(xlabel="t [s]", ylabel="|object - catcher| [m]", title="Fig. 4(a): distance", yscale="log")
    axes[0].legend(fontsize=8)
    axes[1].set(xlabel="t [s]", ylabel="lambda", title="Fig. 4(b): temporal scaling")
    axes[1].legend(fontsize=8)
    save_figure(fig, out / "fig4ab_catch_time.png")
    report["fig4_catch_time"] = rows
    md += ["## Fig. 4(a)-(b): catch at a desired time", "",
           f"Object from {FIG4_START} m at {FIG4_VELOCITY} m/s, catcher at the origin at rest.", "",
           "| case | desired [s] | paper caught [s] | ours caught [s] | error [ms] | final λ | kP (auto) |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        desired = "-" if r["desired"] is None else f"{r['desired']:g}"
        paper = "-" if r["paper"] is None else f"{r['paper']:.2f}"
        err = "-" if r["error_ms"] is None else f"{r['error_ms']:+.1f}"
        lam = "-" if r["lambda"] is None else f"{r['lambda']:.3f}"
        kp = "-" if r["kp"] is None else f"{r['kp']:.3f}"
        md.append(f"| {r['case']} | {desired} | {paper} | {r['catch_time']:.3f} | {err} | {lam} | {kp} |")
    t_unmod = runs[0][2].catch_time
    side = sorted({"λ > 1 (faster than unmodified)" if T < t_unmod else "λ < 1 (slower)" for _, T, _r in runs[1:]})
    md += ["", f"The unmodified catch takes {t_unmod:.3f} s, so these targets need {' and '.join(side)}.", "",
           "![Fig. 4(a)-(b)](fig4ab_catch_time.png)", ""]
    # targets at and beyond the lambda bounds, from the model's fastest / slowest catch R(lambda_max), R(lambda_min)
    from ..timing import DurationPredictor

    pred = DurationPredictor(model)
    xi0 = np.r_[FIG4_START, FIG4_VELOCITY]
    r_fast, r_slow = pred.remaining_time(xi0, 3.0), pred.remaining_time(xi0, 0.25)
    hard = []
    for label, T, t_max in (("fast (lambda* = 0.9 lambda_max)", round(pred.remaining_time(xi0, 2.7), 3), r_fast + 1.5),
                            ("too early (half of R(lambda_max))", round(0.5 * r_fast, 3), r_fast + 1.5),
                            ("too late (1.25 R(lambda_min))", round(1.25 * r_slow, 3), r_slow + 1.0)):
        r = _sim(model, T, t_max=t_max)
        hard.append({"case": label, "desired": T, "catch_time": r.catch_time,
                     "predicted": r.timing["predicted_catch_time"], "lambda": r.timing["lambda"],
                     "reached_target": r.timing["feasible"], "saturated": r.timing["saturated"]})
    report["hard_targets"] = hard
    md += ["Targets near and beyond the λ bounds (the law clips λ; nothing diverges). 'reference' is the last "
           "prediction with time left, i.e. when the reference reached the thresholds:", "",
           "| case | desired [s] | reference [s] | physical catch [s] | final λ | reached target | λ at a bound |",
           "|---|---|---|---|---|---|---|"]
    for r in hard:
        md.append(f"| {r['case']} | {r['desired']:.3f} | {r['predicted']:.3f} | {r['catch_time']:.3f} | "
                  f"{r['lambda']:.3f} | {r['reached_target']} | {r['saturated']} |")
    lag = max(abs(r["catch_time"] - r["predicted"]) for r in hard)
    md += ["", f"The physical catch follows the reference within {1e3 * lag:.0f} ms in these runs; near λ = 3 the "
           "tracker's 20 m/s² limit, not the timing loop, is what can make it lag.", ""]
    # the same targets with measurement noise and latency: the reference against the physical catch
    noisy = fig4_with_noise(model)
    report["fig4_with_noise"] = noisy
    md += ["### With measurement noise (2 mm, 1 cm/s per 1 ms sample) and 20 ms latency, seeds 0-4", "",
           "| desired [s] | reference caught, worst error [ms] | physical caught, errors per seed [ms] | "
           "reference speed at its catch [mm/s] | ms per 0.1 mm of physical offset |", "|---|---|---|---|---|"]
    for T in sorted({r["target"] for r in noisy}):
        sel = [r for r in noisy if r["target"] == T]
        worst_ref = max(abs(r["reference_error_ms"]) for r in sel)
        speed = float(np.mean([r["reference_speed"] for r in sel]))
        md.append(f"| {T:g} | {worst_ref:.1f} | " + " / ".join(f"{r['error_ms']:+.0f}" for r in sel) +
                  f" | {1e3 * speed:.1f} | {1e-4 / speed * 1e3:.0f} |")
    md += ["", "The timing loop holds the *reference* to the target with noise too. The physical catch is the "
           "moment the noisily tracked relative state enters the 1 cm ball, which the closing phase approaches "
           "at a few mm/s: a tracking offset of a tenth of a millimetre moves it by the tens of milliseconds "
           "in the last column. The spread is the catch definition's sensitivity, not the controller's.", ""]

    # --- Fig. 4(c)-(d)
    pruns = fig4_catch_point(model)
    prow = []
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for s, r in pruns:
        axes[0].plot(r.catcher[:, 0], r.catcher[:, 1], label=f"catcher, object {s:g} m/s")
        axes[0].plot(r.object[:, 0], r.object[:, 1], c="grey", lw=0.6)
        axes[1].plot(r.t, r.lam, label=f"{s:g} m/s")
        prow.append({"speed": s, "target_time": r.timing["target_time"], "catch_time": r.catch_time,
                     "catch_position": None if r.catch_position is None else r.catch_position.tolist(),
                     "position_error_mm": None if r.timing["catch_position_error"] is None
                     else 1e3 * r.timing["catch_position_error"], "lambda": r.timing["lambda"]})
    axes[0].plot(*pruns[0][1].timing["target_position"], "k*", ms=12, label="desired catch point")
    axes[0].set(xlabel="x [m]", ylabel="y [m]", title="Fig. 4(c): paths (grey: object)", aspect="equal",
                xlim=(-0.05, 0.8), ylim=(-0.05, 0.5))
    axes[0].legend(fontsize=7)
    axes[1].set(xlabel="t [s]", ylabel="lambda", title="Fig. 4(d): temporal scaling")
    axes[1].legend(fontsize=8)
    save_figure(fig, out / "fig4cd_catch_point.png")
    report["fig4_catch_point"] = prow
    tgt = pruns[0][1].timing["target_position"]
    md += ["## Fig. 4(c)-(d): catch at a desired position", "",
           f"Same start, object along +x at several speeds, desired catch point {tuple(tgt)} m. The target "
           "time is re-derived every period from the measured object state (closest approach of the "
           "predicted path).", "",
           "| object speed [m/s] | target time [s] | caught [s] | catch position [m] | position error [mm] | final λ |",
           "|---|---|---|---|---|---|"]
    for r in prow:
        pos = "-" if r["catch_position"] is None else "(" + ", ".join(f"{v:.4f}" for v in r["catch_position"]) + ")"
        err = "-" if r["position_error_mm"] is None else f"{r['position_error_mm']:.2f}"
        md.append(f"| {r['speed']:g} | {r['target_time']:.3f} | {r['catch_time']:.3f} | {pos} | {err} | "
                  f"{r['lambda']:.3f} |")
    md += ["", "![Fig. 4(c)-(d)](fig4cd_catch_point.png)", ""]
    brake = braking_catch_point(model, target=tuple(tgt))
    brake_old = braking_catch_point(model, target=tuple(tgt), accel_window=None)
    report["braking_catch_point"] = brake
    report["braking_catch_point_per_step_estimate"] = brake_old
    md += [f"A braking object (0.4 m/s, friction 0.01, i.e. −0.098 m/s²) to the same point, which it reaches at "
           f"{brake[0]['arrival']:.3f} s; the target time uses the estimated object acceleration "
           "(`predict_acceleration=True`, least-squares slope of the measured velocities over "
           "`CatcherConfig.accel_window` = 0.2 s); for comparison the earlier per-step average of velocity "
           "differences (`accel_window=None`). Noise as above:", "",
           "| run | caught [s] | catch-time error [ms] | position error [mm] | per-step estimate: error [ms] | "
           "position error [mm] |", "|---|---|---|---|---|---|"]

    def mm(row):
        return "-" if row["position_error_mm"] is None else f"{row['position_error_mm']:.1f}"

    for r, old in zip(brake, brake_old, strict=True):
        md.append(f"| {'noise-free' if r['seed'] is None else 'seed ' + str(r['seed'])} | {r['catch_time']:.3f} | "
                  f"{r['catch_time_error_ms']:+.0f} | {mm(r)} | {old['catch_time_error_ms']:+.0f} | {mm(old)} |")
    md.append("")

    # --- plant gain along catches
    fig, ax = plt.subplots(figsize=(6, 4))
    ops = {}
    for T in (2.5, 3.0, 3.5):
        op = operating_points(model, T)
        ops[T] = op
        line, = ax.plot(op["t"], op["g"], label=f"T = {T} s (g* = {op['g_star']:.2f} s)")
        ax.plot([0.0, T], [op["g_star"], 0.0], ":", c=line.get_color(), lw=0.8)
    ax.set(xlabel="t [s]", ylabel="plant gain g = -dR/dλ [s]", title="plant gain along the catch "
           "(dotted: g*(t) = g*(0)(1 - t/T))")
    ax.legend(fontsize=8)
    save_figure(fig, out / "plant_gain.png")
    report["operating_points"] = {str(T): {k: v for k, v in op.items()} for T, op in ops.items()}
    g_star = ops[3.0]["g_star"]
    kp0, kd0 = ops[3.0]["kp"], ops[3.0]["kd"]
    md += ["## Loop model and operating points", "",
           "Linearised loop (module docstring of `seds_opt.analysis.timing_gains`): plant = static gain "
           "−g with g = −∂R/∂λ ≈ R/λ, controller C(z) = ((kP+kD) z − kD)/(z(z−1)), closed-loop polynomial "
           "z² + (g(kP+kD) − 1) z − g kD. Stable iff kP > 0, g kD > −1, g(kP + 2kD) < 2 (Jury).", "",
           "**Where to linearise.** The loop starts at λ = 1 but leaves it at the first update; it settles at its "
           "equilibrium λ*, where R(ξ, λ*) = T − t. Since R ≈ s*/λ, g = −∂R/∂λ ≈ s*/λ² changes with λ itself, so "
           "the plant gain at the start, g(λ = 1), and at the equilibrium, g* = g(λ*), differ by about λ*². For "
           "a target earlier than the unmodified catch (λ* > 1, every Fig. 4 target on this model) g* < g(1); "
           "for a later one g* > g(1). Only g* predicts convergence or oscillation (tests and the tables below). "
           "With λ* held the path is the same, so λ* stays put and g*(t) ≈ (T − t)/λ* shrinks linearly to 0: "
           "the region (a triangle through the origin in (g kP, g kD)) at g*(0) covers the whole catch, and a pair "
           "outside it at t = 0 re-enters at t = T(1 − c), c = min(2/(g*(kP + 2kD)), −1/(g* kD)).", "",
           "| target T [s] | λ* | g* at start [s] | g(λ = 1) at start [s] | g0 = max used for the gains [s] | "
           "kP = 1/g0 | g* kP (pole 1 − g* kP) |", "|---|---|---|---|---|---|---|"]
    for T, op in ops.items():
        md.append(f"| {T} | {op['lambda_star']:.3f} | {op['g_star']:.3f} | {op['g_start']:.3f} | {op['g0']:.3f} | "
                  f"{op['kp']:.3f} | {op['g_star'] * op['kp']:.3f} |")
    md += ["", "![plant gain](plant_gain.png)", ""]

    # --- region, root locus, margins
    kp_grid = np.linspace(0.0, 3.6 / g_star, 289)
    kd_grid = np.linspace(-2.0 / g_star, 1.5 / g_star, 281)
    rho = stable_region(g_star, kp_grid, kd_grid)
    # python-control cross-check of the grid on a few points
    check_pts = [(0.5 / g_star, 0.1 / g_star), (1.0 / g_star, 0.0), (2.5 / g_star, 0.0), (1.0 / g_star, 0.7 / g_star),
                 (0.3 / g_star, -1.2 / g_star)]
    max_dev = max(float(abs(np.max(np.abs(control_poles(g_star, a, b)))
                            - np.max(np.abs(closed_loop_poles(g_star, a, b))))) for a, b in check_pts)
    # pairs as (g* kP, g* kD) at the equilibrium of the T = 3 s catch
    pairs = [("deadbeat at g*", 1.0, 0.0), ("inside, with D", 0.6, 0.3), ("inside, negative D", 1.2, -0.3),
             ("inside, oscillating", 1.8, 0.0), ("outside, re-enters early", 2.3, 0.0),
             ("outside: kP too large", 3.2, 0.0), ("outside: kD too large", 0.8, 1.3),
             ("outside: kD too negative", 0.5, -1.8)]
    sims = []
    for name, a, b in pairs:
        gs = simulate_gain_pair(model, a, b, 3.0, normalised=True, t_max=3.5)  # window 0.8 T, then the catch
        gs["name"] = name
        sims.append(gs)
    small = []
    for name, a, b in pairs:
        if name.startswith("deadbeat"):
            continue  # its error is at the prediction's jitter after one period: no rate to measure
        ss = small_signal_gain_pair(model, a, b)
        ss["name"] = name
        small.append(ss)
    # the start linearisation against the equilibrium one: a pair designed at g(lambda = 1)
    xi_fig = np.r_[FIG4_START, FIG4_VELOCITY]
    g1 = pred.plant_gain(xi_fig, 1.0)
    start_case = simulate_gain_pair(model, 3.2 / g1, 0.0, 3.0)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    cs = axes[0].contourf(kp_grid * g_star, kd_grid * g_star, np.minimum(rho, 1.5), levels=np.linspace(0, 1.5, 16),
                          cmap="viridis")
    axes[0].contour(kp_grid * g_star, kd_grid * g_star, rho, levels=[1.0], colors="r")
    fig.colorbar(cs, ax=axes[0], label="spectral radius at g*")
    for s in sims:
        ok = s["settle_time"] is not None and s["settle_time"] < 0.5 * s["window"] and s["unstable_until"] <= 0
        axes[0].plot(s["normalised"][0], s["normalised"][1], "o" if ok else "x", c="w" if ok else "r", ms=9, mew=2)
    axes[0].set(xlabel="g* kP", ylabel="g* kD", title="stable region at g* (red: |z| = 1); o/x: simulations")
    for s in sims:
        ax = axes[1] if s["stable_linear"] else axes[2]
        ax.plot(s["t"], s["lambda"], label=f"{s['name']}", lw=1)
    for ax, kind in ((axes[1], "inside"), (axes[2], "outside")):
        ax.set(xlabel="t [s]", ylabel="lambda", xlim=(0, 2.5), title=f"lambda, gain pairs {kind} the region (T = 3 s)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, out / "stable_region.png")
    # root locus (P only) at g* and at half of it
    fig, ax = plt.subplots(figsize=(7, 6))
    gains = np.linspace(0, 3.0 / g_star, 601)
    for ratio, marker in ((0.0, "."), (0.3, "+"), (-0.5, "x")):
        for gg, col in ((g_star, "C0"), (0.5 * g_star, "C1")):
            L = ct.tf([gg * (1 + ratio), -gg * ratio], [1.0, -1.0, 0.0], 0.01)
            rl = ct.root_locus_map(L, gains=gains)
            ax.plot(rl.loci.real.ravel(), rl.loci.imag.ravel(), marker, c=col, ms=3, alpha=0.6,
                    label=f"kD = {ratio:g} kP, g = {gg:.2f} s")
    th = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(th), np.sin(th), "k", lw=0.8)
    ax.set(xlabel="Re z", ylabel="Im z", aspect="equal", xlim=(-3.2, 1.3), ylim=(-1.3, 1.3),
           title="closed-loop poles for kP in [0, 3/g*] (python-control root_locus_map)")
    ax.legend(fontsize=7, loc="lower left")
    save_figure(fig, out / "root_locus.png")
    crit = [critical_gain(g_star, r) for r in (0.0, 0.3)]
    margins = {"default at g(λ = 1) of the start": loop_margins(ops[3.0]["g_start"], kp0, kd0),
               "default at g* (equilibrium, start)": loop_margins(g_star, kp0, kd0),
               "default at g*/2 (mid-catch)": loop_margins(0.5 * g_star, kp0, kd0)}
    strip = ("lambda", "t", "error")
    report.update({"g_star": g_star, "g0": ops[3.0]["g0"],
                   "default_gains": {"kp": kp0, "kd": kd0, "normalised": DEFAULT_NORMALISED_GAINS},
                   "margins": margins, "critical_kp": crit, "python_control_vs_analytic_max_dev": max_dev,
                   "gain_pairs": [{k: v for k, v in s.items() if k not in strip} for s in sims],
                   "small_signal": [{k: v for k, v in s.items() if k not in strip} for s in small],
                   "start_linearisation_case": {k: v for k, v in start_case.items() if k not in strip}})

    def fmt(v, spec=".3f"):
        return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)

    md += ["## Stable gain region, root locus, margins", "",
           f"At the equilibrium of the T = 3 s catch, λ* = {ops[3.0]['lambda_star']:.3f}, g* = {g_star:.3f} s (grid "
           f"poles agree with `control.feedback(L, 1).poles()` to {max_dev:.1e}).", "",
           "![stable region](stable_region.png)", "",
           "**Small-signal check** (linear regime, quantitative): target 0.1 % earlier than the unscaled prediction, "
           "so the loop starts 0.1 % from its equilibrium (λ* ≈ 1.001); gains normalised by that g*; ρ_sim = "
           "least-squares growth of |T̂ − T| per period while λ is within 5 % of λ* and the error above 1 % of its "
           "start (and above 10 µs, the prediction's jitter along the 1 ms reference):", "",
           "| pair | g* kP | g* kD | ρ_lin (poles) | ρ_sim | periods measured |", "|---|---|---|---|---|---|"]
    for s in small:
        md.append(f"| {s['name']} | {s['normalised'][0]:.2f} | {s['normalised'][1]:.2f} | {s['rho_linear']:.3f} | "
                  f"{fmt(s['rho_sim'])} | {len(s['linear_run'])} |")
    md += ["", "**Large-signal check** (the T = 3 s catch from λ0 = 1, gains normalised by g* of its first state, "
           f"window {sims[0]['window']:.1f} s): 'unstable until' is the analysis' prediction of when the shrinking "
           "g* brings the pair back into the region; 'settled at' is when |T̂ − T| falls below 1 ms for good "
           "(simulation); ρ_sim over the longest stretch in the linear range against ρ_lin at g* of that stretch; "
           "ρ_lin(λ = 1) is the linearisation at the start, for comparison:", "",
           "| pair | g* kP | g* kD | ρ_lin at g* | verdict | unstable until [s] | settled at [s] | "
           "ρ_sim / ρ_lin there | ρ_lin(λ = 1) | λ reversals in 1st s | hit λ bounds | catch error [ms] |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in sims:
        md.append(f"| {s['name']} | {s['normalised'][0]:.2f} | {s['normalised'][1]:.2f} | {s['rho_linear']:.3f} | "
                  f"{'stable' if s['stable_linear'] else 'UNSTABLE'} | {s['unstable_until']:.2f} | "
                  f"{fmt(s['settle_time'], '.2f')} | {fmt(s['rho_sim'])} / {fmt(s['rho_linear_run'])} | "
                  f"{s['rho_linear_start']:.3f} | {s['lambda_sign_changes_first_second']} | {s['hit_bounds']} | "
                  f"{fmt(1e3 * s['catch_time_error'], '+.1f')} |")
    sc = start_case
    md += ["", f"**Linearising at the start is not predictive.** kP = 3.2/g(λ = 1) = {sc['kp']:.3f} (kD = 0) is "
           f"outside the region at the start (ρ_lin(λ = 1) = {sc['rho_linear_start']:.2f}) but inside at the "
           f"equilibrium (g* kP = {sc['normalised'][0]:.2f}, ρ_lin = {sc['rho_linear']:.2f}); the simulation "
           f"settles at {fmt(sc['settle_time'], '.2f')} s. This is the pair the old report called unstable on this "
           "model (its g0 was g(λ = 1)).", "",
           "![root locus](root_locus.png)", "",
           f"Largest stable kP at g* (P only): analytic 2/g* = {crit[0]['analytic']:.4f}, root locus "
           f"{crit[0]['root_locus']:.4f}; with kD = 0.3 kP: {crit[1]['analytic']:.4f} vs {crit[1]['root_locus']:.4f}.",
           "", f"Margins of the default loop (kP = 1/g0 = {kp0:.3f}, kD = {kd0:g}; python-control "
           "`stability_margins`):", "",
           "| operating point | gain margin | phase margin [deg] |", "|---|---|---|"]
    for k, m in margins.items():
        md.append(f"| {k} | {m['gain_margin']:.2f} | {m['phase_margin_deg']:.1f} |")
    md += ["", "### The paper's claim: stable for every positive kP", "",
           "* It holds for the continuous-time law (λ' = kP (T̂ − T) gives the pole −g kP < 0 for every kP > 0) "
           "and for the sampled law near the end of a catch, where g* → 0 so g* kP < 2 eventually for any kP.",
           f"* It fails for the sampled law: with kD = 0 the equilibrium pole is z = 1 − g* kP, outside the unit "
           f"circle for kP > 2/g* ({2 / g_star:.3f} here at g* = {g_star:.2f} s); the small-signal runs grow at the "
           "predicted rate. Under the λ bounds the instability is a bounded oscillation (bang-bang between the "
           "bounds), not divergence, and it lasts until the shrinking g* re-enters the region; the simulations "
           "settle only after the predicted re-entry time. g* ≈ (T − t)/λ*, so the limit is lower for later "
           "targets (g* grows as T²/s*).",
           "* With a D term the region is the triangle kP > 0, g kD > −1, g(kP + 2kD) < 2: a large positive "
           "kD destabilises even a small kP.", "",
           "Default gains: kP = 1/g0, kD = 0, with g0 = max(g(λ = 1), g(λ*)) from the first state "
           "(`seds_opt.timing.largest_plant_gain`). Since g ≈ s*/λ² is monotone between λ = 1 and λ*, g kP ≤ 1 "
           "all the way from the start to the equilibrium: no overshoot, and at the equilibrium a real pole "
           "1 − g*/g0 in [0, 1) — deadbeat for targets later than the unmodified catch (g0 = g*), slower "
           f"(1 − g*/g0 = {1 - g_star * kp0:.2f} for T = 3 s here) for earlier ones. Gain margin at g*: "
           f"{margins['default at g* (equilibrium, start)']['gain_margin']:.2f}.", ""]

    # --- benchmark
    if bench:
        b = bench_duration_prediction(model)
        report["prediction_benchmark"] = b
        md += ["## Duration prediction benchmark", "",
               f"One prediction from the first state of {b['methods']['numpy']['n_states']} random catches "
               f"(mean predicted time {b['mean_predicted_time_s']:.2f} s), RK4 step {b['step']} s, single thread; "
               "error against RK4 at 1 ms.", "",
               "| method | ms / prediction | ratio to fastest | max error [ms] |", "|---|---|---|---|"]
        for name, row in b["methods"].items():
            md.append(f"| {name} | {row['ms_per_prediction']:.3f} | {row['ratio_to_fastest']:.1f} | "
                      f"{row['max_abs_error_ms']:.3f} |")
        md += ["", f"Chosen (`method='auto'`): **{b['auto_method']}**, {b['auto_ms_per_prediction']:.3f} ms per "
               f"prediction (requirement ≤ 1 ms: {'met' if b['meets_requirement'] else 'NOT met'}).", ""]
    md += ["## Limits", "",
           "* The catch time is controlled through the *reference*; the physical catch follows it because the "
           "tracker's feed-forward is the exact change of the scaled desired velocity. When the tracker saturates "
           "(λ near 3 from far away: 20 m/s² limit) the physical catch lags the reference (table of hard "
           "targets above).",
           "* With measurement noise the simulator's per-step measurements at a 1 ms step are much noisier than a "
           "camera's at 90 Hz, and the catch-point target time inherits the velocity noise (smoothed per period, "
           "`TimingConfig.target_smoothing`). The physical catch then scatters by tens of ms around the target "
           "(table above) while the reference stays on it.",
           "* The duration prediction samples the path every 20 ms of model time and interpolates both tests "
           "linearly; a window in which both tests hold that is shorter than that and invisible in the "
           "interpolation would be missed (the benchmark's error column bounds it on random starts).", ""]
    write_text(out / "timing_report.md", "\n".join(md) + "\n")
    write_text(out / "timing_report.json", dumps(report, indent=1) + "\n")
    return report


