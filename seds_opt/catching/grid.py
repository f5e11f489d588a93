"""Grids of catching scenarios, run for the learned catcher and the position-only baseline."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import NamedTuple

import numpy as np

from .._validation import check_int, check_positive
from ..exceptions import InvalidValueError
from .simulation import LAWS, CatcherConfig, ObjectLaw, simulate_catch

__all__ = ["run_scenario_grid", "catch_time_curve", "default_catching_model", "check_catching_model", "scenario_grid",
           "GridResult",
           "GridSummary", "CatchTimeCurve", "CatchOutcome", "simulate_scenario"]


CURVE_SPEEDS = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6)


def check_catching_model(model, source: str = "model"):
    """``model`` if it is a relative-state catching model: state ``[x, x_dot]`` of 4 (2-D) or 6 (3-D) dimensions.

    A model that fails the stability condition with its P is still returned (to study it), with an
    :class:`~seds_opt.exceptions.UncertifiedModelWarning`.

    Raises
    ------
    TypeError, ValueError
        Not a DSModel, or another state dimension.
    """
    import warnings

    from ..certify import lyapunov_rate_eigenvalues
    from ..exceptions import InvalidTypeError, UncertifiedModelWarning
    from ..model import DSModel

    if not isinstance(model, DSModel):
        raise InvalidTypeError(f"{source} must be a DSModel, got {type(model).__name__}")
    if model.n_dims not in (4, 6):
        raise InvalidValueError(f"{source}: a catching model's state is [x, x_dot] with 4 (2-D) or 6 (3-D) "
                                f"dimensions, this model has {model.n_dims} (a LASA model? use seds-opt analyze)")
    worst = float(np.max(lyapunov_rate_eigenvalues(model.A, model.lyapunov)[:, -1]))
    if worst >= 0:
        warnings.warn(f"{source} is not certified stable (max eig of the condition with its P = {worst:.3g} >= 0)",
                      UncertifiedModelWarning, stacklevel=2)
    return model


#: Issue 12's "moving objects": at least this fast at the start, m/s (:class:`GridSummary`'s ``moving_*``).
MOVING_SPEED = 0.05


#: the structure of each shipped default catching model, by space dimension
SHIPPED_STRUCTURES = {2: "second_order", 3: "first_order"}


def _shipped_name(n_space_dims: int, structure: str | None, kind: str = "catching") -> str:
    """The resource stem of a shipped catching model (``catching_2d``, ``catching_2d_first_order``, ...).

    ``kind="catching_demos"``: the stem of its demonstrations.
    """
    from .._validation import check_choice

    if isinstance(n_space_dims, bool) or n_space_dims not in SHIPPED_STRUCTURES:
        raise InvalidValueError(f"shipped catching models exist for 2-D and 3-D space, not {n_space_dims!r}-D")
    if structure is None:
        return f"{kind}_{n_space_dims}d"
    check_choice(structure, "structure", {"first_order", "second_order"})
    if structure == SHIPPED_STRUCTURES[n_space_dims]:
        return f"{kind}_{n_space_dims}d"
    if structure == "first_order":  # the earlier default, kept for its reports and for comparison
        return f"{kind}_{n_space_dims}d_first_order"
    raise InvalidValueError(f"no second-order catching model is shipped for {n_space_dims}-D space (the "
                            "3-D fits of the closing design are slow from the demonstrated start: "
                            "analysis/closing/README.md)")


def default_catching_model(n_space_dims: int = 2, structure: str | None = None):
    """The catching model shipped with the package for 2-D or 3-D space (``scripts/fit_catching_model.py``).

    Parameters
    ----------
    n_space_dims : {2, 3}
    structure : {None, "first_order", "second_order"}
        ``None``: the default of that space, :data:`SHIPPED_STRUCTURES` (2-D: the kinematically
        consistent K 12 model driven by :class:`~seds_opt.catching.control.ConsistentCatcher`;
        3-D: first order). ``"first_order"`` in 2-D: the earlier default (K 4), tracked as a
        reference.

    Raises
    ------
    ValueError
        Another dimension, an unknown structure, or one that is not shipped for that space.
    """
    from importlib.resources import files

    from ..model import load_model

    return load_model(files("seds_opt") / "resources" / f"{_shipped_name(n_space_dims, structure)}.json")


def scenario_grid(*, speeds=(0.0, 0.15, 0.3, 0.45, 0.6), n_directions: int = 8,
                  laws=("constant", "turn", "accelerate", "brake", "uphill"), distance_range=(0.2, 0.8),
                  turn_time: float = 1.0, n_space_dims: int = 2, seed: int = 0) -> list[dict]:
    """Every (speed, direction, law), each with a random object start around a catcher at the origin.

    The object starts at a distance drawn uniformly from ``distance_range`` in a uniformly random
    direction (the demonstrations all start 0.4 m straight ahead, so most starts lie outside the
    demonstrated range). A turn rotates the velocity by 90 degrees about the vertical axis at
    ``turn_time``. Directions: evenly spaced angles in 2-D; a Fibonacci sphere in 3-D.

    Returns
    -------
    list of dict
        Keys ``object_start`` (2,), ``object_velocity`` (2,), ``law`` (:class:`ObjectLaw`),
        ``speed``, ``direction_deg``.
    """
    n_directions = check_int(n_directions, "n_directions")
    lo, hi = (float(v) for v in distance_range)
    if not 0 < lo <= hi:
        raise InvalidValueError(f"distance_range must satisfy 0 < low <= high, got {distance_range}")
    unknown = [law for law in laws if law not in LAWS]
    if unknown:
        raise InvalidValueError(f"laws must be among {LAWS}, got {unknown}")
    if n_space_dims not in (2, 3):
        raise InvalidValueError(f"n_space_dims must be 2 or 3, got {n_space_dims}")
    k = np.arange(n_directions)
    if n_space_dims == 2:
        units = np.column_stack([np.cos(2 * np.pi * k / n_directions), np.sin(2 * np.pi * k / n_directions)])
    else:
        z = 1 - 2 * (k + 0.5) / n_directions
        phi = np.pi * (3 - np.sqrt(5)) * k
        units = np.column_stack([np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z])
    rng = np.random.default_rng(seed)
    out = []
    for speed in speeds:
        speed = check_positive(speed, "speeds", allow_zero=True)
        for u in units:
            v = speed * u
            for law in laws:
                direction = rng.normal(size=n_space_dims)
                start = rng.uniform(lo, hi) * direction / np.linalg.norm(direction)
                turned = np.r_[-v[1], v[0], v[2:]]
                out.append({"object_start": start, "object_velocity": v,
                            "law": ObjectLaw(law, turn_time=turn_time, turn_velocity=tuple(turned)),
                            "speed": speed, "direction_deg": float(np.degrees(np.arctan2(u[1], u[0])))})
    return out


@dataclass(frozen=True)
class GridSummary:
    """One catcher over a scenario grid.

    Attributes
    ----------
    rendezvous, contacts : int
        Scenarios that reached the rendezvous thresholds / came within the contact radius.
    worst_final_position_error, worst_final_velocity_error : float
        m and m/s, over the grid.
    worst_scenario : dict
        ``object_start``, ``object_velocity`` (lists) and ``law`` of the largest final position error.
    median_contact_speed_ratio, p90_contact_speed_ratio : float or None
        ``|Δẋ|`` at contact over the object's speed, objects faster than 1 cm/s.
    median_contact_relative_speed : float
        m/s (NaN without contacts).
    median_catch_time, max_catch_time : float or None
        s, over the rendezvous.
    per_law : dict
        ``law -> {"scenarios": n, "rendezvous": n}``.
    moving_median_contact_relative_speed : float or None
    moving_median_contact_speed_ratio, moving_p90_contact_speed_ratio : float or None
        The same over the objects moving at :data:`MOVING_SPEED` or faster at the start (the
        scenario's speed), m/s and ratios; None in summaries written before they existed.
    """

    rendezvous: int
    contacts: int
    worst_final_position_error: float
    worst_final_velocity_error: float
    worst_scenario: dict
    median_contact_speed_ratio: float | None
    p90_contact_speed_ratio: float | None
    median_contact_relative_speed: float
    median_catch_time: float | None
    max_catch_time: float | None
    per_law: dict
    moving_median_contact_relative_speed: float | None = None
    moving_median_contact_speed_ratio: float | None = None
    moving_p90_contact_speed_ratio: float | None = None

    @classmethod
    def of(cls, results, scenarios) -> GridSummary:
        """The summary of ``results`` (CatchResult per scenario of :func:`scenario_grid`)."""
        ratios = [r.contact_relative_speed / r.object_speed for r in results
                  if np.isfinite(r.contact_relative_speed) and r.object_speed > 0.01]
        moving = [r for r, sc in zip(results, scenarios, strict=True)
                  if sc["speed"] >= MOVING_SPEED and np.isfinite(r.contact_relative_speed)]
        moving_speeds = [r.contact_relative_speed for r in moving]
        # the ratio to the object's speed at contact: a braking object nearly at rest there has none
        moving_ratios = [r.contact_relative_speed / r.object_speed for r in moving if r.object_speed > 0.01]
        times = [r.catch_time for r in results if r.rendezvous]
        worst = int(np.argmax([r.final_position_error for r in results]))
        per_law = {}
        for r, sc in zip(results, scenarios, strict=True):
            entry = per_law.setdefault(sc["law"].kind, {"scenarios": 0, "rendezvous": 0})
            entry["scenarios"] += 1
            entry["rendezvous"] += int(r.rendezvous)
        return cls(
            rendezvous=int(sum(r.rendezvous for r in results)),
            contacts=int(sum(np.isfinite(r.contact_relative_speed) for r in results)),
            worst_final_position_error=float(max(r.final_position_error for r in results)),
            worst_final_velocity_error=float(max(r.final_velocity_error for r in results)),
            worst_scenario={"object_start": scenarios[worst]["object_start"].tolist(),
                            "object_velocity": scenarios[worst]["object_velocity"].tolist(),
                            "law": scenarios[worst]["law"].kind},
            median_contact_speed_ratio=float(np.median(ratios)) if ratios else None,
            p90_contact_speed_ratio=float(np.percentile(ratios, 90)) if ratios else None,
            median_contact_relative_speed=float(np.nanmedian([r.contact_relative_speed for r in results])),
            median_catch_time=float(np.median(times)) if times else None,
            max_catch_time=float(np.max(times)) if times else None,
            per_law=per_law,
            moving_median_contact_relative_speed=float(np.median(moving_speeds)) if moving_speeds else None,
            moving_median_contact_speed_ratio=float(np.median(moving_ratios)) if moving_ratios else None,
            moving_p90_contact_speed_ratio=float(np.percentile(moving_ratios, 90)) if moving_ratios else None,
        )

    def to_dict(self) -> dict:
        """JSON-ready dict (the field names as keys, in order)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class GridResult:
    """:func:`run_scenario_grid`: the learned catcher and the baseline over the same scenarios."""

    n_scenarios: int
    config: CatcherConfig
    seds: GridSummary
    baseline: GridSummary

    def to_dict(self) -> dict:
        """JSON-ready dict: ``n_scenarios``, ``config``, ``seds``, ``baseline``."""
        return {"n_scenarios": self.n_scenarios, "config": asdict(self.config), "seds": self.seds.to_dict(),
                "baseline": self.baseline.to_dict()}

    @classmethod
    def from_dict(cls, data: dict) -> GridResult:
        """The result back from :meth:`to_dict`'s JSON."""
        return cls(int(data["n_scenarios"]), CatcherConfig(**data["config"]), GridSummary(**data["seds"]),
                   GridSummary(**data["baseline"]))


@dataclass(frozen=True)
class CatchTimeCurve:
    """:func:`catch_time_curve`: catch time against object speed from the demonstrated start.

    Attributes
    ----------
    speeds : ndarray of shape (S,)
    directions_deg : ndarray of shape (D,)
    catch_time : ndarray of shape (S, D)
        NaN where there was no rendezvous, s.
    median_catch_time : ndarray of shape (S,)
    contact_speed_ratio : ndarray of shape (S, D)
        NaN for objects at rest.
    object_start : ndarray of shape (2,) or None
        The object's start [m] (catcher at rest at the origin); None in curves saved before it was
        recorded.
    """

    speeds: np.ndarray
    directions_deg: np.ndarray
    catch_time: np.ndarray
    median_catch_time: np.ndarray
    contact_speed_ratio: np.ndarray
    object_start: np.ndarray | None = None

    def to_dict(self) -> dict:
        """JSON-ready dict of arrays (the package's ``dumps`` writes NaN as null)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: dict) -> CatchTimeCurve:
        """The curve back from :meth:`to_dict`'s JSON (null read as NaN; no ``object_start`` in older files)."""
        return cls(**{f.name: np.array(data[f.name], dtype=float) for f in fields(cls)
                      if data.get(f.name) is not None})

    def heading_classes(self) -> dict:
        """Columns of :attr:`catch_time` by the object's heading relative to the catcher.

        ``toward``: within 45° of the direction from the object to the catcher; ``away``: within 45°
        of the opposite; ``across``: the rest. Empty without :attr:`object_start`.

        Returns
        -------
        dict of str to ndarray of int
        """
        if self.object_start is None:
            return {}
        toward = np.degrees(np.arctan2(-self.object_start[1], -self.object_start[0]))
        offset = np.abs((self.directions_deg - toward + 180.0) % 360.0 - 180.0)  # 0: toward, 180: away
        is_toward, is_away = offset <= 45.0 + 1e-9, offset >= 135.0 - 1e-9
        return {"toward": np.flatnonzero(is_toward), "across": np.flatnonzero(~(is_toward | is_away)),
                "away": np.flatnonzero(is_away)}


class CatchOutcome(NamedTuple):
    """The numbers of one simulated catch a grid summarises (a :class:`CatchResult` without its trajectories)."""

    rendezvous: bool
    catch_time: float
    contact_relative_speed: float
    object_speed: float
    final_position_error: float
    final_velocity_error: float


def simulate_scenario(task) -> CatchOutcome:
    """One grid task: ``(model or None, scenario, config)`` -> its :class:`CatchOutcome` (picklable, top level)."""
    model, scenario, cfg = task
    r = simulate_catch(model, scenario["object_start"], scenario["object_velocity"], law=scenario["law"], config=cfg)
    return CatchOutcome(r.rendezvous, r.catch_time, r.contact_relative_speed, r.object_speed,
                        r.final_position_error, r.final_velocity_error)


def _map(tasks, runner, label: str, unit: str, quiet: bool) -> list:
    """The tasks on ``runner`` (default: serially here), with a progress bar saying what it counts."""
    from ..parallel import TaskRunner

    runner = TaskRunner(workers=1) if runner is None else runner  # a serial runner starts nothing
    return runner.map(simulate_scenario, tasks, label=label, unit=unit, quiet=quiet)


def grid_summary(model, config: CatcherConfig | None = None, *, progress: bool = False, runner=None,
                 label: str = "learned", **grid) -> GridSummary:
    """One catcher (a model as :func:`~seds_opt.catching.simulation.simulate_catch` runs it, a
    controller, or None for the baseline) over the :func:`scenario_grid`; see :func:`run_scenario_grid`.
    ``label`` names it in the progress bar."""
    return _summary_over(model, (config or CatcherConfig()).for_model(model), scenario_grid(**grid),
                         grid.get("n_space_dims", 2), runner, label, progress)


def _summary_over(model, cfg: CatcherConfig, scenarios: list, n_space_dims: int, runner, label: str,
                  progress: bool) -> GridSummary:
    dims = len(scenarios[0]["object_start"]) if scenarios else n_space_dims
    results = _map([(model, s, cfg) for s in scenarios], runner, f"{dims}-D grid, {label}", "scenarios", not progress)
    return GridSummary.of(results, scenarios)


def run_scenario_grid(model, config: CatcherConfig | None = None, *, progress: bool = False, runner=None,
                      **grid) -> GridResult:
    """Simulate the :func:`scenario_grid` (keyword arguments pass through) for the model and the baseline.

    Parameters
    ----------
    model : DSModel or Controller
    config : CatcherConfig, optional
    progress : bool
        A progress bar (or a line per ~10 %) on stderr, e.g. ``"2-D grid, learned 120/200 scenarios"``.
    runner : seds_opt.parallel.TaskRunner, optional
        Where the scenarios run (default: serially in this process); the numbers are the same for any.
    **grid
        :func:`scenario_grid`'s keyword arguments.

    Returns
    -------
    GridResult
        For the learned catcher (``seds``) and the baseline: rendezvous count, contacts, worst final
        errors (and the scenario), median and 90th-percentile ratio of the relative speed at contact
        to the object's speed (objects faster than 1 cm/s), catch times, rendezvous per law.
    """
    # one estimator for both catchers: the one "auto" picks for the learned model
    cfg = (config or CatcherConfig()).for_model(model)
    scenarios, dims = scenario_grid(**grid), grid.get("n_space_dims", 2)
    return GridResult(len(scenarios), cfg, _summary_over(model, cfg, scenarios, dims, runner, "learned", progress),
                      _summary_over(None, cfg, scenarios, dims, runner, "baseline", progress))


def catch_time_curve(model, config: CatcherConfig | None = None, *, speeds=CURVE_SPEEDS,
                     directions_deg=tuple(range(0, 360, 45)), object_start=(0.0, 0.4), runner=None,
                     progress: bool = False) -> CatchTimeCurve:
    """Catch time against object speed from the demonstrated start (constant-velocity objects).

    ``runner`` and ``progress`` as in :func:`run_scenario_grid`.

    Returns
    -------
    CatchTimeCurve
    """
    cfg = (config or CatcherConfig()).for_model(model)
    speeds = np.asarray(speeds, dtype=float)
    times = np.full((speeds.size, len(directions_deg)), np.nan)
    ratio = np.full_like(times, np.nan)
    start = np.asarray(object_start, dtype=float)
    tasks = [(model, {"object_start": start, "law": ObjectLaw(),
                      "object_velocity": s * np.array([np.cos(np.radians(ang)), np.sin(np.radians(ang))])}, cfg)
             for s in speeds for ang in directions_deg]
    outcomes = iter(_map(tasks, runner, "catch time against speed", "catches", not progress))
    for i, s in enumerate(speeds):
        for j in range(len(directions_deg)):
            r = next(outcomes)
            times[i, j] = r.catch_time
            if s > 0.01:
                ratio[i, j] = r.contact_relative_speed / r.object_speed
    return CatchTimeCurve(speeds, np.asarray(directions_deg, dtype=float), times, np.nanmedian(times, axis=1), ratio,
                          start)
