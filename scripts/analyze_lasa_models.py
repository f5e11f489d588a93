"""Stability reports for the LASA benchmark models, and one summary table.

Usage::

    python scripts/analyze_lasa_models.py [--models analysis/lasa/models] [--out analysis/stability]

Models are read from ``--models`` (``<shape>.json``, as written by ``seds-opt bench lasa``); a
missing one is fitted with the benchmark's settings (K = 6, MSE, seed 0, demos 1-4) and saved there.
Each model gets ``<out>/<shape>/report.md`` with figures; ``<out>/summary.md`` and
``<out>/summary.json`` collect the verdicts.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from seds_opt import load_model
from seds_opt.analysis.stability import analyze_model, write_report
from seds_opt.data.lasa import LASA_SINGLE_PATTERN_SHAPES, lasa_demonstrations
from seds_opt.seds import SEDS


def model_for(shape: str, models: Path):
    path = models / f"{shape}.json"
    if path.exists():
        return load_model(path)
    demos = lasa_demonstrations(shape, [0, 1, 2, 3], subsample=2)
    est = SEDS(6, random_state=0).fit(demos.X, demos.X_dot, starts=demos.starts)
    est.model_.metadata.update({"lasa_shape": shape, "units": "mm, mm/s"})
    models.mkdir(parents=True, exist_ok=True)
    est.save(path)
    return est.model_


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", default="analysis/lasa/models")
    p.add_argument("--out", default="analysis/stability")
    p.add_argument("--shapes", nargs="*", default=list(LASA_SINGLE_PATTERN_SHAPES))
    args = p.parse_args(argv)
    out, models = Path(args.out), Path(args.models)
    rows = []
    for i, shape in enumerate(args.shapes):
        model = model_for(shape, models)
        report = analyze_model(model)
        write_report(report, model, out / shape, title=shape)
        s = report.summary()
        s["shape"] = shape
        rows.append(s)
        print(f"[{i + 1}/{len(args.shapes)}] {shape}: {'stable' if s['stable'] else 'NOT stable'} "
              f"max eig {s['max_sym_eigenvalue']:.3g}, V_dot>=0 {s['vdot_positive_samples']}/{s['vdot_samples']}, "
              f"lyap residual {s['lyap_residual']:.1e}, rollouts {s['rollouts_converged']}/{s['rollouts']}",
              file=sys.stderr, flush=True)
    lines = ["# Stability of the LASA benchmark models", "",
             "Command: `python scripts/analyze_lasa_models.py` (one report per model in `<shape>/report.md`).", "",
             "| shape | verdict | max eig (A+Aᵀ)/2 | V̇ ≥ 0 samples | worst V̇/V | control.lyap residual |"
             " quadratic region radius | rollouts converged | worst time [s] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for s in rows:
        lines.append(f"| [{s['shape']}]({s['shape']}/report.md) | {'stable' if s['stable'] else '**not stable**'} |"
                     f" {s['max_sym_eigenvalue']:.3g} | {s['vdot_positive_samples']} / {s['vdot_samples']} |"
                     f" {s['worst_vdot_over_v']:.3g} | {s['lyap_residual']:.1e} | {s['quadratic_region_radius']:.3g} |"
                     f" {s['rollouts_converged']} / {s['rollouts']} | {s['worst_time_to_converge']:.3g} |")
    n_stable = sum(s["stable"] for s in rows)
    lines += ["", f"{n_stable} of {len(rows)} models certified stable; largest control.lyap residual "
              f"{max(s['lyap_residual'] for s in rows):.1e}; "
              f"{sum(s['vdot_positive_samples'] for s in rows)} samples with V̇ ≥ 0 in all; "
              f"{sum(s['rollouts_converged'] for s in rows)} of {sum(s['rollouts'] for s in rows)} rollouts converged.",
              ""]
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.md").write_text("\n".join(lines))
    (out / "summary.json").write_text(json.dumps(rows, indent=1, default=lambda o: np.asarray(o).tolist()))
    print("\n".join(lines))
    return 0 if n_stable == len(rows) else 3


if __name__ == "__main__":
    raise SystemExit(main())
