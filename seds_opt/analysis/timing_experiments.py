r"""Simulated experiments of the timing loop: Fig. 4 of the paper (catch time and catch point, with
noise, braking), the plant gain along simulated catches, and gain pairs checked against the
linear analysis of :mod:`seds_opt.analysis.timing_loop`.
"""

from __future__ import annotations

import numpy as np

from .._validation import check_positive
from ..exceptions import InvalidValueError
from .timing_loop import closed_loop_poles, operating_point, unstable_until

__all__ = [
    "PAPER_FIG4",
    "operating_points",
    "simulate_gain_pair",
    "small_signal_gain_pair",
    "fig4_catch_time",
    "reference_catch",
    "fig4_with_noise",
    "braking_catch_point",
    "fig4_catch_point",
]


#: paper Fig. 4(a)-(b): desired catch time -> catch time reported in the paper [s]
PAPER_FIG4 = {2.5: 2.47, 3.0: 3.00, 3.5: 3.47}


FIG4_START = (0.0, 0.4)


FIG4_VELOCITY = (0.2, 0.0)


def _sim(model, target_time=None, target_position=None, *, velocity=FIG4_VELOCITY, start=FIG4_START, kp=None,
         kd=None, t_max=None, dt=0.001, lambda_bounds=None):
    from ..catching.simulation import CatcherConfig, simulate_catch
    from ..timing import DEFAULT_LAMBDA_BOUNDS, TimingConfig

    lo, hi = DEFAULT_LAMBDA_BOUNDS if lambda_bounds is None else lambda_bounds
    timing = TimingConfig(target_time=target_time, target_position=target_position, kp=kp, kd=kd,
                          lambda_min=lo, lambda_max=hi)
    horizon = t_max or (max(6.0, (target_time or 0.0) + 2.0))
    return simulate_catch(model, start, velocity, config=CatcherConfig(dt=dt, t_max=horizon), timing=timing)


def operating_points(model, target_time: float, *, every: int = 10, **sim_kwargs) -> dict:
    """Plant gain ``g`` along a controlled catch to ``target_time`` (default gains).

    Returns the time, remaining time ``R``, ``lambda`` and ``g = -dR/dlambda`` every ``every``
    controller periods, with the run's ``kp``, ``kd``, the gain ``g0`` they were designed for and the
    equilibrium gain ``g_star`` of the first state (:func:`operating_point`).
    """
    from ..timing import DurationPredictor

    res = _sim(model, target_time, **sim_kwargs)
    pred = DurationPredictor(model)
    idx = np.arange(0, res.t.size, int(round(res.timing.period / res.timing.dt)) * every)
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
    return {**rows, "kp": res.timing.kp, "kd": res.timing.kd, "g0": res.timing.plant_gain0,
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
    per = int(round(res.timing.period / res.timing.dt))
    lam_after = res.lam[::per]
    lam_before = np.r_[1.0, lam_after[:-1]]
    n = min(lam_after.size, int(np.floor(window / res.timing.period + 1e-9)) + 1)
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
    first_second = lam_after[: int(round(1.0 / res.timing.period))]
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
        "settled": bool(np.all(tail)), "settle_time": None if settle_k >= e.size else settle_k * res.timing.period,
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
        err = r.timing.catch_position_error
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
