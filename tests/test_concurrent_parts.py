"""Several sweeps at once (seds_opt.parallel.run_concurrently) and the output staging they share."""

from __future__ import annotations

import signal
import threading
import time

import pytest

from seds_opt._io import checkpoint, staged_outputs, write_text
from seds_opt.exceptions import OutputFileError
from seds_opt.parallel import TaskRunner, _Baton, run_concurrently, wait_until_idle

pytest.importorskip("distributed")


def slow_square(x):
    time.sleep(0.05)
    return x * x


def sleeper(seconds):
    time.sleep(seconds)
    return seconds


@pytest.fixture(scope="module")
def cluster():
    with TaskRunner(workers=2) as runner:
        runner.map(slow_square, range(4), quiet=True)  # both workers have imported this module
        yield runner


class Recorder:
    """Who runs code in this process, and when: the stretches of every job between its maps."""

    def __init__(self):
        self.lock = threading.Lock()
        self.inside = 0
        self.most_inside = 0
        self.threads = set()

    def stretch(self):
        with self.lock:
            self.inside += 1
            self.most_inside = max(self.most_inside, self.inside)
            self.threads.add(threading.get_ident())
        time.sleep(0.02)  # a chance for another thread to come in, were the baton not held
        with self.lock:
            self.inside -= 1


def _job(runner, recorder, offset):
    def job():
        out = []
        for round_ in range(3):
            recorder.stretch()
            out.append(runner.map(slow_square, [offset + round_ * 10 + i for i in range(6)], quiet=True))
        recorder.stretch()
        return out
    return job


def test_jobs_at_once_give_the_serial_results_and_their_code_here_takes_turns(cluster):
    recorder = Recorder()
    jobs = {name: _job(cluster, recorder, offset) for name, offset in (("a", 0), ("b", 100), ("c", 200))}
    concurrent = run_concurrently(jobs, runner=cluster)
    with TaskRunner(workers=1) as serial:
        expected = {name: _job(serial, Recorder(), offset)() for name, offset in (("a", 0), ("b", 100), ("c", 200))}
    assert concurrent == expected
    assert list(concurrent) == ["a", "b", "c"]
    assert recorder.most_inside == 1  # never two jobs' code here at once
    assert len(recorder.threads) == 3  # but they did run at the same time, each in its thread


def test_jobs_started_inside_a_job_join_its_turns_and_give_the_serial_results(cluster):
    recorder = Recorder()

    def parent(runner, rec, offset):
        def run():
            rec.stretch()
            inner = run_concurrently({"x": _job(runner, rec, offset), "y": _job(runner, rec, offset + 50)},
                                     runner=runner)
            rec.stretch()
            return inner
        return run

    jobs = {"a": parent(cluster, recorder, 0), "b": _job(cluster, recorder, 100)}
    concurrent = run_concurrently(jobs, runner=cluster)
    with TaskRunner(workers=1) as serial:
        rec = Recorder()
        expected = {"a": parent(serial, rec, 0)(), "b": _job(serial, rec, 100)()}
    assert concurrent == expected
    assert list(concurrent["a"]) == ["x", "y"]
    assert recorder.most_inside == 1  # the inner jobs take turns with the outer ones too
    assert len(recorder.threads) == 4  # a, b and a's two inner jobs, each in its thread


def test_the_jobs_first_turns_follow_their_order(cluster):
    order = []

    def job(name):
        def run():
            order.append(name)
            return cluster.map(slow_square, [1], quiet=True)
        return run

    names = ["e", "d", "c", "b", "a"]
    run_concurrently({name: job(name) for name in names}, runner=cluster)
    assert order == names


def test_the_baton_goes_to_the_threads_in_the_order_they_asked():
    baton = _Baton()
    assert baton.acquire()
    order, threads = [], []
    for i in range(5):
        def take(i=i):
            baton.acquire()
            order.append(i)
            baton.release()
        threads.append(threading.Thread(target=take))
        threads[-1].start()
        time.sleep(0.02)  # each has asked before the next starts
    assert not baton.acquire(timeout=0.05)  # held: a timed request gives up, and leaves the queue
    baton.release()
    for thread in threads:
        thread.join(5)
    assert order == [0, 1, 2, 3, 4]
    with pytest.raises(RuntimeError, match="not held"):
        baton.release()


def test_a_serial_runner_runs_the_jobs_in_order_in_this_thread():
    order = []
    here = threading.get_ident()

    def job(name):
        def run():
            order.append((name, threading.get_ident() == here))
            return name
        return run

    with TaskRunner(workers=1) as serial:
        assert run_concurrently({"x": job("x"), "y": job("y")}, runner=serial) == {"x": "x", "y": "y"}
    assert order == [("x", True), ("y", True)]
    assert run_concurrently({"z": job("z")}, runner=None) == {"z": "z"}


def test_a_failing_job_lets_the_others_finish_and_then_raises_with_the_rest_as_notes(cluster):
    finished = []

    def good():
        cluster.map(slow_square, range(6), quiet=True)
        finished.append("good")
        return 1

    def bad(message):
        def run():
            cluster.map(slow_square, range(2), quiet=True)
            raise ValueError(message)
        return run

    with pytest.raises(ValueError, match="first") as info:
        run_concurrently({"one": bad("first"), "two": good, "three": bad("second")}, runner=cluster)
    assert finished == ["good"]
    assert any("three: ValueError: second" in note for note in info.value.__notes__)


def test_a_benchmark_inside_a_job_waits_until_the_workers_are_idle(cluster):
    seen = {}

    def long_tasks():
        return cluster.map(sleeper, [1.0, 1.0, 1.0], quiet=True)

    def bench():
        # whichever job starts first, once this map is back the third long task is still running
        cluster.map(slow_square, [1, 2], quiet=True)
        started = time.monotonic()
        wait_until_idle()
        seen["waited"] = time.monotonic() - started
        with cluster._live_lock:
            seen["live"] = [f for f in cluster._live if not f.done()]

    run_concurrently({"long": long_tasks, "bench": bench}, runner=cluster)
    assert seen["live"] == []
    assert seen["waited"] > 0.3


def test_ctrl_c_cancels_the_jobs_tasks_and_refuses_their_later_writes(tmp_path):
    late = tmp_path / "late.txt"
    events = []

    def waits_long():
        runner.map(sleeper, [30.0, 30.0, 30.0], quiet=True)
        events.append("waits_long went on")

    def writes_after_a_while():
        time.sleep(1.5)  # holds the baton: still running when the interrupt comes
        try:
            write_text(late, "too late")
        except OutputFileError:
            events.append("write refused")

    def interrupt_soon():
        time.sleep(0.5)
        signal.raise_signal(signal.SIGINT)

    runner = TaskRunner(workers=2)
    started = time.monotonic()
    with runner:
        runner.start()
        threading.Thread(target=interrupt_soon, daemon=True).start()
        with pytest.raises(KeyboardInterrupt), staged_outputs():
            run_concurrently({"long": waits_long, "writer": writes_after_a_while}, runner=runner,
                             interrupt_grace=0.2)
        time.sleep(2.0)  # the writer's thread reaches its write after the stage is gone
    assert time.monotonic() - started < 25  # the 30 s tasks were cancelled
    assert not late.exists()
    assert "waits_long went on" not in events
    assert events == ["write refused"]


def test_checkpoint_commits_only_the_files_under_the_paths_it_names(tmp_path):
    with pytest.raises(RuntimeError), staged_outputs():
        write_text(tmp_path / "a" / "one.txt", "1")
        write_text(tmp_path / "b" / "two.txt", "2")
        write_text(tmp_path / "three.txt", "3")
        assert checkpoint(tmp_path / "a", tmp_path / "three.txt") == [tmp_path / "a" / "one.txt",
                                                                     tmp_path / "three.txt"]
        raise RuntimeError("the rest of the run fails")
    assert (tmp_path / "a" / "one.txt").read_text() == "1" and (tmp_path / "three.txt").read_text() == "3"
    assert not (tmp_path / "b" / "two.txt").exists()


def test_jobs_must_be_a_dict_of_callables(cluster):
    from seds_opt.exceptions import InvalidTypeError

    with pytest.raises(InvalidTypeError, match="jobs"):
        run_concurrently({"a": 1}, runner=cluster)
    with pytest.raises(InvalidTypeError, match="jobs"):
        run_concurrently([lambda: 1], runner=cluster)


def _fake_part(name, values, models=None):
    """A part of ``reproduce`` in miniature: tasks on the runner, a file, a checkpoint of its own folder."""

    def part(out, runner, *args):
        squares = runner.map(slow_square, values, quiet=True)
        write_text(out / name / "result.txt", repr(squares))
        checkpoint(out / name)
        return {name: squares}, dict(models or {})

    return part


def test_reproduce_runs_its_parts_at_once_and_merges_them_in_the_order_of_parts(cluster, tmp_path, monkeypatch):
    import seds_opt.analysis.stability as stability
    from seds_opt import reproduce

    monkeypatch.setattr(reproduce, "_lasa", lambda out, shapes, k, command, runner, progress:
                        _fake_part("lasa", [1, 2, 3], models={"lasa_model": None})(out, runner))
    for name, values in (("catching", [4, 5]), ("timing", [6]), ("katana", [7, 8, 9, 10])):
        monkeypatch.setattr(reproduce, f"_{name}", _fake_part(name, values))
    # the parts on shipped models have them analysed while they run; the others after them
    monkeypatch.setattr(reproduce, "_SHIPPED_MODELS", {"catching": lambda: {"c2": None, "c3": None},
                                                       "katana": lambda: {"k3": None}})
    analysed = []

    def fake_analyses(models, out_dir, *, progress, runner, summary, label):
        assert not summary  # one summary of all the parts' rows, written at the end
        runner.map(slow_square, range(len(models)), quiet=True)
        analysed.append(label)
        for name in models:
            write_text(out_dir / name / "report.md", name)
        return [{"name": name, "stable": True, "error": "fake analysis"} for name in models]

    monkeypatch.setattr(stability, "analyze_models", fake_analyses)
    threads = set()
    import seds_opt.parallel as parallel  # reproduce looks it up there when it runs

    original = parallel.run_concurrently

    def spying(jobs, *, runner):
        wrapped = {name: (lambda fn=fn: (threads.add(threading.get_ident()), fn())[1]) for name, fn in jobs.items()}
        return original(wrapped, runner=runner)

    monkeypatch.setattr(parallel, "run_concurrently", spying)
    with staged_outputs():
        summary = reproduce.run(out=tmp_path, runner=cluster, progress=False)
    assert list(summary) == ["lasa", "catching", "timing", "katana", "stability"]
    assert summary["katana"] == [49, 64, 81, 100]
    assert summary["stability"] == {"models": 4, "stable": 4}
    assert sorted(analysed) == ["stability reports, catching", "stability reports, katana", "stability reports, lasa"]
    rows = [line.split(" | ")[0] for line in (tmp_path / "stability" / "summary.md").read_text().splitlines()
            if line.startswith("| ") and "analysis failed" in line]
    assert rows == ["| lasa_model", "| c2", "| c3", "| k3"]  # in the order of PARTS
    assert (tmp_path / "stability" / "k3" / "report.md").read_text() == "k3"
    # the four parts, and in catching and katana the part and its analyses: each job in its thread
    assert len(threads) == 8
    assert (tmp_path / "timing" / "result.txt").read_text() == "[36]"
