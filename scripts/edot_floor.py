"""How much of the LASA direction error ė no stable quadratic-Lyapunov DS can remove.

Usage::

    python scripts/edot_floor.py [--out results/lasa/edot_floor.md] [--json FILE]

For every single-pattern shape and the benchmark's train/test split, prints the floor of ė for
V = ‖ξ − ξ*‖² (every SEDS model) and for the best V = ξᵀPξ over a grid of P (eigenvalue ratio
0.05-20 on 25 log-spaced values, orientation in 24 steps of 7.5°): the room a learned P (the P-QLF
of LPV-DS) leaves that no SEDS model has. ``seds_opt.analysis.metrics.direction_error_floor``.
"""

from __future__ import annotations

import argparse

import numpy as np

from seds_opt._io import write_text
from seds_opt._json import dumps
from seds_opt.analysis.lasa_bench import TEST_DEMOS, TRAIN_DEMOS
from seds_opt.analysis.metrics import direction_error_floor
from seds_opt.data.lasa import LASA_SINGLE_PATTERN_SHAPES, lasa_demonstrations


def p_grid():
    for ratio in np.geomspace(0.05, 20.0, 25):
        for angle in np.linspace(0.0, np.pi, 24, endpoint=False):
            c, s = np.cos(angle), np.sin(angle)
            R = np.array([[c, -s], [s, c]])
            yield R @ np.diag([1.0, ratio]) @ R.T


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/lasa/edot_floor.md",
                   help="markdown table (the committed one: --out analysis/lasa/edot_floor.md)")
    p.add_argument("--json", help="also write the rows as JSON here ('-' for stdout)")
    args = p.parse_args(argv)
    grid = list(p_grid())
    rows = []
    for name in LASA_SINGLE_PATTERN_SHAPES:
        test = lasa_demonstrations(name, list(TEST_DEMOS), subsample=2)
        train = lasa_demonstrations(name, list(TRAIN_DEMOS), subsample=2)
        row = {"shape": name}
        for split, d in (("train", train), ("test", test)):
            row[f"{split}_identity"] = direction_error_floor(d.X, d.X_dot)
            row[f"{split}_best_p"] = min(direction_error_floor(d.X, d.X_dot, P=P) for P in grid)
        rows.append(row)
    mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0] if k != "shape"}
    lines = ["# Floor of the LASA direction error ė for quadratic Lyapunov functions", "",
             f"`python scripts/edot_floor.py --out {args.out}`: the smallest ė any DS with a decreasing V can reach "
             "on the data "
             "(LPV-DS protocol split, every 2nd sample). P = I is every SEDS model; best P is the lowest floor "
             f"over {len(grid)} SPD matrices.", "",
             "| shape | train, P = I | train, best P | test, P = I | test, best P |", "|---|---|---|---|---|"]
    for r in rows + [{"shape": "**mean**", **mean}]:
        lines.append(f"| {r['shape']} | {r['train_identity']:.3f} | {r['train_best_p']:.3f} | "
                     f"{r['test_identity']:.3f} | {r['test_best_p']:.3f} |")
    write_text(args.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    if args.json:
        text = dumps({"rows": rows, "mean": mean}, indent=1)
        if args.json == "-":
            print(text)
        else:
            write_text(args.json, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
