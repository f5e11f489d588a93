"""Stability reports for the LASA benchmark models and the shipped catching models, and one summary table.

Usage::

    python scripts/analyze_lasa_models.py [--models analysis/lasa/models] [--out results/stability]
                                          [--no-catching] [--workers N | --scheduler ADDRESS] [--quiet]

Models are read from ``--models`` (``<shape>.json``, as written by ``seds-opt bench lasa``); a
missing one is fitted with the benchmark's settings (K = 6, MSE, seed 0, demos 1-4) and saved in
``<out>/models`` (the committed reports: ``--out analysis/stability``).
The shipped catching models (2-D and 3-D relative state, and the Katana one) are analysed too.
Each model gets ``<out>/<name>/report.md`` with figures; ``<out>/summary.md`` and
``<out>/summary.json`` collect the verdicts. One task per model (``seds_opt.parallel``): on a local Dask
cluster of ``--workers`` processes (default: the machine's cores) or the cluster of ``--scheduler``; the
reports are the same for any layout.
"""

from __future__ import annotations

import argparse
from importlib.resources import files
from pathlib import Path

from seds_opt import load_model
from seds_opt.analysis.stability import analyze_models
from seds_opt.cli import execution_options, task_runner
from seds_opt.data.lasa import LASA_SINGLE_PATTERN_SHAPES, lasa_demonstrations
from seds_opt.seds import SEDS


def model_for(shape: str, models: Path, out: Path):
    path = models / f"{shape}.json"
    if path.exists():
        return load_model(path)
    path = out / "models" / f"{shape}.json"
    demos = lasa_demonstrations(shape, [0, 1, 2, 3], subsample=2)
    groups = demos.groups
    est = SEDS(6, random_state=0).fit(demos.X, demos.X_dot, starts=demos.starts, groups=groups)
    est.model_.metadata.update({"lasa_shape": shape, "units": "mm, mm/s"})
    est.save(path)
    return est.model_


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], parents=[execution_options()])
    p.add_argument("--models", default="analysis/lasa/models")
    p.add_argument("--out", default="results/stability")
    p.add_argument("--shapes", nargs="*", default=list(LASA_SINGLE_PATTERN_SHAPES))
    p.add_argument("--no-catching", action="store_true", help="skip the shipped catching models")
    args = p.parse_args(argv)
    models = {s: model_for(s, Path(args.models), Path(args.out)) for s in args.shapes}
    if not args.no_catching:
        resources = files("seds_opt") / "resources"
        for name in ("catching_2d", "catching_3d", "katana_catching_3d"):
            models[name] = load_model(resources / f"{name}.json")
    with task_runner(args) as runner:
        rows = analyze_models(models, args.out, progress=not args.quiet, runner=runner)
    print((Path(args.out) / "summary.md").read_text())
    return 0 if all(r["stable"] for r in rows) else 3


if __name__ == "__main__":
    raise SystemExit(main())
