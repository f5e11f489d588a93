"""Headless tests of the interactive catching recorder.

The recorder is driven exactly as a GUI would drive it, minus the window: synthetic
``MouseEvent``/``KeyEvent`` objects go through ``fig.canvas.callbacks.process`` and the timer is
replaced by direct calls of ``tick`` with a scripted clock.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from matplotlib.backend_bases import KeyEvent, MouseEvent
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from seds_opt.catching import load_demonstrations
from seds_opt.catching import recorder as recorder_module
from seds_opt.catching.recorder import MouseRecorder, RecorderConfig, object_law, record_demonstrations
from seds_opt.exceptions import DemonstrationError

# 1/64 s is exact in binary, so the scripted clock's differences carry no round-off
RATE = 64.0
DT = 1.0 / RATE


class ScriptedClock:
    """A clock that only moves when the test says so (starts far from 0: only differences count)."""

    def __init__(self, start: float = 1000.0):
        self.now = start

    def __call__(self) -> float:
        return self.now

    def advance(self, dt: float) -> None:
        self.now += dt


def make_recorder(config=None, *, canvas_cls=None):
    clock = ScriptedClock()
    fig = Figure()
    if canvas_cls is not None:
        canvas_cls(fig)
    rec = MouseRecorder(config, fig=fig, clock=clock)
    return rec, clock


def send_mouse(rec, name, xy=None, *, pixel=None, button=None):
    """Feed a mouse event at data point ``xy`` (or raw canvas ``pixel``) to the recorder's figure."""
    x, y = rec.ax.transData.transform(xy) if pixel is None else pixel
    event = MouseEvent(name, rec.fig.canvas, x, y, button=button)
    rec.fig.canvas.callbacks.process(name, event)
    return event


def send_key(rec, key):
    rec.fig.canvas.callbacks.process("key_press_event", KeyEvent("key_press_event", rec.fig.canvas, key))


def chase(rec, clock, *, speed=0.4, max_ticks=2000):
    """Scripted chaser: head for the object at ``speed``, then sit on it; returns the fed positions.

    The fed position of sample k is the mouse position at the k-th tick (index 0: the starting click).
    """
    cfg = rec.config
    pos = np.asarray(cfg.catcher_start, dtype=float)
    law = object_law(cfg, cfg.trial_directions()[rec.trial_index])
    send_mouse(rec, "button_press_event", pos, button=1)
    fed = [rec.catcher_position]
    for k in range(1, max_ticks):
        if rec.state not in ("running", "moving_on"):
            break
        clock.advance(DT)
        target = law(k * DT)[0]
        gap = target - pos
        step = speed * DT
        pos = target.copy() if np.linalg.norm(gap) <= step else pos + step * gap / np.linalg.norm(gap)
        send_mouse(rec, "motion_notify_event", pos)
        fed.append(rec.catcher_position)
        rec.tick()
    return np.asarray(fed)


def base_config(**kw):
    defaults = dict(rate=RATE, object_start=(0.0, 0.4), object_speed=0.1, directions_deg=(0.0, 90.0),
                    catcher_start=(0.0, 0.0), rendezvous_distance=0.01, rendezvous_hold=0.2, after=0.3,
                    xlim=(-1.0, 1.0), ylim=(-0.5, 1.5), n_trials=2)
    return RecorderConfig(**{**defaults, **kw})


def test_scripted_catch_is_recorded_faithfully():
    cfg = base_config()
    rec, clock = make_recorder(cfg)
    assert rec.state == "idle"
    fed = chase(rec, clock)
    assert rec.state == "review"
    (trial,) = rec.trials
    assert trial.caught and trial.end_reason == "rendezvous" and trial.direction_deg == 0.0
    demo = trial.demo
    # time stamps: t = 0 at the click, then one per tick of the scripted clock
    np.testing.assert_allclose(demo.t, DT * np.arange(demo.t.size), atol=1e-9)
    # the catcher samples are the fed mouse positions in data coordinates (pixel round trip only)
    np.testing.assert_allclose(demo.catcher, fed[: demo.t.size], atol=1e-9)
    assert fed.shape[0] == demo.t.size
    # the object follows its law: constant velocity 0.1 m/s along +x from (0, 0.4)
    np.testing.assert_allclose(demo.object, np.array([0.0, 0.4]) + np.outer(demo.t, [0.1, 0.0]), atol=1e-12)
    # the trial ends `after` seconds after `rendezvous_hold` seconds of matching
    assert trial.rendezvous_time is not None
    assert np.linalg.norm(demo.object - demo.catcher, axis=1)[demo.t >= trial.rendezvous_time].max() <= 0.01
    t_end = trial.rendezvous_time + cfg.rendezvous_hold + cfg.after
    assert t_end <= demo.t[-1] < t_end + 2 * DT  # each of the two waits ends on the first tick past it
    assert rec.demonstrations() == [demo]


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_save_load_round_trip(tmp_path, suffix):
    rec, clock = make_recorder(base_config())
    chase(rec, clock)
    send_key(rec, "n")
    chase(rec, clock)
    assert [tr.direction_deg for tr in rec.trials] == [0.0, 90.0]
    out = rec.save(tmp_path / f"demos{suffix}")
    loaded = load_demonstrations(out)
    assert len(loaded) == 2
    for a, b in zip(loaded, rec.demonstrations(), strict=True):
        np.testing.assert_allclose(a.t, b.t, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(a.catcher, b.catcher, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(a.object, b.object, rtol=1e-9, atol=1e-12)
    # the second trial moved along +y
    np.testing.assert_allclose(loaded[1].object[:, 0], 0.0, atol=1e-12)


def test_events_outside_the_axes_are_ignored():
    rec, clock = make_recorder(base_config())
    # a click outside the axes does not start a trial
    assert send_mouse(rec, "button_press_event", pixel=(1, 1), button=1).inaxes is None
    assert rec.state == "idle"
    send_mouse(rec, "button_press_event", (0.0, 0.0), button=1)
    assert rec.state == "running"
    send_mouse(rec, "motion_notify_event", (0.05, 0.02))
    clock.advance(DT)
    rec.tick()
    send_mouse(rec, "motion_notify_event", pixel=(1, 1))  # left the axes: the last inside position holds
    clock.advance(DT)
    rec.tick()
    np.testing.assert_allclose(rec.current_samples()[1], [[0.0, 0.0], [0.05, 0.02], [0.05, 0.02]], atol=1e-9)


def test_trial_starts_only_on_the_start_marker_with_the_left_button():
    rec, _ = make_recorder(base_config(start_radius=0.02))
    send_mouse(rec, "button_press_event", (0.1, 0.1), button=1)
    assert rec.state == "idle" and "start marker" in rec.ax.get_title().lower()
    send_mouse(rec, "button_press_event", (0.01, 0.0), button=3)
    assert rec.state == "idle"
    send_mouse(rec, "button_press_event", (0.01, 0.0), button=1)
    assert rec.state == "running"


def test_keys_redo_next_and_quit():
    rec, clock = make_recorder(base_config(n_trials=2))
    chase(rec, clock)
    assert len(rec.trials) == 1
    send_key(rec, "r")  # redo: the trial is discarded, same trial again
    assert rec.state == "idle" and rec.trial_index == 0 and rec.trials == ()
    chase(rec, clock)
    send_key(rec, "n")
    assert rec.trial_index == 1 and rec.state == "idle"
    send_mouse(rec, "button_press_event", (0.0, 0.0), button=1)
    clock.advance(DT)
    rec.tick()
    send_key(rec, "r")  # redo from a running trial: nothing kept, trial 0 stays
    assert rec.state == "idle" and len(rec.trials) == 1 and rec.trials[0].index == 0
    chase(rec, clock)
    send_key(rec, "n")
    assert rec.state == "finished" and [tr.index for tr in rec.trials] == [0, 1]
    send_mouse(rec, "button_press_event", (0.0, 0.0), button=1)
    assert rec.state == "finished"
    send_key(rec, "q")
    assert rec.state == "quit" and len(rec.demonstrations()) == 2


def test_quit_during_a_trial_drops_it():
    rec, clock = make_recorder(base_config())
    send_mouse(rec, "button_press_event", (0.0, 0.0), button=1)
    for _ in range(5):
        clock.advance(DT)
        rec.tick()
    send_key(rec, "q")
    assert rec.state == "quit" and rec.trials == ()
    clock.advance(DT)
    rec.tick()  # a late timer tick after quitting records nothing
    assert rec.trials == ()


def test_misses_end_the_trial_and_are_not_saved_by_default(tmp_path):
    rec, clock = make_recorder(base_config(max_duration=0.5))
    send_mouse(rec, "button_press_event", (0.0, 0.0), button=1)
    while rec.state == "running":
        clock.advance(DT)
        rec.tick()  # the mouse never moves: no catch
    (trial,) = rec.trials
    assert not trial.caught and trial.end_reason == "max_duration" and trial.rendezvous_time is None
    assert trial.demo.t[-1] == 0.5
    assert rec.demonstrations() == [] and rec.demonstrations(include_missed=True) == [trial.demo]
    with pytest.raises(DemonstrationError, match="no caught trial"):
        rec.save(tmp_path / "none.npz")
    assert rec.save(tmp_path / "missed.npz", include_missed=True).exists()

    rec, clock = make_recorder(base_config(object_speed=1.0, xlim=(-0.5, 0.5)))
    send_mouse(rec, "button_press_event", (0.0, 0.0), button=1)
    while rec.state == "running":
        clock.advance(DT)
        rec.tick()
    assert rec.trials[0].end_reason == "left_workspace"
    assert rec.trials[0].demo.t[-1] == 33 * DT  # first sample past x = 0.5


def test_rendezvous_speed_rejects_passing_through():
    # the catcher waits on the object's path: the object is within 2 cm of it for 0.4 s
    for speed_limit, caught in ((None, True), (0.03, False)):
        cfg = base_config(rendezvous_distance=0.02, rendezvous_hold=0.1, rendezvous_speed=speed_limit,
                          object_start=(-0.2, 0.4), max_duration=4.0)
        rec, clock = make_recorder(cfg)
        send_mouse(rec, "button_press_event", (0.0, 0.0), button=1)
        send_mouse(rec, "motion_notify_event", (0.0, 0.4))
        while rec.state in ("running", "moving_on"):
            clock.advance(DT)
            rec.tick()
        assert rec.trials[0].caught is caught


def test_stalled_clock_adds_no_duplicate_time_stamp():
    rec, clock = make_recorder(base_config())
    send_mouse(rec, "button_press_event", (0.0, 0.0), button=1)
    rec.tick()  # same clock reading as the click
    clock.advance(DT)
    rec.tick()
    rec.tick()
    np.testing.assert_allclose(rec.current_samples()[0], [0.0, DT])


def test_object_laws():
    t = np.array([0.0, 0.5, 1.0, 2.0])
    rest = object_law(RecorderConfig(object_law="rest", object_start=(0.1, 0.2)), 30.0)(t)
    np.testing.assert_allclose(rest, np.tile([0.1, 0.2], (4, 1)))
    turn_cfg = RecorderConfig(object_law="sudden_turn", object_start=(0.0, 0.4), object_speed=0.2, turn_time=1.0,
                              turn_angle_deg=90.0)
    turn = object_law(turn_cfg, 0.0)(t)
    np.testing.assert_allclose(turn, [[0.0, 0.4], [0.1, 0.4], [0.2, 0.4], [0.2, 0.6]], atol=1e-12)
    line = object_law(RecorderConfig(object_speed=0.2), 90.0)(1.5)
    np.testing.assert_allclose(line, [[0.0, 0.7]], atol=1e-12)


def test_sudden_turn_trial_records_the_turn():
    cfg = base_config(object_law="sudden_turn", turn_time=0.5, turn_angle_deg=-90.0, directions_deg=(90.0,))
    rec, clock = make_recorder(cfg)
    chase(rec, clock)
    demo = rec.trials[0].demo
    np.testing.assert_allclose(demo.object, object_law(cfg, 90.0)(demo.t), atol=1e-12)
    late = demo.t > 0.5
    np.testing.assert_allclose(demo.object[late, 1], 0.45, atol=1e-12)  # heading +x after the turn


def test_directions_are_seeded_or_cycled():
    a = RecorderConfig(seed=3, n_trials=5, direction_range_deg=(0.0, 180.0)).trial_directions()
    b = RecorderConfig(seed=3, n_trials=5, direction_range_deg=(0.0, 180.0)).trial_directions()
    np.testing.assert_array_equal(a, b)
    assert np.all((a >= 0) & (a < 180))
    assert not np.array_equal(a, RecorderConfig(seed=4, n_trials=5).trial_directions())
    np.testing.assert_array_equal(RecorderConfig(directions_deg=(0, 45), n_trials=3).trial_directions(), [0, 45, 0])


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"rate": 0.0}, ValueError, "rate"),
        ({"rate": 5000.0}, ValueError, "rate"),
        ({"rate": "fast"}, TypeError, "rate"),
        ({"max_duration": -1.0}, ValueError, "max_duration"),
        ({"max_duration": 0.01, "rate": 50.0}, ValueError, "max_duration"),
        ({"object_start": (0.0, 0.1, 0.2)}, ValueError, "object_start"),
        ({"object_start": (5.0, 0.0)}, ValueError, "object_start .* outside the workspace"),
        ({"catcher_start": (0.0, -3.0)}, ValueError, "catcher_start"),
        ({"object_speed": -0.1}, ValueError, "object_speed"),
        ({"object_law": "spiral"}, ValueError, "object_law"),
        ({"directions_deg": ()}, ValueError, "directions_deg"),
        ({"directions_deg": (0.0, np.nan)}, ValueError, "directions_deg"),
        ({"direction_range_deg": (90.0, 10.0)}, ValueError, "direction_range_deg"),
        ({"turn_time": 0.0}, ValueError, "turn_time"),
        ({"turn_angle_deg": np.inf}, ValueError, "turn_angle_deg"),
        ({"start_radius": 0.0}, ValueError, "start_radius"),
        ({"rendezvous_distance": -0.01}, ValueError, "rendezvous_distance"),
        ({"rendezvous_hold": -1.0}, ValueError, "rendezvous_hold"),
        ({"rendezvous_speed": 0.0}, ValueError, "rendezvous_speed"),
        ({"after": -0.1}, ValueError, "after"),
        ({"xlim": (1.0, -1.0)}, ValueError, "xlim"),
        ({"ylim": (0.0,)}, ValueError, "ylim"),
        ({"n_trials": 0}, ValueError, "n_trials"),
        ({"n_trials": 2.5}, TypeError, "n_trials"),
        ({"seed": -1}, ValueError, "seed"),
    ],
)
def test_bad_config_raises_naming_the_argument(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        RecorderConfig(**kwargs)


def test_bad_recorder_arguments():
    with pytest.raises(TypeError, match="config"):
        MouseRecorder({"rate": 10}, fig=Figure())
    with pytest.raises(TypeError, match="clock"):
        MouseRecorder(fig=Figure(), clock=3.0)
    with pytest.raises(TypeError, match="fig"):
        MouseRecorder(fig="window")


def test_renders_on_an_agg_canvas():
    rec, clock = make_recorder(base_config(), canvas_cls=FigureCanvasAgg)
    send_mouse(rec, "button_press_event", (0.0, 0.0), button=1)
    for k in range(3):
        clock.advance(DT)
        send_mouse(rec, "motion_notify_event", (0.01 * k, 0.02 * k))
        rec.tick()
    rec.fig.canvas.draw()
    assert any(line.get_xydata().shape == (4, 2) for line in rec.ax.lines)  # the catcher's trace
    assert "Trial 1/2" in rec.ax.get_title()


def test_record_demonstrations_saves_when_the_window_closes(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    def fake_show(rec):
        # stands in for the blocking plt.show(): the "user" catches twice and presses q
        clock = ScriptedClock()
        rec._clock = clock
        # nobody looks at this window: skip Agg's full render on every tick, which is slow
        rec.fig.canvas.draw_idle = lambda *args, **kwargs: None
        chase(rec, clock)
        send_key(rec, "n")
        chase(rec, clock)
        send_key(rec, "q")

    monkeypatch.setattr(recorder_module, "_require_interactive_backend", lambda: None)
    monkeypatch.setattr(recorder_module, "_show", fake_show)
    out = record_demonstrations(tmp_path / "rec.npz", base_config())
    assert out == tmp_path / "rec.npz"
    assert len(load_demonstrations(out)) == 2
    assert plt.get_fignums() == []  # 'q' closed the window

    monkeypatch.setattr(recorder_module, "_show", lambda rec: plt.close(rec.fig))
    with pytest.raises(DemonstrationError, match="no caught trial"):
        record_demonstrations(tmp_path / "empty.npz", base_config())
    assert not (tmp_path / "empty.npz").exists()


def test_record_demonstrations_checks_before_opening_a_window(tmp_path):
    import matplotlib.pyplot as plt

    with pytest.raises(ValueError, match="path must end in .npz or .csv"):
        record_demonstrations(tmp_path / "demos.txt")
    (tmp_path / "blocker").write_text("a file, not a folder")
    with pytest.raises(OSError, match="is a file, not a folder"):
        record_demonstrations(tmp_path / "blocker" / "demos.npz")
    with pytest.raises(TypeError, match="config"):
        record_demonstrations(tmp_path / "demos.npz", config={"rate": 10})
    with pytest.raises(RuntimeError, match="interactive matplotlib backend"):
        record_demonstrations(tmp_path / "demos.npz")  # the test session runs on Agg
    assert plt.get_fignums() == []


def test_importing_the_recorder_does_not_import_matplotlib():
    code = "import sys, seds_opt.catching.recorder; sys.exit('matplotlib' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
