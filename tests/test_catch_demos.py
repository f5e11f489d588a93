"""Synthetic catching demonstrations (minimum-jerk OCP), the relative state, and the file format."""

from __future__ import annotations

import json

import numpy as np
import pytest

from seds_opt.catching import (
    CatchDemonstration,
    demonstrations_fan,
    load_demonstrations,
    minimum_jerk_catch,
    relative_states,
    save_demonstrations,
)
from seds_opt.exceptions import DemonstrationError, DimensionError
from seds_opt.seds import SEDS


@pytest.fixture(scope="module")
def demo():
    return minimum_jerk_catch([0.0, 0.0], [0.0, 0.4], [0.2, 0.0])


@pytest.fixture(scope="module")
def plain():
    return minimum_jerk_catch([0.0, 0.0], [0.0, 0.4], [0.2, 0.0], approach_distance=0.0, after=0.3)


def catch_index(d: CatchDemonstration) -> int:
    return int(np.flatnonzero(d.t <= d.t[-1] - 0.3 + 1e-9)[-1])


def test_plain_rendezvous_matches_position_and_velocity(plain):
    X, _ = relative_states(plain)
    k = catch_index(plain)
    assert np.max(np.abs(X[k:, :2])) < 1e-6  # relative position zero from the catch on
    assert np.max(np.abs(X[k + 2:, 2:])) < 1e-6  # ... and relative velocity
    v_c = np.gradient(plain.catcher, plain.t, axis=0)
    assert np.linalg.norm(v_c[0]) < 1e-2  # the catcher starts at rest
    # the human-like profile: the catcher overshoots the object's speed, then settles on it
    speed = np.linalg.norm(v_c, axis=1)
    assert speed.max() > 1.5 * 0.2 and abs(speed[-1] - 0.2) < 1e-6


def test_velocity_error_is_cancelled_before_contact(demo, plain):
    X, Xd = relative_states(demo)
    dist, rel_speed = np.linalg.norm(X[:, :2], axis=1), np.linalg.norm(X[:, 2:], axis=1)
    # closing phase: x_dot = -beta x (beta = 0.7) once inside the approach distance
    close = dist < 0.045
    assert close.sum() > 50
    assert np.allclose(X[close, 2:], -0.7 * X[close, :2], atol=2e-4)
    assert np.allclose(Xd[close, 2:], 0.49 * X[close, :2], atol=2e-3)
    # the demonstration ends at end_distance from the object, nearly matched
    assert 0.0009 < dist[-1] < 0.0011 and rel_speed[-1] < 1e-3
    # impulse at the 20 mm contact radius: a few per cent of the object's 0.2 m/s; the plain
    # minimum-jerk rendezvous closes both gaps together and hits far harder
    k = np.flatnonzero(dist < 0.02)[0]
    Xp, _ = relative_states(plain)
    kp = np.flatnonzero(np.linalg.norm(Xp[:, :2], axis=1) < 0.02)[0]
    assert rel_speed[k] < 0.015 < 0.3 * 0.2 < np.linalg.norm(Xp[kp, 2:])
    # the approach is continuous in position, velocity and acceleration at the hand-over
    v_c = np.gradient(demo.catcher, demo.t, axis=0)
    assert np.max(np.abs(np.diff(v_c, axis=0))) < 0.05


def test_larger_time_weight_catches_sooner():
    slow = minimum_jerk_catch([0, 0], [0, 0.4], [0.2, 0], time_weight=0.5)
    fast = minimum_jerk_catch([0, 0], [0, 0.4], [0.2, 0], time_weight=8.0)
    assert fast.t[-1] < slow.t[-1]


@pytest.mark.parametrize("angle", [0.0, 90.0, 180.0, 270.0])
def test_every_direction_solves(angle):
    v = 0.3 * np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle))])
    d = minimum_jerk_catch([0, 0], [0, 0.4], v, rate=25.0)
    assert np.linalg.norm(d.object[-1] - d.catcher[-1]) < 1.1e-3


def test_three_dimensional_catch():
    d = minimum_jerk_catch([0, 0, 0], [0.3, 0.2, 0.1], [0.0, -0.1, 0.05])
    X, _ = relative_states(d)
    assert X.shape[1] == 6 and np.max(np.linalg.norm(X[-1:, :3], axis=1)) < 1.1e-3


def test_bad_demonstrator_arguments():
    with pytest.raises(ValueError, match="end_distance"):
        minimum_jerk_catch([0, 0], [0, 0.4], [0.2, 0], end_distance=0.1)
    with pytest.raises(ValueError, match="within approach_distance"):
        minimum_jerk_catch([0, 0], [0, 0.01], [0.2, 0])
    with pytest.raises(ValueError, match="approach_rate"):
        minimum_jerk_catch([0, 0], [0, 0.4], [0.2, 0], approach_rate=0.0)


def test_relative_state_derivatives_match_the_polynomial():
    t = np.linspace(0, 1, 201)
    obj = np.column_stack([t**3, 2 * t])
    cat = np.column_stack([np.zeros_like(t), t**2])
    X, Xd = relative_states(CatchDemonstration(t, cat, obj))
    assert np.allclose(X[:, 2], 3 * t**2, atol=1e-4)  # second-order differences, also at the edges
    inner = slice(2, -2)  # the second derivative is a difference of differences: exact inside only
    assert np.allclose(Xd[inner, 2], 6 * t[inner], atol=1e-3)
    assert np.allclose(Xd[:, 2], 6 * t, atol=0.05)
    assert np.allclose(Xd[:, 3], -2.0, atol=1e-6)


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_round_trip(tmp_path, demo, suffix):
    other = minimum_jerk_catch([0.1, 0.0], [0.0, 0.4], [-0.1, 0.0])
    path = save_demonstrations(tmp_path / f"d{suffix}", [demo, other])
    back = load_demonstrations(path)
    assert len(back) == 2
    for a, b in zip([demo, other], back, strict=True):
        assert np.allclose(a.t, b.t, atol=1e-9) and np.allclose(a.catcher, b.catcher, atol=1e-9)
        assert np.allclose(a.object, b.object, atol=1e-9)


def test_bad_files(tmp_path, demo):
    p = tmp_path / "x.npz"
    np.savez(p, t_0=demo.t)
    with pytest.raises(DemonstrationError, match="missing 'meta'"):
        load_demonstrations(p)
    meta = json.dumps({"format": "other", "format_version": 1, "n_demos": 1, "n_dims": 2})
    np.savez(p, meta=np.array(meta), t_0=demo.t, catcher_0=demo.catcher, object_0=demo.object)
    with pytest.raises(DemonstrationError, match="expected format"):
        load_demonstrations(p)
    meta = json.dumps({"format": "seds_opt.catch_demos", "format_version": 1, "n_demos": 2, "n_dims": 2})
    np.savez(p, meta=np.array(meta), t_0=demo.t, catcher_0=demo.catcher, object_0=demo.object)
    with pytest.raises(DemonstrationError, match="demo 1 lacks"):
        load_demonstrations(p)
    bad_t = demo.t.copy()
    bad_t[5] = bad_t[4]
    meta = json.dumps({"format": "seds_opt.catch_demos", "format_version": 1, "n_demos": 1, "n_dims": 2})
    np.savez(p, meta=np.array(meta), t_0=bad_t, catcher_0=demo.catcher, object_0=demo.object)
    with pytest.raises(DemonstrationError, match="demo 0: time stamps must increase"):
        load_demonstrations(p)
    nan_c = demo.catcher.copy()
    nan_c[3, 1] = np.nan
    np.savez(p, meta=np.array(meta), t_0=demo.t, catcher_0=nan_c, object_0=demo.object)
    with pytest.raises(DemonstrationError, match="non-finite"):
        load_demonstrations(p)
    c = tmp_path / "x.csv"
    c.write_text("demo,t,c_0\n0,0,1\n")
    with pytest.raises(DemonstrationError, match="header must be"):
        load_demonstrations(c)
    c.write_text("demo,t,c_0,o_0\n0,0,1\n0,0.1,1,2\n")
    with pytest.raises(DemonstrationError, match="unreadable numbers|columns"):
        load_demonstrations(c)
    c.write_text("demo,t,c_0,o_0\n0,0,1,2\n0,0.1,1,2\n")
    with pytest.raises(DemonstrationError, match="at least 3 samples"):
        load_demonstrations(c)
    txt = tmp_path / "x.txt"
    txt.write_text("")
    with pytest.raises(ValueError, match=".npz or .csv"):
        load_demonstrations(txt)
    with pytest.raises(FileNotFoundError):
        load_demonstrations(tmp_path / "missing.npz")


def test_demonstration_validation():
    t = np.linspace(0, 1, 10)
    with pytest.raises(DimensionError, match="matching lengths"):
        CatchDemonstration(t, np.zeros((10, 2)), np.zeros((9, 2)))
    with pytest.raises(DemonstrationError, match="at least 3"):
        CatchDemonstration(t[:2], np.zeros((2, 2)), np.zeros((2, 2)))


def test_relative_state_seds_fit_in_4d_passes_its_certificate(assert_certified):
    demos = demonstrations_fan(speeds=(0.2,), directions_deg=(0.0, 90.0, 180.0), rate=10.0)
    pairs = [relative_states(d) for d in demos]
    X = np.vstack([a for a, _ in pairs])
    X_dot = np.vstack([b for _, b in pairs])
    est = SEDS(3).fit(X, X_dot, starts=np.array([a[0] for a, _ in pairs]))
    assert_certified(est)
    assert est.model_.n_dims == 4
