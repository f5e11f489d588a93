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

__all__ = ["signals_raised_after"]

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
