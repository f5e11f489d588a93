"""Grids of catching scenarios, run for the learned catcher and the position-only baseline."""

from __future__ import annotations

import sys

import numpy as np

from .._validation import check_int, check_positive
from ..exceptions import InvalidValueError
from .simulation import LAWS, CatcherConfig, ObjectLaw, simulate_catch

__all__ = ["run_scenario_grid", "catch_time_curve", "default_catching_model", "scenario_grid"]


CURVE_SPEEDS = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6)


def default_catching_model(n_space_dims: int = 2):
    """The catching model shipped with the package for 2-D or 3-D space (``scripts/fit_catching_model.py``)."""
    from importlib.resources import files

    from ..model import load_model

    if n_space_dims not in (2, 3):
        raise InvalidValueError(f"shipped catching models exist for 2-D and 3-D space, not {n_space_dims}-D")
    return load_model(files("seds_opt") / "resources" / f"catching_{n_space_dims}d.json")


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


def _summary(results, scenarios) -> dict:
    ratios = [r.contact_relative_speed / r.object_speed for r in results
              if np.isfinite(r.contact_relative_speed) and r.object_speed > 0.01]
    times = [r.catch_time for r in results if r.rendezvous]
    worst = int(np.argmax([r.final_position_error for r in results]))
    per_law = {}
    for r, s in zip(results, scenarios, strict=True):
        entry = per_law.setdefault(s["law"].kind, {"scenarios": 0, "rendezvous": 0})
        entry["scenarios"] += 1
        entry["rendezvous"] += int(r.rendezvous)
    return {
        "rendezvous": int(sum(r.rendezvous for r in results)),
        "contacts": int(sum(np.isfinite(r.contact_relative_speed) for r in results)),
        "worst_final_position_error": float(max(r.final_position_error for r in results)),
        "worst_final_velocity_error": float(max(r.final_velocity_error for r in results)),
        "worst_scenario": {"object_start": scenarios[worst]["object_start"].tolist(),
                           "object_velocity": scenarios[worst]["object_velocity"].tolist(),
                           "law": scenarios[worst]["law"].kind},
        "median_contact_speed_ratio": float(np.median(ratios)) if ratios else None,
        "p90_contact_speed_ratio": float(np.percentile(ratios, 90)) if ratios else None,
        "median_contact_relative_speed": float(np.nanmedian([r.contact_relative_speed for r in results])),
        "median_catch_time": float(np.median(times)) if times else None,
        "max_catch_time": float(np.max(times)) if times else None,
        "per_law": per_law,
    }


def run_scenario_grid(model, config: CatcherConfig | None = None, *, progress: bool = False, **grid) -> dict:
    """Simulate the :func:`scenario_grid` (keyword arguments pass through) for the model and the baseline.

    Returns
    -------
    dict
        ``n_scenarios``, ``config``, and for ``"seds"`` and ``"baseline"``: rendezvous count,
        contacts, worst final errors (and the scenario), median and 90th-percentile ratio of the
        relative speed at contact to the object's speed (objects faster than 1 cm/s), catch times,
        rendezvous per law.
    """
    cfg = config or CatcherConfig()
    scenarios = scenario_grid(**grid)
    out = {"n_scenarios": len(scenarios), "config": cfg.__dict__}
    for name, mdl in (("seds", model), ("baseline", None)):
        results = []
        for i, s in enumerate(scenarios):
            results.append(simulate_catch(mdl, s["object_start"], s["object_velocity"], law=s["law"], config=cfg))
            if progress and (i + 1) % 20 == 0:
                print(f"[catch grid] {name}: {i + 1}/{len(scenarios)}", file=sys.stderr)
        out[name] = _summary(results, scenarios)
    return out


def catch_time_curve(model, config: CatcherConfig | None = None, *, speeds=CURVE_SPEEDS,
                     directions_deg=tuple(range(0, 360, 45)), object_start=(0.0, 0.4)) -> dict:
    """Catch time against object speed from the demonstrated start (constant-velocity objects).

    Returns
    -------
    dict
        ``speeds`` (S,), ``directions_deg`` (D,), ``catch_time`` (S, D) with ``nan`` where there was
        no rendezvous, ``median_catch_time`` (S,), ``contact_speed_ratio`` (S, D).
    """
    cfg = config or CatcherConfig()
    speeds = np.asarray(speeds, dtype=float)
    times = np.full((speeds.size, len(directions_deg)), np.nan)
    ratio = np.full_like(times, np.nan)
    for i, s in enumerate(speeds):
        for j, ang in enumerate(directions_deg):
            v = s * np.array([np.cos(np.radians(ang)), np.sin(np.radians(ang))])
            r = simulate_catch(model, object_start, v, config=cfg)
            times[i, j] = r.catch_time
            if s > 0.01:
                ratio[i, j] = r.contact_relative_speed / r.object_speed
    return {"speeds": speeds, "directions_deg": np.asarray(directions_deg, dtype=float), "catch_time": times,
            "median_catch_time": np.nanmedian(times, axis=1), "contact_speed_ratio": ratio}
