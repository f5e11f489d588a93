"""Speed benchmarks that measure a peer in the same run and report ratios."""

from __future__ import annotations

import sys
import time

import numpy as np

from ..data.lasa import lasa_demonstrations

__all__ = ["bench_gmr_evaluation", "bench_fit_speed", "cold_start"]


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


_COLD_START_CODE = """
import json, sys, time
t0 = time.perf_counter()
import numpy as np
from seds_opt import SEDS
from seds_opt.data.lasa import lasa_demonstrations
t_import = time.perf_counter() - t0
shape, K, lyapunov = sys.argv[1], int(sys.argv[2]), sys.argv[3]
d = lasa_demonstrations(shape, [0, 1, 2, 3], subsample=2)
groups = d.groups
times = []
for _ in range(3):
    t0 = time.perf_counter()
    SEDS(K, lyapunov=lyapunov).fit(d.X, d.X_dot, starts=d.starts, groups=groups)
    times.append(time.perf_counter() - t0)
print(json.dumps({"import_s": t_import, "fits_s": times}))
"""


def cold_start(shape: str = "Angle", n_components: int = 6, lyapunov: str = "identity", processes: int = 5) -> dict:
    """Time the first fit in a fresh Python process (what every ``seds-opt fit`` pays) against later ones.

    Each of ``processes`` child processes, one after another, imports ``seds_opt`` (timed apart),
    then fits ``shape`` three times; its first fit is the cold one, the median of the other two the
    warm one. One process's ratio moves by ~25 % between runs on a 2-core machine (a cold fit is
    ~0.1 s), hence several. The children inherit this environment (``OPENBLAS_NUM_THREADS``
    included).

    Returns
    -------
    dict
        ``cold_fit_s`` and ``warm_fit_s`` (medians over the processes), ``cold_over_warm`` (their
        ratio), ``cold_over_warm_per_process``, ``import_s`` (median), ``processes``.
    """
    import json
    import subprocess

    from .._validation import check_int
    from ..exceptions import UnavailableError

    processes = check_int(processes, "processes")  # an integer >= 1
    colds, warms, imports = [], [], []
    for _ in range(processes):
        out = subprocess.run([sys.executable, "-c", _COLD_START_CODE, shape, str(n_components), lyapunov],
                             capture_output=True, text=True)
        if out.returncode != 0:
            tail = (out.stderr.strip().splitlines() or ["no output"])[-1]
            raise UnavailableError(f"the cold-start child process ({lyapunov}, {shape}) exited with code "
                                   f"{out.returncode}: {tail}")
        r = json.loads(out.stdout.strip().splitlines()[-1])
        colds.append(r["fits_s"][0])
        warms.append(float(np.median(r["fits_s"][1:])))
        imports.append(r["import_s"])
    cold, warm = float(np.median(colds)), float(np.median(warms))
    return {"shape": shape, "lyapunov": lyapunov, "processes": processes, "import_s": float(np.median(imports)),
            "cold_fit_s": cold, "warm_fit_s": warm, "cold_over_warm": cold / warm,
            "cold_over_warm_per_process": [c / w for c, w in zip(colds, warms, strict=True)]}


def _where_the_time_went(result, fit_s: float) -> dict:
    """A fit's wall time by part: per IPOPT stage kind, the NLP callbacks and IPOPT's own work, and the rest."""
    stages = result.extra.get("stages", [])
    out = {}
    for st in stages:
        kind = st["stage"].replace(" retry", "")
        for part in ("hessian", "gradient", "objective", "constraints", "jacobian", "ipopt_internal"):
            key = f"{kind}: {part}"
            out[key] = out.get(key, 0.0) + st[f"{part}_s"]
    out["outside IPOPT (EM, build, certificate, Python)"] = max(0.0, fit_s - sum(st["wall_s"] for st in stages))
    return out


def _blas_threads() -> dict:
    """BLAS/OpenMP libraries loaded in this process and their thread counts (threadpoolctl)."""
    from threadpoolctl import threadpool_info

    return {f"{i['internal_api']} ({i.get('user_api')})": i["num_threads"] for i in threadpool_info()}


def fit_speed_task(task) -> list[dict]:
    """One shape and repeat of :func:`bench_fit_speed` as a task: ``(shape, repeat, learners, K)`` -> its rows.

    The ``gmr`` EM fit and every learner run one after the other in the same task, so that their
    ratios share the process and the core.
    """
    from ..exceptions import SEDSError
    from ..seds import SEDS
    from .lasa_bench import fit_gmr_peer

    name, rep, learners, n_components = task
    demos = lasa_demonstrations(name, [0, 1, 2, 3], subsample=2)
    t0 = time.perf_counter()
    fit_gmr_peer(demos.X, demos.X_dot, n_components, rep)
    t_gmr = time.perf_counter() - t0
    rows = []
    for ly in learners:
        t0 = time.perf_counter()
        est = SEDS(n_components, random_state=rep, lyapunov=ly)
        try:
            est.fit(demos.X, demos.X_dot, starts=demos.starts, groups=demos.groups)
            error = None
        except SEDSError as exc:  # a failed fit is a row of the benchmark (its time counts), not a crash
            error = f"{type(exc).__name__}: {exc}"
        t_seds = time.perf_counter() - t0
        r = getattr(est, "result_", None)
        rows.append({"shape": name, "repeat": rep, "lyapunov": ly, "n_samples": demos.n_samples,
                     "ok": error is None, "error": error, "seds_fit_s": t_seds,
                     "seds_ipopt_s": None if r is None else r.solve_time,
                     "seds_init_s": None if r is None else r.init_time,
                     "seds_build_s": None if r is None else r.build_time,
                     "seds_iterations": None if r is None else r.n_iter,
                     "gmr_em_s": t_gmr, "ratio_seds_over_gmr": t_seds / t_gmr,
                     "where_s": None if r is None else _where_the_time_went(r, t_seds)})
    return rows


def bench_fit_speed(shapes=("Angle", "CShape", "Sine"), n_components: int = 6, repeats: int = 1,
                    lyapunov=("identity",), cold: bool = True, *, cold_processes: int = 5, runner=None,
                    quiet: bool = False) -> dict:
    """Fit time of SEDS (EM init + IPOPT + certificate) against ``gmr``'s plain EM on the same data.

    SEDS is fitted as the LASA benchmark fits it: with the demonstrations' ``groups``, so EM starts
    from the split of every demonstration in time. Every learner in ``lyapunov`` is timed on every
    shape in the same run, next to one ``gmr`` EM fit of the same data in the same task
    (:func:`fit_speed_task`), so their ratios share the machine's state.

    Parameters
    ----------
    shapes : sequence of str
    n_components : int
    repeats : int
        Fits per shape and learner (seeds 0, 1, ...).
    lyapunov : str or sequence of {"identity", "learned"}
    cold : bool
        Also time the first fit in a fresh process (:func:`cold_start`, first shape) per learner.
    cold_processes : int
        Fresh processes per learner for the cold start (medians over them).
    runner : seds_opt.parallel.TaskRunner, optional
        Where the (shape, repeat) tasks run; default serially in this process. With several workers
        the absolute times are those of a loaded machine; the ratios stay within a task.
    quiet : bool
        No progress and no per-fit lines on stderr.

    Returns
    -------
    report : dict
        ``rows`` (one per shape, repeat and learner), per-learner medians and ratios, the BLAS
        thread counts, and ``cold_start`` per learner.
    """
    from .._validation import check_choice, check_int
    from ..parallel import TaskRunner

    check_int(repeats, "repeats")
    learners = [lyapunov] if isinstance(lyapunov, str) else list(dict.fromkeys(lyapunov))
    for ly in learners:
        check_choice(ly, "lyapunov", {"identity", "learned"})
    tasks = [(name, rep, tuple(learners), n_components) for name in shapes for rep in range(repeats)]

    def say(_index: int, task_rows) -> None:
        if quiet:
            return
        for r in task_rows:
            what = r["error"] if r["error"] else f"{r['seds_iterations']} it, IPOPT {r['seds_ipopt_s']:.2f} s"
            print(f"{r['shape']} rep {r['repeat']} {r['lyapunov']}: SEDS {r['seds_fit_s']:.2f} s ({what}) | gmr EM "
                  f"{r['gmr_em_s']:.2f} s", file=sys.stderr, flush=True)

    runner = TaskRunner(workers=1) if runner is None else runner
    rows = [row for task_rows in runner.map(fit_speed_task, tasks, label="fit benchmark", unit="fits", quiet=quiet,
                                            on_result=say) for row in task_rows]
    per = {}
    for ly in learners:
        rs = [r for r in rows if r["lyapunov"] == ly]
        parts = [r["where_s"] for r in rs if r["where_s"]]
        total = sum(sum(w.values()) for w in parts)
        per[ly] = {"seds_fit_median_s": float(np.median([r["seds_fit_s"] for r in rs])),
                   "seds_ipopt_median_s": float(np.median([r["seds_ipopt_s"] or 0.0 for r in rs])),
                   "seds_init_median_s": float(np.median([r["seds_init_s"] or 0.0 for r in rs])),
                   "seds_iterations_median": float(np.median([r["seds_iterations"] or 0 for r in rs])),
                   "median_ratio_seds_over_gmr": float(np.median([r["ratio_seds_over_gmr"] for r in rs])),
                   # share of all fit time, summed over the fits
                   # (a key a fit lacks, e.g. no coarse stage on few samples, counts 0 for it)
                   "time_share": {k: sum(w.get(k, 0.0) for w in parts) / total
                                  for k in dict.fromkeys(k for w in parts for k in w)} if parts else {}}
    report = {
        "rows": rows,
        "learners": per,
        "gmr_em_median_s": float(np.median([r["gmr_em_s"] for r in rows])),
        "failed_fits": [f"{r['shape']} rep {r['repeat']} {r['lyapunov']}: {r['error']}" for r in rows if not r["ok"]],
        "blas_threads": _blas_threads(),
    }
    # the first learner's numbers at the top level, as before (one learner: the whole report)
    report["seds_fit_median_s"] = per[learners[0]]["seds_fit_median_s"]
    report["median_ratio_seds_over_gmr"] = per[learners[0]]["median_ratio_seds_over_gmr"]
    if "identity" in per and "learned" in per:
        pairs = {(r["shape"], r["repeat"]): r["seds_fit_s"] for r in rows if r["lyapunov"] == "identity"}
        report["median_ratio_learned_over_identity"] = float(np.median(
            [r["seds_fit_s"] / pairs[(r["shape"], r["repeat"])] for r in rows if r["lyapunov"] == "learned"]))
    if cold and shapes:
        report["cold_start"] = {ly: cold_start(shapes[0], n_components, ly, cold_processes) for ly in learners}
    return report
