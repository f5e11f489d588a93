"""Measure the SEDS NLP variants on one LASA shape and write a table.

Usage::

    python scripts/bench_nlp_structure.py [--shape Angle] [--K 6] [--out results/nlp_structure.md]

Each variant is a full ``SEDS.fit`` (EM start, gains-only stage, coarse and full joint solves) on
the LPV-DS training set (demos 1-4, every 2nd sample: 2000 points). "fit [s]" is the wall time of
``fit`` without the one-off NLP construction (``SEDSResult.build_time``, reported separately).
Reported: IPOPT status, iterations, IPOPT wall time, time per iteration, final objective, train
velocity RMSE, and whether the certificate passed. A failed variant is a row of the table, not a crash.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from seds_opt._io import write_text
from seds_opt._json import dumps
from seds_opt.analysis.metrics import velocity_rmse
from seds_opt.data.lasa import lasa_demonstrations
from seds_opt.exceptions import SEDSError
from seds_opt.seds import SEDS

VARIANTS = [
    ("default: structured exact Hessian, 250-sample coarse solve, then all samples warm-started (multipliers, "
     "mu_init 1e-6)", {}),
    ("default with CasADi's AD Hessian graph instead of the structured one (hessian='exact-ad')",
     {"hessian": "exact-ad"}),
    ("single level: all 2000 samples from the EM start", {"coarse_samples": None}),
    ("single level, plain MSE (gating_weight 0)", {"coarse_samples": None, "gating_weight": 0.0}),
    ("single level, leading-minor constraints instead of Cholesky slack",
     {"coarse_samples": None, "stability_constraint": "minors"}),
    ("single level, Gauss-Newton Hessian", {"coarse_samples": None, "hessian": "gauss-newton"}),
    ("single level, limited-memory (L-BFGS) Hessian", {"coarse_samples": None, "hessian": "limited-memory",
                                                       "max_iter": 3000}),
    ("single level, mu_strategy adaptive", {"coarse_samples": None, "ipopt_options": {"mu_strategy": "adaptive"}}),
    ("coarse 125 samples", {"coarse_samples": 125}),
    ("coarse 500 samples", {"coarse_samples": 500}),
    ("default without the gains-only first stage", {"gains_first": False}),
]


def run(shape: str, K: int) -> list[dict]:
    demos = lasa_demonstrations(shape, [0, 1, 2, 3], subsample=2)
    SEDS(2).fit(demos.X[:300], demos.X_dot[:300])  # warm up imports and scikit-learn
    rows = []
    for name, params in VARIANTS:
        est = SEDS(K, **params)
        t0 = time.perf_counter()
        row = {"variant": name}
        try:
            est.fit(demos.X, demos.X_dot, starts=demos.starts)
            row.update(ok=True, certificate=est.certificate_.passed,
                       train_rmse=velocity_rmse(est.predict(demos.X), demos.X_dot))
        except SEDSError as exc:
            row.update(ok=False, error=f"{type(exc).__name__}: {str(exc)[:120]}")
        row["wall"] = time.perf_counter() - t0
        res = getattr(est, "result_", None)
        if res is not None:
            row.update(status=res.status, n_iter=res.n_iter, ipopt_s=res.solve_time, objective=res.objective,
                       s_per_iter=res.solve_time / max(res.n_iter, 1), build_s=res.build_time,
                       fit_s=row["wall"] - res.build_time)
        rows.append(row)
        print(dumps(row), file=sys.stderr, flush=True)
    return rows


def hessian_cost(shape: str, K: int, repeats: int = 30) -> list[dict]:
    """Milliseconds per evaluation of IPOPT's Hessian of the Lagrangian: AD graph vs structured."""
    import numpy as np

    from seds_opt.seds import ProblemKey, SEDSProblem

    demos = lasa_demonstrations(shape, [0, 1, 2, 3], subsample=2)
    X, V = demos.X - demos.X[-1], demos.X_dot
    X, V = X / np.sqrt(np.mean(X**2)), V / np.sqrt(np.mean(V**2))
    rows = []
    for n in (250, X.shape[0]):
        idx = np.linspace(0, X.shape[0] - 1, n).astype(int)
        row = {"n_samples": n}
        for hessian in ("exact-ad", "exact"):
            prob = SEDSProblem(ProblemKey(X.shape[1], K, "mse", int(np.ceil(n / 256) * 256), hessian))
            lay = prob.layout
            w = np.zeros(lay.n_var)
            for k in range(K):  # a generic interior point: components spread along the data
                w[lay.offsets[(k, "prior")]] = 1.0 / K
                w[lay.offsets[(k, "mean")]] = X[idx[(k * n) // K]]
                w[lay.offsets[(k, "chol_logdiag")]] = np.log(0.3)
                w[lay.offsets[(k, "gain")]] = -np.eye(X.shape[1]).ravel()
            p = prob.pack_params(X[idx], V[idx], np.full(n, 1.0 / n), 0.01, 0.01)
            lam = np.ones(prob.n_constraints)
            H = prob.solver.get_function("nlp_hess_l")
            H(w, p, 1.0, lam)
            t0 = time.perf_counter()
            for _ in range(repeats):
                H(w, p, 1.0, lam)
            row[hessian] = 1e3 * (time.perf_counter() - t0) / repeats
        rows.append(row)
    return rows


def table(rows, shape, K, hess_rows=()) -> str:
    out = [f"# SEDS NLP structure, measured on LASA {shape} (K = {K}, 2000 points, MSE)", "",
           "Command: `python scripts/bench_nlp_structure.py`", "",
           "| variant | IPOPT status | iterations | IPOPT [s] | ms / iteration | fit [s] | NLP build [s] | objective |"
           " train RMSE [mm/s] | certificate |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    nan = float("nan")
    for r in rows:
        rmse = f"{r['train_rmse']:.2f}" if r["ok"] else "-"
        cert = "passed" if r.get("certificate") else f"failed: {r.get('error', '')}"
        out.append(f"| {r['variant']} | {r.get('status', '-')} | {r.get('n_iter', '-')} | {r.get('ipopt_s', nan):.2f} |"
                   f" {1e3 * r.get('s_per_iter', nan):.1f} | {r.get('fit_s', nan):.2f} | {r.get('build_s', nan):.2f} |"
                   f" {r.get('objective', nan):.5f} | {rmse} | {cert} |")
    if hess_rows:
        out += ["", "Hessian of the Lagrangian, ms per evaluation at a generic interior point (Python call overhead "
                "included):", "",
                "| samples | CasADi AD graph (`exact-ad`) | structured (`exact`, seds_opt/seds/hessian.py) |",
                "|---|---|---|"]
        out += [f"| {r['n_samples']} | {r['exact-ad']:.2f} | {r['exact']:.2f} |" for r in hess_rows]
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shape", default="Angle")
    p.add_argument("--K", type=int, default=6)
    p.add_argument("--out", default="results/nlp_structure.md",
                   help="markdown table, and JSON beside it (the committed one: --out analysis/nlp_structure.md)")
    args = p.parse_args(argv)
    rows = run(args.shape, args.K)
    hess_rows = hessian_cost(args.shape, args.K)
    write_text(args.out, table(rows, args.shape, args.K, hess_rows))
    write_text(Path(args.out).with_suffix(".json"), dumps({"variants": rows, "hessian_ms": hess_rows}, indent=1))
    print(table(rows, args.shape, args.K, hess_rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
