"""Interactive recorder of human catching demonstrations: chase a moving point with the mouse.

This reproduces the protocol of the catching paper (after Kajikawa et al., 1999): a point (the
*object*) moves in a planar workspace by a simple law, and the subject chases it with the mouse
(the *catcher*) until the two move together. Each trial

1. waits until the subject clicks on the start marker (the catcher's start region); the click is
   ``t = 0`` and the object starts moving from its start point;
2. samples the object's and the mouse's positions at the configured rate on a timer (while the
   mouse is outside the axes, the catcher keeps its last position inside them);
3. ends by itself once the catcher has stayed within ``rendezvous_distance`` of the object for
   ``rendezvous_hold`` seconds (a *catch*), plus an ``after`` period in which the subject moves on
   with the object, or as a *miss* when the object leaves the workspace or the duration cap is hit.

Keys: ``n`` accepts the trial and goes to the next one (during a trial: abandons it and skips to
the next), ``r`` discards the current or last trial and redoes it, ``q`` quits (closes the window).

The recorded trials are :class:`~seds_opt.catching.demonstrations.CatchDemonstration` objects in
workspace coordinates (metres) and are written with
:func:`~seds_opt.catching.demonstrations.save_demonstrations`, so ``load_demonstrations`` reads
them back.

matplotlib is imported inside the functions only: importing this module does not load it.

The recorder is driven by matplotlib events and a canvas timer only, and its time source is an
injectable ``clock``. Tests can therefore run it headless: they feed synthetic ``MouseEvent`` /
``KeyEvent`` objects through ``fig.canvas.callbacks.process`` and call :meth:`MouseRecorder.tick`
with a scripted clock.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._io import check_output_file
from .._validation import as_1d_float, check_choice, check_finite, check_int, check_positive
from ..exceptions import DemonstrationError, InvalidTypeError, InvalidValueError, UnavailableError
from .demonstrations import CatchDemonstration, save_demonstrations

__all__ = [
    "RecorderConfig",
    "TrialRecord",
    "MouseRecorder",
    "object_law",
    "record_demonstrations",
    "OBJECT_LAWS",
]

OBJECT_LAWS = ("constant_velocity", "rest", "sudden_turn")

# Backends that cannot open a window: plt.show() would return at once and nothing would be recorded.
_NON_INTERACTIVE_BACKENDS = frozenset({"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"})


def _pair(value, name: str) -> tuple[float, float]:
    arr = as_1d_float(value, name, length=2)
    return float(arr[0]), float(arr[1])


def _interval(value, name: str) -> tuple[float, float]:
    lo, hi = _pair(value, name)
    if not lo < hi:
        raise InvalidValueError(f"{name} must be an increasing pair (low, high), got {value!r}")
    return lo, hi


@dataclass(frozen=True)
class RecorderConfig:
    """Settings of a recording session.

    Parameters
    ----------
    rate : float
        Sampling rate in Hz (the timer interval is ``1 / rate``; time stamps come from the clock).
    max_duration : float
        Cap of one trial in seconds; a trial that reaches it ends as a miss.
    object_start : pair of float
        Where the object starts, in metres.
    object_speed : float
        Object speed in m/s (ignored by the ``"rest"`` law).
    object_law : {"constant_velocity", "rest", "sudden_turn"}
        How the object moves: at constant velocity, not at all, or at constant speed with one
        sudden change of direction.
    directions_deg : sequence of float or None
        Object direction of each trial in degrees (counter-clockwise from +x), cycled when shorter
        than ``n_trials``. ``None`` draws them uniformly from ``direction_range_deg`` with ``seed``.
    direction_range_deg : pair of float
        Range of the random directions.
    turn_time : float
        Time of the sudden turn in seconds (``"sudden_turn"`` only).
    turn_angle_deg : float
        Angle of the sudden turn, counter-clockwise (``"sudden_turn"`` only).
    catcher_start : pair of float
        Centre of the start marker, in metres.
    start_radius : float
        Radius of the start marker: a trial starts only on a click this close to ``catcher_start``.
    rendezvous_distance : float
        The catcher matches the object while it is at most this far from it (metres).
    rendezvous_hold : float
        Seconds the catcher must keep matching the object for the trial to count as a catch.
    rendezvous_speed : float or None
        If set, the relative speed (least-squares slope of the relative position over the hold
        window) must also be at most this (m/s), so passing through the object slowly does not count.
    after : float
        Seconds recorded after the catch is detected, while the subject moves on with the object.
    xlim, ylim : pair of float
        Workspace limits in metres (the axes limits); an object leaving them ends the trial as a miss.
    n_trials : int
        Number of trials of the session.
    seed : int or None
        Seed of the random directions.
    """

    rate: float = 60.0
    max_duration: float = 8.0
    object_start: tuple[float, float] = (0.0, 0.4)
    object_speed: float = 0.1
    object_law: str = "constant_velocity"
    directions_deg: tuple[float, ...] | None = None
    direction_range_deg: tuple[float, float] = (0.0, 360.0)
    turn_time: float = 1.0
    turn_angle_deg: float = 90.0
    catcher_start: tuple[float, float] = (0.0, 0.0)
    start_radius: float = 0.02
    rendezvous_distance: float = 0.02
    rendezvous_hold: float = 0.3
    rendezvous_speed: float | None = None
    after: float = 0.3
    xlim: tuple[float, float] = (-0.5, 0.5)
    ylim: tuple[float, float] = (-0.2, 0.8)
    n_trials: int = 8
    seed: int | None = 0

    def __post_init__(self):
        rate = check_positive(self.rate, "rate")
        if rate > 1000.0:
            # canvas timers count whole milliseconds
            raise InvalidValueError(f"rate must be <= 1000 Hz, got {self.rate!r}")
        max_duration = check_positive(self.max_duration, "max_duration")
        if max_duration * rate < 2:
            raise InvalidValueError(f"max_duration * rate must allow at least 3 samples, got {max_duration} s "
                                    f"at {rate} Hz")
        values = {
            "rate": rate,
            "max_duration": max_duration,
            "object_start": _pair(self.object_start, "object_start"),
            "object_speed": check_positive(self.object_speed, "object_speed", allow_zero=True),
            "object_law": check_choice(self.object_law, "object_law", OBJECT_LAWS),
            "direction_range_deg": _interval(self.direction_range_deg, "direction_range_deg"),
            "turn_time": check_positive(self.turn_time, "turn_time"),
            "turn_angle_deg": check_finite(self.turn_angle_deg, "turn_angle_deg"),
            "catcher_start": _pair(self.catcher_start, "catcher_start"),
            "start_radius": check_positive(self.start_radius, "start_radius"),
            "rendezvous_distance": check_positive(self.rendezvous_distance, "rendezvous_distance"),
            "rendezvous_hold": check_positive(self.rendezvous_hold, "rendezvous_hold", allow_zero=True),
            "after": check_positive(self.after, "after", allow_zero=True),
            "xlim": _interval(self.xlim, "xlim"),
            "ylim": _interval(self.ylim, "ylim"),
            "n_trials": check_int(self.n_trials, "n_trials", minimum=1),
        }
        if self.directions_deg is not None:
            dirs = as_1d_float(self.directions_deg, "directions_deg")
            if dirs.size == 0:
                raise InvalidValueError("directions_deg must be None or a non-empty sequence of angles")
            values["directions_deg"] = tuple(float(a) for a in dirs)
        if self.rendezvous_speed is not None:
            values["rendezvous_speed"] = check_positive(self.rendezvous_speed, "rendezvous_speed")
        if self.seed is not None:
            values["seed"] = check_int(self.seed, "seed", minimum=0)
        (x0, x1), (y0, y1) = values["xlim"], values["ylim"]
        for name in ("object_start", "catcher_start"):
            px, py = values[name]
            if not (x0 <= px <= x1 and y0 <= py <= y1):
                raise InvalidValueError(f"{name} = {values[name]} lies outside the workspace xlim={values['xlim']}, "
                                 f"ylim={values['ylim']}")
        for name, value in values.items():
            object.__setattr__(self, name, value)

    def trial_directions(self) -> np.ndarray:
        """Object direction of every trial in degrees, shape ``(n_trials,)``."""
        if self.directions_deg is not None:
            return np.resize(np.asarray(self.directions_deg, dtype=float), self.n_trials)
        rng = np.random.default_rng(self.seed)
        return rng.uniform(*self.direction_range_deg, size=self.n_trials)


def object_law(config: RecorderConfig, direction_deg: float) -> Callable[[np.ndarray], np.ndarray]:
    """Position of the object as a function of the trial time.

    Parameters
    ----------
    config : RecorderConfig
        Supplies the start, speed, law and turn.
    direction_deg : float
        Initial direction of motion (counter-clockwise from +x).

    Returns
    -------
    callable
        ``position(t)`` for ``t`` of shape (T,) (or a scalar), returning an array of shape (T, 2).
    """
    if not isinstance(config, RecorderConfig):
        raise InvalidTypeError(f"config must be a RecorderConfig, got {type(config).__name__}")
    o0 = np.asarray(config.object_start, dtype=float)
    ang = np.radians(float(direction_deg))
    v = config.object_speed * np.array([np.cos(ang), np.sin(ang)])
    if config.object_law == "rest":
        v = np.zeros(2)
    turn = np.radians(config.turn_angle_deg)
    rot = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    v_after = rot @ v if config.object_law == "sudden_turn" else v
    t_turn = config.turn_time

    def position(t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        before = np.minimum(t, t_turn)[:, None]
        past = np.maximum(t - t_turn, 0.0)[:, None]
        # the two legs join at the turn, so the path is continuous whatever the law
        return o0 + before * v + past * v_after

    return position


@dataclass(frozen=True, eq=False)
class TrialRecord:
    """One finished trial.

    Attributes
    ----------
    index : int
        Trial number in the session (redone trials keep their number).
    direction_deg : float
        Initial object direction.
    demo : CatchDemonstration
        Time stamps (``t = 0`` at the starting click) and both trajectories.
    caught : bool
        Whether the rendezvous criterion was met.
    rendezvous_time : float or None
        Start of the matching period that made the catch (``None`` for a miss).
    end_reason : {"rendezvous", "max_duration", "left_workspace"}
    """

    index: int
    direction_deg: float
    demo: CatchDemonstration
    caught: bool
    rendezvous_time: float | None
    end_reason: str


class MouseRecorder:
    """Record catching trials in a matplotlib figure from mouse events and a timer.

    Parameters
    ----------
    config : RecorderConfig, optional
        Session settings (defaults: ``RecorderConfig()``).
    fig : matplotlib.figure.Figure, optional
        Figure to draw in; it is cleared and given one workspace axes. ``None`` opens a new pyplot
        figure.
    clock : callable, optional
        Returns the current time in seconds (default :func:`time.perf_counter`). Only differences
        are used; inject a scripted clock for deterministic tests.

    Attributes
    ----------
    state : {"idle", "running", "moving_on", "review", "finished", "quit"}
        ``idle``: waiting for the click on the start marker; ``running``: chasing; ``moving_on``:
        caught, recording the ``after`` period; ``review``: trial over, waiting for ``n``/``r``;
        ``finished``: all trials done; ``quit``: ``q`` was pressed.
    trial_index : int
        The current trial.
    """

    def __init__(self, config: RecorderConfig | None = None, *, fig=None, clock: Callable[[], float] | None = None):
        config = RecorderConfig() if config is None else config
        if not isinstance(config, RecorderConfig):
            raise InvalidTypeError(f"config must be a RecorderConfig or None, got {type(config).__name__}")
        if clock is not None and not callable(clock):
            raise InvalidTypeError(f"clock must be a callable returning seconds, got {type(clock).__name__}")
        if fig is None:
            import matplotlib.pyplot as plt

            fig = plt.figure(figsize=(7.0, 7.0))
        else:
            from matplotlib.figure import Figure

            if not isinstance(fig, Figure):
                raise InvalidTypeError(f"fig must be a matplotlib Figure or None, got {type(fig).__name__}")
        self.config = config
        self.fig = fig
        self._clock = time.perf_counter if clock is None else clock
        self._directions = config.trial_directions()
        self._trials: list[TrialRecord] = []
        self.trial_index = 0
        self.state = "idle"
        self._mouse: np.ndarray | None = None
        self._hint = ""
        self._finished_reason = ""
        self._reset_trial()
        self._build_axes()
        canvas = fig.canvas
        self._cids = [
            canvas.mpl_connect("motion_notify_event", self._on_motion),
            canvas.mpl_connect("button_press_event", self._on_press),
            canvas.mpl_connect("key_press_event", self._on_key),
            canvas.mpl_connect("close_event", self._on_close),
        ]
        self._timer = canvas.new_timer(interval=max(1, round(1000.0 / config.rate)))
        self._timer.add_callback(self.tick)
        self._timer.start()
        self._redraw()

    # ------------------------------------------------------------------------------ public API
    @property
    def trials(self) -> tuple[TrialRecord, ...]:
        """The finished trials kept so far (redone ones removed), catches and misses."""
        return tuple(self._trials)

    @property
    def catcher_position(self) -> np.ndarray | None:
        """Last mouse position inside the axes (data coordinates), or ``None`` before the first one."""
        return None if self._mouse is None else self._mouse.copy()

    def current_samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Samples of the trial in progress: ``t`` (n,), ``catcher`` (n, 2) and ``object`` (n, 2)."""
        return (np.asarray(self._t, dtype=float), np.asarray(self._catcher, dtype=float).reshape(-1, 2),
                np.asarray(self._object, dtype=float).reshape(-1, 2))

    def demonstrations(self, *, include_missed: bool = False) -> list[CatchDemonstration]:
        """The recorded demonstrations, in trial order.

        Parameters
        ----------
        include_missed : bool
            Also return the trials that ended without a rendezvous.
        """
        return [tr.demo for tr in self._trials if tr.caught or include_missed]

    def save(self, path, *, include_missed: bool = False) -> Path:
        """Write :meth:`demonstrations` with :func:`save_demonstrations` (``.npz`` or ``.csv``).

        Raises
        ------
        DemonstrationError
            If no demonstration has been recorded.
        ValueError
            If ``path`` does not end in ``.npz`` or ``.csv``.
        """
        demos = self.demonstrations(include_missed=include_missed)
        if not demos:
            kind = "trial" if include_missed else "caught trial"
            raise DemonstrationError(f"no {kind} has been recorded; nothing written to {path}")
        return save_demonstrations(path, demos)

    def tick(self) -> None:
        """Advance the current trial to the clock's time: sample both positions, check its end.

        Called by the canvas timer at ``config.rate``; tests call it directly.
        """
        if self.state in ("running", "moving_on"):
            self._sample(self._clock() - self._t0)
        self._redraw()

    def close(self) -> None:
        """Stop the timer and disconnect the event handlers (the figure stays open)."""
        self._timer.stop()
        for cid in self._cids:
            self.fig.canvas.mpl_disconnect(cid)
        self._cids = []

    # --------------------------------------------------------------------------------- events
    def _event_position(self, event) -> np.ndarray | None:
        # events over other axes (or none) carry coordinates of another frame, or None
        if event.inaxes is not self.ax or event.xdata is None or event.ydata is None:
            return None
        return np.array([float(event.xdata), float(event.ydata)])

    def _on_motion(self, event) -> None:
        pos = self._event_position(event)
        if pos is not None:
            self._mouse = pos

    def _on_press(self, event) -> None:
        pos = self._event_position(event)
        if pos is None or event.button != 1 or self.state != "idle":
            return
        self._mouse = pos
        if np.linalg.norm(pos - np.asarray(self.config.catcher_start)) > self.config.start_radius:
            self._hint = "Start on the start marker: click inside the grey circle."
            self._redraw()
            return
        self._hint = ""
        self._t0 = self._clock()
        self.state = "running"
        self._sample(0.0)
        self._redraw()

    def _on_key(self, event) -> None:
        key = event.key
        if key == "q":
            self._quit()
        elif key == "r" and self.state in ("running", "moving_on", "review"):
            if self.state == "review" and self._trials and self._trials[-1].index == self.trial_index:
                self._trials.pop()
            self._reset_trial()
            self.state = "idle"
        elif key == "n" and self.state in ("idle", "running", "moving_on", "review"):
            # from a running trial, 'n' abandons it: the subject saw it go wrong
            self.trial_index += 1
            self._reset_trial()
            self.state = "finished" if self.trial_index >= self.config.n_trials else "idle"
        else:
            return
        self._redraw()

    def _on_close(self, event) -> None:
        self._timer.stop()

    def _quit(self) -> None:
        self._reset_trial()  # a trial in progress is incomplete: drop it
        self.state = "quit"
        self._timer.stop()
        import matplotlib.pyplot as plt

        plt.close(self.fig)

    # ------------------------------------------------------------------------------ recording
    def _reset_trial(self) -> None:
        self._t: list[float] = []
        self._catcher: list[np.ndarray] = []
        self._object: list[np.ndarray] = []
        self._t0 = 0.0
        self._matched_since: float | None = None
        self._caught_at: float | None = None
        self._law = object_law(self.config, self._direction()) if self.trial_index < self.config.n_trials else None

    def _direction(self) -> float:
        return float(self._directions[min(self.trial_index, self.config.n_trials - 1)])

    def _sample(self, t: float) -> None:
        if self._t and t <= self._t[-1]:
            return  # the clock has not advanced: a second sample would break strictly increasing stamps
        cfg = self.config
        catcher = self._mouse.copy()
        obj = self._law(t)[0]
        self._t.append(t)
        self._catcher.append(catcher)
        self._object.append(obj)
        if self.state == "moving_on":
            if t >= self._caught_at + cfg.after:
                self._finish("rendezvous")
            return
        if np.linalg.norm(obj - catcher) <= cfg.rendezvous_distance:
            if self._matched_since is None:
                self._matched_since = t
        else:
            self._matched_since = None
        if self._matched_since is not None and t - self._matched_since >= cfg.rendezvous_hold \
                and self._slow_enough():
            self._caught_at = t
            self.state = "moving_on"
            if cfg.after == 0:
                self._finish("rendezvous")
            return
        (x0, x1), (y0, y1) = cfg.xlim, cfg.ylim
        if not (x0 <= obj[0] <= x1 and y0 <= obj[1] <= y1):
            self._finish("left_workspace")
        elif t >= cfg.max_duration:
            self._finish("max_duration")

    def _slow_enough(self) -> bool:
        if self.config.rendezvous_speed is None:
            return True
        t = np.asarray(self._t)
        sel = t >= self._matched_since
        if np.count_nonzero(sel) < 2:
            return False
        rel = np.asarray(self._object)[sel] - np.asarray(self._catcher)[sel]
        # least-squares slope of each coordinate: robust to the jitter of single mouse samples
        tc = t[sel] - t[sel].mean()
        slope = tc @ (rel - rel.mean(axis=0)) / (tc @ tc)
        return float(np.linalg.norm(slope)) <= self.config.rendezvous_speed

    def _finish(self, reason: str) -> None:
        caught = reason == "rendezvous"
        if len(self._t) >= 3:
            demo = CatchDemonstration(np.asarray(self._t), np.asarray(self._catcher), np.asarray(self._object))
            self._trials.append(TrialRecord(self.trial_index, self._direction(), demo, caught,
                                            self._matched_since if caught else None, reason))
        self.state = "review"
        self._finished_reason = reason if len(self._t) >= 3 else "too_short"

    # -------------------------------------------------------------------------------- drawing
    def _build_axes(self) -> None:
        from matplotlib.patches import Circle

        cfg = self.config
        self.fig.clear()
        ax = self.fig.add_subplot(1, 1, 1)
        ax.set_xlim(*cfg.xlim)
        ax.set_ylim(*cfg.ylim)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        # pan/zoom would move the workspace under the subject's hand mid-trial
        ax.set_navigate(False)
        ax.add_patch(Circle(cfg.catcher_start, cfg.start_radius, color="0.7", zorder=1))
        (self._object_trace,) = ax.plot([], [], color="tab:red", lw=1, alpha=0.5)
        (self._catcher_trace,) = ax.plot([], [], color="tab:blue", lw=1, alpha=0.5)
        (self._object_dot,) = ax.plot(*cfg.object_start, "o", color="tab:red", ms=10, label="object")
        (self._catcher_dot,) = ax.plot(*cfg.catcher_start, "o", color="tab:blue", ms=7, label="catcher (mouse)")
        ax.legend(loc="upper right")
        self.ax = ax

    def _status_text(self) -> str:
        n = self.config.n_trials
        head = f"Trial {min(self.trial_index + 1, n)}/{n}, kept {len(self.demonstrations())} catches. "
        if self.state == "idle":
            if self._hint:
                return head + self._hint
            return head + "Click the grey start marker to start; then chase the red point."
        if self.state == "running":
            return head + "Catch the red point and move on with it."
        if self.state == "moving_on":
            return head + "Caught! Keep moving with it."
        if self.state == "review":
            msg = {"rendezvous": "Caught.", "max_duration": "Missed (time is up).",
                   "left_workspace": "Missed (the point left the workspace).",
                   "too_short": "Too short to keep."}[self._finished_reason]
            return head + msg + " n: next trial, r: redo, q: quit."
        if self.state == "finished":
            return head + "All trials done: press q or close the window to save."
        return head + "Quit."

    def _redraw(self) -> None:
        if self._t:
            o, c = np.asarray(self._object), np.asarray(self._catcher)
            self._object_trace.set_data(o[:, 0], o[:, 1])
            self._catcher_trace.set_data(c[:, 0], c[:, 1])
            self._object_dot.set_data([o[-1, 0]], [o[-1, 1]])
        else:
            self._object_trace.set_data([], [])
            self._catcher_trace.set_data([], [])
            self._object_dot.set_data([self.config.object_start[0]], [self.config.object_start[1]])
        if self._mouse is not None:
            self._catcher_dot.set_data([self._mouse[0]], [self._mouse[1]])
        self.ax.set_title(self._status_text(), fontsize=10)
        self.fig.canvas.draw_idle()


def _require_interactive_backend() -> None:
    import matplotlib

    backend = matplotlib.get_backend()
    if backend.lower() in _NON_INTERACTIVE_BACKENDS:
        raise UnavailableError(f"recording needs an interactive matplotlib backend (e.g. TkAgg or QtAgg), got "
                           f"{backend!r}; set MPLBACKEND or run where a display is available")


def _show(recorder: MouseRecorder) -> None:
    import matplotlib.pyplot as plt

    plt.show()  # blocks until the window is closed ('q' closes it)


def record_demonstrations(path, config: RecorderConfig | None = None, *, include_missed: bool = False) -> Path:
    """Open the recording window, run the session and save the demonstrations when it is closed.

    Parameters
    ----------
    path : str or path-like
        Output file, ``.npz`` or ``.csv`` (the format of :func:`save_demonstrations`).
    config : RecorderConfig, optional
        Session settings (defaults: ``RecorderConfig()``).
    include_missed : bool
        Also save the trials that ended without a rendezvous.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    ValueError
        If ``path`` does not end in ``.npz`` or ``.csv`` (checked before the window opens).
    FileNotFoundError
        If the directory of ``path`` does not exist (checked before the window opens).
    RuntimeError
        If matplotlib's backend cannot open a window.
    DemonstrationError
        If the window was closed before any demonstration was recorded.
    """
    path = Path(path)
    # check the output up front: a session is lost if saving fails once the window is closed
    if path.suffix not in (".npz", ".csv"):
        raise InvalidValueError(f"path must end in .npz or .csv, got {path.name!r}")
    check_output_file(path, what="path")  # a missing folder is created at the save; a file in the way is not
    if config is not None and not isinstance(config, RecorderConfig):
        raise InvalidTypeError(f"config must be a RecorderConfig or None, got {type(config).__name__}")
    _require_interactive_backend()
    import matplotlib.pyplot as plt

    # matplotlib's default key bindings use 'q' (close) and 'r' (reset view) too; keep ours only
    ours = {"n", "q", "r"}
    keymaps = {k: [b for b in v if b not in ours] for k, v in plt.rcParams.items() if k.startswith("keymap.")}
    with plt.rc_context(keymaps):
        recorder = MouseRecorder(config)
        try:
            _show(recorder)
        finally:
            recorder.close()
    return recorder.save(path, include_missed=include_missed)
