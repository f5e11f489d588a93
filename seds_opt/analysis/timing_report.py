r"""The timing report (``seds-opt timing-report``): compute a study, draw it, write it.

:func:`run_timing_study` runs the experiments of :mod:`seds_opt.analysis.timing_experiments` and
the analysis of :mod:`seds_opt.analysis.timing_loop` once, into a frozen :class:`TimingStudy`.
The figures (``plot_*``) draw parts of a study on given axes and return their artists, and
:func:`timing_report_markdown` formats a study, taking every number from the study, its
:class:`TimingStudyConfig` or the package's constants. :func:`write_timing_report` does the three.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .._format import MISSING, format_number
from .._io import write_bytes, write_text
from .._json import dumps, strict_json
from ..catching.report import estimator_text
from ..catching.simulation import CatcherConfig, G
from ..exceptions import InvalidValueError
from ..timing import DEFAULT_LAMBDA_BOUNDS, DEFAULT_NORMALISED_GAINS, PREDICTION_STEPS, TimingConfig
from .timing_bench import (
    REFERENCE_STEP,
    PredictionBenchmark,
    bench_duration_prediction,
    benchmark_states,
    prediction_reference,
)
from .timing_experiments import (
    DRIFT_MARGIN,
    ERROR_FLOOR,
    FIG4_CATCHER,
    FIG4_NOISY,
    FIG4_START,
    FIG4_VELOCITY,
    LINEAR_BAND,
    PREDICTION_JITTER,
    REVERSAL_WINDOW,
    SETTLE_TOLERANCE,
    BrakingCatch,
    CatchPointRun,
    GainPairResult,
    HardTarget,
    NoisyCatch,
    OperatingPoints,
    SmallSignalResult,
    TimedCatch,
    braking_catch_point,
    fig4_catch_point,
    fig4_catch_time,
    fig4_with_noise,
    hard_targets,
    operating_points,
    simulate_gain_pair,
    small_signal_gain_pair,
)
from .timing_loop import (
    CriticalGain,
    LoopMargins,
    closed_loop_poles,
    control_poles,
    critical_gain,
    loop_margins,
    stable_region,
)

__all__ = [
    "DEFAULT_GAIN_PAIRS",
    "OFFSET_PROBE",
    "TimingStudyConfig",
    "TimingStudy",
    "run_timing_study",
    "plot_lambda",
    "plot_catch_time",
    "plot_catch_point",
    "plot_plant_gain",
    "plot_stable_region",
    "plot_root_locus",
    "write_timing_figures",
    "timing_figure_task",
    "TIMING_FIGURES",
    "timing_report_markdown",
    "write_timing_report",
]

#: gain pairs of the large-signal check, as (name, g* kP, g* kD) at the equilibrium of the loop target
DEFAULT_GAIN_PAIRS = (
    ("deadbeat at g*", 1.0, 0.0), ("inside, with D", 0.6, 0.3), ("inside, negative D", 1.2, -0.3),
    ("inside, oscillating", 1.8, 0.0), ("outside, re-enters early", 2.3, 0.0), ("outside: kP too large", 3.2, 0.0),
    ("outside: kD too large", 0.8, 1.3), ("outside: kD too negative", 0.5, -1.8),
)

#: the noise table converts the reference's speed at its catch into ms of catch time per this offset [m]
OFFSET_PROBE = 1e-4

# (g* kP, g* kD) where the analytic poles are checked against python-control
_CHECK_POINTS = ((0.5, 0.1), (1.0, 0.0), (2.5, 0.0), (1.0, 0.7), (0.3, -1.2))
# the stable-region grid in (g* kP, g* kD): (start, stop, points)
_REGION_KP = (0.0, 3.6, 289)
_REGION_KD = (-2.0, 1.5, 281)


@dataclass(frozen=True)
class TimingStudyConfig:
    """What :func:`run_timing_study` runs (SI units).

    Attributes
    ----------
    catcher : CatcherConfig
        Catcher of the noise-free runs (step, thresholds, tracker; ``t_max`` is set per run).
    noisy : CatcherConfig
        Catcher of the noisy runs (noise, latency, ``accel_window`` of the braking catch).
    targets : tuple of float
        Desired catch times of Fig. 4(a)-(b) and the noise table [s].
    seeds : tuple of int
        Seeds of the noisy catch-time runs.
    catch_point : (float, float)
        Desired catch point of Fig. 4(c)-(d) and the braking object [m].
    speeds : tuple of float
        Object speeds of Fig. 4(c)-(d) [m/s].
    braking_speed, braking_friction : float
        Start speed [m/s] and friction coefficient of the braking object.
    braking_seeds : tuple of int
        Seeds of its noisy runs.
    loop_target : float
        Catch time whose equilibrium the loop analysis linearises at (one of ``targets``) [s].
    loop_t_max : float
        Horizon of the large-signal gain-pair runs [s].
    gain_pairs : tuple of (str, float, float)
        ``(name, g* kP, g* kD)`` of the large-signal check (the small-signal check skips deadbeat pairs).
    critical_ratios : tuple of float
        Rays ``kD = r kP`` along which the critical gain is computed.
    start_case_gain : float
        ``g(lambda = 1) kP`` of the pair designed at the start linearisation.
    hard_targets : bool
        Run the targets near and beyond the λ bounds (the slowest of them is a ~20 s catch).
    """

    catcher: CatcherConfig = FIG4_CATCHER
    noisy: CatcherConfig = FIG4_NOISY
    targets: tuple[float, ...] = (2.5, 3.0, 3.5)
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    catch_point: tuple[float, float] = (0.6, 0.4)
    speeds: tuple[float, ...] = (0.15, 0.2, 0.25, 0.3)
    braking_speed: float = 0.4
    braking_friction: float = 0.01
    braking_seeds: tuple[int, ...] = (0, 1, 2, 3)
    loop_target: float = 3.0
    loop_t_max: float = 3.5
    gain_pairs: tuple[tuple[str, float, float], ...] = DEFAULT_GAIN_PAIRS
    critical_ratios: tuple[float, ...] = (0.0, 0.3)
    start_case_gain: float = 3.2
    hard_targets: bool = True

    @classmethod
    def with_estimator(cls, estimator: str = "auto", process_noise: float | None = None) -> TimingStudyConfig:
        """The default study with the noisy runs' object estimate ``estimator`` (``CatcherConfig``'s values).

        ``process_noise`` None keeps :class:`CatcherConfig`'s default density.
        """
        extra = {} if process_noise is None else {"process_noise": process_noise}
        return cls(noisy=replace(FIG4_NOISY, estimator=estimator, **extra))

    def __post_init__(self):
        if self.loop_target not in self.targets:
            raise InvalidValueError(f"loop_target must be one of targets {self.targets!r}, got {self.loop_target!r}")
        if self.noisy.accel_window is None:
            raise InvalidValueError("noisy.accel_window must be a window in s (the braking table compares it with "
                                    "the per-step estimate), got None")
        if not self.targets or not self.speeds or not self.gain_pairs:
            raise InvalidValueError("targets, speeds and gain_pairs must not be empty")


@dataclass(frozen=True)
class TimingStudy:
    """Everything the timing report shows, computed once by :func:`run_timing_study`.

    Attributes
    ----------
    config : TimingStudyConfig
    shipped_model : bool
        The shipped 2-D catching model (not a given one).
    n_components : int
        The model's K.
    structure : str
        The model's structure (``first_order`` or ``second_order``).
    catch_time : tuple of TimedCatch
        Fig. 4(a)-(b): the unmodified catch, then one per target.
    hard : tuple of HardTarget
        Targets near and beyond the λ bounds (empty unless :attr:`TimingStudyConfig.hard_targets`).
    noisy : tuple of NoisyCatch
        The targets with noise, per seed.
    catch_point : tuple of CatchPointRun
        Fig. 4(c)-(d).
    braking, braking_per_step : tuple of BrakingCatch
        The braking object with the windowed and with the per-step acceleration estimate.
    operating : dict of float to OperatingPoints
        Plant gain along a catch, per target.
    kp_grid, kd_grid : ndarray of shape (n_kp,), (n_kd,)
        Stable-region grid [1/s].
    rho : ndarray of shape (n_kd, n_kp)
        Spectral radius at ``g*`` of the loop target on that grid.
    max_dev : float
        Largest difference of the analytic spectral radius from python-control's on a few points.
    gain_pairs : tuple of (str, GainPairResult)
        Large-signal check.
    small_signal : tuple of (str, SmallSignalResult)
        Small-signal check.
    start_case : GainPairResult
        The pair designed at the start linearisation.
    critical : tuple of CriticalGain
        Per :attr:`TimingStudyConfig.critical_ratios`.
    margins : dict of str to LoopMargins
        Margins of the default loop at three operating points.
    benchmark : PredictionBenchmark or None
        The duration-prediction benchmark (None if skipped).
    """

    config: TimingStudyConfig
    shipped_model: bool
    n_components: int
    structure: str
    catch_time: tuple[TimedCatch, ...]
    hard: tuple[HardTarget, ...]
    noisy: tuple[NoisyCatch, ...]
    catch_point: tuple[CatchPointRun, ...]
    braking: tuple[BrakingCatch, ...]
    braking_per_step: tuple[BrakingCatch, ...]
    operating: dict[float, OperatingPoints]
    kp_grid: np.ndarray = field(repr=False)
    kd_grid: np.ndarray = field(repr=False)
    rho: np.ndarray = field(repr=False)
    max_dev: float
    gain_pairs: tuple[tuple[str, GainPairResult], ...]
    small_signal: tuple[tuple[str, SmallSignalResult], ...]
    start_case: GainPairResult
    critical: tuple[CriticalGain, ...]
    margins: dict[str, LoopMargins]
    benchmark: PredictionBenchmark | None

    @property
    def loop(self) -> OperatingPoints:
        """Operating points of the loop target's catch."""
        return self.operating[self.config.loop_target]

    @property
    def g_star(self) -> float:
        """Equilibrium plant gain of the loop target's first state [s]."""
        return self.loop.g_star

    @property
    def period(self) -> float:
        """Controller period of the runs [s]."""
        return self.catch_time[1].result.timing.period

    def to_dict(self) -> dict:
        """The report's JSON: every table's rows and the loop analysis (no per-sample traces)."""
        op = self.loop
        out = {
            "fig4_catch_time": [r.to_dict() for r in self.catch_time],
            "hard_targets": [r.to_dict() for r in self.hard],
            "fig4_with_noise": [r.to_dict() for r in self.noisy],
            "noisy_estimator": {"estimator": self.config.noisy.estimator,
                                "process_noise": self.config.noisy.process_noise,
                                "accel_window": self.config.noisy.accel_window},
            "fig4_catch_point": [r.to_dict() for r in self.catch_point],
            "braking_catch_point": [r.to_dict() for r in self.braking],
            "braking_catch_point_per_step_estimate": [r.to_dict() for r in self.braking_per_step],
            "operating_points": {str(T): o.to_dict() for T, o in self.operating.items()},
            "g_star": op.g_star, "g0": op.g0,
            "default_gains": {"kp": op.kp, "kd": op.kd, "normalised": DEFAULT_NORMALISED_GAINS},
            "margins": {k: m.to_dict() for k, m in self.margins.items()},
            "critical_kp": [c.to_dict() for c in self.critical],
            "python_control_vs_analytic_max_dev": self.max_dev,
            "gain_pairs": [{**s.to_dict(traces=False), "name": n} for n, s in self.gain_pairs],
            "small_signal": [{**s.to_dict(traces=False), "name": n} for n, s in self.small_signal],
            "start_linearisation_case": self.start_case.to_dict(traces=False),
        }
        if self.benchmark is not None:
            out["prediction_benchmark"] = self.benchmark.to_dict()
        return strict_json(out)


#: The study's parts that run as tasks, longest first (measured: the noisy Fig. 4 runs 18 s, the gain-pair
#: simulations 12 s, the rest 3-7 s each), so that the last task to start is a short one. The two longest
#: are split further (:func:`_study_tasks`): the noisy runs per target, the gain pairs one by one.
#: In the order they are submitted: the longest first (seconds each, serially, 2-core AMD EPYC: hard 6.5,
#: noisy 6 per target, operating 6.2, catch_point 5.9, braking 4.9, catch_time 4.7, braking_per_step 3.6,
#: the "linearising at the start" case of the report: a target that needs this lambda*
START_CASE_LAMBDA = 1.6

#: prediction_reference 2.3 per piece, gain_pairs 1 per pair, start_case and small_signal 0.7), so
#: that the workers finish together rather than one of them with a long task at the end. "operating"
#: (4.2 s) also runs the loop analysis at its points (2.0 s, 3.5 with python-control's first import),
#: which here, after the study's tasks, kept the workers idle.
STUDY_TASKS = ("hard", "noisy", "operating", "catch_point", "braking", "catch_time", "braking_per_step",
               "prediction_reference", "gain_pairs", "start_case", "small_signal")

#: Tasks the duration-prediction benchmark's reference durations are split into.
REFERENCE_PIECES = 4


def _study_tasks(cfg, bench: bool = True) -> list[tuple[str, int | None]]:
    """``(part, index)`` for every task: ``index`` picks one target of "noisy", one pair of "gain_pairs"
    or one piece of "prediction_reference" (only with ``bench``)."""
    out = []
    for part in STUDY_TASKS:
        if part == "prediction_reference" and not bench:
            continue
        n = {"noisy": len(cfg.targets), "gain_pairs": len(cfg.gain_pairs),
             "prediction_reference": REFERENCE_PIECES}.get(part)
        out += [(part, None)] if n is None else [(part, i) for i in range(n)]
    return out


def timing_study_task(task):
    """One part of the timing study as a task: ``(part, model or None, config[, index])`` -> that part's result.

    ``part`` is one of :data:`STUDY_TASKS`; ``model`` None is the shipped 2-D catching model (loaded in
    the worker, so nothing but a name crosses the wire). ``index`` (optional) runs one target of
    "noisy" or one pair of "gain_pairs" only (a tuple of that one's results).
    """
    from ..catching.grid import default_catching_model
    from ..timing import DurationPredictor

    part, model, cfg, *rest = task
    index = rest[0] if rest else None
    model = default_catching_model(2) if model is None else model
    braking = {"target": cfg.catch_point, "speed": cfg.braking_speed, "friction": cfg.braking_friction,
               "seeds": cfg.braking_seeds, "noisy": cfg.noisy}
    T = cfg.loop_target
    if part == "catch_time":
        return fig4_catch_time(model, cfg.targets, catcher=cfg.catcher)
    if part == "hard":
        return hard_targets(model, catcher=cfg.catcher) if cfg.hard_targets else ()
    if part == "noisy":
        targets = cfg.targets if index is None else (cfg.targets[index],)
        return fig4_with_noise(model, targets, cfg.seeds, noisy=cfg.noisy, t_max=max(cfg.targets) + 1.5)
    if part == "catch_point":
        return fig4_catch_point(model, cfg.catch_point, cfg.speeds, catcher=cfg.catcher)
    if part == "braking":
        return braking_catch_point(model, **braking, accel_window=cfg.noisy.accel_window)
    if part == "braking_per_step":
        return braking_catch_point(model, **braking, accel_window=None)
    if part == "operating":  # and the loop analysis at the loop target's points
        points = {T_: operating_points(model, T_, catcher=cfg.catcher) for T_ in cfg.targets}
        at_target = points[T] if T in points else operating_points(model, T, catcher=cfg.catcher)
        return points, _loop_analysis(cfg, at_target)
    if part == "gain_pairs":
        pairs = cfg.gain_pairs if index is None else (cfg.gain_pairs[index],)
        # the window is 0.8 T (the default), then the run goes on to the catch
        return tuple((name, simulate_gain_pair(model, a, b, T, normalised=True, t_max=cfg.loop_t_max,
                                               catcher=cfg.catcher)) for name, a, b in pairs)
    if part == "small_signal":
        # a deadbeat pair's error is at the prediction's jitter after one period: no rate to measure
        return tuple((name, small_signal_gain_pair(model, a, b, catcher=cfg.catcher))
                     for name, a, b in cfg.gain_pairs if not name.startswith("deadbeat"))
    if part == "start_case":
        # a target that needs lambda* = START_CASE_LAMBDA (earlier than unmodified for any model), so
        # that g* ~ g(1) / lambda*^2 is well below the start's gain
        pred, xi0 = DurationPredictor(model), np.r_[FIG4_START, FIG4_VELOCITY]
        target = pred.remaining_time(xi0, START_CASE_LAMBDA, state_scaling=1.0)
        return simulate_gain_pair(model, cfg.start_case_gain / pred.plant_gain(xi0, 1.0), 0.0, target,
                                  catcher=cfg.catcher, t_max=target + 1.0)
    if part == "prediction_reference":  # the benchmark's reference durations (bench_duration_prediction)
        states = benchmark_states(model)
        pieces = np.array_split(states, REFERENCE_PIECES) if index is not None else [states]
        return tuple(prediction_reference(model, pieces[index or 0]))
    raise InvalidValueError(f"part must be one of {STUDY_TASKS}, got {part!r}")


def _loop_analysis(cfg: TimingStudyConfig, op: OperatingPoints) -> dict:
    """Stable region, critical gains and margins at ``op`` (the operating points at ``cfg.loop_target``)."""
    g_star = op.g_star
    kp_grid = np.linspace(_REGION_KP[0] / g_star, _REGION_KP[1] / g_star, _REGION_KP[2])
    kd_grid = np.linspace(_REGION_KD[0] / g_star, _REGION_KD[1] / g_star, _REGION_KD[2])
    pts = [(a / g_star, b / g_star) for a, b in _CHECK_POINTS]
    max_dev = max(float(abs(np.max(np.abs(control_poles(g_star, a, b)))
                            - np.max(np.abs(closed_loop_poles(g_star, a, b))))) for a, b in pts)
    margins = {"default at g(λ = 1) of the start": loop_margins(op.g_start, op.kp, op.kd),
               "default at g* (equilibrium, start)": loop_margins(g_star, op.kp, op.kd),
               "default at g*/2 (mid-catch)": loop_margins(0.5 * g_star, op.kp, op.kd)}
    return {"kp_grid": kp_grid, "kd_grid": kd_grid, "rho": stable_region(g_star, kp_grid, kd_grid),
            "max_dev": max_dev, "critical": tuple(critical_gain(g_star, r) for r in cfg.critical_ratios),
            "margins": margins}


def run_timing_study(model=None, config: TimingStudyConfig | None = None, *, bench: bool = True, runner=None,
                     quiet: bool = True) -> TimingStudy:
    """Run every experiment and analysis of the timing report once.

    Parameters
    ----------
    model : DSModel, optional
        Relative-state model over ``[x, x_dot]`` of dimension 4; default the shipped 2-D catching model.
    config : TimingStudyConfig, optional
        Default: ``TimingStudyConfig()`` (the committed report's).
    bench : bool
        Also run the duration-prediction benchmark (here, after the other parts, so that it times an
        otherwise idle process; inside :func:`seds_opt.parallel.run_concurrently` it also waits for the
        other jobs' tasks to finish).
    runner : seds_opt.parallel.TaskRunner, optional
        Where the parts (:data:`STUDY_TASKS`) run; default serially in this process. The study is the
        same, number for number, for any runner.
    quiet : bool
        No progress on stderr.

    Returns
    -------
    TimingStudy
    """
    from ..catching.grid import default_catching_model
    from ..parallel import TaskRunner

    cfg = TimingStudyConfig() if config is None else config
    shipped = model is None
    runner = TaskRunner(workers=1) if runner is None else runner
    keys = _study_tasks(cfg, bench)
    tasks = [(part, None if shipped else model, cfg, index) for part, index in keys]
    results = runner.map(timing_study_task, tasks, label="timing study", unit="tasks", quiet=quiet)
    parts: dict = {}
    for (part, index), result in zip(keys, results, strict=True):
        # a split part is the concatenation of its pieces, in order
        parts[part] = result if index is None else parts.get(part, ()) + tuple(result)
    model = default_catching_model(2) if shipped else model
    # the estimator the runs used ("auto" picks it per model): the report states that one
    cfg = replace(cfg, catcher=cfg.catcher.for_model(model), noisy=cfg.noisy.for_model(model))
    parts["operating"], loop_at_target = parts["operating"]
    fig4 = {k: parts[k] for k in ("catch_time", "hard", "noisy", "catch_point", "braking", "braking_per_step",
                                  "operating")}
    loop = {**loop_at_target, "gain_pairs": parts["gain_pairs"], "small_signal": parts["small_signal"],
            "start_case": parts["start_case"]}
    if bench:
        from ..parallel import wait_until_idle

        wait_until_idle()  # inside `reproduce`, other parts' tasks may still be running on the cores
    return TimingStudy(config=cfg, shipped_model=shipped, n_components=model.n_components,
                       structure=model.structure, **fig4, **loop,
                       benchmark=bench_duration_prediction(model, reference=parts["prediction_reference"])
                       if bench else None)


# ------------------------------------------------------------------------------------------- figures


def _axes(ax, n: int, figsize):
    """``ax`` as given, else ``n`` new axes in one row."""
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    _, axes = plt.subplots(1, n, figsize=figsize)
    return axes


def plot_lambda(traces, ax=None, *, title: str, xlim=None, fontsize: float = 8, lw: float | None = None):
    """λ over time, one line per trace.

    Parameters
    ----------
    traces : iterable of (str, array-like of shape (n,), array-like of shape (n,))
        ``(label, t [s], lambda)``.
    ax : matplotlib.axes.Axes, optional
    title : str
    xlim : (float, float), optional
        [s].
    fontsize : float
        Of the legend.
    lw : float, optional
        Line width (default: matplotlib's).

    Returns
    -------
    list of matplotlib.lines.Line2D
    """
    ax = _axes(ax, 1, (6, 4))
    lines = [ax.plot(t, lam, label=label, lw=lw)[0] for label, t, lam in traces]
    ax.set(xlabel="t [s]", ylabel="lambda", title=title)
    if xlim is not None:
        ax.set_xlim(*xlim)
    if lines:  # no traces (a run without timing): no legend to draw
        ax.legend(fontsize=fontsize)
    return lines


def plot_catch_time(runs, axes=None):
    """Fig. 4(a)-(b): distance to the object (log) and λ over time.

    Parameters
    ----------
    runs : sequence of TimedCatch
        :attr:`TimingStudy.catch_time` (the unmodified catch has no λ).
    axes : pair of matplotlib.axes.Axes, optional

    Returns
    -------
    list of matplotlib.artist.Artist
    """
    axes = _axes(axes, 2, (11, 4))
    artists = []
    for run in runs:
        r = run.result
        artists += axes[0].plot(r.t, np.linalg.norm(r.object - r.catcher, axis=1),
                                label=f"{run.label}: caught {r.catch_time:.3f} s")
        if run.target is not None:
            artists.append(axes[0].axvline(run.target, ls=":", c="grey", lw=0.8))
    axes[0].set(xlabel="t [s]", ylabel="|object - catcher| [m]", title="Fig. 4(a): distance", yscale="log")
    axes[0].legend(fontsize=8)
    artists += plot_lambda([(run.label, run.result.t, run.result.lam) for run in runs if run.target is not None],
                           axes[1], title="Fig. 4(b): temporal scaling")
    return artists


def plot_catch_point(runs, axes=None):
    """Fig. 4(c)-(d): paths of catcher and object with the desired point, and λ over time.

    Parameters
    ----------
    runs : sequence of CatchPointRun
        :attr:`TimingStudy.catch_point`.
    axes : pair of matplotlib.axes.Axes, optional

    Returns
    -------
    list of matplotlib.artist.Artist
    """
    axes = _axes(axes, 2, (11, 4))
    artists = []
    for run in runs:
        artists += axes[0].plot(run.result.catcher[:, 0], run.result.catcher[:, 1],
                                label=f"catcher, object {run.speed:g} m/s")
        artists += axes[0].plot(run.result.object[:, 0], run.result.object[:, 1], c="grey", lw=0.6)
    artists += axes[0].plot(*runs[0].result.timing.target_position, "k*", ms=12, label="desired catch point")
    axes[0].set(xlabel="x [m]", ylabel="y [m]", title="Fig. 4(c): paths (grey: object)", aspect="equal",
                xlim=(-0.05, 0.8), ylim=(-0.05, 0.5))
    axes[0].legend(fontsize=7)
    artists += plot_lambda([(f"{run.speed:g} m/s", run.result.t, run.result.lam) for run in runs], axes[1],
                           title="Fig. 4(d): temporal scaling")
    return artists


def plot_plant_gain(operating, ax=None):
    """Plant gain ``g = -dR/dλ`` along catches, with the linear shrinking ``g*(t)`` dotted.

    Parameters
    ----------
    operating : dict of float to OperatingPoints
        :attr:`TimingStudy.operating` (target time [s] -> samples).
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    list of matplotlib.lines.Line2D
    """
    ax = _axes(ax, 1, (6, 4))
    lines = []
    for T, op in operating.items():
        line, = ax.plot(op.t, op.g, label=f"T = {T} s (g* = {op.g_star:.2f} s)")
        lines += [line, *ax.plot([0.0, T], [op.g_star, 0.0], ":", c=line.get_color(), lw=0.8)]
    ax.set(xlabel="t [s]", ylabel="plant gain g = -dR/dλ [s]", title="plant gain along the catch "
           "(dotted: g*(t) = g*(0)(1 - t/T))")
    ax.legend(fontsize=8)
    return lines


def plot_stable_region(study: TimingStudy, axes=None):
    """Spectral radius over ``(g* kP, g* kD)`` with the simulated pairs, and λ of the pairs inside / outside.

    A pair is drawn ``o`` when its simulation settled within half the window and re-entered the
    region at the start, else ``x``.

    Parameters
    ----------
    study : TimingStudy
    axes : three matplotlib.axes.Axes, optional

    Returns
    -------
    list of matplotlib.artist.Artist
    """
    axes = _axes(axes, 3, (16, 4.5))
    g = study.g_star
    cs = axes[0].contourf(study.kp_grid * g, study.kd_grid * g, np.minimum(study.rho, 1.5),
                          levels=np.linspace(0, 1.5, 16), cmap="viridis")
    artists = [cs, axes[0].contour(study.kp_grid * g, study.kd_grid * g, study.rho, levels=[1.0], colors="r")]
    axes[0].figure.colorbar(cs, ax=axes[0], label="spectral radius at g*")
    for _, s in study.gain_pairs:
        ok = s.settle_time is not None and s.settle_time < 0.5 * s.window and s.unstable_until <= 0
        artists += axes[0].plot(*s.normalised, "o" if ok else "x", c="w" if ok else "r", ms=9, mew=2)
    axes[0].set(xlabel="g* kP", ylabel="g* kD", title="stable region at g* (red: |z| = 1); o/x: simulations")
    T = study.config.loop_target
    for ax, inside in ((axes[1], True), (axes[2], False)):
        artists += plot_lambda([(n, s.t, s.lam) for n, s in study.gain_pairs if s.stable_linear is inside], ax,
                               title=f"lambda, gain pairs {'inside' if inside else 'outside'} the region (T = {T:g} s)",
                               xlim=(0, 2.5), fontsize=7, lw=1)
    return artists


def plot_root_locus(g_star: float, ax=None, *, ratios=(0.0, 0.3, -0.5), k_max: float = 3.0, period: float = 0.01):
    """Closed-loop poles for ``kP`` in ``[0, k_max / g*]`` along rays ``kD = r kP``, at ``g*`` and ``g*/2``.

    Parameters
    ----------
    g_star : float
        Equilibrium plant gain [s].
    ax : matplotlib.axes.Axes, optional
    ratios : tuple of float
        The rays.
    k_max : float
        Largest ``g* kP``.
    period : float
        Controller period [s].

    Returns
    -------
    list of matplotlib.lines.Line2D
    """
    import control as ct

    ax = _axes(ax, 1, (7, 6))
    gains = np.linspace(0, k_max / g_star, 601)
    lines = []
    for ratio, marker in zip(ratios, (".", "+", "x"), strict=False):
        for gg, col in ((g_star, "C0"), (0.5 * g_star, "C1")):
            rl = ct.root_locus_map(ct.tf([gg * (1 + ratio), -gg * ratio], [1.0, -1.0, 0.0], period), gains=gains)
            lines += ax.plot(rl.loci.real.ravel(), rl.loci.imag.ravel(), marker, c=col, ms=3, alpha=0.6,
                             label=f"kD = {ratio:g} kP, g = {gg:.2f} s")
    th = np.linspace(0, 2 * np.pi, 200)
    lines += ax.plot(np.cos(th), np.sin(th), "k", lw=0.8)
    ax.set(xlabel="Re z", ylabel="Im z", aspect="equal", xlim=(-3.2, 1.3), ylim=(-1.3, 1.3),
           title=f"closed-loop poles for kP in [0, {k_max:g}/g*] (python-control root_locus_map)")
    ax.legend(fontsize=7, loc="lower left")
    return lines


#: The report's figures: file name -> (draw(study, axes), number of axes, figure size [in]).
TIMING_FIGURES = {
    "fig4ab_catch_time.png": (lambda st, a: plot_catch_time(st.catch_time, a), 2, (11, 4)),
    "fig4cd_catch_point.png": (lambda st, a: plot_catch_point(st.catch_point, a), 2, (11, 4)),
    "plant_gain.png": (lambda st, a: plot_plant_gain(st.operating, a), 1, (6, 4)),
    "stable_region.png": (lambda st, a: plot_stable_region(st, a), 3, (16, 4.5)),
    "root_locus.png": (lambda st, a: plot_root_locus(st.g_star, a, period=st.period), 1, (7, 6)),
}


#: Seconds to draw each figure on a worker (2-core AMD EPYC, 2026-12-24): the longest go first, so the
#: two workers finish together (in file order they ended 0.9 s apart).
_FIGURE_SECONDS = {"root_locus.png": 1.1, "fig4ab_catch_time.png": 0.9, "stable_region.png": 0.6,
                   "fig4cd_catch_point.png": 0.4, "plant_gain.png": 0.15}


def timing_figure_task(task) -> bytes:
    """One figure of the report as a task: ``(file name, study)`` -> its PNG bytes."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from ..plotting import figure_bytes

    name, study = task
    if name not in TIMING_FIGURES:
        raise InvalidValueError(f"figure must be one of {list(TIMING_FIGURES)}, got {name!r}")
    draw, n, figsize = TIMING_FIGURES[name]
    fig, axes = plt.subplots(1, n, figsize=figsize)
    draw(study, axes)
    if n == 3:
        fig.tight_layout()
    return figure_bytes(fig)


def write_timing_figures(study: TimingStudy, out_dir, *, runner=None, quiet: bool = True) -> list[Path]:
    """Write the report's five PNGs into ``out_dir``; returns their paths.

    With a ``runner`` the figures are drawn as its tasks (the same bytes as drawn here).
    """
    from ..parallel import TaskRunner

    out = Path(out_dir)
    runner = TaskRunner(workers=1) if runner is None else runner
    names = list(TIMING_FIGURES)
    pngs = runner.map(timing_figure_task, [(name, study) for name in names], label="timing figures",
                      unit="figures", quiet=quiet, cost=lambda task: _FIGURE_SECONDS.get(task[0], 1.0))
    return [write_bytes(out / name, png, what="figure") for name, png in zip(names, pngs, strict=True)]


# ------------------------------------------------------------------------------------------- text


def _fmt(v, spec=".3f") -> str:
    return format_number(v, spec)


def _num(x: float) -> str:
    return f"{round(x, 9):g}"


def _length(x: float) -> str:
    """A length in cm when it is a whole number of them, else in mm."""
    cm = round(1e2 * x, 9)
    return f"{cm:g} cm" if cm >= 1 and cm == int(cm) else f"{_num(1e3 * x)} mm"


def _speed(v: float) -> str:
    return f"{_num(1e2 * v)} cm/s"


def _ms(t: float) -> str:
    return f"{_num(1e3 * t)} ms"


def _span(lo: float, hi: float, spec: str) -> str:
    """``lo-hi``, or one value when both print the same."""
    a, b = format(lo, spec), format(hi, spec)
    return a if a == b else f"{a}-{b}"


def _seeds(seeds) -> str:
    seeds = list(seeds)
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"seeds {seeds[0]}-{seeds[-1]}"
    return ("seed " if len(seeds) == 1 else "seeds ") + ", ".join(map(str, seeds))


def _md_header(study: TimingStudy, command: str) -> list[str]:
    c = study.config.catcher
    model = ("the shipped 2-D catching model (`catching_2d.json`" if study.shipped_model else "a given model (")
    kp = _gain("kP", DEFAULT_NORMALISED_GAINS[0])
    return ["# Timing loop: catch-time and catch-point control (paper §3.2, Fig. 4)", "",
            f"Generated by `{command}`. Model: {model}, K = {study.n_components}, "
            f"{study.structure.replace('_', ' ')}). Catch time = first sample of "
            f"the {_ms(c.dt)} simulation at which the *physical* relative state has |Δx| < "
            f"{_length(c.position_threshold)} and |Δẋ| < {_speed(c.velocity_threshold)} (so it is quantised to "
            f"{_ms(c.dt)}); the controller runs every {_ms(study.period)}. Gains are chosen at run time ({kp} from "
            "the first state, below), so nothing here is tuned to one model file.", "",
            "Regenerate: the same command (this report, its JSON and PNGs; the committed one with "
            "`--out analysis/timing`); benchmark alone: `seds-opt bench timing`; "
            "tests: `pytest tests/test_timing.py`.", ""]


def _md_catch_time(study: TimingStudy) -> list[str]:
    md = ["## Fig. 4(a)-(b): catch at a desired time", "",
          f"Object from {FIG4_START} m at {FIG4_VELOCITY} m/s, catcher at the origin at rest.", "",
          "| case | desired [s] | paper caught [s] | ours caught [s] | error [ms] | final λ | kP (auto) |",
          "|---|---|---|---|---|---|---|"]
    for r in (run.to_dict() for run in study.catch_time):
        md.append(f"| {r['case']} | {_fmt(r['desired'], 'g')} | {_fmt(r['paper'], '.2f')} | {_fmt(r['catch_time'])} | "
                  f"{_fmt(r['error_ms'], '+.1f')} | {_fmt(r['lambda'])} | {_fmt(r['kp'])} |")
    t_unmod = study.catch_time[0].result.catch_time
    side = sorted({"λ > 1 (faster than unmodified)" if run.target < t_unmod else "λ < 1 (slower)"
                   for run in study.catch_time[1:]})
    return md + ["", f"The unmodified catch takes {t_unmod:.3f} s, so these targets need {' and '.join(side)}.", "",
                 "![Fig. 4(a)-(b)](fig4ab_catch_time.png)", ""]


def _md_hard(study: TimingStudy) -> list[str]:
    if not study.hard:
        return []
    md = ["Targets near and beyond the λ bounds (the law clips λ; nothing diverges). 'reference' is the last "
          "prediction with time left, i.e. when the reference reached the thresholds:", "",
          "| case | desired [s] | reference [s] | physical catch [s] | final λ | reached target | λ at a bound |",
          "|---|---|---|---|---|---|---|"]
    for r in study.hard:
        md.append(f"| {r.case} | {r.desired:.3f} | {r.predicted:.3f} | {r.catch_time:.3f} | "
                  f"{r.lam:.3f} | {r.reached_target} | {r.saturated} |")
    lag = max(abs(r.catch_time - r.predicted) for r in study.hard)
    return md + ["", f"The physical catch follows the reference within {1e3 * lag:.0f} ms in these runs; near "
                 f"λ = {DEFAULT_LAMBDA_BOUNDS[1]:g} the tracker's {study.config.catcher.max_accel:g} m/s² limit, "
                 "not the timing loop, is what can make it lag.", ""]


def _md_noise(study: TimingStudy) -> list[str]:
    n = study.config.noisy
    md = [f"### With measurement noise ({_length(n.noise_position)}, {_speed(n.noise_velocity)} per {_ms(n.dt)} "
          f"sample) and {_ms(n.latency)} latency, {_seeds(study.config.seeds)}", "",
          f"Object estimate: {estimator_text(n)} (`CatcherConfig.estimator = {n.estimator!r}`).", "",
          "| desired [s] | reference caught, worst error [ms] | physical caught, errors per seed [ms] | "
          f"reference speed at its catch [mm/s] | ms per {_length(OFFSET_PROBE)} of physical offset |",
          "|---|---|---|---|---|"]
    consistent = study.structure == "second_order"  # no reference: its columns stay empty
    speeds = []
    for T in sorted({r.target for r in study.noisy}):
        sel = [r for r in study.noisy if r.target == T]
        physical = " / ".join(f"{r.error_ms:+.0f}" for r in sel)
        if consistent:
            md.append(f"| {T:g} | {MISSING} | {physical} | {MISSING} | {MISSING} |")
            continue
        worst_ref = max(abs(r.reference_error_ms) for r in sel)
        speeds.append(float(np.mean([r.reference_speed for r in sel])))
        md.append(f"| {T:g} | {worst_ref:.1f} | {physical} | {1e3 * speeds[-1]:.1f} | "
                  f"{OFFSET_PROBE / speeds[-1] * 1e3:.0f} |")
    if consistent:
        return md + ["", "A second-order model drives the catcher directly (`ConsistentCatcher`): there is no "
                     "reference, and the model's state is the noisy, latency-compensated observation. The "
                     "physical catch is the moment that relative state enters the "
                     f"{_length(n.position_threshold)} ball.", ""]
    shift = [OFFSET_PROBE / v * 1e3 for v in speeds]
    return md + ["", "The timing loop holds the *reference* to the target with noise too. The physical catch is the "
                 f"moment the noisily tracked relative state enters the {_length(n.position_threshold)} ball, which "
                 f"the closing phase approaches at {_span(1e3 * min(speeds), 1e3 * max(speeds), '.1f')} mm/s: a "
                 f"tracking offset of {_length(OFFSET_PROBE)} moves it by {_span(min(shift), max(shift), '.0f')} ms "
                 "(last column). The spread is the catch definition's sensitivity, not the controller's.", ""]


def _md_catch_point(study: TimingStudy) -> list[str]:
    tgt = study.catch_point[0].result.timing.target_position
    md = ["## Fig. 4(c)-(d): catch at a desired position", "",
          f"Same start, object along +x at several speeds, desired catch point {tuple(tgt)} m. The target "
          "time is re-derived every period from the measured object state (closest approach of the "
          "predicted path).", "",
          "| object speed [m/s] | target time [s] | caught [s] | catch position [m] | position error [mm] | final λ |",
          "|---|---|---|---|---|---|"]
    for r in (run.to_dict() for run in study.catch_point):
        pos = MISSING if r["catch_position"] is None else "(" + ", ".join(f"{v:.4f}" for v in r["catch_position"]) + ")"
        md.append(f"| {r['speed']:g} | {_fmt(r['target_time'])} | {_fmt(r['catch_time'])} | {pos} | "
                  f"{_fmt(r['position_error_mm'], '.2f')} | {r['lambda']:.3f} |")
    return md + ["", "![Fig. 4(c)-(d)](fig4cd_catch_point.png)", ""]


def _md_braking(study: TimingStudy) -> list[str]:
    cfg = study.config
    md = [f"A braking object ({cfg.braking_speed:g} m/s, friction {cfg.braking_friction:g}, i.e. "
          f"−{cfg.braking_friction * G:.3f} m/s²) to the same point, which it reaches at "
          f"{study.braking[0].arrival:.3f} s; the target time uses the estimated object acceleration "
          "(`predict_acceleration=True`, least-squares slope of the measured velocities over "
          f"`CatcherConfig.accel_window` = {cfg.noisy.accel_window:g} s); for comparison the earlier per-step "
          "average of velocity differences (`accel_window=None`). Noise as above"
          + (" (with the Kalman filter both columns are its estimate: the window settings do not enter)"
             if cfg.noisy.estimator == "kalman" else "") + ":", "",
          "| run | caught [s] | catch-time error [ms] | position error [mm] | per-step estimate: error [ms] | "
          "position error [mm] |", "|---|---|---|---|---|---|"]
    for r, old in zip(study.braking, study.braking_per_step, strict=True):
        md.append(f"| {'noise-free' if r.seed is None else 'seed ' + str(r.seed)} | {r.catch_time:.3f} | "
                  f"{r.catch_time_error_ms:+.0f} | {_fmt(r.position_error_mm, '.1f')} | "
                  f"{old.catch_time_error_ms:+.0f} | {_fmt(old.position_error_mm, '.1f')} |")
    return md + [""]


def _md_loop_model(study: TimingStudy) -> list[str]:
    every = ", every target here" if all(op.lambda_star > 1 for op in study.operating.values()) else ""
    md = ["## Loop model and operating points", "",
          "Linearised loop (module docstring of `seds_opt.analysis.timing_loop`): plant = static gain "
          "−g with g = −∂R/∂λ ≈ R/λ, controller C(z) = ((kP+kD) z − kD)/(z(z−1)), closed-loop polynomial "
          "z² + (g(kP+kD) − 1) z − g kD. Stable iff kP > 0, g kD > −1, g(kP + 2kD) < 2 (Jury).", "",
          "**Where to linearise.** The loop starts at λ = 1 but leaves it at the first update; it settles at its "
          "equilibrium λ*, where R(ξ, λ*) = T − t. Since R ≈ s*/λ, g = −∂R/∂λ ≈ s*/λ² changes with λ itself, so "
          "the plant gain at the start, g(λ = 1), and at the equilibrium, g* = g(λ*), differ by about λ*². For "
          f"a target earlier than the unmodified catch (λ* > 1{every}) g* < g(1); "
          "for a later one g* > g(1). Only g* predicts convergence or oscillation (tests and the tables below). "
          "With λ* held the path is the same, so λ* stays put and g*(t) ≈ (T − t)/λ* shrinks linearly to 0: "
          "the region (a triangle through the origin in (g kP, g kD)) at g*(0) covers the whole catch, and a pair "
          "outside it at t = 0 re-enters at t = T(1 − c), c = min(2/(g*(kP + 2kD)), −1/(g* kD)).", "",
          "| target T [s] | λ* | g* at start [s] | g(λ = 1) at start [s] | g0 = max used for the gains [s] | "
          "kP = 1/g0 | g* kP (pole 1 − g* kP) |", "|---|---|---|---|---|---|---|"]
    for T, op in study.operating.items():
        md.append(f"| {T} | {op.lambda_star:.3f} | {op.g_star:.3f} | {op.g_start:.3f} | {op.g0:.3f} | "
                  f"{op.kp:.3f} | {op.g_star * op.kp:.3f} |")
    return md + ["", "![plant gain](plant_gain.png)", ""]


def _md_small_signal(study: TimingStudy) -> list[str]:
    T, op = study.config.loop_target, study.loop
    offset = study.small_signal[0][1].offset if study.small_signal else float("nan")
    md = ["## Stable gain region, root locus, margins", "",
          f"At the equilibrium of the T = {T:g} s catch, λ* = {op.lambda_star:.3f}, g* = {op.g_star:.3f} s (grid "
          f"poles agree with `control.feedback(L, 1).poles()` to {study.max_dev:.1e}).", "",
          "![stable region](stable_region.png)", "",
          f"**Small-signal check** (linear regime, quantitative): target {_num(1e2 * offset)} % earlier than the "
          f"unscaled prediction, so the loop starts {_num(1e2 * offset)} % from its equilibrium "
          f"(λ* ≈ {_num(1 + offset)}); gains normalised by that g*; ρ_sim = least-squares growth of |T̂ − T| per "
          f"period while λ is within {_num(1e2 * LINEAR_BAND)} % of λ* and the error above "
          f"{_num(1e2 * ERROR_FLOOR)} % of its start, and above the floor: {_num(DRIFT_MARGIN)} times the "
          f"largest change of the unscaled prediction t + R per period along the {_ms(study.config.catcher.dt)} "
          f"catch, at least {_num(1e6 * PREDICTION_JITTER)} µs. ρ_lin(run) is the linear loop at g* of the "
          "run's middle state (g* ≈ R / λ shrinks along the catch):", "",
          "| pair | g* kP | g* kD | ρ_lin (poles) | ρ_lin(run) | ρ_sim | periods measured | floor [µs] |",
          "|---|---|---|---|---|---|---|---|"]
    for name, s in study.small_signal:
        md.append(f"| {name} | {s.normalised[0]:.2f} | {s.normalised[1]:.2f} | {s.rho_linear:.3f} | "
                  f"{_fmt(s.rho_linear_run)} | {_fmt(s.rho_sim)} | {len(s.linear_run)} | {1e6 * s.noise_floor:.0f} |")
    return md


def _md_large_signal(study: TimingStudy) -> list[str]:
    sims = [s for _, s in study.gain_pairs]
    md = ["", f"**Large-signal check** (the T = {study.config.loop_target:g} s catch from λ0 = 1, gains normalised "
          f"by g* of its first state, window {sims[0].window:.1f} s): 'unstable until' is the analysis' prediction of "
          "when the shrinking g* brings the pair back into the region; 'settled at' is when |T̂ − T| falls below "
          f"{_ms(SETTLE_TOLERANCE)} for good (simulation); ρ_sim over the longest stretch in the linear range against "
          "ρ_lin at g* of that stretch; ρ_lin(λ = 1) is the linearisation at the start, for comparison:", "",
          "| pair | g* kP | g* kD | ρ_lin at g* | verdict | unstable until [s] | settled at [s] | "
          f"ρ_sim / ρ_lin there | ρ_lin(λ = 1) | λ reversals in first {REVERSAL_WINDOW:g} s | hit λ bounds | "
          "catch error [ms] |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, s in study.gain_pairs:
        md.append(f"| {name} | {s.normalised[0]:.2f} | {s.normalised[1]:.2f} | {s.rho_linear:.3f} | "
                  f"{'stable' if s.stable_linear else 'UNSTABLE'} | {s.unstable_until:.2f} | "
                  f"{_fmt(s.settle_time, '.2f')} | {_fmt(s.rho_sim)} / {_fmt(s.rho_linear_run)} | "
                  f"{s.rho_linear_start:.3f} | {s.lambda_sign_changes_first_second} | {s.hit_bounds} | "
                  f"{_fmt(1e3 * s.catch_time_error, '+.1f')} |")
    return md


def _md_start_case_and_margins(study: TimingStudy) -> list[str]:
    sc, op = study.start_case, study.loop
    crit = [f"{'P only' if r == 0 else f'with kD = {r:g} kP'}: {c.analytic:.4f} vs {c.root_locus:.4f}"
            for r, c in zip(study.config.critical_ratios, study.critical, strict=True)]
    verdict = "but inside" if sc.stable_linear else "and also outside"
    md = ["", f"**Linearising at the start is not predictive.** For a target that needs λ* = "
          f"{sc.lambda_star:.2f} (earlier than unmodified), kP = {study.config.start_case_gain:g}/g(λ = 1) = "
          f"{sc.kp:.3f} (kD = 0) is outside the region at the start (ρ_lin(λ = 1) = {sc.rho_linear_start:.2f}) "
          f"{verdict} at the equilibrium (g* kP = {sc.normalised[0]:.2f}, ρ_lin = {sc.rho_linear:.2f}); the "
          f"simulation {'settles at ' + _fmt(sc.settle_time, '.2f') + ' s' if sc.settled else 'does not settle'}"
          " (window 0.8 T). A gain chosen from g(λ = 1) alone would call this pair unstable.", "",
          "![root locus](root_locus.png)", "",
          "Largest stable kP at g*, analytic (Jury: 2/(g*(1 + 2r)) for kD = r kP) vs root locus: "
          + "; ".join(crit) + ".", "",
          f"Margins of the default loop (kP = 1/g0 = {op.kp:.3f}, kD = {op.kd:g}; python-control "
          "`stability_margins`):", "",
          "| operating point | gain margin | phase margin [deg] |", "|---|---|---|"]
    for k, m in study.margins.items():
        md.append(f"| {k} | {m.gain_margin:.2f} | {m.phase_margin_deg:.1f} |")
    return md


def _gain(name: str, c: float) -> str:
    """``name = c/g0`` for a normalised gain ``c``, written as a reader would."""
    if c == 0:
        return f"{name} = 0"
    return f"{name} = 1/g0" if c == 1 else f"{name} = {c:g}/g0"


def _md_claim(study: TimingStudy) -> list[str]:
    g_star, op = study.g_star, study.loop
    kp, kd = (_gain(n, c) for n, c in zip(("kP", "kD"), DEFAULT_NORMALISED_GAINS, strict=True))
    return ["", "### The paper's claim: stable for every positive kP", "",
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
            f"Default gains: {kp}, {kd}, with g0 = max(g(λ = 1), g(λ*)) from the first state "
            "(`seds_opt.timing.largest_plant_gain`). Since g ≈ s*/λ² is monotone between λ = 1 and λ*, g kP ≤ 1 "
            "all the way from the start to the equilibrium: no overshoot, and at the equilibrium a real pole "
            "1 − g*/g0 in [0, 1) — deadbeat for targets later than the unmodified catch (g0 = g*), slower "
            f"(1 − g*/g0 = {1 - g_star * op.kp:.2f} for T = {study.config.loop_target:g} s here) for earlier ones. "
            f"Gain margin at g*: {study.margins['default at g* (equilibrium, start)'].gain_margin:.2f}.", ""]


def _md_bench(b: PredictionBenchmark | None) -> list[str]:
    if b is None:
        return []
    md = ["## Duration prediction benchmark", "",
          f"One prediction from the first state of each of {max(r.n_states for r in b.methods.values())} random "
          f"catches (the slow ones timed on the first few, column `states`; the errors over all of them but the two "
          f"peers', `generic` and `casadi_cvodes`, over their few; mean predicted time "
          f"{b.mean_predicted_time_s:.2f} s), RK4 step {b.step} s, single thread; "
          f"error against RK4 at {_ms(REFERENCE_STEP)}.", "",
          "| method | states | ms / prediction | ratio to fastest | max error [ms] |", "|---|---|---|---|---|"]
    for name, row in b.methods.items():
        md.append(f"| {name} | {row.n_states} | {row.ms_per_prediction:.3f} | {row.ratio_to_fastest:.1f} "
                  f"| {row.max_abs_error_ms:.3f} |")
    return md + ["", f"Chosen (`method='auto'`): **{b.auto_method}**, {b.auto_ms_per_prediction:.3f} ms per "
                 f"prediction (requirement ≤ {_num(b.requirement_ms)} ms: "
                 f"{'met' if b.meets_requirement else 'NOT met'}).", ""]


def _md_limits(study: TimingStudy) -> list[str]:
    c = study.config.catcher
    limit = f"λ near {DEFAULT_LAMBDA_BOUNDS[1]:g} from far away: {c.max_accel:g} m/s² limit"
    if study.structure == "second_order":
        control = ("* The catch time is controlled through the model's clock: the catcher warps time exactly "
                   "(c'' = o'' − λ² f_v(x, ẋ/λ) − (λ'/λ) ẋ, λ ramped over each period, taken half a step ahead), "
                   "so the physical relative state is the model's path on that clock. When the catcher's "
                   f"acceleration saturates ({limit}) it leaves the path, and the prediction from it corrects.")
        noise = ("The physical catch then scatters by tens of ms around the target (table above): the model's "
                 "state is the noisy observation itself, and its gentle closing phase enters the "
                 f"{_length(study.config.noisy.position_threshold)} ball slowly.")
    else:
        control = ("* The catch time is controlled through the *reference*; the physical catch follows it because "
                   "the tracker's feed-forward is the exact change of the scaled desired velocity. When the tracker "
                   f"saturates ({limit}) the physical catch lags the reference (table of hard targets above).")
        noise = ("The physical catch then scatters by tens of ms around the target (table above) while the "
                 "reference stays on it.")
    return ["## Limits", "", control,
            f"* With measurement noise the simulator's per-step measurements at a {_ms(study.config.noisy.dt)} step "
            "are much noisier than a camera's per frame (`seds_opt.sim.camera.CameraConfig.fps`), and the "
            "catch-point target time inherits the velocity noise (smoothed per period, "
            f"`TimingConfig.target_smoothing` = {_num(TimingConfig.target_smoothing)}). " + noise,
            f"* The duration prediction samples the path every {_ms(PREDICTION_STEPS[study.structure])} of model time "
            "and interpolates both tests linearly; a window in which both tests hold that is shorter than that and "
            "invisible in the interpolation would be missed (the benchmark's error column bounds it on random "
            "starts).", ""]


def timing_report_markdown(study: TimingStudy, command: str = "seds-opt timing-report") -> str:
    """The report's markdown: every number from ``study``, its config or the package's constants.

    Parameters
    ----------
    study : TimingStudy
    command : str
        The command line named as the one that made the report.

    Returns
    -------
    str
    """
    parts = (_md_header(study, command), _md_catch_time(study), _md_hard(study), _md_noise(study),
             _md_catch_point(study), _md_braking(study), _md_loop_model(study), _md_small_signal(study),
             _md_large_signal(study), _md_start_case_and_margins(study), _md_claim(study),
             _md_bench(study.benchmark), _md_limits(study))
    return "\n".join(line for part in parts for line in part) + "\n"


def write_timing_report(out_dir="results/timing", model=None, *, bench: bool = True, command: str | None = None,
                        config: TimingStudyConfig | None = None, runner=None, quiet: bool = True) -> TimingStudy:
    """Run the study and write ``timing_report.md``, ``timing_report.json`` and the PNG figures into ``out_dir``.

    ``command`` is the command line named in the report as the one that made it (default:
    ``seds-opt timing-report --out OUT_DIR``); ``runner`` and ``quiet`` go to :func:`run_timing_study`.
    Returns the study (``study.to_dict()`` is the JSON).
    """
    out = Path(out_dir)
    study = run_timing_study(model, config, bench=bench, runner=runner, quiet=quiet)
    # on the workers: here they and python-control's import were 4 s that the idle workers waited for
    write_timing_figures(study, out, runner=runner, quiet=quiet)
    text = timing_report_markdown(study, command or f"seds-opt timing-report --out {out}")
    write_text(out / "timing_report.md", text)
    write_text(out / "timing_report.json", dumps(study.to_dict(), indent=1) + "\n")
    return study
