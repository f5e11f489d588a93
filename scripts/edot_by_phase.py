"""Where along the LASA test demonstrations the velocity-direction error of fitted models sits.

Usage::

    python scripts/edot_by_phase.py --models results/lasa_auto/learned/models [--start-fraction 0.05]
        [--shapes ...]

For every shape's model (``<name>.json`` in ``--models``, as ``seds-opt bench lasa`` writes them) and each
test demonstration (demos 5-7, every 2nd sample, the benchmark's protocol), the test ė
(:func:`seds_opt.analysis.metrics.direction_error`) is split into the part of the first
``--start-fraction`` of that demonstration's samples and the rest; both are shares of the whole ė, so
they add up to it. Prints one row per shape on stderr and a JSON summary: the mean ė over shapes and
demonstrations (the benchmark's test ė), its start and rest parts, and per shape the start cosines
(model against demonstration) and speeds (mm/s) of the demonstration whose start part is largest.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from seds_opt import load_model
from seds_opt._json import dumps
from seds_opt.analysis.metrics import direction_cosines, direction_error
from seds_opt.data.lasa import LASA_SINGLE_PATTERN_SHAPES, lasa_demonstrations

TEST_DEMOS = (4, 5, 6)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", required=True, help="folder of <shape>.json models")
    p.add_argument("--start-fraction", type=float, default=0.05, help="the start part of each demonstration")
    p.add_argument("--shapes", nargs="*", default=list(LASA_SINGLE_PATTERN_SHAPES))
    args = p.parse_args(argv)
    if not 0.0 < args.start_fraction < 1.0:
        p.error(f"--start-fraction must be in (0, 1), got {args.start_fraction}")
    totals, starts, shapes = [], [], {}
    for name in args.shapes:
        model = load_model(Path(args.models) / f"{name}.json")
        rows = []
        for j in TEST_DEMOS:
            d = lasa_demonstrations(name, [j], subsample=2)
            f = model.predict(d.X)
            cosines = direction_cosines(f, d.X_dot)
            terms = np.nan_to_num(np.abs(1.0 - cosines))  # direction_error's terms
            n = terms.size
            k = max(1, int(n * args.start_fraction))
            total = direction_error(f, d.X_dot)
            start = float(terms[:k].sum() / n)
            totals.append(total)
            starts.append(start)
            rows.append({"demo": j + 1, "edot": total, "start_part": start,
                         "start_cosines": np.round(cosines[:k], 2).tolist(),
                         "start_speeds": np.round(np.linalg.norm(d.X_dot[:k], axis=1), 1).tolist()})
        worst = max(rows, key=lambda r: r["start_part"])
        shapes[name] = {"edot": float(np.mean([r["edot"] for r in rows])),
                        "start_part": float(np.mean([r["start_part"] for r in rows])), "worst_start": worst}
        print(f"{name}: test e_dot {shapes[name]['edot']:.3f}, first {args.start_fraction:.0%} "
              f"{shapes[name]['start_part']:.3f} (demo {worst['demo']}: {worst['start_part']:.3f})", file=sys.stderr)
    summary = {"models": str(args.models), "start_fraction": args.start_fraction,
               "test_edot_mean": float(np.mean(totals)), "start_part_mean": float(np.mean(starts)),
               "rest_part_mean": float(np.mean(totals) - np.mean(starts)), "shapes": shapes}
    print(dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
