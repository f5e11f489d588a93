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
from closing_designs import (  # the same folder
    DESIGNS,
    MOVING,
    _cpu_name,
    fan,
    fit_selected,
    hard_contacts,
    measure,
)

from seds_opt._io import write_text
from seds_opt._json import dumps
from seds_opt.catching.grid import default_catching_model


def measure_3d(model, estimator: str) -> dict:
    """``closing_designs.measure`` on the 3-D grid, with the moving objects' hard contacts counted."""
    out = measure(model, 1, {"estimator": estimator}, n_dims=3)
    speeds = [r["contact_speed"] for r in out["scenarios"] if r["speed"] >= MOVING and r["contact_speed"] is not None]
    out["contacts_above_20cm_s"] = hard_contacts(out["scenarios"])
    out["max_contact_speed"] = float(max(speeds))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("design", choices=sorted(DESIGNS), help="a design of scripts/closing_designs.py")
    p.add_argument("--out-of-plane", action="store_true", help="closing data out of the horizontal plane too")
    p.add_argument("--thin", type=int, default=None, help="keep every n-th sample (default the design's)")
    p.add_argument("--estimator", choices=("window", "kalman"), default="kalman")
    p.add_argument("--seeds", type=int, nargs="+", default=None,
                   help="the k-means starts to fit and select among (default the design's); the files' names "
                        "then end in _s<first>to<last>, so that two runs over other starts can go side by side")
    p.add_argument("--out", default="results/closing_3d", help="output folder")
    args = p.parse_args(argv)
    if args.seeds is not None and (min(args.seeds) < 0 or len(set(args.seeds)) != len(args.seeds)):
        p.error("--seeds must be distinct non-negative integers")
    out = Path(args.out)
    design = {**DESIGNS[args.design], "out_of_plane": args.out_of_plane}
    if args.thin is not None:
        design["thin"] = args.thin
    name = args.design + ("_oop" if args.out_of_plane else "")
    if args.seeds is not None:
        design["seeds"] = tuple(args.seeds)
        name += f"_s{args.seeds[0]}to{args.seeds[-1]}"
    host = f"{_cpu_name()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}"
    t0 = time.perf_counter()
    demos = fan(3, design)
    # raises when every fit fails its solve or certificate: no model is measured then; a design with
    # seeds is selected on the 3-D validation draw
    est, selection = fit_selected(demos, design, {"estimator": args.estimator}, n_dims=3)
    fit_seconds = time.perf_counter() - t0
    est.save(out / "models" / f"{name}.json")
    entry = {"design": design, "n_demos": len(demos), "fit_seconds": fit_seconds,
             "status": est.result_.to_dict().get("status"), "certified": bool(est.certificate_.passed),
             "lyapunov_condition": float(np.linalg.cond(est.model_.lyapunov)), "estimator": args.estimator,
             **({"selection": selection} if selection else {}),
             "model": measure_3d(est.model_, args.estimator),
             "shipped_first_order": measure_3d(default_catching_model(3, "first_order"), args.estimator),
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
