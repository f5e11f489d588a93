"""Fit the default 2-D catching model shipped with the package.

Usage::

    python scripts/fit_catching_model.py [--dims 2|3] [--approach-rate 0.7] [--out FILE]
    python scripts/fit_catching_model.py --dims 3 --design graded_0.4_3_fast_rot --out results/closing/catching_3d.json

``--design NAME`` takes a closing design of ``scripts/closing_designs.py`` (its demonstrator, K and
sample weights) and fits the kinematically consistent model ``SEDS(K, lyapunov="learned",
structure="second_order")`` from the k-means start ``--seed`` (the one the design's selection on
its validation draw chose); ``--out-of-plane`` and ``--thin`` as in ``scripts/closing_3d.py``. The
2-D design that meets issue 12's four numbers is made again, bit for bit, by::

    python scripts/fit_catching_model.py --design c08_K12_d3_tw60_u2_s8to23 --seed 13 --out FILE --demos FILE

With a design, ``--demos`` receives the demonstrations from the demonstrated start only (the fan:
8 directions in 2-D, 16 in 3-D, at the design's speeds; the report's figures reproduce them); the
fit uses all of the design's (other start distances, rotated closings, recoveries), which
``--all-demos FILE`` writes. Without ``--design`` the script fits the shipped first-order models.

Demonstrations: the synthetic demonstrator (``seds_opt.catching.minimum_jerk_catch``: minimum-jerk
approach, then a velocity-matched exponential closing phase) from a common start, objects leaving in
8 directions (2-D; 16 in 3-D, tilted up and down) at 0.1, 0.2 and 0.3 m/s (Fig. 2(a) of the paper),
sampled at ``--rate``. Model: SEDS (MSE, K = 4 as in the paper) on the relative state
``[x, x_dot]`` (4-D, or 6-D with ``--dims 3``).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from seds_opt._io import check_distinct_paths
from seds_opt._json import dumps
from seds_opt.catching import demonstrations_fan, relative_states, save_demonstrations
from seds_opt.seds import SEDS


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dims", type=int, choices=(2, 3), default=2, help="space dimension (state: 2 x dims)")
    # the shipped files are regenerated with --out seds_opt/resources/catching_<dims>d.json
    # --demos seds_opt/resources/catching_demos_<dims>d.npz; by default nothing committed is touched
    p.add_argument("--out", help="model file (default: results/catching_<dims>d.json)")
    p.add_argument("--demos", help="demonstrations file written (default: results/catching_demos_<dims>d.npz)")
    p.add_argument("--K", type=int, default=4)
    p.add_argument("--rate", type=float, default=25.0, help="sampling rate of the demonstrations [Hz]")
    p.add_argument("--approach-rate", type=float, default=0.7, help="beta of the closing phase [1/s]")
    p.add_argument("--time-weight", type=float, default=4.0, help="weight of the approach time in the OCP cost")
    p.add_argument("--design", help="a closing design of scripts/closing_designs.py (second-order model)")
    p.add_argument("--seed", type=int, default=0, help="with --design: the k-means start (SEDS random_state)")
    p.add_argument("--out-of-plane", action="store_true",
                   help="with --design and --dims 3: closing data out of the horizontal plane too")
    p.add_argument("--thin", type=int, default=None,
                   help="with --design: keep every n-th sample (default the design's)")
    p.add_argument("--all-demos", help="with --design: every demonstration the fit used, written here (.npz)")
    # The shipped models were fitted with CasADi's AD Hessian; the structured Hessian (the SEDS
    # default since) is the same matrix, but its rounding takes IPOPT to a different local optimum
    # here, so reproducing the shipped files needs the AD path.
    p.add_argument("--hessian", choices=["exact", "exact-ad"], default="exact-ad",
                   help="SEDS Hessian (default exact-ad: the setting the shipped models were made with)")
    args = p.parse_args(argv)
    if args.design is None and (args.seed != 0 or args.out_of_plane or args.thin is not None or args.all_demos):
        p.error("--seed, --out-of-plane, --thin and --all-demos go with --design")
    if args.seed < 0:
        p.error(f"--seed must be >= 0, got {args.seed}")
    if args.thin is not None and args.thin < 1:
        p.error(f"--thin must be >= 1, got {args.thin}")
    if args.out_of_plane and args.dims != 3:
        p.error("--out-of-plane needs --dims 3")
    args.out = args.out or f"results/catching_{args.dims}d.json"
    args.demos = args.demos or f"results/catching_demos_{args.dims}d.npz"
    check_distinct_paths({}, {"--demos": args.demos, "--out": args.out,
                              **({"--all-demos": args.all_demos} if args.all_demos else {})})
    azimuths = np.radians(np.arange(0, 360, 45))
    if args.dims == 2:
        directions = np.column_stack([np.cos(azimuths), np.sin(azimuths)])
        start = (0.0, 0.4)
    else:  # the horizontal fan, and four directions tilted 45 degrees up and four down
        tilted = np.radians(np.arange(0, 360, 90) + 45)
        directions = np.vstack([np.column_stack([np.cos(azimuths), np.sin(azimuths), np.zeros(8)]),
                                np.column_stack([np.cos(tilted), np.sin(tilted), np.full(4, np.sqrt(2))]),
                                np.column_stack([np.cos(tilted), np.sin(tilted), -np.full(4, np.sqrt(2))])])
        start = (0.0, 0.4, 0.0)
    if args.design is not None:
        # the closing designs live with their measurements (scripts/ is not a package: load by path)
        import importlib.util
        from pathlib import Path

        path = Path(__file__).with_name("closing_designs.py")
        spec = importlib.util.spec_from_file_location("closing_designs", path)
        designs = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(designs)
        if args.design not in designs.DESIGNS:
            p.error(f"--design must be one of {sorted(designs.DESIGNS)}, got {args.design!r}")
        design = {**designs.DESIGNS[args.design], "out_of_plane": args.out_of_plane}
        if args.thin is not None:
            design["thin"] = args.thin
        demos = designs.fan(args.dims, design, rate=args.rate)
        # the demonstrated start's fan comes first (closing_designs.fan)
        n_fan = len(directions) * len(design.get("speeds", (0.1, 0.2, 0.3)))
        save_demonstrations(args.demos, demos[:n_fan])
        if args.all_demos:
            save_demonstrations(args.all_demos, demos)
        est = designs.fit(demos, design, random_state=args.seed)
        meta = {"closing_design": args.design, "design": design, "structure": "second_order",
                "random_state": args.seed, "n_demos_shipped": n_fan,
                "command": "python scripts/fit_catching_model.py " + " ".join(sys.argv[1:] if argv is None else argv)}
    else:
        demos = demonstrations_fan(np.zeros(args.dims), start, speeds=(0.1, 0.2, 0.3), directions=directions,
                                   rate=args.rate, approach_rate=args.approach_rate, time_weight=args.time_weight)
        save_demonstrations(args.demos, demos)
        pairs = [relative_states(d) for d in demos]
        X = np.vstack([a for a, _ in pairs])
        X_dot = np.vstack([b for _, b in pairs])
        est = SEDS(args.K, hessian=args.hessian, verbose=1).fit(X, X_dot, starts=np.array([a[0] for a, _ in pairs]))
        meta = {"hessian": args.hessian}
    est.model_.metadata.update({"skill": "catching", "state": "[x, x_dot], x = object - catcher", "units": "m, m/s",
                                "demonstrations": args.demos, "n_demos": len(demos), **meta})
    est.save(args.out)
    print(dumps({"model": args.out, "result": est.result_.to_dict(), "certificate": est.certificate_.to_dict()},
                indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
