"""The certificate's adaptive rollouts against scipy's integrators on every committed model.

Usage::

    python scripts/check_adaptive_rollouts.py [--json results/adaptive_rollouts.json]

For each model file under ``analysis/*/models`` and ``seds_opt/resources``, integrates from the
LASA demonstration starts (LASA shapes) or 8 uniform starts over the GMM means' box (the others)
with ``seds_opt.rollout.converge_adaptive`` (stacked and one start at a time) and with scipy's
LSODA at its defaults of the earlier certificate (rtol 1e-6) and tight (rtol 1e-9, the
reference), and reports: outcomes that differ, the largest relative difference of the time to
converge to the reference, model calls per start (ours and LSODA's at rtol 1e-6), and wall times.
"""

from __future__ import annotations

import argparse
import glob
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from seds_opt._io import write_text
from seds_opt._json import dumps
from seds_opt.certify import _batch_field
from seds_opt.data.lasa import LASA_SHAPES, lasa_demonstrations
from seds_opt.model import load_model
from seds_opt.progress import track
from seds_opt.rollout import converge_adaptive


def model_files() -> list[Path]:
    root = Path(__file__).resolve().parent.parent
    files = sorted(glob.glob(str(root / "analysis" / "*" / "models" / "*.json")))
    files += sorted(glob.glob(str(root / "seds_opt" / "resources" / "*.json")))
    return [Path(f) for f in files]


def starts_for(model, name: str) -> np.ndarray:
    if name in LASA_SHAPES:
        return lasa_demonstrations(name, list(range(7)), subsample=2).starts
    d, xs = model.n_dims, model.attractor
    box = np.max(np.abs(model.gmm.means[:, :d] - xs), axis=0)
    return xs + np.random.default_rng(0).uniform(-1.0, 1.0, (8, d)) * box


def _counted(field):
    """``field`` and a one-element list counting the states it evaluates (model calls)."""
    calls = [0]

    def counted(X):
        calls[0] += len(X)
        return field(X)

    return counted, calls


def scipy_times(model, starts, tol, t_max, rtol, atol):
    from scipy.integrate import solve_ivp

    xs = model.attractor
    out, calls = [], 0
    for s in starts:
        def arrived(_t, x):
            return float(np.linalg.norm(x - xs)) - tol

        arrived.terminal, arrived.direction = True, -1
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            sol = solve_ivp(lambda _t, x: model.predict(x[None])[0], (0.0, t_max), s, method="LSODA",
                            events=arrived, rtol=rtol, atol=atol)
        out.append(sol.t_events[0][0] if sol.t_events[0].size else np.inf)
        calls += sol.nfev
    return np.array(out), calls


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default="results/adaptive_rollouts.json", help="write the JSON here ('-': stdout)")
    ap.add_argument("--t-max", type=float, default=200.0)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    files = model_files()
    for path in track(files, "adaptive rollouts vs LSODA, models", unit="models", quiet=args.quiet):
        model = load_model(path)
        starts = starts_for(model, path.stem)
        tol = 1e-3 * float(np.max(np.linalg.norm(starts - model.attractor, axis=1)))
        field, calls = _counted(_batch_field(model))
        t0 = time.perf_counter()
        conv, _, t_conv = converge_adaptive(field, starts, attractor=model.attractor, tol=tol,
                                            t_max=args.t_max, vectorized=True)
        t_stacked = time.perf_counter() - t0
        t0 = time.perf_counter()
        conv_one, _, _ = converge_adaptive(model.predict, starts, attractor=model.attractor, tol=tol,
                                           t_max=args.t_max)
        t_one = time.perf_counter() - t0
        t0 = time.perf_counter()
        t_lsoda, calls_lsoda = scipy_times(model, starts, tol, args.t_max, 1e-6, 1e-3 * tol)
        t_scipy = time.perf_counter() - t0
        t_ref, _ = scipy_times(model, starts, tol, args.t_max, 1e-9, 1e-6 * tol)
        both = np.isfinite(t_ref) & np.isfinite(t_conv)
        rows.append({
            "model": str(path.relative_to(path.parent.parent.parent)),
            "starts": int(len(starts)),
            "outcomes_differing": int(np.sum(conv != np.isfinite(t_ref)) + np.sum(conv != conv_one)),
            "max_rel_time_difference": float(np.max(np.abs(t_conv[both] - t_ref[both]) / t_ref[both], initial=0)),
            "lsoda_rtol_1e-6_max_rel_time_difference": float(
                np.max(np.abs(t_lsoda[both] - t_ref[both]) / t_ref[both], initial=0)),
            "calls_per_start": calls[0] / len(starts),
            "lsoda_calls_per_start": calls_lsoda / len(starts),
            "stacked_s": t_stacked, "one_at_a_time_s": t_one, "lsoda_s": t_scipy,
        })
    summary = {
        "models": len(rows),
        "outcomes_differing": sum(r["outcomes_differing"] for r in rows),
        "max_rel_time_difference": max(r["max_rel_time_difference"] for r in rows),
        "lsoda_rtol_1e-6_max_rel_time_difference": max(r["lsoda_rtol_1e-6_max_rel_time_difference"] for r in rows),
        "calls_per_start_max": max(r["calls_per_start"] for r in rows),
        "calls_over_lsoda_calls": sum(r["calls_per_start"] * r["starts"] for r in rows)
        / sum(r["lsoda_calls_per_start"] * r["starts"] for r in rows),
        "stacked_s": sum(r["stacked_s"] for r in rows),
        "one_at_a_time_s": sum(r["one_at_a_time_s"] for r in rows),
        "lsoda_s": sum(r["lsoda_s"] for r in rows),
    }
    text = dumps({"summary": summary, "models": rows})
    if args.json == "-":
        sys.stdout.write(text + "\n")
    else:
        write_text(args.json, text + "\n")
        print(dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
