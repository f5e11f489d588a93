"""One execution layer for every sweep: serial in this process, a local Dask cluster, or a remote one.

:func:`map_tasks` (or :class:`TaskRunner`, to reuse one cluster for several maps) applies a picklable
top-level function to every item and returns the results **in input order**, whatever order the tasks
finish in.

- ``workers=1`` (and no scheduler): serially, in this process; Dask is not imported. Tests and
  debugging use it (a breakpoint in the task works).
- ``workers=N > 1``: an in-process ``dask.distributed.LocalCluster`` of ``N`` worker *processes* with one
  thread each (CasADi and pybullet are not thread-safe), started on the first map with more than one
  item and closed with the runner.
- ``scheduler="tcp://host:8786"``: a ``Client`` of an existing Dask cluster (``dask scheduler`` and
  ``dask worker tcp://host:8786 --nworkers N --nthreads 1`` on any machines with this version of seds_opt
  installed; workers with more than one thread, or another seds_opt, are refused). An address that does
  not answer, or a scheduler without workers, raises :class:`~seds_opt.exceptions.SchedulerUnreachableError`
  after ``connect_timeout`` seconds instead of waiting forever.

Every task runs with one BLAS/OpenMP thread (``threadpoolctl`` inside the task, and ``OMP_NUM_THREADS``,
``OPENBLAS_NUM_THREADS``, ``MKL_NUM_THREADS`` = 1 in the environment of local worker processes), in the
serial mode too: N workers do not oversubscribe the cores, and a task computes the same bits wherever
it runs (a BLAS reduction split over threads may round differently).

A task that raises does not stop the others. When all have finished, the default (``on_error="raise"``)
raises one :class:`~seds_opt.exceptions.TaskError` that carries every failure (item, error type,
message, remote traceback) *and* the results of the tasks that succeeded, so a long sweep never loses
its finished work and never hands back a failure disguised as a result. ``on_error="return"`` puts a
:class:`TaskFailure` in the failed task's place instead, for sweeps in which a failure is itself a result.

Ctrl-C (or SIGTERM) cancels the pending tasks and closes the client and the cluster before the
interrupt propagates; a second signal during that clean-up does not cut it short.

Examples
--------
>>> from operator import neg
>>> map_tasks(neg, [1, 2, 3], workers=1, quiet=True)
[-1, -2, -3]
"""

from __future__ import annotations

import collections
import contextlib
import contextvars
import functools
import math
import numbers
import os
import signal
import threading
import traceback as _traceback
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from ._validation import check_choice, check_int, check_positive
from .exceptions import InvalidTypeError, InvalidValueError, SchedulerUnreachableError, TaskError
from .progress import Progress

__all__ = ["TaskFailure", "TaskRunner", "map_tasks", "default_workers", "use_runner", "current_runner",
           "run_concurrently", "wait_until_idle", "DEFAULT_CONNECT_TIMEOUT", "THREAD_ENV"]

#: Seconds to wait for a ``scheduler`` address to answer, and for its cluster to have a worker
DEFAULT_CONNECT_TIMEOUT = 10.0

#: Environment of local worker processes: one BLAS / OpenMP thread each
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

# Whether the user set glibc's trim threshold before this module was imported (then it is theirs to keep).
_USER_MALLOC_TRIM = "MALLOC_TRIM_THRESHOLD_" in os.environ

ON_ERROR = ("raise", "return")


_CURRENT_RUNNER: contextvars.ContextVar = contextvars.ContextVar("seds_opt_runner", default=None)


@contextlib.contextmanager
def use_runner(runner) -> Iterator:
    """Make ``runner`` the one that library code without a ``runner`` argument uses inside the block.

    For sweeps nested inside an estimator, whose ``fit`` keeps scikit-learn's signature: the K selection
    of ``SEDS(n_components="auto")`` maps its trial fits on :func:`current_runner`. (As joblib's
    ``parallel_backend`` does for scikit-learn.) The setting does not travel into the tasks, so a task
    that selects K does it serially in its worker.

    Parameters
    ----------
    runner : TaskRunner or None
        ``None`` inside the block means serially here.

    Examples
    --------
    >>> with use_runner(TaskRunner(workers=1)) as runner:
    ...     current_runner() is runner
    True
    """
    if runner is not None and not isinstance(runner, TaskRunner):
        raise InvalidTypeError(f"runner must be a TaskRunner or None, got {type(runner).__name__}")
    token = _CURRENT_RUNNER.set(runner)
    try:
        yield runner
    finally:
        _CURRENT_RUNNER.reset(token)


def current_runner():
    """The runner of the innermost :func:`use_runner` block, or None (serially here)."""
    return _CURRENT_RUNNER.get()


def default_workers() -> int:
    """The cores this process may run on (its CPU affinity where the OS tells it, else ``os.cpu_count()``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # macOS and Windows have no sched_getaffinity
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class TaskFailure:
    """A task that raised: where it was, what it was given, and what went wrong.

    Attributes
    ----------
    index : int
        Position of the item in the input.
    item : object
        The item the task was given.
    error_type : str
        Name of the exception's class (``"SolverError"``, ``"KilledWorker"``).
    message : str
        The exception's message.
    traceback : str
        The formatted traceback, from the worker that ran the task.
    description : str
        How the item is named in messages (see ``describe`` of :meth:`TaskRunner.map`).
    """

    index: int
    item: Any
    error_type: str
    message: str
    traceback: str = ""
    description: str = ""

    def __str__(self) -> str:
        return f"{self.description or _short_repr(self.item)}: {self.error_type}: {self.message}"


def _short_repr(item, limit: int = 100) -> str:
    text = repr(item)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _run_pinned(fn: Callable, item):
    """Run ``fn(item)`` with one BLAS/OpenMP thread; an exception comes back as data, not as a raise.

    Catching here (in the worker) keeps the error's own traceback and makes the serial and the Dask
    paths report failures the same way.
    """
    from threadpoolctl import threadpool_limits

    try:
        with threadpool_limits(limits=1):
            return True, fn(item)
    except Exception as exc:  # a failing task is reported with its item; KeyboardInterrupt still stops
        return False, (type(exc).__name__, str(exc), _traceback.format_exc())


@contextlib.contextmanager
def _signals_deferred() -> Iterator[list]:
    """Record SIGINT/SIGTERM during the block instead of raising; yields the list of received signals.

    For the clean-up after an interrupt: the CLI re-delivers SIGINT every 0.25 s until it has handled
    the first one, which would otherwise cut a cluster's shutdown short and leave worker processes
    behind. Only the main thread can change handlers; elsewhere the block runs unchanged.
    """
    received: list = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return
    previous = {}
    for sig in (getattr(signal, "SIGINT", None), getattr(signal, "SIGTERM", None)):
        if sig is not None and callable(signal.getsignal(sig)):
            previous[sig] = signal.signal(sig, lambda signum, frame: received.append((signum, frame)))
    try:
        yield received
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    received[:] = [(signum, previous[signum], frame) for signum, frame in received if signum in previous]


class TaskRunner:
    """Where the tasks of :meth:`map` run: this process, a local Dask cluster, or a remote one.

    Use it as a context manager; the cluster (or the client of a remote one) is closed on exit, also
    on an exception or Ctrl-C.

    Parameters
    ----------
    workers : int, optional
        Worker processes of the local cluster; 1 runs serially in this process without Dask. Default:
        the machine's cores (:func:`default_workers`). Must be left out with ``scheduler``.
    scheduler : str, optional
        Address of an existing Dask scheduler, e.g. ``"tcp://host:8786"``; its workers run the tasks.
        It is connected to when the runner is entered, so an unreachable address fails before any work.
    connect_timeout : float
        Seconds to wait for ``scheduler`` to answer and to have at least one worker.

    Raises
    ------
    InvalidValueError
        If ``workers`` < 1, both ``workers`` and ``scheduler`` are given, or the address is malformed.
    SchedulerUnreachableError
        On entering, if ``scheduler`` does not answer or has no workers within ``connect_timeout``.
    UnavailableError
        On starting, if dask.distributed is not installed (the ``[parallel]`` extra), or the scheduler's
        workers cannot import this version of seds_opt.
    """

    def __init__(self, workers: int | None = None, scheduler: str | None = None, *,
                 connect_timeout: float = DEFAULT_CONNECT_TIMEOUT):
        if scheduler is not None:
            if workers is not None:
                raise InvalidValueError(f"workers ({workers}) and scheduler ({scheduler!r}) contradict each other: "
                                        "the scheduler's workers run the tasks; give one of them")
            if not isinstance(scheduler, str) or not scheduler.strip():
                raise InvalidTypeError(f"scheduler must be an address such as 'tcp://host:8786', got {scheduler!r}")
            _check_address(scheduler)
        self.workers = check_int(workers, "workers") if workers is not None else (
            None if scheduler is not None else default_workers())
        self.scheduler = scheduler
        self.connect_timeout = check_positive(connect_timeout, "connect_timeout")
        self._client = None
        self._cluster = None
        # the futures of every map in flight, from any thread (run_concurrently runs several maps at once)
        self._live: set = set()
        self._live_lock = threading.Lock()

    @property
    def serial(self) -> bool:
        """True when the tasks run in this process (``workers=1``, no scheduler)."""
        return self.scheduler is None and self.workers == 1

    def describe(self) -> str:
        """Where the tasks run, for a log line."""
        if self.scheduler is not None:
            n = len(self._client.scheduler_info().get("workers", {})) if self._client is not None else "?"
            return f"the Dask cluster at {self.scheduler} ({n} worker(s))"
        if self.serial:
            return "this process (serial)"
        return f"a local Dask cluster of {self.workers} worker processes"

    # -- connection ---------------------------------------------------------------------------------

    def __enter__(self) -> TaskRunner:
        if self.scheduler is not None:
            self._connect()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(raise_deferred=exc_type is None)

    def start(self) -> TaskRunner:
        """Start the local cluster, or connect to the scheduler, now rather than at the first map (idempotent).

        A serial runner has nothing to start. Callers that show a progress bar start the runner first,
        so that the cluster's start-up is not counted in the bar's rate and ETA.
        """
        if not self.serial:
            self._connect()
        return self

    def _connect(self):
        if self._client is not None:
            return self._client
        try:
            import distributed  # noqa: F401
        except ModuleNotFoundError:
            from .exceptions import UnavailableError

            wanted = f"scheduler={self.scheduler!r}" if self.scheduler is not None else f"workers={self.workers}"
            raise UnavailableError(f"{wanted} needs dask.distributed, which is not installed: pip install "
                                   "'seds-opt[parallel]' (or run serially: workers=1, --workers 1)") from None
        if self.scheduler is not None:
            self._client = _connect_scheduler(self.scheduler, self.connect_timeout)
        else:
            self._cluster, self._client = _start_local_cluster(self.workers, self.connect_timeout)
        return self._client

    def close(self, *, raise_deferred: bool = True) -> None:
        """Close the client and the local cluster (idempotent).

        A SIGINT/SIGTERM that arrives meanwhile is held until both are closed, then raised (unless
        ``raise_deferred`` is false, as when an exception is already on its way).
        """
        with _signals_deferred() as received:
            client, cluster, self._client, self._cluster = self._client, self._cluster, None, None
            for closeable in (client, cluster):
                if closeable is not None:
                    with contextlib.suppress(Exception):  # a scheduler already gone has nothing left to close
                        closeable.close(timeout=self.connect_timeout)
        if received and raise_deferred:
            signum, handler, frame = received[0]
            handler(signum, frame)

    # -- the map --------------------------------------------------------------------------------------

    def map(self, fn: Callable, items: Sequence, *, label: str = "tasks", unit: str = "tasks",
            quiet: bool = False, progress: Progress | None = None,
            on_result: Callable[[int, Any], None] | None = None, on_error: str = "raise",
            describe: Callable[[Any], str] | None = None, cost: Callable[[Any], float] | None = None) -> list:
        """``[fn(item) for item in items]``, run where the runner says; results in input order.

        Parameters
        ----------
        fn : callable
            A top-level (importable) function of one argument; with Dask it and the items are pickled
            to the workers, so pass names, seeds and configurations, not solver objects.
        items : sequence
        label, unit : str
            What the progress bar counts: ``"LASA benchmark, identity"``, ``"fits"``.
        quiet : bool
            No progress output.
        progress : Progress, optional
            A bar of the caller's to count on (its ``label``/``unit``/``quiet`` win; it is not closed).
        on_result : callable, optional
            ``on_result(index, result)`` in this process as each task finishes (completion order), for
            writing or checkpointing finished work. With ``on_error="return"`` it also receives the
            :class:`TaskFailure` of a failed task.
        on_error : {"raise", "return"}
            After all tasks finished: raise one :class:`~seds_opt.exceptions.TaskError` with the
            failures and the results, or return the results with a :class:`TaskFailure` in place of
            each failed task.
        describe : callable, optional
            ``describe(item) -> str`` names an item in failure messages (default: its short repr).
        cost : callable, optional
            ``cost(item) -> float``, an estimate of the task's run time in any unit. On workers the
            tasks are then submitted most costly first (ties in input order): with few tasks of unequal
            length, a long one started last is what keeps one worker busy while the others idle.
            Serially they run in input order. The results are the same either way.

        Returns
        -------
        results : list
            One per item, in input order.

        Raises
        ------
        TaskError
            With ``on_error="raise"``, when any task raised (after the others finished).
        """
        check_choice(on_error, "on_error", ON_ERROR)
        if not callable(fn):
            raise InvalidTypeError(f"fn must be callable, got {type(fn).__name__}")
        items = list(items)
        n = len(items)
        order = list(range(n)) if cost is None else _costliest_first(cost, items)
        # one item gains nothing from starting a cluster, but on one already up it leaves this process free
        local = self.serial or (n <= 1 and self.scheduler is None and self._client is None)
        if not local:
            self.start()
        results: list = [None] * n
        failures: list[TaskFailure] = []
        bar = progress if progress is not None else Progress(n, label, unit=unit, quiet=quiet)

        def finish(i: int, outcome) -> None:
            ok, payload = outcome
            if ok:
                results[i] = payload
            else:
                error_type, message, tb = payload
                payload = TaskFailure(i, items[i], error_type, message, tb,
                                      describe(items[i]) if describe is not None else _short_repr(items[i]))
                results[i] = payload
                failures.append(payload)
                bar.write(f"{bar.label}: task failed: {payload}")
            if on_result is not None and (ok or on_error == "return"):
                on_result(i, payload)
            bar.update()

        try:
            if local:
                # pinned as on a worker, so the bits agree
                for i, item in enumerate(items):
                    finish(i, _run_pinned(fn, item))
            else:
                self._map_dask(fn, items, finish, order)
        finally:
            if progress is None:
                bar.close()
        if failures and on_error == "raise":
            failures.sort(key=lambda f: f.index)
            shown = "; ".join(str(f) for f in failures[:3]) + ("; ..." if len(failures) > 3 else "")
            raise TaskError(f"{len(failures)} of {n} {unit} failed ({bar.label}): {shown}", failures, results)
        return results

    def _map_dask(self, fn: Callable, items: list, finish: Callable[[int, Any], None], order: list[int]) -> None:
        from distributed import as_completed

        client = self._connect()
        # unique keys: a shared scheduler may hold another map's tasks of the same function and items
        token = uuid.uuid4().hex[:12]
        keys = [f"seds-opt-{getattr(fn, '__name__', 'task')}-{token}-{i}" for i in order]
        # the scheduler runs independent tasks of one client in the order they were submitted
        futures = client.map(functools.partial(_run_pinned, fn), [items[i] for i in order], key=keys)
        index = {f.key: i for i, f in zip(order, futures, strict=True)}
        with self._live_lock:
            self._live.update(futures)
        try:
            completed = iter(as_completed(futures, loop=client.loop))
            while True:
                with _baton_released():  # other parts of run_concurrently run here meanwhile
                    future = next(completed, None)
                if future is None:
                    break
                i = index[future.key]
                try:
                    outcome = future.result()
                except Exception as exc:  # outside the task: a killed worker, an unpicklable result, ...
                    tb = "".join(_traceback.format_exception(exc))
                    outcome = (False, (type(exc).__name__, str(exc), tb))
                future.release()
                finish(i, outcome)
        finally:
            with self._live_lock:
                self._live.difference_update(futures)
            pending = [f for f in futures if not f.done()]
            if pending:
                with _signals_deferred(), contextlib.suppress(Exception):
                    client.cancel(pending)

    def cancel(self) -> None:
        """Cancel every task of this runner still pending, from any thread (the maps then report them failed)."""
        with self._live_lock:
            live = [f for f in self._live if not f.done()]
        if live and self._client is not None:
            with contextlib.suppress(Exception):
                self._client.cancel(live)

    def wait_until_idle(self) -> None:
        """Return when no task of this runner is running or queued (at once when serial or nothing is live)."""
        with self._live_lock:
            live = [f for f in self._live if not f.done()]
        if live and self._client is not None:
            from distributed import as_completed

            # (distributed.wait needs a default client, which ours are not)
            with contextlib.suppress(Exception):  # a cancelled or failed task is as idle as a finished one
                for _ in as_completed(live, loop=self._client.loop):
                    pass


def _costliest_first(cost: Callable[[Any], float], items: list) -> list[int]:
    """Indices of ``items`` by decreasing ``cost(item)``, ties in input order; a bad cost is refused."""
    if not callable(cost):
        raise InvalidTypeError(f"cost must be callable, got {type(cost).__name__}")
    costs = []
    for i, item in enumerate(items):
        value = cost(item)
        if isinstance(value, bool) or not isinstance(value, numbers.Real) \
                or not math.isfinite(value):
            raise InvalidValueError(f"cost must return a finite number for every item, got {value!r} "
                                    f"for item {i} ({_short_repr(item)})")
        costs.append(float(value))
    return sorted(range(len(items)), key=lambda i: -costs[i])


def _check_address(address: str) -> None:
    """Refuse a malformed address before any ``Client`` exists.

    A ``Client`` whose constructor failed on a bad address later blocks the interpreter's exit for 20 s
    in its ``__del__``, trying to close a connection it never had.
    """
    try:
        from distributed.comm import get_address_host_port
    except ModuleNotFoundError:  # connecting says what to install
        return
    try:
        get_address_host_port(address)
    except ValueError as exc:  # no port, an unknown protocol
        raise InvalidValueError(f"scheduler {address!r} is not a Dask address such as 'tcp://host:8786' "
                                f"({exc})") from None


async def _identity(address: str, timeout: float):
    """What answers at ``address``: the reply of distributed's ``identity`` handler."""
    import asyncio

    from distributed.comm import connect

    comm = await connect(address, timeout=timeout)
    try:
        await comm.write({"op": "identity", "reply": True})
        return await asyncio.wait_for(comm.read(), timeout)
    finally:
        comm.abort()


def _probe_scheduler(address: str, timeout: float) -> None:
    """Check that a Dask scheduler answers at ``address`` before a ``Client`` is made.

    A ``Client`` whose constructor failed (refused, timed out, or a reply that is not Dask's protocol)
    blocks later, in its ``__del__``, for twice its timeout; the probe uses a connection of its own,
    in a thread of its own (the caller may be running an event loop, as a notebook does).
    """
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    hint = ("start one with `dask scheduler`, and `dask worker ADDRESS --nworkers N --nthreads 1` on the machines "
            "that should work, "
            "or leave the scheduler out to use a local cluster")
    with ThreadPoolExecutor(1, thread_name_prefix="seds-opt-probe") as pool:
        future = pool.submit(asyncio.run, asyncio.wait_for(_identity(address, timeout), timeout))
        try:
            reply = future.result()
        except Exception as exc:  # refused, timed out, or something that is not a Dask scheduler answered
            reason = "timed out" if isinstance(exc, TimeoutError) and not str(exc) else f"{type(exc).__name__}: {exc}"
            raise SchedulerUnreachableError(f"scheduler {address!r}: no Dask scheduler answered within {timeout:g} s "
                                            f"({reason}); {hint}") from None
    if not (isinstance(reply, dict) and reply.get("type") == "Scheduler"):
        kind = reply.get("type") if isinstance(reply, dict) else type(reply).__name__
        raise SchedulerUnreachableError(f"{address!r} answered, but it is a {kind}, not a Dask scheduler; {hint}")


def _connect_scheduler(address: str, timeout: float):
    """A ``Client`` of the scheduler at ``address`` that has at least one worker, or a typed error."""
    from distributed import Client

    _probe_scheduler(address, timeout)
    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except Exception as exc:  # it answered the probe a moment ago: gone since, or overloaded
        raise SchedulerUnreachableError(f"scheduler {address!r} answered, then the client could not connect "
                                        f"({type(exc).__name__}: {exc})") from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except Exception:
        with contextlib.suppress(Exception):
            client.close(timeout=timeout)
        raise SchedulerUnreachableError(f"scheduler {address!r} answered but has no workers after {timeout:g} s; "
                                        f"start some with `dask worker {address}`") from None
    _check_worker_versions(client, address)
    _warn_worker_trim_threshold(client, address)
    _check_worker_threads(client, address)
    return client


def _check_worker_threads(client, address: str) -> None:
    """Refuse workers that run several tasks at once in threads of one process.

    CasADi (and pybullet) are not thread-safe, nor is the NLP cache of a process; ``dask worker``
    starts one thread per core unless told otherwise.
    """
    from .exceptions import UnavailableError

    workers = client.scheduler_info().get("workers", {})
    threaded = {w: info.get("nthreads") for w, info in workers.items() if info.get("nthreads", 1) > 1}
    if threaded:
        with contextlib.suppress(Exception):
            client.close()
        shown = ", ".join(f"{w}: {n} threads" for w, n in list(threaded.items())[:3])
        raise UnavailableError(f"workers of scheduler {address!r} run several threads ({shown}); the tasks "
                               "(CasADi, pybullet) are not thread-safe: start the workers with "
                               f"`dask worker {address} --nworkers N --nthreads 1`")


def _seds_opt_version() -> str:
    from . import __version__

    return __version__


def _check_worker_versions(client, address: str) -> None:
    """Refuse a cluster whose workers cannot import seds_opt, or import another version of it.

    The tasks are this package's functions, looked up by name on the workers: another version would
    compute other numbers without saying so.
    """
    from . import __version__
    from .exceptions import UnavailableError

    try:
        versions = client.run(_seds_opt_version)
    except Exception as exc:  # a worker without seds_opt cannot even unpickle the function
        with contextlib.suppress(Exception):
            client.close()
        raise UnavailableError(f"the workers of scheduler {address!r} cannot run seds_opt ({type(exc).__name__}: "
                               f"{exc}); install seds-opt {__version__} where the workers run") from None
    other = {worker: v for worker, v in versions.items() if v != __version__}
    if other:
        with contextlib.suppress(Exception):
            client.close()
        shown = ", ".join(f"{w}: {v}" for w, v in list(other.items())[:3])
        raise UnavailableError(f"workers of scheduler {address!r} run another seds_opt ({shown}) than this process "
                               f"({__version__}); install the same version everywhere")


def _worker_trim_threshold():
    return os.environ.get("MALLOC_TRIM_THRESHOLD_")


def _warn_worker_trim_threshold(client, address: str) -> None:
    """Say so when remote workers run with distributed's fixed malloc trim threshold (2x slower SEDS fits)."""
    import sys

    with contextlib.suppress(Exception):
        trims = client.run(_worker_trim_threshold)
        slow = sorted(w for w, v in trims.items() if v == "65536")
        if slow:
            print(f"seds-opt: warning: {len(slow)} worker(s) of {address} run with MALLOC_TRIM_THRESHOLD_=65536 "
                  "(distributed's default), which doubles the CPU time of a SEDS fit; start them with "
                  "DASK_DISTRIBUTED__NANNY__PRE_SPAWN_ENVIRON='{\"MALLOC_TRIM_THRESHOLD_\": None}' (None unsets "
                  "it; see the README)",
                  file=sys.stderr, flush=True)


#: Intervals of the housekeeping that wakes every process of a local cluster, instead of distributed's
#: (the event-loop watchdog 20 ms, the dashboard's system monitor 0.5 s, the memory monitor 0.1 s). With
#: those an idle cluster of 2 workers used 0.105 CPU seconds per second (this process, which runs the
#: scheduler and the nannies, 0.057; each worker 0.024), with these 0.016; a short task cost 14.2 ms of
#: CPU in all, with these 11.8 ms (``python scripts/bench_cluster_overhead.py``, medians of 2 rounds).
#: With as many workers as cores that CPU is the tasks'.
#: The price: a worker whose memory runs away may allocate for up to 2 s before it is paused or restarted
#: (distributed's memory thresholds still apply). A value the user configured (a Dask config file,
#: ``DASK_*`` variables) is left as it is.
LOCAL_HOUSEKEEPING = {"distributed.admin.tick.interval": "1s",
                      "distributed.admin.system-monitor.interval": "5s",
                      "distributed.worker.memory.monitor-interval": "2s"}


#: How many queued tasks the local scheduler hands each worker thread at a time: one, not distributed's
#: 1.1 (which rounds up to two per single-threaded worker). Our tasks are few and seconds long, so a
#: second task waiting on a busy worker is what leaves the other worker idle at the end: in the Katana
#: part (13 tasks of 2.6-7 s) a worker that finished first sat idle 4 s while its last task waited on the
#: other one; with one per thread that idle end fell to 1.9 s, the last task (2.7 s) starting on the first
#: worker to come free (2026-12-24, 2 workers, Dask's task stream; the whole part 1.1 s sooner).
#: The price, a scheduler round trip between a worker's tasks, did not show where tasks are many and
#: short: the catching part took 0.98x the time with 1.0 as with 1.1 (2 alternating pairs, 0.91-1.06x).
LOCAL_SCHEDULING = {"distributed.scheduler.worker-saturation": 1.0}


def _user_unset(settings: dict) -> dict:
    """The entries of ``settings`` whose keys are still at distributed's own default (not the user's)."""
    import dask
    import distributed  # noqa: F401  (registers its defaults)

    shipped = dask.config.merge(*dask.config.defaults)
    return {key: value for key, value in settings.items()
            if dask.config.get(key, None) == dask.config.get(key, None, config=shipped)}


def _housekeeping_overrides() -> dict:
    """:data:`LOCAL_HOUSEKEEPING` for every key still at distributed's own default."""
    return _user_unset(LOCAL_HOUSEKEEPING)


def _start_local_cluster(workers: int, timeout: float):
    """A ``LocalCluster`` of ``workers`` single-threaded processes with one BLAS thread each, and its client."""
    import logging
    import multiprocessing

    if multiprocessing.parent_process() is not None:
        # a spawned worker re-runs the parent's main module: without a main guard it would start a
        # cluster of its own, and so on; say so instead of distributed's pages of "Nanny failed to start".
        # A task that asks for a cluster of its own (nested parallelism) ends here too.
        from .exceptions import UnavailableError

        raise UnavailableError(f"workers={workers}: a local cluster cannot start in a child process: either a "
                               "task asked for one (run nested maps with workers=1), or a script without "
                               "`if __name__ == '__main__':` is being imported by its worker processes")
    import dask
    from distributed import Client, LocalCluster

    # the nanny puts these into each worker's environment before the process starts (BLAS reads them once)
    environ = {**dask.config.get("distributed.nanny.pre-spawn-environ", {}), **THREAD_ENV}
    # ... but not distributed's MALLOC_TRIM_THRESHOLD_ = 65536: a fixed trim threshold switches off glibc's
    # adaptive one, and a SEDS fit, which allocates and frees many small arrays, then took 2x the CPU time in
    # a worker (0.9 s against 0.43 s alone, Sine, K = 6; scripts/bench_core_contention.py measures it).
    # The nanny also writes these into this process's environment, so a trim threshold an earlier cluster
    # left there goes too (unless the user had set it).
    environ.pop("MALLOC_TRIM_THRESHOLD_", None)
    if os.environ.get("MALLOC_TRIM_THRESHOLD_") == "65536" and not _USER_MALLOC_TRIM:
        del os.environ["MALLOC_TRIM_THRESHOLD_"]
    # No statistical profiler in the workers (nobody looks at a dashboard here): sampling every thread's
    # stack every 10 ms cost a SEDS fit 7-10 % more CPU on a worker (scripts/bench_core_contention.py).
    with dask.config.set({"distributed.nanny.pre-spawn-environ": environ,
                          "distributed.worker.profile.enabled": False, **_housekeeping_overrides(),
                          **_user_unset(LOCAL_SCHEDULING)}):
        # no dashboard; the scheduler's small HTTP server (health, metrics) on a free localhost port, since
        # its default 8787 is taken by any other cluster on the machine (and then warns)
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                               silence_logs=logging.ERROR)
    try:
        client = Client(cluster, timeout=timeout, set_as_default=False)
    except BaseException:
        cluster.close()
        raise
    return cluster, client


def map_tasks(fn: Callable, items: Sequence, *, workers: int | None = None, scheduler: str | None = None,
              label: str = "tasks", unit: str = "tasks", quiet: bool = False,
              on_result: Callable[[int, Any], None] | None = None, on_error: str = "raise",
              describe: Callable[[Any], str] | None = None, cost: Callable[[Any], float] | None = None,
              connect_timeout: float = DEFAULT_CONNECT_TIMEOUT) -> list:
    """``[fn(item) for item in items]`` on ``workers`` processes or a Dask ``scheduler``, in input order.

    One :class:`TaskRunner` for one map: see there and :meth:`TaskRunner.map` for the parameters.
    ``workers`` defaults to the machine's cores; ``workers=1`` runs serially in this process.

    Returns
    -------
    results : list
        One per item, in input order.

    Raises
    ------
    TaskError
        With ``on_error="raise"``, when any task raised (after the others finished).
    SchedulerUnreachableError
        If ``scheduler`` does not answer or has no workers within ``connect_timeout`` seconds.
    """
    with TaskRunner(workers, scheduler, connect_timeout=connect_timeout) as runner:
        return runner.map(fn, items, label=label, unit=unit, quiet=quiet, on_result=on_result, on_error=on_error,
                          describe=describe, cost=cost)


# ------------------------------------------------------------------ several sweeps at once


class _PartsCancelled(BaseException):
    """Raised in a part of :func:`run_concurrently` when it next takes the baton after an interrupt.

    A ``BaseException``, as ``KeyboardInterrupt`` is: a part's ``except Exception`` must not swallow it.
    """


class _Baton:
    """A lock handed over in the order it was asked for (``threading.Lock`` wakes any waiter).

    The jobs of :func:`run_concurrently` then start in the order they were given, and a job that
    waits for its tasks queues behind the ones already waiting for their turn.
    """

    def __init__(self) -> None:
        self._turns = threading.Condition(threading.Lock())
        self._queue: collections.deque = collections.deque()
        self._held = False
        self.asked = 0  # acquire calls so far

    def acquire(self, timeout: float | None = None) -> bool:
        ticket = object()
        with self._turns:
            self._queue.append(ticket)
            self.asked += 1
            self._turns.notify_all()  # for wait_asked
            if not self._turns.wait_for(lambda: not self._held and self._queue[0] is ticket, timeout):
                self._queue.remove(ticket)
                self._turns.notify_all()  # the next in line may be free to go now
                return False
            self._queue.popleft()
            self._held = True
            return True

    def wait_asked(self, count: int) -> None:
        """Return once ``acquire`` has been called ``count`` times in all."""
        with self._turns:
            self._turns.wait_for(lambda: self.asked >= count)

    def release(self) -> None:
        with self._turns:
            if not self._held:
                raise RuntimeError("release of a baton that is not held")
            self._held = False
            self._turns.notify_all()


@dataclass(eq=False)
class _Group:
    """The parts of one :func:`run_concurrently`: the baton their main-process code takes turns with."""

    runner: TaskRunner
    baton: _Baton
    cancelled: threading.Event


_GROUP: contextvars.ContextVar = contextvars.ContextVar("seds_opt_parts", default=None)


@contextlib.contextmanager
def _baton_released() -> Iterator[None]:
    """Let the other parts of this thread's :func:`run_concurrently` run while this one waits for its tasks."""
    group = _GROUP.get()
    if group is None:
        yield
        return
    group.baton.release()
    try:
        yield
    finally:
        group.baton.acquire()
        if group.cancelled.is_set():
            raise _PartsCancelled


def wait_until_idle() -> None:
    """Wait until the workers have no task of any part of this :func:`run_concurrently` (else: at once).

    For a benchmark inside a part: it holds the baton, so no other part submits work meanwhile, and
    once the tasks already submitted have finished it times an otherwise idle machine, as it would
    when the parts run one after the other.
    """
    group = _GROUP.get()
    if group is not None:
        group.runner.wait_until_idle()


def run_concurrently(jobs: dict, *, runner: TaskRunner | None, interrupt_grace: float = 1.0) -> dict:
    """Run the callables of ``jobs`` at the same time, their sweeps sharing ``runner``'s workers.

    Each job runs in a thread of this process, but only one of them runs Python code here at a time
    (a baton, handed over whenever a job waits for the tasks of a :meth:`TaskRunner.map`), so code
    that is not thread-safe (CasADi, matplotlib's pyplot, the NLP caches) needs no change; what runs at
    once is one job's code here and every job's tasks on the workers. The tail of one sweep (a
    single long task on one worker, figures drawn here) is filled with the next one's tasks. A
    serial runner (or none, or a single job) runs the jobs one after the other in this thread, in
    order. The results are the same either way: every task computes the same bits wherever it runs.
    Called inside a job of another ``run_concurrently`` (a part whose own sweeps are independent),
    the new jobs join that group and take turns with all its jobs; the caller waits without the
    baton. The baton goes to the jobs in the order they asked for it.

    Parameters
    ----------
    jobs : dict of str to callable
        ``name -> fn()``; names say which job failed.
    runner : TaskRunner or None
        The runner every job maps its tasks on.
    interrupt_grace : float
        Seconds an interrupt waits for the job running code here to reach its next map.

    Returns
    -------
    results : dict
        ``name -> fn()``, in the order of ``jobs``.

    Raises
    ------
    Exception
        The first failed job's exception (in the order of ``jobs``), after every other job finished;
        the later failures are added to it as notes.
    KeyboardInterrupt
        On Ctrl-C: the pending tasks are cancelled and no job runs more code here; the jobs' output
        staged by :func:`seds_opt._io.staged_outputs` is refused from then on.
    """
    from . import _io

    if not isinstance(jobs, dict) or not all(callable(fn) for fn in jobs.values()):
        raise InvalidTypeError("jobs must be a dict of name -> callable")
    if runner is None or runner.serial or len(jobs) <= 1:
        return {name: fn() for name, fn in jobs.items()}
    runner.start()
    # inside a job of another run_concurrently, these jobs join its group: they take turns with all
    # the other jobs, while the job that started them waits here without the baton
    enclosing = _GROUP.get()
    group = enclosing if enclosing is not None else _Group(runner, _Baton(), threading.Event())
    stage = _io.current_stage()
    results: dict = {}
    errors: dict = {}

    def body(name, fn):
        group.baton.acquire()
        try:
            if not group.cancelled.is_set():
                results[name] = fn()
        except _PartsCancelled:
            pass
        except BaseException as exc:  # reported after the other jobs finished
            errors[name] = exc
        finally:
            group.baton.release()

    threads = []
    for name, fn in jobs.items():
        context = contextvars.copy_context()
        context.run(_GROUP.set, group)
        context.run(_io.bind_stage, stage)  # after an interrupt its writes are refused, not made unstaged
        threads.append(threading.Thread(target=context.run, args=(body, name, fn), daemon=True,
                                        name=f"seds-opt-{name}"))

    def start_in_order() -> None:
        # with the baton held here, every job asks for it before the first one runs: their first turns
        # follow the order of the jobs (which submits, say, the longest tasks first)
        asked = group.baton.asked
        for thread in threads:
            thread.start()
        group.baton.wait_asked(asked + len(threads))

    if enclosing is not None:
        start_in_order()
        with _baton_released():  # an interrupt is the enclosing run's to handle: it cancels the group
            for thread in threads:
                thread.join()
        return _results_or_raise(jobs, results, errors)
    try:
        group.baton.acquire()
        try:
            start_in_order()
        finally:
            group.baton.release()
        for thread in threads:
            while thread.is_alive():
                thread.join(0.1)
    except BaseException:
        group.cancelled.set()
        runner.cancel()
        if group.baton.acquire(timeout=interrupt_grace):  # the job running here reached a map: all are stopped
            group.baton.release()
        for thread in threads:
            thread.join(interrupt_grace / max(1, len(threads)))
        raise
    return _results_or_raise(jobs, results, errors)


def _results_or_raise(jobs: dict, results: dict, errors: dict) -> dict:
    """The jobs' results in their order, or the first failure with the others as notes."""
    failed = [name for name in jobs if name in errors]
    if failed:
        first = errors[failed[0]]
        for name in failed[1:]:
            first.add_note(f"also failed: {name}: {type(errors[name]).__name__}: {errors[name]}")
        raise first
    return {name: results[name] for name in jobs}
