"""A grid of catching scenarios, run for the learned catcher and the position-only baseline."""

from __future__ import annotations

import numpy as np

from .simulation import CatcherConfig, ObjectLaw, simulate_catch

__all__ = ["run_scenario_grid", "default_catching_model"]


def default_catching_model():
    """The 2-D catching model shipped with the package (``scripts/fit_catching_model.py``)."""
    from importlib.resources import files

    from ..model import load_model

    return load_model(files("seds_opt") / "resources" / "catching_2d.json")


def run_scenario_grid(model, config: CatcherConfig | None = None, *, speeds=(0.0, 0.1, 0.3, 0.6),
                      n_directions: int = 8, laws=("constant", "turn", "accelerate", "brake", "uphill"),
                      start=(0.0, 0.4), start_spread: float = 0.3, seed: int = 0) -> dict:
    """Simulate every (speed, direction, law) with a random start around ``start``.

    A turn rotates the velocity by 90 degrees at t = 1 s. Returns counts, worst final errors and the
    median ratio of relative speed at contact to object speed, for the model and the baseline.
    """
    cfg = config or CatcherConfig()
    rng = np.random.default_rng(seed)
    scenarios = []
    for speed in speeds:
        for k in range(n_directions):
            ang = 2 * np.pi * k / n_directions
            for law in laws:
                v = speed * np.array([np.cos(ang), np.sin(ang)])
                s = np.asarray(start, dtype=float) + start_spread * rng.uniform(-1, 1, size=2)
                scenarios.append((s, v, ObjectLaw(law, turn_time=1.0, turn_velocity=(-v[1], v[0]))))
    out = {"n_scenarios": len(scenarios), "config": cfg.__dict__}
    for name, mdl in (("seds", model), ("baseline", None)):
        res = [simulate_catch(mdl, s, v, law=law, config=cfg) for s, v, law in scenarios]
        ratios = [r.contact_relative_speed / r.object_speed for r in res
                  if np.isfinite(r.contact_relative_speed) and r.object_speed > 0.01]
        times = [r.catch_time for r in res if r.rendezvous]
        out[name] = {
            "rendezvous": int(sum(r.rendezvous for r in res)),
            "contacts": int(sum(np.isfinite(r.contact_relative_speed) for r in res)),
            "worst_final_position_error": float(max(r.final_position_error for r in res)),
            "worst_final_velocity_error": float(max(r.final_velocity_error for r in res)),
            "median_contact_speed_ratio": float(np.median(ratios)) if ratios else None,
            "median_catch_time": float(np.median(times)) if times else None,
        }
    return out
