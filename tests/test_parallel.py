"""The execution layer (seds_opt.parallel) and the progress output (seds_opt.progress).

One local Dask cluster of 2 worker processes serves the module (started by the ``cluster`` fixture and
closed after the last test); the tests that stop a cluster on purpose start their own.
"""

from __future__ import annotations

import io
import os
import socket
import subprocess
import sys
import time

import pytest

from seds_opt.exceptions import InvalidTypeError, InvalidValueError, SchedulerUnreachableError, TaskError
from seds_opt.parallel import TaskFailure, TaskRunner, default_workers, map_tasks
from seds_opt.progress import Progress, track

pytest.importorskip("distributed")


# ---------------------------------------------------------------- tasks (top level: the workers import them)
def square_or_fail(x):
    if x == 3:
        raise ValueError(f"item {x} is refused")
    return x * x


def slower_first(x):
    # item 0 finishes last: completion order is not input order
    time.sleep(1.0 if x == 0 else 0.01)
    return x


def started_at(x):
    start = time.time()
    time.sleep(0.3)
    return x, start


def threads_and_pid(_):
    from threadpoolctl import threadpool_info

    return (os.getpid(), os.environ.get("OPENBLAS_NUM_THREADS"), os.environ.get("OMP_NUM_THREADS"),
            sorted({pool["num_threads"] for pool in threadpool_info()}))


def trim_threshold(_):
    return os.environ.get("MALLOC_TRIM_THRESHOLD_")


def profiler_enabled(_):
    import dask

    return dask.config.get("distributed.worker.profile.enabled")


def housekeeping(_):
    import dask

    from seds_opt.parallel import LOCAL_HOUSEKEEPING

    return tuple(dask.config.get(key) for key in LOCAL_HOUSEKEEPING)


@pytest.fixture(scope="module")
def cluster():
    with TaskRunner(workers=2) as runner:
        # both workers import this module once, so that no test times the import
        assert len({pid for pid, *_ in runner.map(threads_and_pid, range(8), quiet=True)}) == 2
        yield runner


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------- same results, any layout
def _without_times(report: dict) -> dict:
    """The report without wall-clock values (the only thing that may differ between layouts)."""
    times = {"fit_time", "solve_time", "wall_time", "fit_time_median", "fit_time_mean"}

    def strip(o):
        if isinstance(o, dict):
            return {k: strip(v) for k, v in o.items() if k not in times}
        if isinstance(o, list):
            return [strip(v) for v in o]
        return o

    return strip(report)


def test_lasa_benchmark_serial_and_on_two_workers_agree_bit_for_bit(cluster, tmp_path):
    from seds_opt.analysis.lasa_bench import LasaBenchConfig, run_lasa_benchmark

    # the order of the shapes is kept: Angle is listed second although it fits faster than Line
    cfg = LasaBenchConfig(shapes=("Line", "Angle"), n_components=2, peer=False, figures=False)
    serial = run_lasa_benchmark(cfg, out_dir=tmp_path / "serial", progress=False, command="test")
    parallel = run_lasa_benchmark(cfg, out_dir=tmp_path / "parallel", progress=False, command="test", runner=cluster)
    assert [r["shape"] for r in parallel["shapes"]] == ["Line", "Angle"]
    assert all(r["seds"]["ok"] for r in parallel["shapes"])
    assert _without_times(parallel) == _without_times(serial)  # exact: floats compared with ==
    for name in ("Line", "Angle"):  # the model files too, byte for byte
        assert ((tmp_path / "parallel" / "models" / f"{name}.json").read_bytes()
                == (tmp_path / "serial" / "models" / f"{name}.json").read_bytes())


def test_a_catching_grid_serial_and_on_two_workers_agree_bit_for_bit(cluster):
    from seds_opt._json import dumps
    from seds_opt.catching.grid import catch_time_curve, default_catching_model, run_scenario_grid
    from seds_opt.catching.simulation import CatcherConfig

    model = default_catching_model(2)
    cfg = CatcherConfig(noise_position=0.002, noise_velocity=0.01, latency=0.02, t_max=8.0)
    grid = {"speeds": (0.0, 0.3), "n_directions": 5, "laws": ("constant",)}  # 10 scenarios
    serial = run_scenario_grid(model, cfg, **grid)
    parallel = run_scenario_grid(model, cfg, runner=cluster, **grid)
    assert serial.n_scenarios == 10 and dumps(parallel.to_dict()) == dumps(serial.to_dict())
    curve = {"speeds": (0.1, 0.3), "directions_deg": (0, 90, 180)}
    assert dumps(catch_time_curve(model, cfg, runner=cluster, **curve).to_dict()) == \
        dumps(catch_time_curve(model, cfg, **curve).to_dict())


def test_a_small_timing_study_serial_and_on_two_workers_agree_bit_for_bit(cluster):
    from seds_opt._json import dumps
    from seds_opt.analysis.timing_report import TimingStudyConfig, run_timing_study

    cfg = TimingStudyConfig(targets=(3.0,), seeds=(0,), speeds=(0.2,), braking_seeds=(0,), hard_targets=False,
                            gain_pairs=(("default", 1.0, 0.0),))
    serial = run_timing_study(config=cfg, bench=False)
    parallel = run_timing_study(config=cfg, bench=False, runner=cluster)
    assert dumps(parallel.to_dict()) == dumps(serial.to_dict())


def test_the_timing_figures_drawn_on_workers_are_the_bytes_drawn_here(cluster, tmp_path):
    from seds_opt.analysis.timing_report import TimingStudyConfig, run_timing_study, write_timing_figures

    cfg = TimingStudyConfig(targets=(3.0,), seeds=(0,), speeds=(0.2,), braking_seeds=(0,), hard_targets=False,
                            gain_pairs=(("default", 1.0, 0.0),))
    study = run_timing_study(config=cfg, bench=False)
    here = write_timing_figures(study, tmp_path / "here")
    there = write_timing_figures(study, tmp_path / "workers", runner=cluster)
    assert [p.name for p in here] == [p.name for p in there] and len(here) == 5
    assert all(a.read_bytes() == b.read_bytes() for a, b in zip(here, there, strict=True))


def test_the_k_selection_of_a_fit_runs_its_trial_fits_on_the_current_runner(cluster):
    import numpy as np

    from seds_opt.data.lasa import lasa_demonstrations
    from seds_opt.parallel import current_runner, use_runner
    from seds_opt.seds import SEDS

    demos = lasa_demonstrations("Line", [0, 1, 2], subsample=4)
    fits = {}
    for layout, runner in (("serial", None), ("cluster", cluster)):
        with use_runner(runner):
            assert current_runner() is runner
            for selection in ("validation", "bic"):
                est = SEDS("auto", max_components=3, selection=selection, random_state=0)
                fits[layout, selection] = est.fit(demos.X, demos.X_dot, groups=demos.groups)
    assert current_runner() is None
    for selection in ("validation", "bic"):
        a, b = fits["serial", selection], fits["cluster", selection]
        assert a.n_components_ == b.n_components_
        assert a.result_.extra["selection_scores"] == b.result_.extra["selection_scores"]
        assert np.array_equal(a.predict(demos.X), b.predict(demos.X))
    with pytest.raises(TypeError, match="runner"):
        with use_runner("tcp://x"):
            pass


def test_results_come_back_in_input_order(cluster):
    finished = []
    out = cluster.map(slower_first, range(6), quiet=True, on_result=lambda i, r: finished.append(i))
    assert out == list(range(6))
    assert sorted(finished) == list(range(6)) and finished.index(0) > 0  # completion order differs


def test_with_a_cost_the_costliest_tasks_start_first_and_results_keep_input_order(cluster):
    out = cluster.map(started_at, range(6), quiet=True, cost=float)
    assert [x for x, _ in out] == list(range(6))
    by_start = [x for x, _ in sorted(out, key=lambda r: r[1])]
    assert set(by_start[:2]) == {5, 4} and set(by_start[-2:]) == {1, 0}


def test_with_a_cost_a_serial_map_runs_in_input_order():
    finished = []
    out = TaskRunner(workers=1).map(started_at, [0, 2, 1], quiet=True, cost=float,
                                    on_result=lambda i, r: finished.append(i))
    assert [x for x, _ in out] == [0, 2, 1] and finished == [0, 1, 2]


@pytest.mark.parametrize("cost, error, match", [
    (lambda x: float("nan"), InvalidValueError, "finite number.*item 0"),
    (lambda x: "long", InvalidValueError, "finite number"),
    (lambda x: True, InvalidValueError, "finite number"),
    ("long first", InvalidTypeError, "cost must be callable"),
])
def test_a_bad_cost_is_refused_before_any_task_runs(cost, error, match):
    with pytest.raises(error, match=match):
        TaskRunner(workers=1).map(square_or_fail, [0, 1], quiet=True, cost=cost)


def test_local_workers_keep_glibcs_adaptive_trim_threshold_and_run_no_profiler(cluster):
    # distributed's default MALLOC_TRIM_THRESHOLD_=65536 doubled the CPU time of a SEDS fit in a worker
    if "MALLOC_TRIM_THRESHOLD_" in os.environ and os.environ["MALLOC_TRIM_THRESHOLD_"] != "65536":
        pytest.skip("the user set a trim threshold of their own")
    assert set(cluster.map(trim_threshold, range(4), quiet=True)) == {None}
    assert os.environ.get("MALLOC_TRIM_THRESHOLD_") is None  # and this process's environment is not poisoned
    assert set(cluster.map(profiler_enabled, range(4), quiet=True)) == {False}  # no stack sampling either


def test_local_workers_wake_for_housekeeping_at_the_longer_intervals(cluster):
    from seds_opt.parallel import LOCAL_HOUSEKEEPING

    assert set(cluster.map(housekeeping, range(4), quiet=True)) == {tuple(LOCAL_HOUSEKEEPING.values())}


def sleep_then_pid(seconds):
    time.sleep(seconds)
    return os.getpid()


def test_a_busy_worker_holds_no_second_task_while_another_worker_is_free(cluster):
    # the first task keeps one worker busy for 2 s; the five short ones must all go to the other worker
    # (with distributed's saturation 1.1 the busy worker would hold one of them until the long task ends)
    pids = cluster.map(sleep_then_pid, [2.0] + [0.1] * 5, quiet=True)
    assert pids[0] not in pids[1:] and len(set(pids[1:])) == 1


def test_a_housekeeping_interval_the_user_configured_is_kept():
    import dask

    from seds_opt.parallel import LOCAL_HOUSEKEEPING, _housekeeping_overrides

    assert _housekeeping_overrides() == LOCAL_HOUSEKEEPING
    with dask.config.set({"distributed.admin.tick.interval": "50ms"}):
        overrides = _housekeeping_overrides()
    assert "distributed.admin.tick.interval" not in overrides
    assert set(overrides) == set(LOCAL_HOUSEKEEPING) - {"distributed.admin.tick.interval"}


def test_every_task_runs_with_one_blas_thread(cluster):
    out = cluster.map(threads_and_pid, range(4), quiet=True)
    assert len({pid for pid, *_ in out}) == 2 and os.getpid() not in {pid for pid, *_ in out}
    for _, openblas, omp, threads in out:
        assert openblas == "1" and omp == "1" and threads in ([], [1])
    # serially too: the same pinning, in this process
    (pid, _, _, threads), = map_tasks(threads_and_pid, [0], workers=1, quiet=True)
    assert pid == os.getpid() and threads in ([], [1])


# ---------------------------------------------------------------- failures
@pytest.mark.parametrize("layout", ["serial", "cluster"])
def test_a_raising_task_is_reported_with_its_item_and_the_others_finish(layout, cluster, capsys):
    runner = TaskRunner(workers=1) if layout == "serial" else cluster
    with pytest.raises(TaskError, match=r"1 of 6 tasks failed .*3: ValueError: item 3 is refused") as info:
        runner.map(square_or_fail, range(6), label="squares")
    (failure,) = info.value.failures
    assert (failure.index, failure.item, failure.error_type) == (3, 3, "ValueError")
    assert "square_or_fail" in failure.traceback  # the worker's own traceback
    assert info.value.results[:3] == [0, 1, 4] and info.value.results[4:] == [16, 25]
    assert "squares: task failed: 3: ValueError: item 3 is refused" in capsys.readouterr().err
    # or, where a failure is a result: in its place, and the map returns
    out = runner.map(square_or_fail, range(6), quiet=True, on_error="return")
    assert isinstance(out[3], TaskFailure) and out[:3] + out[4:] == [0, 1, 4, 16, 25]


def test_a_failed_analysis_is_a_row_with_its_error(tmp_path):
    from seds_opt.analysis.stability import analyze_models

    rows = analyze_models({"not a model": "model.json"}, tmp_path, progress=False)
    assert rows == [{"name": "not a model", "stable": False,
                     "error": "InvalidTypeError: model must be a DSModel, got str"}]
    assert "**analysis failed**: InvalidTypeError" in (tmp_path / "summary.md").read_text()


def test_ctrl_c_closes_the_cluster_and_its_worker_processes():
    psutil = pytest.importorskip("psutil")

    def interrupt(index, result):
        raise KeyboardInterrupt

    before = {p.pid for p in psutil.Process().children(recursive=True)}
    runner = TaskRunner(workers=2)
    with pytest.raises(KeyboardInterrupt), runner:
        runner.map(slower_first, range(4), quiet=True, on_result=interrupt)
    assert runner._client is None and runner._cluster is None
    left = _new_children(psutil, before)
    assert not left, left


def _is_resource_tracker(process) -> bool:
    # multiprocessing's one resource tracker of this process: started with the first spawned child, it
    # lives as long as this process (a test run alone sees it appear)
    try:
        return any("resource_tracker" in part for part in process.cmdline())
    except Exception:  # gone meanwhile
        return False


def _new_children(psutil, before) -> list:
    """This process's children not in ``before`` still running after up to 10 s (but the resource tracker)."""
    deadline = time.time() + 10
    while time.time() < deadline:
        left = [p for p in psutil.Process().children(recursive=True) if p.pid not in before and p.is_running()
                and p.status() != psutil.STATUS_ZOMBIE and not _is_resource_tracker(p)]
        if not left:
            break
        time.sleep(0.2)
    return left


# ---------------------------------------------------------------- the scheduler option
def test_an_unreachable_scheduler_fails_fast_with_one_typed_error():
    address = f"tcp://127.0.0.1:{_free_port()}"
    t0 = time.perf_counter()
    with pytest.raises(SchedulerUnreachableError, match=rf"scheduler '{address}': no Dask scheduler answered within"
                                                        r" 1 s .*dask scheduler"):
        with TaskRunner(scheduler=address, connect_timeout=1.0):
            pass
    assert time.perf_counter() - t0 < 5


def test_the_cli_says_one_line_for_an_unreachable_or_malformed_scheduler(tmp_path):
    address = f"tcp://127.0.0.1:{_free_port()}"
    cmd = [sys.executable, "-m", "seds_opt.cli", "bench", "lasa", "--shapes", "Line", "--no-figures", "--no-peer",
           "--out", str(tmp_path / "out")]
    t0 = time.perf_counter()
    done = subprocess.run([*cmd, "--scheduler", address, "--connect-timeout", "1"], capture_output=True, text=True,
                          timeout=60)
    assert time.perf_counter() - t0 < 15  # the interpreter's exit included: no Client left waiting to close
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [done.stderr.strip()]  # one line
    assert done.stderr.startswith(f"seds-opt: error: SchedulerUnreachableError: scheduler '{address}'")
    assert not (tmp_path / "out").exists()
    bad = subprocess.run([*cmd, "--scheduler", "no-port-here"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "is not a Dask address" in bad.stderr and len(bad.stderr.splitlines()) == 1


def test_contradicting_or_invalid_options_are_refused():
    from seds_opt.cli import main

    with pytest.raises(InvalidValueError, match="workers .* and scheduler .* contradict"):
        TaskRunner(workers=2, scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(InvalidValueError, match="workers must be >= 1, got 0"):
        TaskRunner(workers=0)
    assert main(["bench", "lasa", "--workers", "0"]) == 2
    assert main(["bench", "lasa", "--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"]) == 2
    assert TaskRunner().workers == default_workers() >= 1


# ---------------------------------------------------------------- progress
def test_progress_is_silent_when_quiet(capsys):
    map_tasks(square_or_fail, [0, 1, 2], workers=1, label="squares", quiet=True)
    bar = Progress(5, "quiet bar", quiet=True)
    bar.update(5)
    bar.write("a result line")
    bar.close()
    list(track(range(3), "loop", quiet=True))
    assert capsys.readouterr() == ("", "")


def test_progress_without_a_tty_is_one_line_per_tenth_saying_what_it_counts():
    stream = io.StringIO()  # not a TTY, like a pipe or CI
    with Progress(40, "LASA benchmark, learned", unit="fits", stream=stream) as bar:
        for _ in range(40):
            bar.update()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 10
    assert lines[0].startswith("LASA benchmark, learned 4/40 fits (10 %), ") and "ETA" in lines[0]
    assert lines[-1].startswith("LASA benchmark, learned 40/40 fits (100 %), ") and "ETA" not in lines[-1]
    assert "\r" not in stream.getvalue()


def test_progress_of_a_map_goes_to_stderr_in_lines(capsys):
    assert map_tasks(square_or_fail, [0, 1, 2, 4], workers=1, label="squares", unit="numbers") == [0, 1, 4, 16]
    out, err = capsys.readouterr()
    assert out == ""
    assert [ln.split(",")[0] for ln in err.splitlines()] == [
        "squares 1/4 numbers (25 %)", "squares 2/4 numbers (50 %)", "squares 3/4 numbers (75 %)",
        "squares 4/4 numbers (100 %)"]


def test_progress_on_a_tty_is_a_tqdm_bar_with_an_eta():
    stream = io.StringIO()
    with Progress(3, "3-D grid, learned", unit="scenarios", stream=stream, tty=True) as bar:
        bar.update()
        bar.write("one result")
        bar.update(2)
    text = stream.getvalue()
    assert "3-D grid, learned" in text and "3/3" in text and "\r" in text and "one result\n" in text


def test_track_counts_a_serial_loop():
    stream = io.StringIO()
    assert list(track(range(20), "loop", unit="steps", stream=stream)) == list(range(20))
    assert stream.getvalue().splitlines()[-1].startswith("loop 20/20 steps (100 %)")


# ---------------------------------------------------------------- the core import stays light
def test_import_seds_opt_loads_neither_dask_nor_tqdm():
    code = ("import sys, seds_opt, seds_opt.parallel, seds_opt.progress; "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'dask', 'distributed', 'tqdm', 'tornado'}))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert done.stdout.strip() == "[]"


def test_serial_map_does_not_import_dask():
    code = ("import sys; from seds_opt.parallel import map_tasks; from operator import neg; "
            "assert map_tasks(neg, [1, 2], workers=1, quiet=True) == [-1, -2]; "
            "print('distributed' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert done.stdout.strip() == "False"


def test_a_separately_started_scheduler_and_worker_run_the_tasks(monkeypatch):
    """``dask scheduler`` and ``dask worker`` started as their own processes, as on other machines."""
    import math
    import shutil

    import seds_opt
    from seds_opt.exceptions import UnavailableError

    dask_cli = shutil.which("dask")
    if dask_cli is None:
        pytest.skip("the dask command is not installed")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    processes = [subprocess.Popen([dask_cli, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                   "--no-dashboard"], **quiet)]

    def worker(threads: int) -> None:
        processes.append(subprocess.Popen([dask_cli, "worker", address, "--nworkers", "1", "--nthreads",
                                           str(threads), "--no-dashboard"], **quiet))

    try:
        worker(1)
        with TaskRunner(scheduler=address, connect_timeout=30) as runner:
            assert "1 worker" in runner.describe()
            out = runner.map(math.sqrt, [4.0, -1.0, 9.0], quiet=True, on_error="return")
        assert out[0] == 2.0 and out[2] == 3.0
        assert isinstance(out[1], TaskFailure) and (out[1].item, out[1].error_type) == (-1.0, "ValueError")
        # workers with another seds_opt would compute other numbers: refused before any task
        with monkeypatch.context() as patch:
            patch.setattr(seds_opt, "__version__", "0.0.0-other")
            with pytest.raises(UnavailableError, match=r"run another seds_opt .* than this process \(0.0.0-other\)"):
                TaskRunner(scheduler=address, connect_timeout=30).start()
        # a worker that runs two tasks at once in threads of one process (dask worker's default: one per core)
        worker(2)
        deadline = time.time() + 30
        while True:
            runner = TaskRunner(scheduler=address, connect_timeout=30)
            try:
                runner.start()
            except UnavailableError as exc:
                assert "run several threads" in str(exc) and "--nthreads 1" in str(exc)
                break
            runner.close()  # the threaded worker has not registered yet
            assert time.time() < deadline, "the threaded worker never registered"
            time.sleep(0.3)
    finally:
        for process in reversed(processes):
            process.terminate()
        for process in processes:
            try:
                process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


@pytest.mark.parametrize("columns", [100, 0])
def test_progress_on_a_real_terminal(columns):
    """A child on a pseudo-terminal: a tqdm bar, or lines if the terminal reports no size (as `script`'s)."""
    import fcntl
    import pty
    import struct
    import termios

    code = ("from seds_opt.progress import Progress\n"
            "with Progress(2, 'pty bar', unit='x') as b:\n"
            "    b.update(); b.write('a result'); b.update()\n")
    pid, fd = pty.fork()
    if pid == 0:  # the child: its terminal's size set before Python starts, so nothing races it
        fcntl.ioctl(0, termios.TIOCSWINSZ, struct.pack("HHHH", 24 if columns else 0, columns, 0, 0))
        os.execv(sys.executable, [sys.executable, "-c", code])
    out = b""
    while True:
        try:
            chunk = os.read(fd, 4096)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    os.waitpid(pid, 0)
    text = out.decode()
    assert "a result" in text
    if columns:
        assert "\rpty bar: 100%|" in text and "2/2" in text
    else:
        assert "pty bar 2/2 x (100 %)" in text and "|" not in text
