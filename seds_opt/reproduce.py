"""``seds-opt reproduce``: every part of the paper's evaluation into one folder.

With a runner of several workers the parts run at the same time (:func:`seds_opt.parallel.run_concurrently`:
their tasks share the workers, their code here takes turns), so one part's tail is filled with another's
tasks; serially they run one after the other. Each part writes its report, JSON and figures under
``out`` and commits them (:func:`seds_opt._io.checkpoint`) when it is done, so an interrupted run keeps
the parts it finished. The models of every part get a stability analysis: the shipped models of the
catching and Katana parts while those parts run (their tasks share the workers), the LASA models right
after the benchmark that made them; one summary of all of them comes last. Progress goes to stderr.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from ._io import checkpoint, current_stage, read_back, resolved, write_text
from ._json import dumps

__all__ = ["PARTS", "run"]

#: The parts, in the order they run serially (and of the summary)
PARTS = ("lasa", "catching", "timing", "katana")


#: Name of the list, in each part's folder, of the files the last run wrote there.
WRITTEN_LIST = ".seds_opt_files.json"


def _commit(*under) -> list[Path]:
    """Commit a finished part's files (:func:`~seds_opt._io.checkpoint`), then delete in each folder of
    ``under`` the files the previous run had written there (its :data:`WRITTEN_LIST`) and this one did
    not: a re-run into the same ``out`` leaves no stale figure of an older version or option beside the
    new ones. Files nobody listed (the user's own, or those of a version before the list) stay."""
    stage = current_stage()
    done = checkpoint(*under)
    if stage is None or stage.closed:  # written directly: which files are this run's is not known
        return done
    for root in (resolved(u) for u in under):
        if root.is_dir():
            # Every file this run committed there, not only those of this call: another part's commit
            # may have renamed some into place already, and pruning by this call's alone would list
            # them as not written and delete them.
            _prune(root, [f for f in stage.committed if root in f.parents])
    return done


def _prune(root: Path, written: list[Path]) -> None:
    listing = root / WRITTEN_LIST
    try:
        old = json.loads(listing.read_text(encoding="utf-8"))["files"]
        old = {f for f in old if isinstance(f, str)} if isinstance(old, list) else set()
    except (OSError, ValueError, KeyError, TypeError):
        old = set()
    new = sorted(f.relative_to(root).as_posix() for f in written if f != listing)
    for rel in sorted(old - set(new)):
        path = root / rel
        # Only regular files inside the folder, named by a relative path without "..".
        if Path(rel).is_absolute() or ".." in Path(rel).parts or path.is_symlink() or not path.is_file():
            continue
        path.unlink()
        for folder in path.parents:  # folders the deletions emptied, up to the part's own
            if folder == root or root not in folder.parents or any(folder.iterdir()):
                break
            os.rmdir(folder)
    write_text(listing, dumps({"files": new}) + "\n")
    checkpoint(listing)


def _say(message: str, progress: bool) -> None:
    if progress:
        print(message, file=sys.stderr, flush=True)


def run(parts=PARTS, out="results", *, shapes=None, n_components=6, command: str | None = None, runner=None,
        progress: bool = True) -> dict:
    """Run the chosen parts and the stability analysis of their models.

    Parameters
    ----------
    parts : iterable of {"lasa", "catching", "timing", "katana"}
    out : path-like
        Folder of the results (a sub-folder per part, and ``stability/``).
    shapes : sequence of str, optional
        LASA shapes of the ``lasa`` part (default: the 26 single-pattern shapes).
    n_components : int or "auto"
    command : str, optional
        The command line, named in the reports.
    runner : seds_opt.parallel.TaskRunner, optional
        Where every part's tasks and the stability analyses run (default: serially in this process, the
        parts one after the other); with workers the parts run at the same time. The results are the
        same for any runner.
    progress : bool
        Progress on stderr (bars or lines per ~10 %, and the parts' headers).

    Returns
    -------
    summary : dict
        JSON-ready: each part's headline numbers and the stability count.
    """
    from ._validation import check_choice
    from .parallel import run_concurrently

    out = Path(out)
    parts = set(parts)
    for part in parts:
        check_choice(part, "parts", set(PARTS))
    jobs = {"lasa": lambda: _lasa(out, shapes, n_components, command, runner, progress),
            "catching": lambda: _catching(out, runner, progress),
            "timing": lambda: _timing(out, runner, progress),
            "katana": lambda: _katana(out, runner, progress)}

    def analysed(name: str, models: dict) -> list[dict]:
        from .analysis.stability import analyze_models

        if not models:
            return []
        rows = analyze_models(models, out / "stability", progress=progress, runner=runner, summary=False,
                              label=f"stability reports, {name}")
        _commit(*(out / "stability" / model for model in models))
        return rows

    def part(name: str):
        shipped = _SHIPPED_MODELS.get(name)
        if shipped is None:  # the part makes its models: their analyses follow it
            def job():
                part_summary, models = jobs[name]()
                return part_summary, analysed(name, models)
        else:  # the part's models are the shipped ones: analysed while the part runs (first: their
            # analyses are longer tasks than most of the part's, and long tasks first balance the workers)
            def job():
                both = run_concurrently({"stability": lambda: analysed(name, shipped()), "part": jobs[name]},
                                        runner=runner)
                return both["part"][0], both["stability"]
        return job

    done = run_concurrently({name: part(name) for name in PARTS if name in parts}, runner=runner)
    summary = {}
    rows = []
    for part_summary, part_rows in done.values():  # in the order of PARTS, whichever finished first
        summary.update(part_summary)
        rows += part_rows
    if rows:
        from .analysis.stability import write_stability_summary

        write_stability_summary(rows, out / "stability")
        checkpoint(out / "stability" / "summary.md", out / "stability" / "summary.json")
        print(read_back(out / "stability" / "summary.md"), file=sys.stderr)
        summary["stability"] = {"models": len(rows), "stable": sum(s["stable"] for s in rows)}
    return summary


# Each part returns its summary entries and the models it made, which the stability analysis then
# certifies, and commits its own files when it is done (checkpoint), whatever the other parts are doing
# meanwhile. The parts that use the shipped models have them analysed while they run.


def _catching_models() -> dict:
    from .catching.grid import default_catching_model

    # every shipped catching model: the defaults and the earlier first-order 2-D one
    return {**{f"catching_{dims}d": default_catching_model(dims) for dims in (2, 3)},
            "catching_2d_first_order": default_catching_model(2, "first_order")}


def _katana_models() -> dict:
    from .model import load_model
    from .sim.experiments import default_model_path

    return {"katana_catching_3d": load_model(default_model_path()),
            "katana_catching_3d_second_order": load_model(default_model_path("second_order"))}


_SHIPPED_MODELS = {"catching": _catching_models, "katana": _katana_models}


def _lasa(out: Path, shapes, n_components, command, runner, progress) -> tuple[dict, dict]:
    from .analysis.lasa_bench import LasaBenchConfig, run_lasa_benchmark
    from .analysis.speed import bench_gmr_evaluation
    from .data.lasa import LASA_SINGLE_PATTERN_SHAPES
    from .model import load_model
    from .parallel import wait_until_idle

    cfg = LasaBenchConfig(shapes=tuple(shapes or LASA_SINGLE_PATTERN_SHAPES), objective="mse",
                          n_components=n_components)
    report = run_lasa_benchmark(cfg, out_dir=out / "lasa", progress=progress, command=command, runner=runner)
    wait_until_idle()  # a timing: not while other parts' tasks load the cores
    speed = bench_gmr_evaluation()
    write_text(out / "gmr_speed.json", dumps(speed, indent=1))
    print(read_back(out / "lasa" / "lasa_benchmark.md"), file=sys.stderr)
    # this run's models only (a reused folder may hold models of other shapes)
    models = {row["shape"]: load_model(out / "lasa" / "models" / f"{row['shape']}.json")
              for row in report["shapes"] if row["seds"]["ok"]}
    _commit(out / "lasa", out / "gmr_speed.json")  # an interrupt in a later part keeps this one
    return {"lasa_summary": report["summary"], "gmr_evaluation": speed}, models


def _catching(out: Path, runner, progress) -> tuple[dict, dict]:
    from .catching.report import write_catching_report

    _say("[reproduce] catching: scenario grid, figures 1-3, closed loop", progress)
    catching = write_catching_report(out / "catching", progress=progress, runner=runner)
    print(read_back(out / "catching" / "catching.md"), file=sys.stderr)
    grid = catching["grid"]
    summary = {"catching": {"n_scenarios": grid["n_scenarios"], "seds": grid["seds"], "baseline": grid["baseline"],
                            "streamlines": catching["streamlines"]}}
    _commit(out / "catching")
    return summary, {}


def _timing(out: Path, runner, progress) -> tuple[dict, dict]:
    from .analysis.timing_report import write_timing_report

    _say("[reproduce] timing controller: Fig. 4, gain analysis, prediction benchmark", progress)
    timing = write_timing_report(out / "timing", runner=runner, quiet=not progress).to_dict()
    _commit(out / "timing")
    return {"timing": {"fig4_catch_time": timing["fig4_catch_time"], "fig4_catch_point": timing["fig4_catch_point"],
                       "default_gains": timing["default_gains"]}}, {}


#: Seeds of the physical catch in ``reproduce``: those of the README's table (its 1/5-impulse target is per seed)
PHYSICAL_SEEDS = (0, 1, 2)


def _katana(out: Path, runner, progress) -> tuple[dict, dict]:
    from dataclasses import replace

    from .sim.experiments import (
        EXPERIMENTS,
        ExperimentConfig,
        by_experiment,
        default_model_path,
        physical_report_text,
        run_experiments,
        write_report,
    )
    from .sim.gripper import GripperConfig

    _say("[reproduce] pybullet Katana experiments (rendezvous, then the physical catch)", progress)
    n = len(EXPERIMENTS)
    physical_cfg = ExperimentConfig(gripper=GripperConfig())
    # the physical catch as `seds-opt katana --experiment all --physical --seeds 0 1 2` runs it (experiment-major)
    physical_tasks = [(name, replace(physical_cfg, seed=seed)) for name in EXPERIMENTS for seed in PHYSICAL_SEEDS]
    # the second-order model's experiments, as `seds-opt katana --experiment all --structure second_order`
    second = ExperimentConfig(model=str(default_model_path("second_order")))
    # one map of all three modes: more tasks fill the workers better than several maps
    summaries = run_experiments(list(EXPERIMENTS) * 2 + [name for name, _ in physical_tasks],
                                [ExperimentConfig()] * n + [second] * n + [cfg for _, cfg in physical_tasks],
                                out_dir=[out / "katana"] * n + [out / "katana_second_order"] * n
                                + [out / "katana_physical"] * len(physical_tasks),
                                runner=runner, quiet=not progress)
    results = dict(zip(EXPERIMENTS, summaries[:n], strict=True))
    second_results = dict(zip(EXPERIMENTS, summaries[n:2 * n], strict=True))
    physical = by_experiment([name for name, _ in physical_tasks], summaries[2 * n:])
    seeds = " ".join(map(str, PHYSICAL_SEEDS))
    write_report(results, out / "katana" / "katana.md")
    write_report(second_results, out / "katana_second_order" / "katana.md",
                 command="seds-opt katana --experiment all --structure second_order")
    write_text(out / "katana_second_order" / "katana.json", dumps(second_results, indent=1))
    write_text(out / "katana_physical" / "katana_physical.md",
               physical_report_text(physical, command=f"seds-opt katana --experiment all --physical --seeds {seeds}"),
               what="report")
    write_text(out / "katana_physical" / "katana.json", dumps(physical, indent=1))
    write_text(out / "katana" / "katana.json", dumps(results, indent=1))
    _commit(out / "katana", out / "katana_second_order", out / "katana_physical")
    summary = {"katana": results, "katana_second_order": second_results,
               "katana_physical": {name: [r["catch"] for r in rs] for name, rs in physical.items()}}
    return summary, {}
