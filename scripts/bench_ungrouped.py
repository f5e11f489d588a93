"""Test velocity RMSE of SEDS fitted with and without the demonstrations' grouping, on the LASA shapes.

Usage::

    python scripts/bench_ungrouped.py [--lyapunov identity|learned] [--shapes ...] [--K 6]

``SEDS().fit(X, X_dot)`` without ``groups`` starts EM from seeded k-means; with ``groups`` (the
benchmark's way) from the split of every demonstration in time. Prints per-shape rows on stderr and a
JSON summary: the mean test RMSE (LPV-DS definition, demos 1-4 train / 5-7 test, every 2nd sample) of
both paths over the shapes that both fitted, and the failed fits.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from seds_opt import SEDS, SEDSError
from seds_opt._json import dumps
from seds_opt.analysis.metrics import velocity_rmse
from seds_opt.data.lasa import LASA_SINGLE_PATTERN_SHAPES, lasa_demonstrations


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lyapunov", choices=["identity", "learned"], default="identity")
    p.add_argument("--shapes", nargs="*", default=list(LASA_SINGLE_PATTERN_SHAPES))
    p.add_argument("--K", type=int, default=6)
    args = p.parse_args(argv)
    rows, failed = [], []
    for shape in args.shapes:
        train = lasa_demonstrations(shape, [0, 1, 2, 3], subsample=2)
        test = lasa_demonstrations(shape, [4, 5, 6], subsample=2)
        groups = train.groups
        row = {"shape": shape}
        for path, extra in (("grouped", {"groups": groups}), ("ungrouped", {})):
            try:
                est = SEDS(args.K, lyapunov=args.lyapunov).fit(train.X, train.X_dot, starts=train.starts, **extra)
                row[path] = velocity_rmse(est.predict(test.X), test.X_dot)
            except SEDSError as exc:
                failed.append(f"{shape} {path}: {type(exc).__name__}: {exc}")
        print(dumps(row), file=sys.stderr, flush=True)
        rows.append(row)
    both = [r for r in rows if "grouped" in r and "ungrouped" in r]
    grouped = float(np.mean([r["grouped"] for r in both])) if both else float("nan")
    ungrouped = float(np.mean([r["ungrouped"] for r in both])) if both else float("nan")
    print(dumps({"lyapunov": args.lyapunov, "K": args.K, "shapes_compared": len(both),
                      "test_rmse_mean_grouped": grouped, "test_rmse_mean_ungrouped": ungrouped,
                      "ungrouped_over_grouped": ungrouped / grouped, "failed_fits": failed}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
