"""Progress of long runs on stderr: a tqdm bar on a terminal, a line per ~10 % on a pipe, nothing when quiet.

A bar says what it counts (``LASA benchmark, identity 12/26 fits``). On a terminal (the stream's
``isatty()``) it is a tqdm bar with the elapsed time and an ETA, redrawn in place; in a pipe, a log file
or CI, where a redrawn bar turns into thousands of carriage returns, it is one line each time another
tenth of the work is done, and one at the end. ``quiet=True`` prints nothing. tqdm is imported only for
the terminal bar, so ``import seds_opt`` never loads it.

Examples
--------
>>> import io
>>> out = io.StringIO()
>>> with Progress(4, "demo", unit="items", stream=out) as bar:
...     for _ in range(4):
...         bar.update()
>>> out.getvalue().splitlines()[-1].split(",")[0]
'demo 4/4 items (100 %)'
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable, Iterator
from typing import TextIO, TypeVar

from ._validation import check_int
from .exceptions import InvalidValueError

__all__ = ["Progress", "track"]

T = TypeVar("T")


def _duration(seconds: float) -> str:
    """``42 s``, ``3 min 05 s``, ``1 h 02 min``: short enough for a log line."""
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def _columns(stream) -> int:
    """Width of the terminal behind ``stream`` (0 if it reports none)."""
    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, OSError, ValueError):
        return 0


class Progress:
    """A counter of finished work, shown on ``stream`` (default ``sys.stderr``).

    Parameters
    ----------
    total : int
        How many units the run has (0 is allowed: nothing is shown but the final line).
    label : str
        What is counted, shown before the count: ``"LASA benchmark, identity"``.
    unit : str
        Name of one unit, shown after the count (``"fits"``, ``"models"``).
    quiet : bool
        Print nothing at all.
    stream : text stream, optional
        Where the progress goes (default ``sys.stderr``, looked up when the bar is created, so that a
        test's captured stderr is used).
    tty : bool, optional
        Force the terminal bar (True) or the line mode (False); default: ``stream.isatty()``.
    steps : int
        Lines of the line mode: one each time another ``1 / steps`` of the total is done.

    Notes
    -----
    :meth:`write` prints a message above the bar (through ``tqdm.write`` on a terminal, so the bar is
    redrawn below it instead of being torn); use it for per-item results while a bar is shown.
    """

    def __init__(self, total: int, label: str, *, unit: str = "tasks", quiet: bool = False,
                 stream: TextIO | None = None, tty: bool | None = None, steps: int = 10):
        self.total = check_int(total, "total", minimum=0)
        self.steps = check_int(steps, "steps", minimum=1)
        if not isinstance(label, str) or not label:
            raise InvalidValueError(f"label must be a non-empty string saying what is counted, got {label!r}")
        self.label = label
        self.unit = unit
        self.quiet = bool(quiet)
        self.stream = sys.stderr if stream is None else stream
        self.done = 0
        self._t0 = time.perf_counter()
        self._printed_step = 0
        self._closed = False
        self._bar = None
        if self.quiet:
            return
        if tty is None:
            isatty = getattr(self.stream, "isatty", None)
            tty = bool(isatty()) if callable(isatty) else False
            # a terminal that reports no size (the pty of `script`, some CI runners) shows no tqdm bar
            # at all, so it gets the lines
            tty = tty and _columns(self.stream) > 0
        if tty:
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=self.label, unit=f" {unit}", file=self.stream,
                             dynamic_ncols=True, mininterval=0.5, leave=True)

    @property
    def elapsed(self) -> float:
        """Seconds since the bar was created."""
        return time.perf_counter() - self._t0

    def update(self, n: int = 1) -> None:
        """Count ``n`` more finished units."""
        self.done += n
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.update(n)
            return
        step = self.steps if self.total == 0 else (self.done * self.steps) // self.total
        if step > self._printed_step or self.done == self.total:
            self._printed_step = max(step, self._printed_step)
            self._line()

    def _line(self) -> None:
        el = self.elapsed
        text = f"{self.label} {self.done}/{self.total} {self.unit}"
        if self.total:
            text += f" ({100 * self.done // self.total} %)"
        text += f", {_duration(el)}"
        if 0 < self.done < self.total:
            text += f", ETA {_duration(el / self.done * (self.total - self.done))}"
        print(text, file=self.stream, flush=True)

    def write(self, message: str) -> None:
        """Print ``message`` as its own line (above the bar on a terminal); nothing when quiet."""
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.write(message, file=self.stream)
        else:
            print(message, file=self.stream, flush=True)

    def close(self) -> None:
        """End the bar (idempotent). The line mode says nothing more: its last line was printed at 100 %."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def track(items: Iterable[T], label: str, *, total: int | None = None, unit: str = "tasks", quiet: bool = False,
          stream: TextIO | None = None) -> Iterator[T]:
    """Iterate over ``items`` and show the progress, for a serial loop.

    Parameters
    ----------
    items : iterable
    label, unit, quiet, stream
        As for :class:`Progress`.
    total : int, optional
        Number of items (default ``len(items)``).

    Yields
    ------
    item
        The items, in order; each counts as done when the loop asks for the next one.
    """
    if total is None:
        total = len(items)  # type: ignore[arg-type]
    with Progress(total, label, unit=unit, quiet=quiet, stream=stream) as bar:
        for item in items:
            yield item
            bar.update()
