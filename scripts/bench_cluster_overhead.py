"""What a local Dask cluster costs in CPU by itself: idle, and per short task, with distributed's housekeeping
intervals against :data:`seds_opt.parallel.LOCAL_HOUSEKEEPING`.

Two layouts of ``TaskRunner(workers=N)``, alternating for ``--rounds`` rounds:

* ``distributed``: the event-loop watchdog, system monitor and memory monitor at distributed's defaults;
* ``seds_opt``: at :data:`~seds_opt.parallel.LOCAL_HOUSEKEEPING` (what ``TaskRunner`` uses).

For each: the CPU seconds per wall second of this process (the scheduler, the nannies and the client: a
local cluster runs them all here) and of each worker process while the cluster idles for ``--idle``
seconds, then the CPU seconds of each of them for ``--tasks`` tasks that only sleep ``--sleep`` seconds
(no work of their own: all their CPU is the cluster's). The numbers are each process's own CPU time, so
they hold on a busy machine too; the ratios compare layouts measured one after the other.

Usage::

    python scripts/bench_cluster_overhead.py [--workers 2] [--rounds 2] [--idle 10] [--tasks 400] [--sleep 0.05]
                                             [--json FILE]

Prints JSON (stdout, or ``--json``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time


def nap(seconds: float) -> None:
    time.sleep(seconds)


def _own_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _cpu_of(pids: list[int]) -> list[float]:
    import psutil

    out = []
    for pid in pids:
        t = psutil.Process(pid).cpu_times()
        out.append(t.user + t.system)
    return out


def measure(layout: str, workers: int, idle: float, tasks: int, sleep: float) -> dict:
    import seds_opt.parallel as parallel

    saved = parallel.LOCAL_HOUSEKEEPING
    if layout == "distributed":
        parallel.LOCAL_HOUSEKEEPING = {}
    try:
        with parallel.TaskRunner(workers=workers) as runner:
            runner.map(nap, [0.01] * (4 * workers), quiet=True)  # every worker up and warm
            worker_pids = list(runner._client.run(os.getpid).values())

            def snapshot():
                return _own_cpu(), _cpu_of(worker_pids), time.perf_counter()

            a = snapshot()
            time.sleep(idle)
            b = snapshot()
            runner.map(nap, [sleep] * tasks, quiet=True)
            c = snapshot()
    finally:
        parallel.LOCAL_HOUSEKEEPING = saved

    def per(x, y, divide):
        if isinstance(x, list):
            return [round((v - u) / divide, 5) for u, v in zip(x, y, strict=True)]
        return round((y - x) / divide, 5)

    wall_idle = b[2] - a[2]
    return {
        "layout": layout,
        "idle_cpu_per_s": {"scheduler": per(a[0], b[0], wall_idle), "workers": per(a[1], b[1], wall_idle)},
        "tasks_cpu_s": {"scheduler": per(b[0], c[0], 1.0), "workers": per(b[1], c[1], 1.0)},
        "tasks_wall_s": round(c[2] - b[2], 3),
    }


def _total(row: dict, what: str) -> float:
    d = row[what]
    return d["scheduler"] + sum(d["workers"])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--idle", type=float, default=10.0, help="seconds of idling measured")
    parser.add_argument("--tasks", type=int, default=400)
    parser.add_argument("--sleep", type=float, default=0.05, help="seconds each task sleeps")
    parser.add_argument("--json", default="-")
    args = parser.parse_args(argv)
    for name in ("workers", "rounds", "tasks"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    if args.idle <= 0 or args.sleep < 0:
        parser.error("--idle must be positive and --sleep non-negative")
    rows = []
    for r in range(args.rounds):
        for layout in ("distributed", "seds_opt"):
            print(f"[cluster overhead] round {r + 1}/{args.rounds}: {layout}", file=sys.stderr, flush=True)
            rows.append(measure(layout, args.workers, args.idle, args.tasks, args.sleep))
    summary = {}
    for layout in ("distributed", "seds_opt"):
        mine = [row for row in rows if row["layout"] == layout]
        summary[layout] = {"idle_cpu_per_s_total": statistics.median(_total(row, "idle_cpu_per_s") for row in mine),
                           "tasks_cpu_ms_per_task_total":
                               1e3 * statistics.median(_total(row, "tasks_cpu_s") for row in mine) / args.tasks}
    summary["ratio_idle"] = summary["seds_opt"]["idle_cpu_per_s_total"] / summary["distributed"]["idle_cpu_per_s_total"]
    summary["ratio_per_task"] = (summary["seds_opt"]["tasks_cpu_ms_per_task_total"]
                                 / summary["distributed"]["tasks_cpu_ms_per_task_total"])
    text = json.dumps({"workers": args.workers, "tasks": args.tasks, "sleep_s": args.sleep, "idle_s": args.idle,
                       "summary": summary, "rows": rows}, indent=1)
    if args.json == "-":
        print(text)
    else:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
