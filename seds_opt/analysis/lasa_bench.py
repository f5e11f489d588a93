"""LASA benchmark under the LPV-DS protocol, with the unconstrained ``gmr`` peer in the same run.

Protocol (Figueroa & Billard, CoRL 2018, ``ds-opt`` evaluation scripts): the 26 single-pattern
shapes; train on demos 1-4 and test on demos 5-7 (0-based 0-3 and 4-6), every 2nd sample
(500 points per demo), the dataset's own velocities. Metrics (``seds_opt.analysis.metrics``):
velocity RMSE (LPV-DS definition), direction error e_dot, classic DTW distance between each
demo and the reproduction from its 20th sample (Euler, dt = 0.01 s, stop when the speed falls
below 0.1 mm/s or after 3000 steps). Convergence: an adaptive (Dormand-Prince) rollout from every demo's
first point must come within 1 mm of the target within ``converge_t_max`` (300 s); the time it
takes is reported. Figures show fixed-step RK4 rollouts (dt = 0.01 s, up to 60 s).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._format import MISSING, format_number
from .._io import checkpoint, write_bytes, write_text
from .._json import dumps
from ..data.lasa import LASA_SINGLE_PATTERN_SHAPES, lasa_demonstrations
from ..rollout import converge_adaptive, rollout
from .metrics import direction_error, direction_error_floor, dtw_distance, velocity_rmse

__all__ = ["LasaBenchConfig", "ShapeRun", "run_lasa_benchmark", "run_shape", "evaluate_model", "fit_gmr_peer",
           "markdown_table"]

TRAIN_DEMOS = (0, 1, 2, 3)
TEST_DEMOS = (4, 5, 6)


@dataclass(frozen=True)
class LasaBenchConfig:
    """Settings of one benchmark run."""

    shapes: tuple = LASA_SINGLE_PATTERN_SHAPES
    objective: str = "mse"
    n_components: int | str = 6
    max_components: int = 10
    selection: str = "validation"
    selection_score: str = "rmse"
    init: str = "auto"
    lyapunov: str = "identity"
    max_condition: float = 100.0
    gating: str | None = None
    reg_covar: float | None = None
    random_state: int = 0
    repeats: int = 1
    figures: bool = True
    peer: bool = True
    dtw_dt: float = 0.01
    dtw_max_steps: int = 3000
    dtw_speed_tol: float = 0.1
    converge_tol: float = 1.0
    converge_t_max: float = 300.0
    converge_dt: float = 0.01
    converge_max_steps: int = 6000


def fit_gmr_peer(X, X_dot, n_components: int, random_state: int = 0):
    """Plain EM GMM from the ``gmr`` package (its defaults: random init, up to 100 iterations), as a DSModel.

    The peer's own parameters become a :class:`~seds_opt.model.DSModel` (attractor at the origin, as
    the LASA data are shifted there; the peer is not constrained to it), so prediction runs through
    the package's one GMR kernel (``seds-opt bench gmr`` checks it agrees with ``gmr.GMM.predict`` to
    ~1e-12, which costs ~1 ms per call and would dominate the rollouts' wall time).
    """
    from gmr import GMM as PeerGMM

    from ..gmm import GMM
    from ..model import DSModel

    peer = PeerGMM(n_components=n_components, random_state=random_state)
    peer.from_samples(np.hstack([X, X_dot]))
    priors = np.asarray(peer.priors, dtype=float)
    return DSModel(GMM(priors / priors.sum(), peer.means, peer.covariances), np.zeros(np.asarray(X).shape[1]),
                   {"fitted_by": "gmr.GMM.from_samples (unconstrained EM)"})


def _reproductions(f, demos, cfg: LasaBenchConfig):
    """DTW reproductions from each demo's 20th sample and convergence rollouts from its start."""
    dtws, finals, times_to = [], [], []
    starts20 = np.array([X[19] for X, _ in demos])
    rep = rollout(f, starts20, dt=cfg.dtw_dt, max_steps=cfg.dtw_max_steps, pos_tol=None,
                  vel_tol=cfg.dtw_speed_tol, method="euler")
    for i, (X, _) in enumerate(demos):
        traj = rep.trajectory(i)
        if not np.all(np.isfinite(traj)):
            dtws.append(float("inf"))
        else:
            dtws.append(dtw_distance(X, traj))
    starts0 = np.array([X[0] for X, _ in demos])
    conv = rollout(f, starts0, dt=cfg.converge_dt, max_steps=cfg.converge_max_steps, pos_tol=cfg.converge_tol,
                   method="rk4")
    with np.errstate(all="ignore"):
        converged, finals, times_to = converge_adaptive(f, starts0, tol=cfg.converge_tol, t_max=cfg.converge_t_max)
    return dtws, converged, finals, times_to, conv


def evaluate_model(f, train, test, cfg: LasaBenchConfig) -> dict:
    """Metrics of one model (anything with ``predict``) on the train and test demonstrations."""
    out = {}
    reps = {}
    for split, demos in (("train", train), ("test", test)):
        X = np.vstack([d[0] for d in demos])
        V = np.vstack([d[1] for d in demos])
        with np.errstate(all="ignore"):
            P = f.predict(X)
        dtws, converged, finals, times_to, conv = _reproductions(f.predict, demos, cfg)
        out[split] = {
            "rmse": velocity_rmse(P, V) if np.all(np.isfinite(P)) else float("inf"),
            "edot": direction_error(P, V) if np.all(np.isfinite(P)) else float("inf"),
            "dtwd": float(np.mean(dtws)),
            "final_distance_max": float(np.max(finals)),
            "converged": int(np.sum(converged)),
            "n_starts": len(demos),
            "time_to_converge_max": float(np.max(times_to)),
        }
        reps[split] = conv
    return out, reps


def _demos_of(dem):
    return [dem.demo(i) for i in range(dem.n_demos)]


def _shape_data(name: str):
    """The benchmark's train and test demonstrations of one shape (as datasets and as lists of demos)."""
    train_d = lasa_demonstrations(name, list(TRAIN_DEMOS), subsample=2)
    test_d = lasa_demonstrations(name, list(TEST_DEMOS), subsample=2)
    return train_d, test_d, _demos_of(train_d), _demos_of(test_d)


@dataclass(frozen=True)
class ShapeRun:
    """One task of the benchmark: one shape, one repetition; what crosses to a worker process.

    Only names and the configuration are sent: each worker loads the data itself and builds its own
    NLPs (CasADi functions do not cross processes, and a worker's NLP cache serves all its fits).
    """

    shape: str
    repetition: int
    config: LasaBenchConfig
    figure: bool = False

    def __str__(self) -> str:
        return f"{self.shape} (seed {self.config.random_state + self.repetition})"


def run_shape(task: ShapeRun) -> dict:
    """Fit SEDS (and the peer) on one shape with one seed and evaluate them: the benchmark's task.

    Returns
    -------
    result : dict
        ``seds`` and ``peer`` (None without the peer): the run's JSON-ready results; ``model``: the
        fitted :class:`~seds_opt.model.DSModel` (None if the fit failed); ``floor``: the e_dot floors
        of the data (and of the model's learned V); ``figure``: PNG bytes if ``task.figure`` and the
        fit succeeded.
    """
    from ..seds import SEDS

    cfg, name = task.config, task.shape
    train_d, test_d, train, test = _shape_data(name)
    seed = cfg.random_state + task.repetition
    t0 = time.perf_counter()
    est = SEDS(cfg.n_components, max_components=cfg.max_components, selection=cfg.selection,
               selection_score=cfg.selection_score, objective=cfg.objective, init=cfg.init,
               lyapunov=cfg.lyapunov, max_condition=cfg.max_condition, gating=cfg.gating,
               reg_covar=cfg.reg_covar, random_state=seed)
    model, reps = None, None
    try:
        est.fit(train_d.X, train_d.X_dot, starts=train_d.starts, groups=train_d.groups)
        fit_time = time.perf_counter() - t0
        metrics, reps = evaluate_model(est, train, test, cfg)
        seds_run = {"ok": True, "seed": seed, "K": est.n_components_, "fit_time": fit_time,
                    "solve_time": est.result_.solve_time, "n_iter": est.result_.n_iter,
                    "status": est.result_.status, "certificate": est.certificate_.to_dict(), **metrics}
        model = est.model_
    except Exception as exc:  # a failed fit is a result of the benchmark, not a crash
        seds_run = {"ok": False, "seed": seed, "error": f"{type(exc).__name__}: {exc}",
                    "fit_time": time.perf_counter() - t0}
    peer_run = None
    if cfg.peer:
        K = seds_run.get("K", cfg.n_components if isinstance(cfg.n_components, int) else 6)
        t0 = time.perf_counter()
        peer = fit_gmr_peer(train_d.X, train_d.X_dot, K, seed)
        peer_time = time.perf_counter() - t0
        pm, _ = evaluate_model(peer, train, test, cfg)
        peer_run = {"ok": True, "seed": seed, "K": K, "fit_time": peer_time, **pm}
    # the e_dot no SEDS model can go below on this data (V = ||xi - xi*||^2 must decrease)
    floor = {split: direction_error_floor(d.X, d.X_dot) for split, d in (("train", train_d), ("test", test_d))}
    if model is not None and not model.lyapunov_is_identity:
        # the floor for this model's learned V, next to the one for P = I
        floor.update({f"{split}_learned_p": direction_error_floor(d.X, d.X_dot, P=model.lyapunov)
                      for split, d in (("train", train_d), ("test", test_d))})
    figure = _figure_png(name, model, train, test, reps, cfg) if task.figure and model is not None else None
    return {"seds": seds_run, "peer": peer_run, "model": model, "floor": floor, "figure": figure}


def _progress_line(done: int, total: int, name: str, row: dict, peer: bool) -> str:
    s = row["seds"]
    msg = (f"[{done}/{total}] {name}: " + (
        f"SEDS K={s['K']} fit {s['fit_time']:.2f} s ({s['n_iter']:.0f} it) test RMSE {s['test']['rmse']:.2f} "
        f"edot {s['test']['edot']:.3f} conv {s['train']['converged'] + s['test']['converged']}/"
        f"{s['train']['n_starts'] + s['test']['n_starts']}"
        if s["ok"] else f"SEDS FAILED {s['error']}"))
    if peer:
        g = row["gmr"]
        msg += (f" | gmr fit {g['fit_time']:.2f} s test RMSE {g['test']['rmse']:.2f} "
                f"conv {g['train']['converged'] + g['test']['converged']}/"
                f"{g['train']['n_starts'] + g['test']['n_starts']}")
    return msg


def run_lasa_benchmark(cfg: LasaBenchConfig, out_dir=None, progress=True, *, command: str | None = None,
                       runner=None) -> dict:
    """Fit SEDS (and the ``gmr`` peer) on every shape and evaluate both.

    One task per shape and repetition (:func:`run_shape`), run by ``runner``; the report is the same,
    number for number, whichever runner runs it (only the times differ), and its rows keep the order
    of ``cfg.shapes``.

    Parameters
    ----------
    cfg : LasaBenchConfig
    out_dir : path-like, optional
        Where the markdown table, models (``models/<shape>.json``) and figures (``figures/<shape>.png``)
        go. Each shape's files are committed as soon as all its repetitions are done, so an
        interrupted benchmark keeps the shapes it finished.
    progress : bool
        Progress on stderr (a bar on a terminal, a line per ~10 % otherwise) and one line per shape.
    command : str, optional
        The command line named in the markdown.
    runner : seds_opt.parallel.TaskRunner, optional
        Where the tasks run (default: serially in this process).

    Returns
    -------
    report : dict
        JSON-ready: per-shape results and the summary. A task that failed outside the fit (a worker
        that died, say) is a failed run with its error, like a failed fit.
    """
    from ..parallel import TaskFailure, TaskRunner
    from ..progress import Progress

    out_dir = Path(out_dir) if out_dir is not None else None
    t_all = time.perf_counter()
    tasks = [ShapeRun(name, rep, cfg, figure=rep == 0 and cfg.figures and out_dir is not None)
             for name in cfg.shapes for rep in range(cfg.repeats)]
    done: dict[str, list] = {name: [None] * cfg.repeats for name in cfg.shapes}
    rows: dict[str, dict] = {}
    own = runner is None
    runner = TaskRunner(workers=1) if own else runner
    if len(tasks) > 1:
        runner.start()  # before the bar, so that the cluster's start-up does not skew its ETA
    bar = Progress(len(tasks), f"LASA benchmark, {cfg.lyapunov}", unit="fits" if cfg.repeats == 1 else "runs",
                   quiet=not progress)

    def finished(index: int, result) -> None:
        task = tasks[index]
        if isinstance(result, TaskFailure):
            error = f"{result.error_type}: {result.message}"
            result = {"seds": {"ok": False, "seed": task.config.random_state + task.repetition, "error": error,
                               "fit_time": float("nan")},
                      "peer": None, "model": None, "floor": None, "figure": None}
        runs = done[task.shape]
        runs[task.repetition] = result
        if any(r is None for r in runs):
            return
        rows[task.shape] = row = _shape_row(task.shape, runs, cfg, out_dir)
        if progress:
            bar.write(_progress_line(len(rows), len(cfg.shapes), task.shape, row, cfg.peer))

    try:
        runner.map(run_shape, tasks, progress=bar, on_result=finished, on_error="return", describe=str)
    finally:
        bar.close()
        if own:
            runner.close()
    report = {
        "protocol": "LPV-DS: train demos 1-4, test 5-7, every 2nd sample; RMSE = mean_i sqrt(mean_d err^2)",
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()},
        "shapes": [rows[name] for name in cfg.shapes],
        "summary": summarize([rows[name] for name in cfg.shapes]),
        "wall_time": time.perf_counter() - t_all,
        # the command named in the markdown as the one that made it
        "command": command or (f"seds-opt bench lasa --out {out_dir}" if out_dir is not None else None),
    }
    if out_dir is not None:
        write_text(out_dir / "lasa_benchmark.md", markdown_table(report))
        write_text(out_dir / "lasa_benchmark.json", dumps(report, indent=1))
    return report


def _shape_row(name: str, results: list[dict], cfg: LasaBenchConfig, out_dir: Path | None) -> dict:
    """One shape's row from its repetitions; writes the first good repetition's model and figure."""
    first = next((r for r in results if r["model"] is not None), None)
    floors = [r["floor"] for r in results if r["floor"] is not None]
    if floors:
        floor = dict(floors[0])
    else:  # every task of the shape failed before it got that far; the data's floor is still known
        train_d, test_d, _, _ = _shape_data(name)
        floor = {split: direction_error_floor(d.X, d.X_dot) for split, d in (("train", train_d), ("test", test_d))}
    if first is not None:
        # the learned-V floor of the first repetition whose fit succeeded (the data's floor is the same in all)
        floor.update(first["floor"])
    row = {"shape": name, "edot_floor": floor, "seds": _average_runs([r["seds"] for r in results])}
    if cfg.peer:
        row["gmr"] = _average_runs([r["peer"] for r in results if r["peer"] is not None]
                                   or [{"ok": False, "error": row["seds"].get("error", "no peer run"),
                                        "fit_time": float("nan")}])
    if out_dir is not None and first is not None:
        model = first["model"]
        # the first repetition's model, for `seds-opt analyze` and scripts/analyze_lasa_models.py
        model.metadata.update({"lasa_shape": name, "units": "mm, mm/s", "seed": cfg.random_state})
        model.save(out_dir / "models" / f"{name}.json")
        if cfg.figures:
            png = first["figure"]
            if png is None:  # the first repetition failed, a later one did not: draw that one here
                _, _, train, test = _shape_data(name)
                png = _figure_png(name, model, train, test, None, cfg)
            if png is not None:
                write_bytes(out_dir / "figures" / f"{name}.png", png, what="figure")
        # an interrupted benchmark keeps the shapes it finished (the CLI lists them); only this shape's files:
        # inside `reproduce` the other parts' staged files are theirs to commit
        checkpoint(out_dir / "models" / f"{name}.json", out_dir / "figures" / f"{name}.png")
    return row


def comparison_table(reports: dict, *, command: str | None = None) -> str:
    """Markdown: the summaries of several benchmark reports of one run side by side, with the peer and the
    published stable-DS results.

    Parameters
    ----------
    reports : dict of str to dict
        Reports of :func:`run_lasa_benchmark` keyed by a label (the Lyapunov choice); the peer is taken
        from the first that has it.
    """
    peer = next((r["summary"]["gmr"] for r in reports.values() if "gmr" in r["summary"]), {})
    labels = list(reports)
    lines = ["# LASA benchmark: the learners of one run side by side", ""]
    if command:
        lines += [f"Generated by `{command}`.", ""]
    lines += ["| | " + " | ".join(f"SEDS, {lab}" for lab in labels) + " | gmr (peer) | SEDS published | "
              "PC-GMM LPV-DS O2 published |", "|---|" + "---|" * (len(labels) + 3)]
    published = {"test_rmse_mean": ("6.34", "5.19"), "test_edot_mean": ("0.099", "0.062"),
                 "test_dtwd_mean": ("3954", "1749"), "train_rmse_mean": ("3.58", MISSING),
                 "train_edot_mean": ("0.066", MISSING)}

    def fmt(d, key, p):
        return format_number(d.get(key), f".{p}f")

    for key, p in (("train_rmse_mean", 2), ("test_rmse_mean", 2), ("test_rmse_median", 2), ("train_edot_mean", 3),
                   ("test_edot_mean", 3), ("test_dtwd_mean", 0), ("fit_time_median", 2)):
        cells = [fmt(reports[lab]["summary"].get("seds", {}), key, p) for lab in labels]
        pub = published.get(key, (MISSING, MISSING))
        lines.append(f"| {key} | " + " | ".join(cells) + f" | {fmt(peer, key, p)} | {pub[0]} | {pub[1]} |")
    for key, label in (("converged_within_1mm", "converged within 1 mm"), ("certificates_passed", "certificates")):
        cells = [f"{reports[lab]['summary'].get('seds', {}).get(key, '-')}/"
                 f"{reports[lab]['summary'].get('seds', {}).get('starts' if 'conv' in key else 'runs', '-')}"
                 for lab in labels]
        lines.append(f"| {label} | " + " | ".join(cells) + " | | | |")
    return "\n".join(lines) + "\n"


def _average_runs(runs: list[dict]) -> dict:
    """One row from the repetitions of a shape: means of the metrics, sums of the counts.

    A shape counts as failed if any repetition failed (its errors are listed).
    """
    good = [r for r in runs if r["ok"]]
    failed = [r for r in runs if not r["ok"]]
    if not good:
        return {"ok": False, "error": "; ".join(r["error"] for r in failed), "runs": runs,
                "fit_time": float(np.mean([r["fit_time"] for r in runs]))}
    out = {"ok": not failed, "n_runs": len(runs), "n_failed_runs": len(failed), "runs": runs,
           "K": good[0]["K"] if len({r["K"] for r in good}) == 1 else float(np.mean([r["K"] for r in good]))}
    if failed:
        out["error"] = "; ".join(r["error"] for r in failed)
    for key in ("fit_time", "solve_time", "n_iter"):
        if key in good[0]:
            out[key] = float(np.mean([r[key] for r in good]))
    for split in ("train", "test"):
        out[split] = {m: float(np.mean([r[split][m] for r in good]))
                      for m in ("rmse", "edot", "dtwd", "final_distance_max", "time_to_converge_max")}
        out[split]["final_distance_max"] = float(np.max([r[split]["final_distance_max"] for r in good]))
        out[split]["time_to_converge_max"] = float(np.max([r[split]["time_to_converge_max"] for r in good]))
        out[split]["converged"] = int(sum(r[split]["converged"] for r in good))
        out[split]["n_starts"] = int(sum(r[split]["n_starts"] for r in good))
    if "certificate" in good[0]:
        certs = [r["certificate"] for r in good]
        out["certificate"] = {"passed": all(c["passed"] for c in certs),
                              "max_sym_eigenvalue": float(max(c["max_sym_eigenvalue"] for c in certs)),
                              "n_passed": int(sum(c["passed"] for c in certs))}
    return out




def _finite_mean(values):
    v = np.asarray(values, dtype=float)
    return float(np.mean(v)) if v.size else float("nan")


def summarize(rows) -> dict:
    """Means and medians over shapes, and the convergence counts, for SEDS and the peer."""
    out = {}
    if rows and all("edot_floor" in r for r in rows):
        out["edot_floor"] = {f"{split}_mean": float(np.mean([r["edot_floor"][split] for r in rows]))
                             for split in ("train", "test")}
        if all("test_learned_p" in r["edot_floor"] for r in rows):
            out["edot_floor"].update({f"{split}_learned_p_mean": float(np.mean(
                [r["edot_floor"][f"{split}_learned_p"] for r in rows])) for split in ("train", "test")})
    for method in ("seds", "gmr"):
        sel = [r[method] for r in rows if method in r and r[method].get("ok", True)]
        n_failed = sum(1 for r in rows if method in r and not r[method].get("ok", True))
        if not sel:
            if n_failed:  # every shape failed: say so instead of leaving the method out
                out[method] = {"n_shapes": 0, "n_failed_fits": n_failed}
            continue
        s = {"n_shapes": len(sel), "n_failed_fits": n_failed}
        for split in ("train", "test"):
            for m in ("rmse", "edot", "dtwd"):
                vals = [x[split][m] for x in sel]
                s[f"{split}_{m}_mean"] = _finite_mean(vals)
                s[f"{split}_{m}_median"] = float(np.median(vals))
        s["starts"] = int(sum(x[sp]["n_starts"] for x in sel for sp in ("train", "test")))
        s["converged_within_1mm"] = int(sum(x[sp]["converged"] for x in sel for sp in ("train", "test")))
        s["fit_time_median"] = float(np.median([x["fit_time"] for x in sel]))
        s["fit_time_mean"] = float(np.mean([x["fit_time"] for x in sel]))
        s["runs"] = int(sum(x.get("n_runs", 1) for x in sel))
        if method == "seds":
            s["certificates_passed"] = int(sum(x["certificate"].get("n_passed", int(x["certificate"]["passed"]))
                                               for x in sel))
            s["worst_max_sym_eigenvalue"] = float(max(x["certificate"]["max_sym_eigenvalue"] for x in sel))
            s["K_mean"] = float(np.mean([x["K"] for x in sel]))
        out[method] = s
    return out


def _conv(entry: dict) -> str:
    n = entry["train"]["converged"] + entry["test"]["converged"]
    return f"{n}/{entry['train']['n_starts'] + entry['test']['n_starts']}"


def _gating_name(config: dict) -> str:
    """The gating a report's SEDS fits used (its default when the config left it None)."""
    from ..seds.estimator import DEFAULT_GATING

    return config.get("gating") or DEFAULT_GATING[config.get("lyapunov", "identity")]


def _reg_covar(config: dict) -> float:
    """EM's covariance regularisation a report's SEDS fits used (its default when the config left it None;
    reports from before the option existed used 1e-6)."""
    from ..seds.estimator import DEFAULT_REG_COVAR

    if "reg_covar" not in config:
        return 1e-6
    return config["reg_covar"] if config["reg_covar"] is not None else DEFAULT_REG_COVAR[_gating_name(config)]


def markdown_table(report: dict) -> str:
    """The benchmark as a markdown document (per-shape table and summary)."""
    lines = ["# LASA benchmark (LPV-DS protocol)", "",
             *([f"Generated by `{report['command']}`.", ""] if report.get("command") else []),
             f"Objective `{report['config']['objective']}`, K = `{report['config']['n_components']}`"
             + (f" (K ≤ {report['config'].get('max_components', 10)}, {report['config'].get('selection', 'validation')}"
               f" on `{report['config'].get('selection_score', 'rmse')}`)" if report['config']['n_components'] == "auto"
                else "") + ", "
             f"Lyapunov function `{report['config'].get('lyapunov', 'identity')}`, "
             f"gating `{_gating_name(report['config'])}` (EM regularisation {_reg_covar(report['config']):g}), "
             f"EM start `{report['config'].get('init', 'auto')}`, "
             f"{report['config']['repeats']} repetition(s) per shape (seeds {report['config']['random_state']}.."
             f"{report['config']['random_state'] + report['config']['repeats'] - 1}; per-shape values are means). "
             "RMSE in mm/s (LPV-DS definition), e_dot dimensionless, DTWD unnormalised (classic DTW). "
             "`conv` = reproductions from the 7 demo starts (per repetition) ending within 1 mm of the target. "
             "`ė floor te` = the smallest test ė any model with a decreasing V = ‖ξ − ξ*‖² (every SEDS model) "
             "can reach on that data (`direction_error_floor`); with a learned P, `P = I / learned P`.", "",
             "| shape | K | SEDS fit [s] | SEDS RMSE tr/te | SEDS ė tr/te | ė floor te | SEDS DTWD te | SEDS conv |"
             " max eig (model V) | gmr fit [s] | gmr RMSE te | gmr ė te | gmr conv |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in report["shapes"]:
        s, g = r["seds"], r.get("gmr")
        fl = format_number(r["edot_floor"]["test"] if "edot_floor" in r else None)
        if "test_learned_p" in r.get("edot_floor", {}):
            fl += f" / {r['edot_floor']['test_learned_p']:.3f}"
        if s["ok"]:
            left = (f"| {r['shape']} | {s['K']:g} | {s['fit_time']:.2f} |"
                    f" {s['train']['rmse']:.2f} / {s['test']['rmse']:.2f}"
                    f" | {s['train']['edot']:.3f} / {s['test']['edot']:.3f} | {fl} | {s['test']['dtwd']:.0f} |"
                    f" {_conv(s)} |"
                    f" {s['certificate']['max_sym_eigenvalue']:.3g} |")
        else:
            left = f"| {r['shape']} | - | {s['fit_time']:.2f} | FAILED: {s['error'][:60]} | | {fl} | | | |"
        if g:
            right = (f" {g['fit_time']:.2f} | {g['test']['rmse']:.2f} | {g['test']['edot']:.3f} |"
                     f" {_conv(g)} |")
        else:
            right = " | | | |"
        lines.append(left + right)
    lines += ["", "## Summary", "",
              "| | SEDS (ours) | gmr (peer) | SEDS published (ds-opt) | PC-GMM LPV-DS O2 published (ds-opt) |",
              "|---|---|---|---|---|"]
    S, G = report["summary"].get("seds", {}), report["summary"].get("gmr", {})

    def fmt(d, key, p=2):
        return format_number(d.get(key), f".{p}f")

    pub = {"test_rmse_mean": "6.34", "test_edot_mean": "0.099", "test_dtwd_mean": "3954", "train_rmse_mean": "3.58",
           "train_edot_mean": "0.066"}
    # the strongest stable-DS result on this protocol: a learned quadratic Lyapunov function (P-QLF)
    lpv = {"test_rmse_mean": "5.19", "test_edot_mean": "0.062", "test_dtwd_mean": "1749"}
    for key, p in (("train_rmse_mean", 2), ("test_rmse_mean", 2), ("test_rmse_median", 2), ("train_edot_mean", 3),
                   ("test_edot_mean", 3), ("test_dtwd_mean", 0), ("fit_time_median", 2), ("fit_time_mean", 2)):
        lines.append(f"| {key} | {fmt(S, key, p)} | {fmt(G, key, p)} | {pub.get(key, '-')} | {lpv.get(key, '-')} |")
    lines.append(f"| converged within 1 mm | {S.get('converged_within_1mm', '-')}/{S.get('starts', '-')} |"
                 f" {G.get('converged_within_1mm', '-')}/{G.get('starts', '-')} | | |")
    lines.append(f"| certificates passed | {S.get('certificates_passed', '-')}/{S.get('runs', '-')} fits | n/a | | |")
    lines.append(f"| failed fits | {S.get('n_failed_fits', '-')} | {G.get('n_failed_fits', '-')} | | |")
    F = report["summary"].get("edot_floor")
    if F:
        lines.append(f"| test ė floor of any SEDS model (mean) | {F['test_mean']:.3f} | | | |")
        if "test_learned_p_mean" in F:
            lines.append(f"| test ė floor with the learned P (mean) | {F['test_learned_p_mean']:.3f} | | | |")
    lines += ["", f"Wall time {report['wall_time']:.0f} s.", ""]
    return "\n".join(lines)


def _convergence_rollouts(model, demos, cfg: LasaBenchConfig):
    starts0 = np.array([X[0] for X, _ in demos])
    return rollout(model.predict, starts0, dt=cfg.converge_dt, max_steps=cfg.converge_max_steps,
                   pos_tol=cfg.converge_tol, method="rk4")


def _figure_png(name, model, train, test, reps, cfg: LasaBenchConfig | None = None) -> bytes | None:
    """The shape's figure (demonstrations, model, reproductions) as PNG bytes.

    ``reps``: the convergence rollouts of :func:`evaluate_model` (recomputed from the model if None).
    """
    from ..plotting import figure_bytes, plot_lasa_result

    if reps is None:
        cfg = cfg or LasaBenchConfig()
        reps = {"train": _convergence_rollouts(model, train, cfg), "test": _convergence_rollouts(model, test, cfg)}
    trajs = [reps["train"].trajectory(i) for i in range(len(train))]
    trajs += [reps["test"].trajectory(i) for i in range(len(test))]
    art = plot_lasa_result([d[0] for d in train], [d[0] for d in test], trajs, model, model.gmm,
                           f"{name}: SEDS K={model.n_components}")
    ax = art["train"][0].axes if art.get("train") else None
    return None if ax is None else figure_bytes(ax.figure)
