r"""Simulated experiments of the timing loop: Fig. 4 of the paper (catch time and catch point, with
noise, braking), the plant gain along simulated catches, and gain pairs checked against the
linear analysis of :mod:`seds_opt.analysis.timing_loop`.

Every experiment returns frozen result types with a ``to_dict()`` for JSON; the report
(:mod:`seds_opt.analysis.timing_report`) formats them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np

from .._json import strict_json
from .._validation import check_positive
from ..catching.simulation import CatcherConfig, CatchResult
from ..exceptions import InvalidValueError
from .timing_loop import closed_loop_poles, operating_point, unstable_until

__all__ = [
    "PAPER_FIG4",
    "FIG4_START",
    "FIG4_VELOCITY",
    "FIG4_CATCHER",
    "FIG4_NOISY",
    "SETTLE_TOLERANCE",
    "SETTLE_HOLD",
    "LINEAR_BAND",
    "ERROR_FLOOR",
    "PREDICTION_JITTER",
    "DRIFT_MARGIN",
    "REVERSAL_WINDOW",
    "SMALL_SIGNAL_OFFSET",
    "OperatingPoints",
    "GainPairResult",
    "SmallSignalResult",
    "TimedCatch",
    "HardTarget",
    "NoisyCatch",
    "BrakingCatch",
    "CatchPointRun",
    "operating_points",
    "simulate_gain_pair",
    "small_signal_gain_pair",
    "prediction_drift",
    "fig4_catch_time",
    "hard_targets",
    "reference_catch",
    "fig4_with_noise",
    "braking_catch_point",
    "fig4_catch_point",
]


#: paper Fig. 4(a)-(b): desired catch time -> catch time reported in the paper [s]
PAPER_FIG4 = {2.5: 2.47, 3.0: 3.00, 3.5: 3.47}

#: Fig. 4 start: object position [m] (the catcher starts at the origin at rest)
FIG4_START = (0.0, 0.4)

#: Fig. 4 object velocity [m/s]
FIG4_VELOCITY = (0.2, 0.0)

#: catcher of every experiment here: a 1 ms step, default thresholds and tracker (``t_max`` per run)
FIG4_CATCHER = CatcherConfig(dt=0.001)

#: the noisy catcher of :func:`fig4_with_noise` and :func:`braking_catch_point` (``seed`` per run)
FIG4_NOISY = replace(FIG4_CATCHER, noise_position=0.002, noise_velocity=0.01, latency=0.02)

#: :func:`simulate_gain_pair`: settled when ``|T_hat - T|`` stays below this [s] ...
SETTLE_TOLERANCE = 1e-3
#: ... over this many periods
SETTLE_HOLD = 20
#: linear range: ``|lambda / lambda* - 1|`` at most this
LINEAR_BAND = 0.05
#: growth measured while ``|e|`` is above this fraction of its value at the start of the run ...
ERROR_FLOOR = 1e-2
#: ... and above the prediction's own jitter along the 1 ms reference [s], at least ...
PREDICTION_JITTER = 1e-5
#: ... or this many times the largest change of ``T_hat`` per period along the unscaled catch
#: (:func:`prediction_drift`): a drift ``d`` per period holds the error of a loop of rate ``rho`` at
#: ``d / (1 - rho)``, which a rate measured down to it would mistake for slower convergence
DRIFT_MARGIN = 10.0
#: reversals of lambda are counted over the first this many seconds [s]
REVERSAL_WINDOW = 1.0
#: :func:`small_signal_gain_pair`: the target is this fraction earlier than the unscaled prediction
SMALL_SIGNAL_OFFSET = 1e-3

# moves of lambda smaller than this are the settled loop correcting the prediction's jitter,
# not reversals of a swing
_REAL_MOVE = 1e-2


def _sim(model, target_time=None, target_position=None, *, velocity=FIG4_VELOCITY, start=FIG4_START, kp=None,
         kd=None, t_max=None, catcher: CatcherConfig = FIG4_CATCHER, lambda_bounds=None) -> CatchResult:
    from ..catching.simulation import simulate_catch
    from ..timing import DEFAULT_LAMBDA_BOUNDS, TimingConfig

    lo, hi = DEFAULT_LAMBDA_BOUNDS if lambda_bounds is None else lambda_bounds
    timing = TimingConfig(target_time=target_time, target_position=target_position, kp=kp, kd=kd,
                          lambda_min=lo, lambda_max=hi)
    horizon = t_max or (max(6.0, (target_time or 0.0) + 2.0))
    return simulate_catch(model, start, velocity, config=replace(catcher, t_max=horizon), timing=timing)


def _fields_dict(obj, rename=None) -> dict:
    """JSON-ready dict of a dataclass's fields in declaration order (``rename``: field -> key)."""
    rename = rename or {}
    return strict_json({rename.get(f.name, f.name): getattr(obj, f.name) for f in fields(obj)})


@dataclass(frozen=True)
class OperatingPoints:
    """Plant gain along a controlled catch (:func:`operating_points`).

    Attributes
    ----------
    t, R, lam, g : ndarray of shape (n,)
        Time [s], remaining time ``R`` [s], ``lambda`` and plant gain ``g = -dR/dlambda`` [s] every
        few controller periods, until ``R`` reaches 0.
    kp, kd : float
        The run's gains.
    g0 : float
        The gain they were designed for [s].
    g_star, lambda_star, g_start : float
        Equilibrium of the first state (:func:`~seds_opt.analysis.timing_loop.operating_point`).
    catch_time : float
        [s].
    """

    t: np.ndarray = field(repr=False)
    R: np.ndarray = field(repr=False)
    lam: np.ndarray = field(repr=False)
    g: np.ndarray = field(repr=False)
    kp: float
    kd: float
    g0: float
    g_star: float
    lambda_star: float
    g_start: float
    catch_time: float

    def to_dict(self) -> dict:
        """JSON-ready dict (``lam`` under the key ``"lambda"``)."""
        return _fields_dict(self, {"lam": "lambda"})


def operating_points(model, target_time: float, *, every: int = 10, **sim_kwargs) -> OperatingPoints:
    """Plant gain ``g`` along a controlled catch to ``target_time`` (default gains).

    Samples the time, remaining time ``R``, ``lambda`` and ``g = -dR/dlambda`` every ``every``
    controller periods, with the run's ``kp``, ``kd``, the gain ``g0`` they were designed for and the
    equilibrium gain ``g_star`` of the first state (:func:`operating_point`).
    """
    from ..timing import DurationPredictor

    res = _sim(model, target_time, **sim_kwargs)
    pred = DurationPredictor(model)
    idx = np.arange(0, res.t.size, int(round(res.timing.period / res.timing.dt)) * every)
    rows = {"t": [], "R": [], "lam": [], "g": []}
    for i in idx:
        lam = float(res.lam[i])
        R = pred.remaining_time(res.reference[i], lam)
        if R <= 0:
            break
        rows["t"].append(float(res.t[i]))
        rows["R"].append(R)
        rows["lam"].append(lam)
        rows["g"].append(pred.plant_gain(res.reference[i], lam))
    op = operating_point(pred, res.reference[0], 0.0, target_time)
    return OperatingPoints(**{k: np.array(v, dtype=float) for k, v in rows.items()}, kp=res.timing.kp,
                           kd=res.timing.kd, g0=res.timing.plant_gain0, g_star=op.g_star,
                           lambda_star=op.lambda_star, g_start=op.g_start, catch_time=res.catch_time)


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


def _above_floor(e: np.ndarray, in_band: np.ndarray, floor: float) -> np.ndarray:
    """``in_band`` where ``|e|`` is above ``floor`` times its value at the start of each in-band stretch.

    A stretch ends at the first sample below the floor; the next in-band sample starts a new one.
    """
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
    return ok


def _reversals(lam: np.ndarray) -> int:
    """Sign changes between consecutive moves of ``lam`` larger than the settled loop's jitter."""
    dl = np.diff(lam)
    dl = dl[np.abs(dl) > _REAL_MOVE]
    return int(np.sum(np.sign(dl[1:]) * np.sign(dl[:-1]) < 0))


_TRACES = ("error", "lambda", "t")


@dataclass(frozen=True)
class GainPairResult:
    """A catch with fixed gains against the linear loop (:func:`simulate_gain_pair`).

    Attributes
    ----------
    kp, kd : float
        The gains used.
    g_star, lambda_star, g_start : float
        Equilibrium of the first state: its plant gain [s], ``lambda*``, and the gain at ``lambda = 1`` [s].
    normalised : tuple of float
        ``(g* kP, g* kD)``.
    rho_linear, rho_linear_start : float
        Spectral radius of the linear loop at ``g*`` and at ``g(lambda = 1)``.
    stable_linear, stable_linear_start : bool
        Those radii below one.
    unstable_until : float
        When the shrinking ``g*`` brings the pair back into the region [s] (0 if stable from the start).
    window : float
        Span of controller updates analysed [s].
    rho_sim : float
        Measured growth of ``|T_hat - T|`` per period in the linear range (``nan`` if never there).
    linear_run : tuple of int
        The periods it was measured over.
    rho_linear_run : float
        The linear loop's radius at ``g*`` of the middle of that run (``nan`` without a run).
    noise_floor : float
        The error below which no growth was measured [s] (:func:`simulate_gain_pair`'s ``noise``).
    settled : bool
        ``|T_hat - T|`` within the tolerance over the last periods of the window.
    settle_time : float or None
        From when on it stays there [s].
    residual : float
        Largest ``|T_hat - T|`` over those periods [s].
    lambda_sign_changes_first_second : int
        Reversals of real moves of ``lambda`` in the first :data:`REVERSAL_WINDOW` seconds.
    hit_bounds : bool
        ``lambda`` touched a bound.
    catch_time, catch_time_error : float
        Physical catch time and its error against the target [s].
    error : ndarray of shape (n_updates,)
        ``T_hat_k - T`` per controller update [s].
    lam, t : ndarray of shape (n_periods,)
        ``lambda`` after each update and its time [s].
    """

    kp: float
    kd: float
    g_star: float
    lambda_star: float
    g_start: float
    normalised: tuple[float, float]
    rho_linear: float
    stable_linear: bool
    rho_linear_start: float
    stable_linear_start: bool
    unstable_until: float
    window: float
    rho_sim: float
    linear_run: tuple[int, ...]
    rho_linear_run: float
    noise_floor: float
    settled: bool
    settle_time: float | None
    residual: float
    lambda_sign_changes_first_second: int
    hit_bounds: bool
    catch_time: float
    catch_time_error: float
    error: np.ndarray = field(repr=False)
    lam: np.ndarray = field(repr=False)
    t: np.ndarray = field(repr=False)

    def to_dict(self, *, traces: bool = True) -> dict:
        """JSON-ready dict (``lam`` under ``"lambda"``; non-finite values as ``None``).

        ``traces=False`` leaves out the per-period ``error``, ``lambda`` and ``t``.
        """
        out = _fields_dict(self, {"lam": "lambda"})
        return out if traces else {k: v for k, v in out.items() if k not in _TRACES}


@dataclass(frozen=True)
class SmallSignalResult(GainPairResult):
    """:class:`GainPairResult` of :func:`small_signal_gain_pair`, with its target.

    Attributes
    ----------
    target_time : float
        ``(1 - offset)`` times the unscaled prediction [s].
    offset : float
        Relative distance of the start from the equilibrium.
    """

    target_time: float
    offset: float


def simulate_gain_pair(model, kp: float, kd: float, target_time: float, *, normalised: bool = False,
                       window: float | None = None, settle_tolerance: float = SETTLE_TOLERANCE,
                       hold: int = SETTLE_HOLD, linear_band: float = LINEAR_BAND, floor: float = ERROR_FLOOR,
                       noise: float | None = None, **sim_kwargs) -> GainPairResult:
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
      (default: the prediction's own drift along the unscaled catch, :func:`prediction_drift`,
      times :data:`DRIFT_MARGIN`, at least :data:`PREDICTION_JITTER`). ``nan`` when the loop never
      enters that range (it oscillates between the bounds). ``rho_linear_run`` is the linear loop's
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
    noise : float, optional
        [s]; see ``rho_sim``.
    **sim_kwargs
        Passed to the simulation (``t_max``, ``start``, ``velocity``, ``catcher``, ``lambda_bounds``).

    Returns
    -------
    GainPairResult
    """
    from ..timing import DEFAULT_LAMBDA_BOUNDS, DurationPredictor

    pred = DurationPredictor(model)
    bounds = sim_kwargs.get("lambda_bounds") or DEFAULT_LAMBDA_BOUNDS
    xi0 = np.r_[sim_kwargs.get("start", FIG4_START), sim_kwargs.get("velocity", FIG4_VELOCITY)]
    op = operating_point(pred, xi0, 0.0, target_time, bounds)
    g_star = op.g_star
    if normalised:
        kp, kd = kp / g_star, kd / g_star
    window = 0.8 * target_time if window is None else check_positive(window, "window")
    sim_kwargs.setdefault("t_max", window + 0.01)
    res = _sim(model, target_time, kp=kp, kd=kd, **sim_kwargs)
    if noise is None:
        drift = prediction_drift(model, window, start=xi0[: xi0.size // 2], velocity=xi0[xi0.size // 2:],
                                 catcher=sim_kwargs.get("catcher", FIG4_CATCHER), predictor=pred)
        noise = max(PREDICTION_JITTER, DRIFT_MARGIN * drift)
    noise = check_positive(noise, "noise")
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
    in_band = (np.abs(lam_k / op.lambda_star - 1.0) <= linear_band) & ~at_bound & (np.abs(e) > noise)
    rho_sim, run = _growth_rate(e, _above_floor(e, in_band, floor))
    inside = np.abs(e) <= settle_tolerance
    tail = inside[-hold:] if e.size >= hold else np.array([False])
    outside_idx = np.flatnonzero(~inside)
    settle_k = 0 if outside_idx.size == 0 else int(outside_idx[-1]) + 1
    rho_lin = float(np.max(np.abs(closed_loop_poles(g_star, kp, kd))))
    rho_start = float(np.max(np.abs(closed_loop_poles(op.g_start, kp, kd))))
    rho_run = float("nan")
    if run and np.isfinite(rho_sim):
        k_mid = run[len(run) // 2]
        g_run = pred.plant_gain(res.reference[k_mid * per], op.lambda_star)
        rho_run = float(np.max(np.abs(closed_loop_poles(g_run, kp, kd))))
    return GainPairResult(
        kp=kp, kd=kd, g_star=g_star, lambda_star=op.lambda_star, g_start=op.g_start,
        normalised=(g_star * kp, g_star * kd),
        rho_linear=rho_lin, stable_linear=rho_lin < 1.0,
        rho_linear_start=rho_start, stable_linear_start=rho_start < 1.0,
        unstable_until=unstable_until(g_star, kp, kd, target_time), window=window,
        rho_sim=rho_sim, linear_run=tuple(run), rho_linear_run=rho_run, noise_floor=noise,
        settled=bool(np.all(tail)), settle_time=None if settle_k >= e.size else settle_k * res.timing.period,
        residual=float(np.max(np.abs(e[-hold:]))) if e.size else float("nan"),
        lambda_sign_changes_first_second=_reversals(lam_after[: int(round(REVERSAL_WINDOW / res.timing.period))]),
        hit_bounds=bool(np.any(np.isclose(lam_after, bounds[0]) | np.isclose(lam_after, bounds[1]))),
        catch_time=res.catch_time, catch_time_error=res.catch_time - target_time,
        error=e, lam=np.asarray(lam_after, dtype=float), t=np.asarray(res.t[::per], dtype=float),
    )


def prediction_drift(model, window: float, *, start=FIG4_START, velocity=FIG4_VELOCITY,
                     catcher: CatcherConfig = FIG4_CATCHER, period: float | None = None, predictor=None) -> float:
    """Largest change of the predicted catch time ``t + R`` per timing period along the unscaled catch [s].

    Without timing the prediction from successive states of one catch would be constant; what it
    moves by is the floor of any measurement of the loop's error. A first-order model's reference
    is integrated with RK4 at ``dt``, and its prediction jitters with the predictor's RK4 grid
    (period to period, a few µs); a second-order model's state is the physical one, which follows
    the model as closely as the catcher's hold of the acceleration allows (K 12 model, 1 ms step:
    up to 0.45 ms per period with the acceleration from the step's start, 0.01 ms, the predictor's
    own floor, with the midpoint hold of :class:`~seds_opt.catching.control.ConsistentCatcher`).

    Parameters
    ----------
    model : DSModel
    window : float
        Span of the catch measured [s].
    start, velocity : array-like of shape (d,)
        The object's start [m] and velocity [m/s] (catcher at rest at the origin).
    catcher : CatcherConfig
    period : float, optional
        Timing period [s]; default :attr:`seds_opt.timing.TimingConfig.period`.
    predictor : DurationPredictor, optional
        Default: a fresh one of ``model``.

    Returns
    -------
    float
    """
    from ..catching.simulation import simulate_catch
    from ..timing import DurationPredictor, TimingConfig

    window = check_positive(window, "window")
    period = TimingConfig.period if period is None else check_positive(period, "period")
    pred = DurationPredictor(model) if predictor is None else predictor
    res = simulate_catch(model, start, velocity, config=replace(catcher, t_max=window + period))
    per = max(1, int(round(period / catcher.dt)))
    t_hat = []
    for k in range(0, res.t.size, per):
        remaining = pred.remaining_time(res.reference[k], 1.0)
        if remaining <= 0.0 or res.t[k] > window:
            break
        t_hat.append(res.t[k] + remaining)
    return float(np.max(np.abs(np.diff(t_hat)))) if len(t_hat) > 1 else 0.0


def small_signal_gain_pair(model, norm_kp: float, norm_kd: float, *, offset: float = SMALL_SIGNAL_OFFSET,
                           n_periods: int = 30, **sim_kwargs) -> SmallSignalResult:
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
    window = n_periods * TimingConfig.period  # the period _sim's default TimingConfig runs at
    out = simulate_gain_pair(model, norm_kp, norm_kd, target, normalised=True, window=window,
                             t_max=window + 0.01, hold=min(SETTLE_HOLD, n_periods), **sim_kwargs)
    return SmallSignalResult(**{f.name: getattr(out, f.name) for f in fields(out)}, target_time=target,
                             offset=offset)


@dataclass(frozen=True)
class TimedCatch:
    """One run of :func:`fig4_catch_time`.

    Attributes
    ----------
    label : str
    target : float or None
        Desired catch time [s] (None: the unmodified catch).
    result : CatchResult
    """

    label: str
    target: float | None
    result: CatchResult = field(repr=False)

    def to_dict(self) -> dict:
        """The report's table row: desired, paper and achieved catch time, its error [ms], final λ, kP."""
        r, T = self.result, self.target
        return strict_json({"case": self.label, "desired": T, "paper": PAPER_FIG4.get(T), "catch_time": r.catch_time,
                            "error_ms": None if T is None else 1e3 * (r.catch_time - T),
                            "lambda": None if r.timing is None else r.timing.lam,
                            "kp": None if r.timing is None else r.timing.kp,
                            "contact_relative_speed": r.contact_relative_speed})


def fig4_catch_time(model, targets=(2.5, 3.0, 3.5), *, catcher: CatcherConfig = FIG4_CATCHER
                    ) -> tuple[TimedCatch, ...]:
    """Fig. 4(a)-(b): the unmodified catch, then catches at the desired times.

    The horizon covers the targets and the unmodified catch (predicted from the first state).
    """
    from ..catching.simulation import simulate_catch
    from ..timing import DurationPredictor

    unmodified = DurationPredictor(model).remaining_time(np.r_[FIG4_START, FIG4_VELOCITY], 1.0)
    t_max = max(max(targets), unmodified) + 1.5
    runs = [TimedCatch("unmodified", None, simulate_catch(model, FIG4_START, FIG4_VELOCITY,
                                                          config=replace(catcher, t_max=t_max)))]
    for T in targets:
        runs.append(TimedCatch(f"T = {T:g} s", T, _sim(model, T, t_max=max(targets) + 1.5, catcher=catcher)))
    return tuple(runs)


@dataclass(frozen=True)
class HardTarget:
    """A catch-time target near or beyond the λ bounds (:func:`hard_targets`).

    Attributes
    ----------
    case : str
    desired : float
        Target [s].
    catch_time : float
        Physical catch [s].
    predicted : float
        Last prediction with time left, i.e. when the reference reached the thresholds [s].
    lam : float
        Final λ.
    reached_target, saturated : bool
        The timing loop's verdicts (:class:`~seds_opt.catching.control.TimingOutcome`).
    """

    case: str
    desired: float
    catch_time: float
    predicted: float
    lam: float
    reached_target: bool
    saturated: bool

    def to_dict(self) -> dict:
        """JSON-ready dict (``lam`` under the key ``"lambda"``)."""
        return _fields_dict(self, {"lam": "lambda"})


def _fraction_words(f: float) -> str:
    return "half of" if f == 0.5 else f"{f:g} ×"


def hard_targets(model, *, fast_fraction: float = 0.9, early_fraction: float = 0.5, late_factor: float = 1.25,
                 catcher: CatcherConfig = FIG4_CATCHER, lambda_bounds=None) -> tuple[HardTarget, ...]:
    """Catch-time targets at and beyond the λ bounds, from the fastest and slowest catch of the model.

    With ``R(λ)`` the predicted time from the Fig. 4 start: a feasible target ``R(fast_fraction λ_max)``,
    a too early one ``early_fraction R(λ_max)`` and a too late one ``late_factor R(λ_min)`` (each
    rounded to 1 ms).
    """
    from ..timing import DEFAULT_LAMBDA_BOUNDS, DurationPredictor

    lo, hi = DEFAULT_LAMBDA_BOUNDS if lambda_bounds is None else lambda_bounds
    pred = DurationPredictor(model)
    xi0 = np.r_[FIG4_START, FIG4_VELOCITY]
    r_fast, r_slow = pred.remaining_time(xi0, hi), pred.remaining_time(xi0, lo)
    rows = []
    for label, T, t_max in (
            (f"fast (lambda* = {fast_fraction:g} lambda_max)", round(pred.remaining_time(xi0, fast_fraction * hi), 3),
             r_fast + 1.5),
            (f"too early ({_fraction_words(early_fraction)} R(lambda_max))", round(early_fraction * r_fast, 3),
             r_fast + 1.5),
            (f"too late ({late_factor:g} R(lambda_min))", round(late_factor * r_slow, 3), r_slow + 1.0)):
        r = _sim(model, T, t_max=t_max, catcher=catcher, lambda_bounds=(lo, hi))
        rows.append(HardTarget(case=label, desired=T, catch_time=r.catch_time, predicted=r.timing.predicted_catch_time,
                               lam=r.timing.lam, reached_target=r.timing.feasible, saturated=r.timing.saturated))
    return tuple(rows)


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


@dataclass(frozen=True)
class NoisyCatch:
    """One noisy run of :func:`fig4_with_noise`.

    Attributes
    ----------
    target : float
        Desired catch time [s].
    seed : int
    catch_time : float
        Physical catch [s].
    reference_catch_time : float
        When the reference met the thresholds [s] (NaN if never, and for a second-order model,
        whose catcher has no reference).
    reference_speed : float
        ``|x_dot_r|`` then [m/s] (NaN likewise).
    error_ms, reference_error_ms : float
        Both against the target [ms].
    """

    target: float
    seed: int
    catch_time: float
    reference_catch_time: float
    reference_speed: float
    error_ms: float
    reference_error_ms: float

    def to_dict(self) -> dict:
        """JSON-ready dict of the fields (non-finite values as ``None``)."""
        return _fields_dict(self)


def fig4_with_noise(model, targets=(2.5, 3.0, 3.5), seeds=range(5), *, noisy: CatcherConfig = FIG4_NOISY,
                    t_max: float | None = None) -> tuple[NoisyCatch, ...]:
    """Fig. 4(a) with measurement noise and latency: physical and reference catch times per seed.

    A second-order model's catcher has no reference (:class:`~seds_opt.catching.control.ConsistentCatcher`):
    its rows hold the physical catch only.

    ``noisy`` gives the noise, latency and step (its ``t_max`` and ``seed`` are set per run); every
    run lasts ``t_max`` (default: the largest target + 1.5 s), so a subset of the targets run with
    the whole set's ``t_max`` gives the same rows.
    """
    from ..catching.simulation import simulate_catch
    from ..timing import TimingConfig

    t_max = max(targets) + 1.5 if t_max is None else float(t_max)
    consistent = getattr(model, "structure", "first_order") == "second_order"
    rows = []
    for T in targets:
        for seed in seeds:
            cfg = replace(noisy, t_max=t_max, seed=seed)
            r = simulate_catch(model, FIG4_START, FIG4_VELOCITY, config=cfg, timing=TimingConfig(target_time=T))
            # a second-order model drives the catcher directly: its state is the noisy observation, and
            # there is no reference to hold to the target (its catch is the physical one)
            t_ref, speed = (float("nan"), float("nan")) if consistent else reference_catch(r, cfg)
            rows.append(NoisyCatch(target=T, seed=int(seed), catch_time=r.catch_time, reference_catch_time=t_ref,
                                   reference_speed=speed, error_ms=1e3 * (r.catch_time - T),
                                   reference_error_ms=1e3 * (t_ref - T)))
    return tuple(rows)


@dataclass(frozen=True)
class BrakingCatch:
    """One run of :func:`braking_catch_point`.

    Attributes
    ----------
    seed : int or None
        None for the noise-free run.
    arrival : float
        The object's true arrival at the target [s].
    catch_time : float
        [s].
    catch_time_error_ms : float
        Against ``arrival`` [ms].
    position_error_mm : float or None
        Distance of the object at the catch from the target [mm] (None without a catch).
    """

    seed: int | None
    arrival: float
    catch_time: float
    catch_time_error_ms: float
    position_error_mm: float | None

    def to_dict(self) -> dict:
        """JSON-ready dict of the fields."""
        return _fields_dict(self)


def braking_catch_point(model, target=(0.6, 0.4), speed=0.4, friction=0.01, seeds=range(4), *,
                        noisy: CatcherConfig = FIG4_NOISY, accel_window: float | None = 0.2
                        ) -> tuple[BrakingCatch, ...]:
    """Catch point for a braking object from the Fig. 4 start, noise-free and with noise per seed.

    The target time comes from the measured object state and its estimated acceleration
    (``TimingConfig(predict_acceleration=True)``). The object's true arrival at ``target`` is
    solved from its constant deceleration ``friction * g``. ``noisy`` gives the noise and latency of
    the seeded runs (the first run is ``noisy`` without them); ``accel_window`` replaces its
    :attr:`CatcherConfig.accel_window` (``None``: the earlier per-step estimate, for comparison).
    """
    from ..catching.simulation import G, ObjectLaw, simulate_catch
    from ..timing import TimingConfig

    dec = friction * G
    gap = float(np.linalg.norm(np.subtract(target, FIG4_START)))
    disc = speed**2 - 2.0 * dec * gap
    if disc <= 0:
        raise InvalidValueError(f"the braking object stops before the target "
                                f"(stopping distance {speed**2 / (2 * dec):.3f} m)")
    arrival = float((speed - np.sqrt(disc)) / dec)
    direction = np.subtract(target, FIG4_START) / gap
    clean = replace(noisy, noise_position=0.0, noise_velocity=0.0, latency=0.0)
    rows = []
    for seed in [None, *seeds]:
        cfg = replace(clean if seed is None else noisy, t_max=arrival + 2.0, seed=seed or 0, accel_window=accel_window)
        r = simulate_catch(model, FIG4_START, speed * direction, law=ObjectLaw("brake", friction=friction), config=cfg,
                           timing=TimingConfig(target_position=tuple(target), predict_acceleration=True))
        err = r.timing.catch_position_error
        rows.append(BrakingCatch(seed=seed, arrival=arrival, catch_time=r.catch_time,
                                 catch_time_error_ms=1e3 * (r.catch_time - arrival),
                                 position_error_mm=None if err is None else 1e3 * err))
    return tuple(rows)


@dataclass(frozen=True)
class CatchPointRun:
    """One run of :func:`fig4_catch_point`.

    Attributes
    ----------
    speed : float
        Object speed along +x [m/s].
    result : CatchResult
    """

    speed: float
    result: CatchResult = field(repr=False)

    def to_dict(self) -> dict:
        """The report's table row: target and catch time [s], catch position [m], its error [mm], final λ."""
        r = self.result
        return strict_json({"speed": self.speed, "target_time": r.timing.target_time, "catch_time": r.catch_time,
                            "catch_position": None if r.catch_position is None else r.catch_position.tolist(),
                            "position_error_mm": None if r.timing.catch_position_error is None
                            else 1e3 * r.timing.catch_position_error, "lambda": r.timing.lam})


def fig4_catch_point(model, target=(0.6, 0.4), speeds=(0.15, 0.2, 0.25, 0.3), *,
                     catcher: CatcherConfig = FIG4_CATCHER) -> tuple[CatchPointRun, ...]:
    """Fig. 4(c)-(d): same start, several object speeds, caught at the desired position."""
    from ..timing import object_arrival_time

    runs = []
    for s in speeds:
        arrival = object_arrival_time(FIG4_START, (s, 0.0), target)[0]
        runs.append(CatchPointRun(s, _sim(model, target_position=tuple(target), velocity=(s, 0.0),
                                          t_max=max(6.0, arrival + 1.5), catcher=catcher)))
    return tuple(runs)
