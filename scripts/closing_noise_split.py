"""Median contact speed of a catching model on the 2-D grid, noise-free, with the measurement noise
alone, with the latency alone, and with both (issue 12's setting; observed by the window estimator
and by the Kalman filter): which of them sets the median.

    python scripts/closing_noise_split.py analysis/closing/models/t06_rot_frecw_n015_l5.json [MODEL ...]

Prints one JSON object per model: the median ‖Δẋ‖ at contact [m/s] over the grid's moving objects
(speed ≥ 0.05 m/s at the start), and how many of them made contact, for each setting.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from closing_designs import MOVING, NOISE  # the grid's definitions of the closing designs (same folder)

from seds_opt import load_model
from seds_opt._json import dumps
from seds_opt.catching.grid import scenario_grid
from seds_opt.catching.simulation import CatcherConfig, simulate_catch

# the setting (NOISE) split into its measurement noise and its latency
# (the window explicitly: CatcherConfig's default "auto" would pick the Kalman filter for a second-order model)
WINDOW = {"estimator": "window"}
SETTINGS = {"noise-free": WINDOW, "noise only": {**WINDOW, **{k: v for k, v in NOISE.items() if k != "latency"}},
            "latency only": {**WINDOW, "latency": NOISE["latency"]}, "noise and latency": {**WINDOW, **NOISE},
            "noise and latency, Kalman estimator": {**NOISE, "estimator": "kalman"}}


def split(model) -> dict:
    """Median contact speed (m/s) and contact count over the grid's moving objects, per setting."""
    out = {}
    for label, kwargs in SETTINGS.items():
        cfg = CatcherConfig(**kwargs)
        speeds = [r.contact_relative_speed for r in (
            simulate_catch(model, s["object_start"], s["object_velocity"], law=s["law"], config=cfg)
            for s in scenario_grid() if s["speed"] >= MOVING) if np.isfinite(r.contact_relative_speed)]
        out[label] = {"median_contact_speed": float(np.median(speeds)) if speeds else None, "n_contacts": len(speeds)}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+", help="model files (seds_opt.load_model)")
    args = p.parse_args(argv)
    for path in args.models:
        print(dumps({"model": path, **split(load_model(path))}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
