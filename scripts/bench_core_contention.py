"""What limits the speed-up of N workers: the same work alone, in N plain processes at once, and on N Dask workers.

Each job does ``--repeats`` units of one kind of work (``--task``: SEDS fits of one LASA shape, seeds
0, 1, ...; catching-grid scenarios; pybullet Katana experiments) and reports the wall-clock and CPU
seconds of every unit, measured inside the job. Three layouts run one after the other in this command:

1. ``alone``: one job in this process, nothing else running;
2. ``processes``: N jobs in N plain processes started at once (``multiprocessing``, no Dask);
3. ``dask``: N jobs on a ``TaskRunner(workers=N)`` (a local Dask cluster of N processes).

If the CPU seconds of a unit grow from (1) to (2), the machine itself slows each core down when the others
are busy (shared caches, memory bandwidth, hyperthreads or a hypervisor's vCPUs), and no software layout
can scale better than ``N x cpu_alone / cpu_processes``; what (3) adds on top of (2) is Dask's own cost.

Usage::

    python scripts/bench_core_contention.py [--task fit|catch|katana] [--shape Sine] [--repeats 5] [--workers 2]
                                            [--json FILE]

Prints JSON (to stdout, or ``--json``); progress lines go to stderr. Run it on an otherwise idle machine
and give the CPU model (``lscpu``) and the load with the numbers.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import sys
import time


def _workload(kind: str, shape: str):
    """``run(rep)``: one unit of the chosen work, already warmed up in this process."""
    if kind == "fit":
        from seds_opt.data.lasa import lasa_demonstrations
        from seds_opt.seds import SEDS

        demos = lasa_demonstrations(shape, [0, 1, 2, 3], subsample=2)

        def run(rep):
            SEDS(6, random_state=rep).fit(demos.X, demos.X_dot, starts=demos.starts, groups=demos.groups)
    elif kind == "catch":  # one scenario of the catching grid (the shipped 2-D model, the report's config)
        from seds_opt.catching.grid import default_catching_model, scenario_grid, simulate_scenario
        from seds_opt.catching.report import REPORT_CONFIG

        model, scenarios = default_catching_model(2), scenario_grid()

        def run(rep):
            simulate_scenario((model, scenarios[rep % len(scenarios)], REPORT_CONFIG))
    else:  # one pybullet Katana experiment (experiment 2, rendezvous mode)
        from seds_opt.sim.experiments import ExperimentConfig, experiment_task

        def run(rep):
            experiment_task(("2", ExperimentConfig(), False))
    run(0)  # the warm-up builds this process's NLP or model caches (its cost is the cold start)
    return run


def fit_job(task) -> dict:
    """``(kind, shape, repeats)`` -> the wall and CPU seconds of each unit of work, measured here."""
    from threadpoolctl import threadpool_limits

    kind, shape, repeats = task
    run = _workload(kind, shape)
    wall, cpu = [], []
    with threadpool_limits(1):
        for rep in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            run(rep)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    return {"pid": os.getpid(), "wall_s": wall, "cpu_s": cpu}


def _summary(jobs: list[dict], elapsed: float) -> dict:
    cpu = [c for j in jobs for c in j["cpu_s"]]
    wall = [w for j in jobs for w in j["wall_s"]]
    return {"jobs": len(jobs), "units": len(cpu), "median_cpu_s": statistics.median(cpu),
            "median_wall_s": statistics.median(wall), "elapsed_s": elapsed, "units_per_s": len(cpu) / elapsed}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=("fit", "catch", "katana"), default="fit",
                        help="the work: a SEDS fit (default), a catching-grid scenario, a pybullet Katana experiment")
    parser.add_argument("--shape", default="Sine", help="LASA shape of --task fit (default Sine)")
    parser.add_argument("--repeats", type=int, default=5, help="timed fits per job (default 5)")
    parser.add_argument("--workers", type=int, default=2, help="N (default 2)")
    parser.add_argument("--json", help="write the JSON here instead of stdout")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.workers < 1:
        parser.error("--repeats and --workers must be >= 1")
    task = (args.task, args.shape, args.repeats)
    out = {"task": args.task, "shape": args.shape if args.task == "fit" else None, "repeats": args.repeats,
           "workers": args.workers, "cpus": os.cpu_count(), "load_at_start": os.getloadavg()}

    print("[contention] alone", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    out["alone"] = _summary([fit_job(task)], time.perf_counter() - t0)

    print(f"[contention] {args.workers} plain processes", file=sys.stderr, flush=True)
    with mp.get_context("spawn").Pool(args.workers) as pool:
        pool.map(_noop, range(args.workers))  # the interpreters are up before the clock starts
        t0 = time.perf_counter()
        jobs = pool.map(fit_job, [task] * args.workers)
        out["processes"] = _summary(jobs, time.perf_counter() - t0)

    print(f"[contention] {args.workers} Dask workers", file=sys.stderr, flush=True)
    from seds_opt.parallel import TaskRunner

    with TaskRunner(workers=args.workers) as runner:
        runner.map(_noop, list(range(args.workers)), quiet=True)
        t0 = time.perf_counter()
        jobs = runner.map(fit_job, [task] * args.workers, quiet=True)
        out["dask"] = _summary(jobs, time.perf_counter() - t0)

    alone = out["alone"]["median_cpu_s"]
    out["cpu_slowdown_processes"] = out["processes"]["median_cpu_s"] / alone
    out["cpu_slowdown_dask"] = out["dask"]["median_cpu_s"] / alone
    # the best N jobs at once can do, given how much each unit slows down with the others running
    out["speedup_bound"] = args.workers / out["cpu_slowdown_processes"]
    out["speedup_processes"] = out["processes"]["units_per_s"] / out["alone"]["units_per_s"]
    out["speedup_dask"] = out["dask"]["units_per_s"] / out["alone"]["units_per_s"]
    out["load_at_end"] = os.getloadavg()
    text = json.dumps(out, indent=1)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
    else:
        print(text)
    return 0


def _noop(x):
    return x


if __name__ == "__main__":
    sys.exit(main())
