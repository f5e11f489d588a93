"""A closing design of ``scripts/closing_designs.py`` fitted in 3-D and measured on the 3-D grid (issue 12).

    python scripts/closing_3d.py c08_t035_m10_f4_tw60_K8_rot_frecw_l5 [--out-of-plane] [--thin 3]
        [--estimator kalman] [--out results/closing_3d]

The design's 3-D fan (``closing_designs.fan(3, ...)``: 16 object directions, 8 of them tilted out
of the horizontal plane) is fitted with ``SEDS(K, lyapunov="learned", structure="second_order")``
(certificate required) and run on the 200 scenarios of ``scenario_grid(n_space_dims=3)`` with the
issue's noise and latency, the shipped 3-D first-order model in the same run. ``--out-of-plane``
adds closing data out of the horizontal plane: every fan closing turned to arrive from above and
below, and the closing recoveries' bearings all over the sphere (in the plane only, catches from
above or below extrapolate the field). Writes ``<out>/<name>[_oop].json`` (numbers and every
scenario) and the model to ``<out>/models/``; prints the summary as JSON.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from closing_designs import DESIGNS, MOVING, NOISE, _cpu_name, fan, fit  # the same folder

from seds_opt._io import write_text
from seds_opt._json import dumps
from seds_opt.catching.grid import default_catching_model, scenario_grid
from seds_opt.catching.simulation import CatcherConfig, simulate_catch

CURVE_SPEEDS = (0.05, 0.1, 0.2, 0.3, 0.4)


def measure(model, config: CatcherConfig) -> dict:
    """Rendezvous, contact speeds and ratios (as ``closing_designs.py`` counts them), catch times, in 3-D."""
    rows = []
    for s in scenario_grid(n_space_dims=3):
        r = simulate_catch(model, s["object_start"], s["object_velocity"], law=s["law"], config=config)
        contact = bool(np.isfinite(r.contact_relative_speed))
        rows.append({"law": s["law"].kind, "speed": s["speed"], "rendezvous": bool(r.rendezvous),
                     "catch_time": r.catch_time if r.rendezvous else None,
                     "contact_speed": r.contact_relative_speed if contact else None,
                     "object_speed_at_contact": r.object_speed if contact else 0.0})

    def stats(moving):
        sel = [r for r in rows if moving(r) and r["contact_speed"] is not None]
        speeds = np.array([r["contact_speed"] for r in sel])
        ratios = np.array([r["contact_speed"] / r["object_speed_at_contact"] for r in sel
                           if r["object_speed_at_contact"] > 0])
        return {"n": len(sel), "median_contact_speed": float(np.median(speeds)),
                "median_contact_ratio": float(np.median(ratios)), "p90_contact_ratio": float(np.percentile(ratios, 90)),
                "contacts_above_20cm_s": int(np.sum(speeds > 0.2)), "max_contact_speed": float(speeds.max())}

    times = [r["catch_time"] for r in rows if r["rendezvous"]]
    start, speed = (0.0, 0.4, 0.0), lambda v: (v, 0.0, 0.0)
    demo = simulate_catch(model, start, speed(0.2))
    return {"rendezvous": sum(r["rendezvous"] for r in rows), "n_scenarios": len(rows),
            "moving_at_start": stats(lambda r: r["speed"] >= MOVING),
            "moving_at_contact": stats(lambda r: r["object_speed_at_contact"] >= MOVING),
            "median_catch_time": float(np.median(times)) if times else None,
            "demo_start_catch_time": demo.catch_time, "demo_start_contact_speed": demo.contact_relative_speed,
            "catch_time_by_speed": {str(v): simulate_catch(model, start, speed(v)).catch_time for v in CURVE_SPEEDS},
            "scenarios": rows}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("design", choices=sorted(DESIGNS), help="a design of scripts/closing_designs.py")
    p.add_argument("--out-of-plane", action="store_true", help="closing data out of the horizontal plane too")
    p.add_argument("--thin", type=int, default=None, help="keep every n-th sample (default the design's)")
    p.add_argument("--estimator", choices=("window", "kalman"), default="kalman")
    p.add_argument("--out", default="results/closing_3d", help="output folder")
    args = p.parse_args(argv)
    out = Path(args.out)
    design = {**DESIGNS[args.design], "out_of_plane": args.out_of_plane}
    if args.thin is not None:
        design["thin"] = args.thin
    name = args.design + ("_oop" if args.out_of_plane else "")
    host = f"{_cpu_name()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}"
    t0 = time.perf_counter()
    demos = fan(3, design)
    est = fit(demos, design)  # raises on a failed solve or certificate: no model is measured then
    fit_seconds = time.perf_counter() - t0
    est.save(out / "models" / f"{name}.json")
    config = CatcherConfig(**NOISE, estimator=args.estimator)
    entry = {"design": design, "n_demos": len(demos), "fit_seconds": fit_seconds,
             "status": est.result_.to_dict().get("status"), "certified": bool(est.certificate_.passed),
             "lyapunov_condition": float(np.linalg.cond(est.model_.lyapunov)), "estimator": args.estimator,
             "model": measure(est.model_, config), "shipped_first_order": measure(default_catching_model(3), config),
             "command": "python scripts/closing_3d.py " + " ".join(sys.argv[1:] if argv is None else argv),
             "host": host}
    entry["seconds"] = time.perf_counter() - t0
    write_text(out / f"{name}.json", dumps(entry, indent=1))

    def brief(m):
        return {k: v for k, v in m.items() if k != "scenarios"}

    print(dumps({"design": name, "model": brief(entry["model"]),
                 "shipped_first_order": brief(entry["shipped_first_order"])}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
