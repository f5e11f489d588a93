"""Speed benchmarks that measure a peer in the same run and report ratios."""

from __future__ import annotations

import sys
import time

import numpy as np

from ..data.lasa import lasa_demonstrations

__all__ = ["bench_gmr_evaluation", "bench_fit_speed"]


def _best_of(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return float(best)


def bench_gmr_evaluation(n_states: int = 10_000, shape: str = "Angle", n_components: int = 6,
                         repeats: int = 20, seed: int = 0) -> dict:
    """Time GMR of a fitted SEDS model on ``n_states`` states: ours (numpy, CasADi) vs ``gmr``.

    The same mixture parameters are given to ``gmr.GMM``; outputs are compared too.
    """
    import casadi as ca
    from gmr import GMM as PeerGMM

    from .._validation import check_int
    from ..gmm import gmr_function
    from ..seds import SEDS

    check_int(n_states, "n_states")
    check_int(repeats, "repeats")
    demos = lasa_demonstrations(shape, [0, 1, 2, 3], subsample=2)
    est = SEDS(n_components).fit(demos.X, demos.X_dot, starts=demos.starts)
    model = est.model_
    rng = np.random.default_rng(seed)
    lo, hi = demos.X.min(0), demos.X.max(0)
    X = rng.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo), size=(n_states, 2))
    peer = PeerGMM(n_components=model.n_components, priors=model.gmm.priors, means=model.gmm.means,
                   covariances=model.gmm.covariances)
    idx = np.array([0, 1])
    ours = model.predict(X)
    theirs = peer.predict(idx, X)
    f_ca = gmr_function(model.gmm, 2, n_states)
    XT = ca.DM(X.T)
    via_casadi = np.asarray(f_ca(XT)).T
    t_ours = _best_of(lambda: model.predict(X), repeats)
    t_peer = _best_of(lambda: peer.predict(idx, X), repeats)
    t_ca = _best_of(lambda: f_ca(XT), repeats)
    out = {
        "n_states": n_states,
        "shape": shape,
        "n_components": model.n_components,
        "seds_opt_numpy_s": t_ours,
        "seds_opt_casadi_s": t_ca,
        "gmr_predict_s": t_peer,
        "speedup_numpy_vs_gmr": t_peer / t_ours,
        "speedup_casadi_vs_gmr": t_peer / t_ca,
        "max_abs_difference_vs_gmr": float(np.max(np.abs(ours - theirs))),
        "max_abs_difference_casadi_vs_numpy": float(np.max(np.abs(via_casadi - ours))),
        "timing": f"best of {repeats}",
    }
    return out


def bench_fit_speed(shapes=("Angle", "CShape", "Sine"), n_components: int = 6, repeats: int = 1,
                    lyapunov: str = "identity") -> dict:
    """Fit time of SEDS (EM init + IPOPT + certificate) against ``gmr``'s plain EM on the same data.

    SEDS is fitted as the LASA benchmark fits it: with the demonstrations' ``groups``, so EM starts
    from the split of every demonstration in time.
    """
    from .._validation import check_int
    from ..exceptions import SEDSError
    from ..seds import SEDS
    from .lasa_bench import fit_gmr_peer

    check_int(repeats, "repeats")
    rows = []
    for name in shapes:
        demos = lasa_demonstrations(name, [0, 1, 2, 3], subsample=2)
        groups = np.repeat(np.arange(demos.n_demos), demos.lengths)
        for rep in range(repeats):
            t0 = time.perf_counter()
            est = SEDS(n_components, random_state=rep, lyapunov=lyapunov)
            try:
                est.fit(demos.X, demos.X_dot, starts=demos.starts, groups=groups)
                error = None
            except SEDSError as exc:  # a failed fit is a row of the benchmark (its time counts), not a crash
                error = f"{type(exc).__name__}: {exc}"
            t_seds = time.perf_counter() - t0
            t0 = time.perf_counter()
            fit_gmr_peer(demos.X, demos.X_dot, n_components, rep)
            t_gmr = time.perf_counter() - t0
            r = getattr(est, "result_", None)
            rows.append({"shape": name, "repeat": rep, "n_samples": demos.n_samples, "ok": error is None,
                         "error": error, "seds_fit_s": t_seds,
                         "seds_ipopt_s": None if r is None else r.solve_time,
                         "seds_init_s": None if r is None else r.init_time,
                         "seds_iterations": None if r is None else r.n_iter,
                         "gmr_em_s": t_gmr, "ratio_seds_over_gmr": t_seds / t_gmr})
            what = error if error else f"{r.n_iter} it, IPOPT {r.solve_time:.2f} s"
            print(f"{name} rep {rep}: SEDS {t_seds:.2f} s ({what}) | gmr EM {t_gmr:.2f} s", file=sys.stderr,
                  flush=True)
    return {
        "rows": rows,
        "seds_fit_median_s": float(np.median([r["seds_fit_s"] for r in rows])),
        "gmr_em_median_s": float(np.median([r["gmr_em_s"] for r in rows])),
        "failed_fits": [f"{r['shape']} rep {r['repeat']}: {r['error']}" for r in rows if not r["ok"]],
        "median_ratio_seds_over_gmr": float(np.median([r["ratio_seds_over_gmr"] for r in rows])),
    }
