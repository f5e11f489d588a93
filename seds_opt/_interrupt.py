"""Signals inside compiled solvers: an interrupt during IPOPT stops the program, not only the solve.

CasADi checks for Python signals during an IPOPT solve (``PyErr_CheckSignals``). The handler runs
and raises, but CasADi turns that into IPOPT's ``NonIpopt_Exception_Thrown`` and returns normally:
Ctrl-C during a coarse stage ended only that stage and the fit went on. :func:`signals_raised_after`
records what the Python handlers of SIGINT and SIGTERM raised during the call and raises it again
when the call returns, so ``KeyboardInterrupt`` (or the CLI's termination error) propagates.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

__all__ = ["signals_raised_after", "StopOnSignals"]

_SIGNALS = tuple(s for s in (getattr(signal, "SIGINT", None), getattr(signal, "SIGTERM", None)) if s is not None)


@contextlib.contextmanager
def signals_raised_after() -> Iterator[None]:
    """Re-raise, after the block, the exception a Python signal handler raised inside it.

    The exception replaces whatever the compiled code made of it (a failed status, a RuntimeError).
    Handlers that are not Python callables (ignored, default) are left alone; outside the main
    thread signals are not delivered to Python code at all, so nothing is changed there.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raised: list[BaseException] = []
    previous = {}
    for sig in _SIGNALS:
        handler = signal.getsignal(sig)
        if not callable(handler):
            continue

        def forward(signum, frame, _handler=handler):
            try:
                _handler(signum, frame)
            except BaseException as exc:  # KeyboardInterrupt, SystemExit, ...: kept to raise after the call
                raised.append(exc)
                raise

        previous[sig] = handler
        signal.signal(sig, forward)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if raised:
            raise raised[0]


class StopOnSignals:
    """For a command-line program: SIGINT and SIGTERM stop it, even through code that swallows them.

    The handler raises ``KeyboardInterrupt`` (SIGINT) or ``terminated`` (SIGTERM). Compiled code that
    checks for signals (CasADi while it builds a function, for one) can catch that exception and go
    on; so after the first signal a thread delivers it again every ``resend`` seconds until
    :meth:`stop` (called where the program handles the interrupt). A signal that was ignored when the
    program started (a shell's background job) stays ignored.

    Parameters
    ----------
    terminated : type
        Exception raised for SIGTERM, a subclass of KeyboardInterrupt.
    resend : float
        Seconds between deliveries after the first one.
    """

    def __init__(self, terminated: type[KeyboardInterrupt], resend: float = 0.25):
        self.terminated = terminated
        self.resend = resend
        self.signum: int | None = None
        self._stopped = threading.Event()
        self._previous: dict = {}
        self._thread: threading.Thread | None = None

    def __enter__(self) -> StopOnSignals:
        if threading.current_thread() is not threading.main_thread():
            return self
        self._main = threading.main_thread().ident
        for sig in _SIGNALS:
            if signal.getsignal(sig) is not signal.SIG_IGN:
                self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, frame):
        if self._stopped.is_set():
            return
        if self.signum is None:
            self.signum = signum
            self._thread = threading.Thread(target=self._redeliver, name="seds-opt-stop", daemon=True)
            self._thread.start()
        raise self.terminated() if self.signum == getattr(signal, "SIGTERM", None) else KeyboardInterrupt()

    def _redeliver(self):
        while not self._stopped.wait(self.resend):
            signal.pthread_kill(self._main, self.signum)

    def stop(self) -> None:
        """No more deliveries; further signals are ignored until the block ends."""
        self._stopped.set()

    def __exit__(self, *exc) -> None:
        self.stop()
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
