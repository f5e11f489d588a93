"""The catching report, in three steps: compute a :class:`CatchingStudy`, draw it, write it.

:func:`catching_study` runs every simulation the report rests on once (the scenario grids in 2-D
and 3-D against the baseline, catch time against speed, the streamlines, the generalisation catches
of Fig. 3, the closed-loop analysis); the figures of :mod:`seds_opt.catching.figures` draw its parts;
:func:`catching_report_text` formats it, taking every number from the study and its configuration;
:func:`write_catching_report` writes ``catching.md``, ``catching.json`` and the PNGs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._io import write_text
from .._json import dumps
from ..exceptions import InvalidValueError
from ..model import DSModel
from .grid import MOVING_SPEED, CatchTimeCurve, GridResult, GridSummary
from .loop_analysis import CascadeLoopAnalysis, ConsistentLoopAnalysis
from .simulation import CatcherConfig, CatchResult, ObjectLaw

__all__ = [
    "REPORT_CONFIG",
    "FIGURE_FILES",
    "GENERALISATION_CASES",
    "GridSettings",
    "Streamlines",
    "GeneralisationCatch",
    "CatchingStudy",
    "default_demonstrations",
    "reproduce_demonstrations",
    "streamline_starts",
    "streamline_convergence",
    "compute_streamlines",
    "generalisation_catches",
    "catching_study",
    "catching_report_text",
    "write_catching_report",
    "make_figure",
]

REPORT_CONFIG = CatcherConfig(noise_position=0.002, noise_velocity=0.01, latency=0.02)
"""The report's catcher: the default loop with measurement noise and a command latency."""

FIGURE_FILES = {"1": "fig1_demonstrations.png", "2": "fig2_model_streamlines.png", "3": "fig3_generalisation.png",
                "catch-time": "catch_time_vs_speed.png"}
"""Figure key (``seds-opt figure WHICH``) to the PNG's file name in the report folder."""


@dataclass(frozen=True)
class GridSettings:
    """The scenario grid of the report (keyword arguments of :func:`~seds_opt.catching.grid.scenario_grid`).

    Parameters
    ----------
    speeds : tuple of float
        Object speeds, m/s.
    n_directions : int
        Directions per speed (a circle in 2-D, a Fibonacci sphere in 3-D).
    laws : tuple of str
        Object laws (:data:`~seds_opt.catching.simulation.LAWS`).
    distance_range : tuple of float
        Range of the random object starts' distance to the catcher, m.
    """

    speeds: tuple = (0.0, 0.15, 0.3, 0.45, 0.6)
    n_directions: int = 8
    laws: tuple = ("constant", "turn", "accelerate", "brake", "uphill")
    distance_range: tuple = (0.2, 0.8)

    def kwargs(self) -> dict:
        """The keyword arguments of :func:`~seds_opt.catching.grid.run_scenario_grid`."""
        return {"speeds": self.speeds, "n_directions": self.n_directions, "laws": self.laws,
                "distance_range": self.distance_range}


@dataclass(frozen=True)
class Streamlines:
    """Fig. 2(b): rollouts of a 2-D catching model from a meshgrid of ``(dx, dx_dot)``.

    Attributes
    ----------
    dy : float
        The fixed relative position ``dy`` of the starts, m (``dy_dot = 0``).
    starts : ndarray of shape (n * n, 4)
    trajectories : tuple of ndarray of shape (T_i, 4)
        Fixed-step rollouts (for the figure).
    convergence : dict
        :func:`streamline_convergence` of the starts (adaptive Runge-Kutta).
    """

    dy: float
    starts: np.ndarray = field(repr=False)
    trajectories: tuple = field(repr=False)
    convergence: dict

    def to_dict(self) -> dict:
        """The convergence counts (JSON-ready)."""
        return dict(self.convergence)


@dataclass(frozen=True)
class GeneralisationCatch:
    """One catch of Fig. 3: its case (a key of :data:`GENERALISATION_CASES`), its label and result."""

    case: str
    label: str
    result: CatchResult = field(repr=False)

    def to_dict(self) -> dict:
        """JSON-ready summary: ``case``, ``label`` and :meth:`CatchResult.to_dict`."""
        return {"case": self.case, "label": self.label, **self.result.to_dict()}


def _case_titles() -> dict:
    law = ObjectLaw()
    return {"speeds": "slower and faster objects", "rest": "object at rest",
            "turn": f"sudden turn at t = {law.turn_time:g} s",
            "accelerate": f"accelerating (downhill, {law.accel:g} m/s²)",
            "brake": f"braking (friction {law.friction:g})",
            "uphill": f"strongly braking (uphill {law.slope_deg:g}°)"}


GENERALISATION_CASES = _case_titles()
"""Fig. 3's panels: case to title (the laws' parameters are :class:`ObjectLaw`'s defaults)."""


@dataclass(frozen=True)
class CatchingStudy:
    """Everything the catching report shows, computed once by :func:`catching_study`.

    Attributes
    ----------
    config : CatcherConfig
        The catcher of every simulation.
    grid_settings : GridSettings
        The scenario grid (the same in 2-D and 3-D).
    model, model_3d : DSModel
        The 2-D and 3-D relative-state models.
    demos : tuple of CatchDemonstration
        The 2-D demonstrations (Figs. 1 and 2).
    fastest_demonstration : float
        The fastest object speed of the demonstrations, m/s.
    grid, grid_3d : GridResult
        :func:`~seds_opt.catching.grid.run_scenario_grid` in 2-D and 3-D.
    catch_time_curve : CatchTimeCurve
        :func:`~seds_opt.catching.grid.catch_time_curve`.
    reproductions : tuple of (t, catcher, object)
        :func:`reproduce_demonstrations` of ``demos``.
    streamlines : Streamlines
    generalisation : tuple of GeneralisationCatch
    closed_loop : CascadeLoopAnalysis or ConsistentLoopAnalysis
        The learned catcher's loop linearised: for a first-order model the reference-plus-tracker loop
        (:func:`~seds_opt.catching.loop_analysis.closed_loop_analysis` with the config's gains); for a
        second-order one the loop through the model's own acceleration
        (:func:`~seds_opt.catching.loop_analysis.consistent_loop_analysis` with the config's noise,
        latency and estimator).
    grid_tracked : GridSummary or None
        A second-order model's 2-D grid run the other way too, as a reference tracked by the PD
        tracker (:class:`~seds_opt.catching.control.LearnedCatcher`), in the same run; None for a
        first-order model (that is its only loop).
    """

    config: CatcherConfig
    grid_settings: GridSettings
    model: DSModel = field(repr=False)
    model_3d: DSModel = field(repr=False)
    demos: tuple = field(repr=False)
    fastest_demonstration: float
    grid: GridResult = field(repr=False)
    grid_3d: GridResult = field(repr=False)
    catch_time_curve: CatchTimeCurve = field(repr=False)
    reproductions: tuple = field(repr=False)
    streamlines: Streamlines = field(repr=False)
    generalisation: tuple = field(repr=False)
    closed_loop: CascadeLoopAnalysis | ConsistentLoopAnalysis = field(repr=False)
    grid_tracked: GridSummary | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        """JSON-ready summary (the figures' paths are added by :func:`write_catching_report`)."""
        return {"estimator": {"estimator": self.config.estimator, "process_noise": self.config.process_noise,
                              "accel_window": self.config.accel_window},
                "model": _model_facts(self.model), "model_3d": _model_facts(self.model_3d),
                "grid": self.grid.to_dict(), "grid_3d": self.grid_3d.to_dict(),
                "grid_tracked": None if self.grid_tracked is None else self.grid_tracked.to_dict(),
                "catch_time_curve": self.catch_time_curve.to_dict(),
                "streamlines": self.streamlines.to_dict(), "closed_loop": self.closed_loop.to_dict(),
                "generalisation": [c.to_dict() for c in self.generalisation]}


def _model_facts(model: DSModel) -> dict:
    """What the report says of a model: its structure, components and Lyapunov matrix's kind."""
    return {"structure": model.structure, "n_components": model.n_components,
            "lyapunov": "identity" if np.array_equal(model.lyapunov, np.eye(model.n_dims)) else "learned"}


# --------------------------------------------------------------------------- compute
def default_demonstrations(n_space_dims: int = 2, structure: str | None = None):
    """The synthetic demonstrations the shipped model of ``(n_space_dims, structure)`` was learned from.

    See :func:`~seds_opt.catching.grid.default_catching_model` for the arguments.
    """
    from importlib.resources import files

    from .demonstrations import load_demonstrations
    from .grid import _shipped_name

    name = _shipped_name(n_space_dims, structure, kind="catching_demos")
    return load_demonstrations(files("seds_opt") / "resources" / f"{name}.npz")


def _fastest_object_speed(demos) -> float:
    return max(float(np.max(np.linalg.norm(np.diff(d.object, axis=0) / np.diff(d.t)[:, None], axis=1)))
               for d in demos)


def reproduce_demonstrations(model, demos, *, dt: float = 0.01, t_max: float | None = None) -> list:
    """Roll the model out from each demonstration's first relative state.

    Parameters
    ----------
    t_max : float, optional
        Length of the rollouts (default: the longest demonstration).

    Returns
    -------
    list of (t, catcher, object)
        ``t`` of shape (T,); the reproduced catcher ``object - x_r`` and the object, each (T, d),
        along the demonstration's object path (continued at its last velocity past its end).
    """
    if t_max is None:
        t_max = max(float(d.t[-1]) for d in demos)
    from ..rollout import rollout
    from .demonstrations import relative_states

    out = []
    starts = np.array([relative_states(d)[0][0] for d in demos])
    res = rollout(model.predict, starts, dt=dt, max_steps=int(t_max / dt), pos_tol=1e-3, vel_tol=None)
    for i, d in enumerate(demos):
        xr = res.trajectory(i)
        t = np.arange(xr.shape[0]) * dt
        v_end = (d.object[-1] - d.object[-2]) / (d.t[-1] - d.t[-2])
        obj = np.array([np.interp(t, d.t, d.object[:, k]) for k in range(d.n_dims)]).T
        late = t > d.t[-1]
        obj[late] = d.object[-1] + np.outer(t[late] - d.t[-1], v_end)
        out.append((t, obj - xr[:, : d.n_dims], obj))
    return out


def streamline_starts(model, *, dy: float = -0.4, n: int = 9, x_range=None, xdot_range=None) -> np.ndarray:
    """Starts on a meshgrid of ``dx`` and ``dx_dot`` with ``dy`` fixed and ``dy_dot = 0`` (Fig. 2(b)).

    Returns
    -------
    ndarray of shape (n * n, 4)
    """
    if model.n_dims != 4:
        raise InvalidValueError(f"streamlines are defined for the 2-D catching model (4-D state), got {model.n_dims}-D")
    x_range = x_range or (-0.4, 0.4)
    xdot_range = xdot_range or (-0.6, 0.6)
    gx, gv = np.meshgrid(np.linspace(*x_range, n), np.linspace(*xdot_range, n))
    return np.column_stack([gx.ravel(), np.full(gx.size, dy), gv.ravel(), np.zeros(gx.size)])


def streamline_convergence(model, starts, *, tol: float = 1e-3, t_max: float = 200.0) -> dict:
    """Integrate every start (:func:`seds_opt.rollout.converge_adaptive`) and count those reaching ``|xi| <= tol``.

    Returns
    -------
    dict
        ``n_starts``, ``converged``, ``tolerance``, ``t_max``, ``max_final_distance``,
        ``max_time_to_converge``.
    """
    from ..rollout import converge_adaptive

    converged, final, t_conv = converge_adaptive(model.predict, starts, tol=tol, t_max=t_max)
    return {"n_starts": int(len(starts)), "converged": int(converged.sum()), "tolerance": tol, "t_max": t_max,
            "max_final_distance": float(final.max()), "max_time_to_converge": float(np.max(t_conv))}


def compute_streamlines(model, *, dy: float = -0.4, n: int = 9, dt: float = 0.01, max_steps: int = 3000) -> Streamlines:
    """:func:`streamline_starts`, their convergence (adaptive) and fixed-step rollouts for the figure."""
    from ..rollout import rollout

    starts = streamline_starts(model, dy=dy, n=n)
    res = rollout(model.predict, starts, dt=dt, max_steps=max_steps, pos_tol=1e-3)
    return Streamlines(dy=dy, starts=starts, trajectories=tuple(res.trajectory(i) for i in range(len(starts))),
                       convergence=streamline_convergence(model, starts))


def _generalisation_runs(case: str) -> list:
    """``(label, object velocity, law)`` of each catch of one Fig. 3 case."""
    if case == "speeds":
        return [(f"{s:.2f} m/s", np.array([s, 0.0]), ObjectLaw("constant")) for s in (0.1, 0.3, 0.5, 0.6)]
    if case == "rest":
        return [("at rest", np.zeros(2), ObjectLaw("rest"))]
    if case == "turn":
        # at the law's turn time the velocity turns by each angle, keeping its speed
        return [(f"turn to {ang}°", np.array([0.2, 0.0]),
                 ObjectLaw("turn", turn_velocity=(0.2 * np.cos(np.radians(ang)), 0.2 * np.sin(np.radians(ang)))))
                for ang in (90, -90, 180)]
    return [(f"{case} from {s} m/s", np.array([s, 0.1]), ObjectLaw(case)) for s in (0.2, 0.4)]


def generalisation_catches(model, config: CatcherConfig | None = None, *,
                           object_start=(0.0, 0.4)) -> tuple[GeneralisationCatch, ...]:
    """Fig. 3's catches: object speeds, at rest, sudden turns, accelerating, braking, uphill.

    Returns
    -------
    tuple of GeneralisationCatch
        In the order of :data:`GENERALISATION_CASES`.
    """
    from .simulation import simulate_catch

    return tuple(GeneralisationCatch(case, label, simulate_catch(model, object_start, v, law=law, config=config))
                 for case in GENERALISATION_CASES for label, v, law in _generalisation_runs(case))


#: The analyses of :func:`catching_study` that are not catches of a grid, each a task, longest first
#: (seconds serially, 2-core AMD EPYC: generalisation 4.8, streamlines 4.3, closed loop 3.2, reproductions 0.3).
ANALYSES = ("generalisation", "streamlines", "closed_loop", "reproductions")


def catching_analysis(task):
    """One of :data:`ANALYSES` as a task: ``(name, model, demos, config)`` -> its result (picklable, top level)."""
    from .loop_analysis import closed_loop_analysis, consistent_loop_analysis

    name, model, demos, cfg = task
    if name == "generalisation":
        return generalisation_catches(model, cfg)
    if name == "streamlines":
        return compute_streamlines(model)
    if name == "closed_loop":
        if model.structure == "second_order":
            return consistent_loop_analysis(model, cfg)
        return closed_loop_analysis(model, cfg.kp, cfg.kv)
    if name == "reproductions":
        return tuple(reproduce_demonstrations(model, demos))
    raise InvalidValueError(f"analysis must be one of {ANALYSES}, got {name!r}")


def catching_study(model=None, config: CatcherConfig | None = None, *, demos=None, model_3d=None,
                   grid: GridSettings | None = None, progress: bool = True, runner=None) -> CatchingStudy:
    """Run every simulation of the catching report once.

    Parameters
    ----------
    model, model_3d : DSModel, optional
        Default: the shipped 2-D and 3-D models (the 3-D one runs the same grid in space).
    config : CatcherConfig, optional
        Default :data:`REPORT_CONFIG`.
    demos : sequence of CatchDemonstration, optional
        Default: the shipped 2-D demonstrations.
    grid : GridSettings, optional
    progress : bool
        Progress bars of the grids and the catch-time curve on stderr.
    runner : seds_opt.parallel.TaskRunner, optional
        Where the grids' and the curve's catches run (default: serially here); same numbers for any.

    Returns
    -------
    CatchingStudy
    """
    from ..parallel import TaskRunner
    from .control import LearnedCatcher
    from .grid import catch_time_curve, default_catching_model, grid_summary, run_scenario_grid

    model = model if model is not None else default_catching_model(2)
    model_3d = model_3d if model_3d is not None else default_catching_model(3)
    demos = tuple(demos if demos is not None else default_demonstrations(2))
    # one estimator for the whole study (both catchers, both grids): the one "auto" picks for the 2-D model
    cfg = (config or REPORT_CONFIG).for_model(model)
    grid = grid or GridSettings()
    # first, so that their few long tasks do not end up as the tail of the grids' many short ones
    analyses = (TaskRunner(workers=1) if runner is None else runner).map(
        catching_analysis, [(name, model, demos, cfg) for name in ANALYSES], label="catching analyses",
        unit="analyses", quiet=not progress, describe=lambda item: item[0])
    grid_2d = run_scenario_grid(model, cfg, progress=progress, runner=runner, **grid.kwargs())
    grid_3d = run_scenario_grid(model_3d, cfg, progress=progress, runner=runner, n_space_dims=3, **grid.kwargs())
    tracked = None
    if model.structure == "second_order":
        # issue 12: the loop through the model's own acceleration against the earlier reference-plus-
        # tracker loop, for the same model and scenarios (the tracker's PD gains are the config's)
        tracked = grid_summary(LearnedCatcher(model, cfg.dt), cfg, progress=progress, runner=runner,
                               label="learned as a tracked reference", **grid.kwargs())
    return CatchingStudy(
        config=cfg, grid_settings=grid, model=model, model_3d=model_3d, demos=demos,
        fastest_demonstration=_fastest_object_speed(demos), grid=grid_2d, grid_3d=grid_3d,
        catch_time_curve=catch_time_curve(model, cfg, runner=runner, progress=progress), grid_tracked=tracked,
        **dict(zip(ANALYSES, analyses, strict=True)))


# --------------------------------------------------------------------------- report
def _range(values, unit: str, scale: float = 1.0) -> str:
    return f"{min(values) * scale:g}-{max(values) * scale:g} {unit}"


def estimator_text(cfg: CatcherConfig) -> str:
    """How the catcher estimates the object's state from its noisy samples, in words."""
    if cfg.estimator == "kalman":
        return f"Kalman filter (constant acceleration, white-jerk density {cfg.process_noise:g} m²/s⁵)"
    window = "per-step differences" if cfg.accel_window is None else f"over {cfg.accel_window:g} s"
    return f"sliding window (acceleration {window})"


def _heading_rows(curve) -> list[str]:
    """Rows of the catch-time table by heading (:meth:`~seds_opt.catching.grid.CatchTimeCurve.heading_classes`)."""
    labels = {"toward": "toward the catcher", "across": "across", "away": "away from the catcher"}
    rows = []
    for name, columns in curve.heading_classes().items():
        if columns.size:
            degrees = ", ".join(f"{curve.directions_deg[c]:.0f}°" for c in columns)
            values = np.nanmedian(curve.catch_time[:, columns], axis=1)
            rows.append(f"| heading {labels[name]} ({degrees}) [s] | " + " | ".join(f"{v:.2f}" for v in values) + " |")
    return rows


def catching_report_text(study: CatchingStudy, *, command: str) -> str:
    """The markdown of the catching report: every number from ``study`` and its configuration."""
    cfg, gs, conv, loop = study.config, study.grid_settings, study.streamlines.convergence, study.closed_loop
    grid, g3 = study.grid, study.grid_3d
    s, b = grid.seds, grid.baseline
    n, n3 = grid.n_scenarios, g3.n_scenarios
    curve = study.catch_time_curve
    lines = [
        "# Catching: learned relative-state SEDS catcher vs position-only baseline",
        "",
        f"Generated by `{command}` (also part of `seds-opt reproduce`).",
        f"Measurement noise {cfg.noise_position * 1e3:.0f} mm / {cfg.noise_velocity * 1e2:.0f} cm/s, "
        f"latency {cfg.latency * 1e3:.0f} ms, rendezvous when |Δx| < {cfg.position_threshold * 1e3:.0f} mm and "
        f"|Δẋ| < {cfg.velocity_threshold * 1e3:.0f} mm/s; impulse per unit mass = |Δẋ| when |Δx| first drops "
        f"below the {cfg.contact_radius * 1e3:.0f} mm contact radius. Object estimate: {estimator_text(cfg)}. "
        f"{_model_text(study.model, study.model_3d)}",
        "",
        f"## Scenario grid ({n} scenarios: speeds {_range(gs.speeds, 'm/s')} = "
        f"{max(gs.speeds) / study.fastest_demonstration:.3g}x the fastest demonstration, {gs.n_directions} directions, "
        f"{' / '.join(gs.laws)}, random starts {_range(gs.distance_range, 'm')} away)",
        "",
        "| | learned catcher | baseline (intercept, Kim et al. style) |",
        "|---|---|---|",
        f"| rendezvous | {s.rendezvous}/{n} | {b.rendezvous}/{n} |",
        f"| contacts | {s.contacts} | {b.contacts} |",
        f"| median ‖Δẋ‖ at contact / object speed | {s.median_contact_speed_ratio:.3f} | "
        f"{b.median_contact_speed_ratio:.3f} |",
        f"| 90th percentile of that ratio | {s.p90_contact_speed_ratio:.3f} | {b.p90_contact_speed_ratio:.3f} |",
        f"| median ‖Δẋ‖ at contact [m/s] | {s.median_contact_relative_speed:.4f} | "
        f"{b.median_contact_relative_speed:.4f} |",
        f"| worst final position error [m] | {s.worst_final_position_error:.4f} | "
        f"{b.worst_final_position_error:.4f} |",
        f"| worst final velocity error [m/s] | {s.worst_final_velocity_error:.4f} | "
        f"{b.worst_final_velocity_error:.4f} |",
        f"| median / max catch time [s] | {s.median_catch_time:.2f} / {s.max_catch_time:.2f} | "
        f"{b.median_catch_time:.2f} / {b.max_catch_time:.2f} |",
        *_moving_rows(s, b),
        "",
        "The baseline reaches 'rendezvous' only where the object comes to rest (at rest, braking) "
        "and it waits for it. The ratios above divide by the object's speed at contact (objects then "
        f"faster than 1 cm/s); 'moving' rows: the objects moving at {MOVING_SPEED * 1e2:g} cm/s or faster "
        "at the start (a braking one may have nearly stopped at contact).",
        "",
        *_tracked_rows(study),
        f"### The same grid in 3-D (6-D relative state, {n3} scenarios, directions on a Fibonacci sphere)",
        "",
        "| | learned catcher | baseline |",
        "|---|---|---|",
        f"| rendezvous | {g3.seds.rendezvous}/{n3} | {g3.baseline.rendezvous}/{n3} |",
        f"| median ‖Δẋ‖ at contact / object speed | {g3.seds.median_contact_speed_ratio:.3f} | "
        f"{g3.baseline.median_contact_speed_ratio:.3f} |",
        f"| worst final position / velocity error | {g3.seds.worst_final_position_error:.4f} m / "
        f"{g3.seds.worst_final_velocity_error:.4f} m/s | "
        f"{g3.baseline.worst_final_position_error:.4f} m / "
        f"{g3.baseline.worst_final_velocity_error:.4f} m/s |",
        "",
        f"## Catch time against object speed (constant velocity, from the demonstrated start, "
        f"{len(curve.directions_deg)} directions)",
        "",
        "| speed [m/s] | " + " | ".join(f"{v:.2f}" for v in curve.speeds) + " |",
        "|---|" + "---|" * len(curve.speeds),
        "| median catch time [s] | " + " | ".join(f"{v:.2f}" for v in curve.median_catch_time) + " |",
        *_heading_rows(curve),
        "",
        f"![catch time]({FIGURE_FILES['catch-time']})",
        "",
        f"## Streamlines (Fig. 2(b)): {conv['converged']}/{conv['n_starts']} converge to ξ* = 0 "
        f"(|ξ| ≤ {conv['tolerance']}, adaptive RK, slowest {conv['max_time_to_converge']:.1f} s)",
        "",
        *_loop_lines(loop),
        "",
        "## Figures",
        "",
    ]
    for which, label in (("1", "Fig. 1"), ("2", "Fig. 2"), ("3", "Fig. 3")):
        lines += [f"![{label}]({FIGURE_FILES[which]})", ""]
    return "\n".join(lines)


def _model_text(model: DSModel, model_3d: DSModel) -> str:
    def one(m):
        kind = ("kinematically consistent (second order: gains [[0, I], [K_k, D_k]], the catcher feeds the "
                "model's acceleration to the plant)" if m.structure == "second_order" else
                "first order (a reference the PD tracker follows)")
        facts = _model_facts(m)
        return f"{kind}, K = {facts['n_components']}, {facts['lyapunov']} Lyapunov matrix"
    return f"Models: 2-D {one(model)}; 3-D {one(model_3d)}."


def _moving_rows(s: GridSummary, b: GridSummary) -> list[str]:
    if s.moving_median_contact_relative_speed is None or b.moving_median_contact_relative_speed is None:
        return []
    return [f"| moving objects: median ‖Δẋ‖ at contact [m/s] | {s.moving_median_contact_relative_speed:.4f} | "
            f"{b.moving_median_contact_relative_speed:.4f} |",
            f"| moving objects: median / 90th percentile ratio | {s.moving_median_contact_speed_ratio:.3f} / "
            f"{s.moving_p90_contact_speed_ratio:.3f} | {b.moving_median_contact_speed_ratio:.3f} / "
            f"{b.moving_p90_contact_speed_ratio:.3f} |"]


def _tracked_rows(study: CatchingStudy) -> list[str]:
    """The two loops of a second-order model over the same grid, in the same run (none for first order)."""
    t, s, n = study.grid_tracked, study.grid.seds, study.grid.n_scenarios
    if t is None:
        return []

    def row(label, a, b, spec):
        return "| " + " | ".join([label] + ["–" if v is None else f"{v:{spec}}" for v in (a, b)]) + " |"

    return [
        "### The same model, the same scenarios: its own acceleration fed to the catcher, or tracked as a reference",
        "",
        f"| | model's acceleration (the certified system) | reference + PD tracker (K_p = {study.config.kp:g}, "
        f"K_v = {study.config.kv:g}) |",
        "|---|---|---|",
        f"| rendezvous | {s.rendezvous}/{n} | {t.rendezvous}/{n} |",
        row("moving objects: median ‖Δẋ‖ at contact [m/s]", s.moving_median_contact_relative_speed,
            t.moving_median_contact_relative_speed, ".4f"),
        row("moving objects: median ratio", s.moving_median_contact_speed_ratio, t.moving_median_contact_speed_ratio,
            ".3f"),
        row("moving objects: 90th percentile ratio", s.moving_p90_contact_speed_ratio,
            t.moving_p90_contact_speed_ratio, ".3f"),
        row("worst final position error [m]", s.worst_final_position_error, t.worst_final_position_error, ".4f"),
        row("median catch time [s]", s.median_catch_time, t.median_catch_time, ".2f"),
        "",
    ]


def _loop_lines(loop) -> list[str]:
    """The closed-loop section: the consistent loop of a second-order model, or the cascade of a first-order one."""
    if isinstance(loop, ConsistentLoopAnalysis):
        return [
            "## Closed loop (the model's acceleration fed to the catcher), linearised at the attractor",
            "",
            "With the observation ξ̂ = ξ + e and the acceleration estimate's error e_a the relative state obeys "
            "ξ' = f(ξ) + [0; f_v(ξ + e) − f_v(ξ)] − [0; e_a]: the certified learned system plus bounded "
            "disturbances from noise and latency (python-control).",
            "",
            f"- loop poles (the model's Jacobian): {', '.join(f'{v.real:.3f}' for v in loop.model_poles)}",
            f"- sampled loop poles, largest modulus {np.max(np.abs(loop.discrete_poles)):.5f}; stable: {loop.stable}",
            f"- H∞ gains to the relative position: from the state error e {loop.hinf_measurement:.3f}, from the "
            f"acceleration error e_a {loop.hinf_acceleration:.4f} m per m/s²",
            f"- worst-case position error at the attractor under 3-sigma bounded disturbances: "
            f"{loop.position_error_bound * 1e3:.2f} mm; stationary RMS under the white measurement noise "
            f"(control.dlyap): {loop.stationary_position_rms * 1e3:.2f} mm",
        ]
    return [
        "## Closed loop (reference + tracker), linearised at the attractor",
        "",
        f"- reference poles: {', '.join(f'{v.real:.3f}' for v in loop.reference_poles)}",
        f"- tracker poles (K_p = {loop.kp}, K_v = {loop.kv}): "
        f"{', '.join(f'{v.real:.2f}' for v in loop.tracker_poles)}",
        f"- closed loop stable: {loop.closed_loop_stable} (block-triangular: reference and tracker poles)",
        "- our feed-forward is the exact derivative of the model's velocity output along the reference, "
        "so the tracking error is unforced: e'' + K_v e' + K_p e = 0",
        f"- had the feed-forward been the model's acceleration output f_v (stable too: "
        f"{loop.fv_feedforward_stable}), the mismatch w = J_x f − f_v would reach {loop.max_mismatch:.3f} "
        f"m/s² along rollouts; tracker H∞ gain w → e {loop.tracker_hinf_gain:.4f} (DC "
        f"{loop.tracker_dc_gain:.4f}); simulated max tracking error {loop.max_tracking_error:.4f} m",
        f"- naive loop (only the model's acceleration fed to the double integrator) stable here: "
        f"{loop.naive_loop_stable}; poles {', '.join(f'{v.real:.3f}' for v in loop.naive_loop_poles)}",
    ]


def write_catching_report(out_dir, model=None, config: CatcherConfig | None = None, *, demos=None,
                          model_3d=None, progress: bool = True, command: str | None = None, runner=None) -> dict:
    """Compute the :func:`catching_study` and write ``catching.md``, ``catching.json`` and the PNGs.

    Parameters
    ----------
    out_dir : str or os.PathLike
    model, model_3d, config, demos, progress, runner
        As in :func:`catching_study`.
    command : str, optional
        The command line quoted in the report.

    Returns
    -------
    dict
        :meth:`CatchingStudy.to_dict` with ``figures`` (figure key to PNG path); also ``catching.json``.
    """
    from .figures import write_figures

    out_dir = Path(out_dir)
    study = catching_study(model, config, demos=demos, model_3d=model_3d, progress=progress, runner=runner)
    figures = write_figures(study, out_dir)
    command = command or f"seds-opt catching-report --out {out_dir}"
    write_text(out_dir / "catching.md", catching_report_text(study, command=command))
    summary = {**study.to_dict(), "figures": figures}
    write_text(out_dir / "catching.json", dumps(summary, indent=1))
    return summary


def make_figure(which: str, out_dir, model=None, demos=None, config: CatcherConfig | None = None) -> dict:
    """Compute what one figure needs and write it to ``out_dir`` (``seds-opt figure``).

    Parameters
    ----------
    which : {"1", "2", "3", "catch-time"}

    Returns
    -------
    dict
        ``figure`` (the PNG's path) and the figure's data: ``streamlines`` (Fig. 2), ``catches``
        (Fig. 3), ``curve`` (catch time).
    """
    from . import figures
    from .grid import catch_time_curve, default_catching_model

    if which not in FIGURE_FILES:
        raise InvalidValueError(f"figure must be one of {', '.join(map(repr, FIGURE_FILES))}, got {which!r}")
    path = Path(out_dir) / FIGURE_FILES[which]
    model = model if model is not None else default_catching_model(2)
    if which in ("1", "2"):
        demos = tuple(demos if demos is not None else default_demonstrations(2))
    if which == "1":
        return {"figure": figures.figure_1(demos, path)}
    if which == "2":
        streamlines = compute_streamlines(model)
        path = figures.figure_2(model, demos, reproduce_demonstrations(model, demos), streamlines, path)
        return {"figure": path, "streamlines": streamlines.to_dict()}
    if which == "3":
        catches = generalisation_catches(model, config)
        return {"figure": figures.figure_3(catches, path), "catches": [c.to_dict() for c in catches]}
    curve = catch_time_curve(model, config)
    return {"figure": figures.figure_catch_time(curve, path), "curve": curve}
