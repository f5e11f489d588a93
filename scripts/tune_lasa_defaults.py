"""Choose SEDS defaults by leave-one-demonstration-out validation on the LASA *training* demonstrations.

Usage::

    python scripts/tune_lasa_defaults.py [--lyapunov learned] [--configs JSON ...] [--shapes ...]
        [--workers N | --scheduler ADDRESS] [--quiet] [--out results/tune_lasa]

The test demonstrations of the benchmark (demos 5-7) are never loaded. For every shape and every fold
f = 1..4, a configuration is fitted on the other three training demonstrations (every 2nd sample, as
the benchmark does) and scored on demonstration f: velocity RMSE (LPV-DS definition), direction error
e_dot, and the DTW distance of the reproduction from its 20th sample (the benchmark's metrics, from
``seds_opt.analysis.lasa_bench.evaluate_model``). A configuration's score is the mean, over the three
metrics, of its mean over shapes and folds divided by the best configuration's mean of that metric
(1.0 = best on all three). A fit that fails counts as a failure and its configuration is not ranked.

Writes ``defaults_cv.md`` and ``defaults_cv.json`` to ``--out``; the committed report is regenerated
with ``--out analysis/lasa``. Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

TRAIN_DEMOS = (0, 1, 2, 3)
METRICS = ("rmse", "edot", "dtwd")

#: The grid of the committed report: the gating choice against K and the joint gating's density weight
#: (at EM's regularisation of the time, 1e-6), then EM's regularisation of the EM gating (``reg_covar``)
#: at K = 6 and with ``--K auto``.
DEFAULT_CONFIGS = (
    {"gating": "joint", "n_components": 6},
    {"gating": "joint", "n_components": 8},
    {"gating": "joint", "n_components": 10},
    {"gating": "joint", "n_components": 6, "gating_weight": 0.3},
    {"gating": "em", "n_components": 6, "reg_covar": 1e-6},
    {"gating": "em", "n_components": 8, "reg_covar": 1e-6},
    {"gating": "em", "n_components": 10, "reg_covar": 1e-6},
    {"gating": "em", "n_components": 12, "reg_covar": 1e-6},
    {"gating": "em", "n_components": 6, "reg_covar": 1e-3},
    {"gating": "em", "n_components": 6, "reg_covar": 1e-2},
    {"gating": "em", "n_components": "auto", "max_components": 15, "reg_covar": 1e-6},
    {"gating": "em", "n_components": "auto", "max_components": 15, "reg_covar": 1e-3},
    {"gating": "em", "n_components": "auto", "max_components": 15, "reg_covar": 1e-2},
)


def _score_one(task):
    """Fit one configuration on one shape's fold and score it on the held-out training demo.

    Runs in a worker of ``seds_opt.parallel`` (one BLAS thread, like every task there).
    """
    from seds_opt import SEDS
    from seds_opt.analysis.lasa_bench import LasaBenchConfig, evaluate_model
    from seds_opt.data.lasa import lasa_demonstrations

    shape, fold, lyapunov, config = task
    fit_demos = [i for i in TRAIN_DEMOS if i != fold]
    fit = lasa_demonstrations(shape, fit_demos, subsample=2)
    held = lasa_demonstrations(shape, [fold], subsample=2)
    groups = fit.groups
    t0 = time.perf_counter()
    try:
        est = SEDS(**{"lyapunov": lyapunov, **config}).fit(fit.X, fit.X_dot, starts=fit.starts, groups=groups)
    except Exception as exc:  # a failed fit is a result of the search
        return {"shape": shape, "fold": fold, "ok": False, "error": f"{type(exc).__name__}: {exc}"}
    fit_time = time.perf_counter() - t0
    metrics, _ = evaluate_model(est, [fit.demo(i) for i in range(fit.n_demos)], [held.demo(0)], LasaBenchConfig())
    return {"shape": shape, "fold": fold, "ok": True, "fit_time": fit_time,
            **{m: float(metrics["test"][m]) for m in METRICS}}


def _label(config: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in config.items())


def _describe(task) -> str:
    shape, fold, _, config = task
    return f"{shape} fold {fold + 1} ({_label(config)})"


def main(argv=None) -> int:
    from seds_opt.cli import execution_options, task_runner
    from seds_opt.data.lasa import LASA_SINGLE_PATTERN_SHAPES
    from seds_opt.exceptions import UsageError

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], parents=[execution_options()])
    p.add_argument("--lyapunov", choices=["identity", "learned"], default="learned")
    p.add_argument("--configs", nargs="*", type=json.loads, default=list(DEFAULT_CONFIGS),
                   help="SEDS keyword arguments as JSON objects, one per configuration")
    p.add_argument("--shapes", nargs="*", default=list(LASA_SINGLE_PATTERN_SHAPES))
    p.add_argument("--out", default="results/tune_lasa")
    args = p.parse_args(argv)
    for c in args.configs:
        if not isinstance(c, dict):
            p.error(f"--configs: each configuration must be a JSON object, got {c!r}")
    tasks = [(s, f, args.lyapunov, c) for c in args.configs for s in args.shapes for f in TRAIN_DEMOS]
    t_all = time.perf_counter()
    try:
        runner = task_runner(args)
    except UsageError as exc:
        p.error(str(exc))
    with runner:
        # a failed fit is a result of the search (_score_one returns it); anything else that raises is
        # reported with its shape, fold and configuration once the other fits have finished
        results = runner.map(_score_one, tasks, label=f"LOO validation, {args.lyapunov}", unit="fits",
                             quiet=args.quiet, describe=_describe)
        where = runner.describe()
    n_per = len(args.shapes) * len(TRAIN_DEMOS)
    rows = []
    for j, c in enumerate(args.configs):
        rs = results[j * n_per:(j + 1) * n_per]
        ok = [r for r in rs if r["ok"]]
        row = {"config": c, "failed": [f"{r['shape']} fold {r['fold'] + 1}: {r['error']}" for r in rs if not r["ok"]]}
        for m in METRICS:
            row[m] = float(np.mean([r[m] for r in ok])) if ok else float("nan")
        row["fit_time_median"] = float(np.median([r["fit_time"] for r in ok])) if ok else float("nan")
        row["per_shape_dtwd"] = {s: float(np.mean([r["dtwd"] for r in ok if r["shape"] == s] or [np.nan]))
                                 for s in args.shapes}
        rows.append(row)
    ranked = [r for r in rows if not r["failed"]]
    best = {m: min(r[m] for r in ranked) for m in METRICS} if ranked else {}
    for r in rows:
        r["score"] = float(np.mean([r[m] / best[m] for m in METRICS])) if ranked and not r["failed"] else None
    choice = min(ranked, key=lambda r: r["score"]) if ranked else None

    out = Path(args.out)
    from seds_opt._io import write_text
    from seds_opt._json import dumps

    command = "python scripts/tune_lasa_defaults.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [
        "# SEDS defaults by leave-one-demonstration-out validation (LASA training demos only)", "",
        f"Generated by `{command.strip()}`.", "",
        f"Lyapunov function `{args.lyapunov}`; {len(args.shapes)} shapes x 4 folds: fit on 3 of the training "
        "demos 1-4 (every 2nd sample), score on the 4th. The benchmark's test demos 5-7 are never used. "
        "Values are means over shapes and folds; `score` is the mean over RMSE, ė and DTWD of the ratio to the "
        "best configuration (1.0 = best on all three). Fit time: median per fit, one BLAS thread, "
        f"run on {where}. The package's defaults are read off at equal K: the gating "
        "(`DEFAULT_GATING`) by the gating rows, EM's regularisation of the EM gating (`DEFAULT_REG_COVAR`) by "
        "the `reg_covar` rows; K itself stays 6, or `--K auto`.", "",
        "| configuration | RMSE [mm/s] | ė | DTWD | score | fit [s] | failed fits |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        mark = " **(best score)**" if r is choice else ""
        score = f"{r['score']:.3f}" if r["score"] is not None else "-"
        lines.append(f"| {_label(r['config'])}{mark} | {r['rmse']:.2f} | {r['edot']:.4f} | {r['dtwd']:.0f} | "
                     f"{score} | {r['fit_time_median']:.2f} | {len(r['failed'])} |")
    lines += ["", f"Wall time {time.perf_counter() - t_all:.0f} s.", ""]
    for r in rows:
        for f in r["failed"]:
            lines.append(f"- failed ({_label(r['config'])}): {f}")
    report = {"lyapunov": args.lyapunov, "shapes": args.shapes, "rows": rows,
              "chosen": choice["config"] if choice else None, "command": command.strip()}
    write_text(out / "defaults_cv.md", "\n".join(lines) + "\n")
    write_text(out / "defaults_cv.json", dumps(report, indent=1))
    print(dumps({"chosen": report["chosen"], "out": str(out)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
