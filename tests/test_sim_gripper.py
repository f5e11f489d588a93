"""The physical catch: gripper contact, holding, the measured impulse, the physical stick and the tool point."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from seds_opt.exceptions import InvalidValueError
from seds_opt.sim.gripper import LEFT_FINGER, PALM, RIGHT_FINGER, GripperConfig, Hand
from seds_opt.sim.robot import ArmConfig, KatanaArm, forward_kinematics
from seds_opt.sim.scene import BALL_MASS, SceneConfig
from seds_opt.sim.world import CatchWorld


@pytest.fixture
def world():
    w = CatchWorld(with_camera=False, gripper=GripperConfig())
    yield w
    w.close()


def _approach(arm) -> np.ndarray:
    x, y, z, w = arm.tcp_pose()[1]
    return np.array([1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)])


def _tcp(arm) -> np.ndarray:
    """The TCP itself (between the finger tips), whatever the arm's tool offset."""
    return np.array(p.getLinkState(arm.body_id, arm.tcp_link_index, physicsClientId=arm.client_id)[0])


def _settle(world, frames: int) -> None:
    for _ in range(frames):
        world.arm.hold()
        world.advance()


def test_the_tool_point_has_its_own_jacobian_velocity_and_forward_kinematics():
    offset = (-0.012, 0.0, -0.006)
    cid = p.connect(p.DIRECT)
    try:
        p.setTimeStep(1 / 900, physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        arm = KatanaArm(cid, config=ArmConfig(tool_offset=offset))
        q = arm.joint_positions()
        np.testing.assert_allclose(arm.tcp_position(), forward_kinematics(q, offset), atol=1e-12)
        eps = 1e-6
        numeric = np.column_stack([(forward_kinematics(q + eps * e, offset) - forward_kinematics(q - eps * e, offset))
                                   / (2 * eps) for e in np.eye(5)])
        np.testing.assert_allclose(arm.jacobian(), numeric, atol=1e-8)
        arm.command_joint_velocity([0.3, -0.2, 0.1, 0.4, 0.5])
        arm.step_physics(1)
        np.testing.assert_allclose(arm.tcp_velocity(), arm.jacobian() @ arm.joint_velocities(), atol=1e-9)
        # the wrist roll moves the offset point (its z part), unlike the TCP on the roll axis
        assert np.linalg.norm(arm.jacobian()[:, 4]) > 1e-3
    finally:
        p.disconnect(cid)


def test_a_ball_released_between_the_closing_fingers_stays_in_the_hand(world):
    arm, hand, scene = world.arm, world.hand, world.scene
    grasp = arm.tcp_position()
    world.reset(held=lambda t: (grasp, np.zeros(3)))
    _settle(world, 5)
    hand.close(world.time)
    for _ in range(120):
        _settle(world, 1)
        if hand.holding:
            break
    assert hand.holding
    _settle(world, 6)  # the experimenter lets go once both fingers have held the ball for release_after
    assert not scene.is_held and not scene.on_physical_stick
    t_grasp = world.time
    _settle(world, 90)  # one second, gravity on
    assert hand.holding
    assert np.linalg.norm(scene.ball_state().position - arm.tcp_position()) < 0.004
    log = hand.log()
    assert set(np.unique(log.links)) <= {0, RIGHT_FINGER, LEFT_FINGER, RIGHT_FINGER | LEFT_FINGER,
                                         RIGHT_FINGER | LEFT_FINGER | PALM}
    # in the hand, the fingers carry the weight: the hand's impulse over the hold is m g t upwards
    impulse = log.impulse(t_grasp + 0.1, world.time)
    expected = BALL_MASS * 9.81 * (world.time - t_grasp - 0.1)
    assert impulse[2] == pytest.approx(expected, rel=0.02)


@pytest.fixture
def weightless():
    """A world without gravity: a thrown ball flies straight."""
    w = CatchWorld(with_camera=False, gripper=GripperConfig(), scene_config=SceneConfig(gravity=0.0))
    yield w
    w.close()


def test_a_ball_thrown_at_the_static_open_hand_bounces_off(weightless):
    world = weightless
    arm, hand, scene = world.arm, world.hand, world.scene
    _settle(world, 10)
    tcp, axis = _tcp(arm), _approach(arm)
    # Thrown along the approach axis into the open hand, at the palm; a straight flight (no gravity)
    # so that it reaches the palm wherever the hand points.
    v0 = -1.0 * axis
    scene.place_ball(tcp + 0.1 * axis, v0)
    hand.reset()
    _settle(world, 45)
    log = hand.log()
    intervals = log.intervals()
    assert len(intervals) >= 1 and intervals[0][1] < world.time - 0.05  # contact ended: a bounce
    assert not hand.holding
    assert float(log.ball_velocity[-1] @ axis) > 0.1  # thrown back out of the hand
    assert log.peak_force() > 0.0


@pytest.mark.parametrize("friction", [0.0, 1.0])
def test_the_impulse_of_the_contact_forces_is_the_momentum_change_in_a_scripted_collision(friction):
    with CatchWorld(with_camera=False, gripper=GripperConfig(finger_friction=friction),
                    scene_config=SceneConfig(gravity=0.0)) as w:
        arm, hand, scene = w.arm, w.hand, w.scene
        grasp, axis = arm.tcp_position(), _approach(arm)
        v0 = -0.6 * axis + np.array([0.0, 0.05, 0.0])  # obliquely: friction acts
        scene.place_ball(grasp + 0.15 * axis, v0)
        _settle(w, 60)
        log = hand.log()
        assert log.in_contact.any()
        impulse = log.impulse()
        change = BALL_MASS * (log.ball_velocity[-1] - v0)
        assert np.linalg.norm(change) > 1e-4
        np.testing.assert_allclose(impulse, change, atol=1e-6 * np.linalg.norm(change))


def test_the_momentum_balance_closes_with_gravity_the_table_and_the_stick(world):
    arm, hand = world.arm, world.hand
    grasp = arm.tcp_position()
    world.reset(held=lambda t: (grasp + np.array([0.05 * t, 0.0, 0.0]), np.array([0.05, 0.0, 0.0])))
    _settle(world, 20)
    hand.close(world.time)
    _settle(world, 120)
    log = hand.log()
    start, end = float(log.t[0]), float(log.t[-1])
    change = log.momentum_change(start, end)
    np.testing.assert_allclose(log.momentum_balance(start, end), change, atol=1e-9)
    with pytest.raises(InvalidValueError, match="does not cover"):
        log.momentum_change(start, end + 1.0)


def test_the_physical_stick_follows_its_path_and_gives_way_to_a_push(world):
    scene = world.scene
    path = lambda t: (np.array([0.45 + 0.1 * t, 0.1, 0.2]), np.array([0.1, 0.0, 0.0]))  # noqa: E731
    world.reset(held=path)
    _settle(world, 45)
    state = scene.ball_state()
    assert np.linalg.norm(state.position - path(world.time)[0]) < 1e-4
    assert np.linalg.norm(state.velocity - path(world.time)[1]) < 1e-3
    # the stick carries the weight: its force is m g up (the path does not accelerate)
    np.testing.assert_allclose(scene.stick_force(), [0.0, 0.0, BALL_MASS * 9.81], atol=1e-4)
    # a steady 10 mN sideways push moves the ball off the path by about F / k
    push = 0.01
    for _ in range(4 * 90):
        for _ in range(world.arm.n_substeps):
            t = world.time
            scene.move_stick(*path(t))
            world.scene.step(1, before_step=lambda: p.applyExternalForce(
                scene.ball_id, -1, [0.0, push, 0.0], scene.ball_state().position.tolist(), p.WORLD_FRAME,
                physicsClientId=world.client))
            world.time += world.scene.config.dt
    offset = scene.ball_state().position[1] - 0.1
    assert offset == pytest.approx(push / scene.config.stick_stiffness, rel=0.05)
    assert np.linalg.norm(scene.stick_force()) <= scene.config.stick_max_force


def test_an_episode_of_a_physical_catch_reports_its_contact_outcome():
    from dataclasses import replace

    from seds_opt.model import load_model
    from seds_opt.sim.camera import CameraConfig
    from seds_opt.sim.experiments import (
        ExperimentConfig,
        catch_outcome,
        default_model_path,
        physical_report_text,
        run_episode,
        summarize,
    )
    from seds_opt.sim.teacher import demo_arm_config

    cfg = ExperimentConfig(gripper=GripperConfig(), seed=0)
    arm_cfg = replace(demo_arm_config(), latency_steps=2)
    with CatchWorld(arm_config=arm_cfg, camera_config=CameraConfig(seed=0), gripper=cfg.gripper) as w:
        searches = []  # (window_only, searched the whole frame) of every detection, in order
        detect = w.detector.detect

        def recorded(depth, *, predicted=None, window_only=False):
            searches.append((window_only, predicted is None))
            return detect(depth, predicted=predicted, window_only=window_only)

        w.detector.detect = recorded
        ep = run_episode(w, "1", "learned", cfg, load_model(default_model_path()))
    out = catch_outcome(ep)
    assert out["caught"] is True and ep.closed_at is not None and ep.grasped_at > ep.closed_at
    # once the ball is held the detector looks at the grasp point only: no search of the whole frame
    held = ep.t > ep.grasped_at + ep.control_period
    assert len(searches) >= ep.t.size and held.sum() > 30
    assert all(only and not full for only, full in searches[-int(held.sum()):])
    assert out["momentum_balance_error"] < 1e-9
    assert out["impulse"] > 0 and out["peak_contact_force"] > 0 and out["contacts"] >= 1
    # the impulse split by the fingers on the ball adds up to it, and its one-finger phase lies in the window
    before, both, one_finger = ep.contact.impulse_by_fingers(out["first_contact_time"], ep.grasped_at)
    np.testing.assert_allclose(before + both, ep.contact.impulse(out["first_contact_time"], ep.grasped_at),
                               rtol=0, atol=1e-15)
    assert out["impulse_before_both_fingers"] == pytest.approx(np.linalg.norm(before), abs=1e-15)
    assert out["impulse_both_fingers"] == pytest.approx(np.linalg.norm(both), abs=1e-15) and np.any(both)
    assert 0 < out["one_finger_time"] < ep.grasped_at - out["first_contact_time"] + 1e-9
    # the episode ran hold_time past the closure, and the caught ball's centre is within a radius of the grasp point
    assert ep.t[-1] + ep.control_period == pytest.approx(ep.closed_at + cfg.gripper.hold_time, abs=0.02)
    assert ep.position_error[-1] < 0.02
    summary = summarize("1", ep, None, cfg, 2 / 90)
    assert summary["catch"]["learned"] == out and summary["settings"]["gripper"]["grasp_depth"] == 0.012
    text = physical_report_text({"1": [summary]}, command="seds-opt katana --physical")
    assert "| 1 | 0 | yes / – |" in text and "Caught: learned 1/1, baseline 0/1" in text
    with pytest.raises(InvalidValueError, match="physical catch"):
        physical_report_text({"1": [{k: v for k, v in summary.items() if k != "catch"}]}, command="x")
    from seds_opt.plotting import figure_bytes
    from seds_opt.sim.figures import experiment_figure, plot_contact_force

    assert len(plot_contact_force(ep)) >= 2  # the force curve and the closure line
    assert figure_bytes(experiment_figure("1", ep, None, cfg), dpi=40)[:4] == b"\x89PNG"


@pytest.mark.parametrize("kwargs, match", [
    ({"force": 0.0}, "force"),
    ({"force": -1.0}, "force"),
    ({"close_distance": -0.01}, "close_distance"),
    ({"close_speed": -0.01}, "close_speed"),
    ({"close_distance": 0.0}, "close_distance"),
    ({"open_angle": 0.5}, "open_angle"),
    ({"close_angle": 0.3, "open_angle": 0.2}, "close_angle"),
    ({"grasp_height": 0.02}, "grasp_height"),
    ({"grasp_depth": 0.1}, "grasp_depth"),
    ({"speed": 5.0}, "speed"),
    ({"finger_restitution": 1.5}, "finger_restitution"),
    ({"hold_time": 0.0}, "hold_time"),
    ({"pregrasp_distance": -0.1}, "pregrasp_distance"),
    ({"preclose_angle": 0.35}, "preclose_angle"),
    ({"preclose_angle": 0.0}, "preclose_angle"),
    ({"centring_time": -0.01}, "centring_time"),
    ({"release_after": -0.05}, "release_after"),
    ({"release_after": float("nan")}, "release_after"),
    ({"contact_force": 0.0}, "contact_force"),
    ({"contact_force": -0.005}, "contact_force"),
    ({"contact_force": 0.06}, "contact_force"),
    ({"squeeze_time": -0.01}, "squeeze_time"),
    ({"close_lead": -0.1}, "close_lead"),
    ({"close_lead": float("inf")}, "close_lead"),
])
def test_bad_gripper_settings_name_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GripperConfig(**kwargs)


def test_a_bad_ball_mass_or_restitution_is_refused(world):
    with pytest.raises(ValueError, match="ball_mass"):
        SceneConfig(ball_mass=0.0)
    with pytest.raises(ValueError, match="ball_mass"):
        SceneConfig(ball_mass=-0.0027)
    with pytest.raises(ValueError, match="ball_restitution"):
        SceneConfig(ball_restitution=1.2)
    with pytest.raises(ValueError, match="stick_max_force"):
        SceneConfig(stick_max_force=0.0)
    with pytest.raises(ValueError, match="stick_stiffness"):
        SceneConfig(stick_stiffness=-1.0)
    with pytest.raises(ValueError, match="ball_mass"):
        Hand(world.arm, world.scene.ball_id, ball_mass=0.0)
    with pytest.raises(TypeError, match="gripper"):
        CatchWorld(with_camera=False, gripper={"force": 1.0})
    with pytest.raises(TypeError, match="guarded"):
        GripperConfig(guarded=1)
    with pytest.raises(InvalidValueError, match="attach_stick"):
        world.scene.move_stick((0.4, 0.0, 0.2))


def test_moving_the_stick_by_hand_still_checks_its_arguments(world):
    world.scene.attach_stick((0.4, 0.0, 0.2))
    try:
        with pytest.raises(ValueError, match="position"):
            world.scene.move_stick((0.4, float("nan"), 0.2))
        with pytest.raises(ValueError, match="acceleration"):
            world.scene.move_stick((0.4, 0.0, 0.2), (0.0, 0.0, 0.0), (1.0, 2.0))
    finally:
        world.scene.release_ball()


def _closing_axis(arm) -> np.ndarray:
    """Unit vector from the left finger towards the right one (world frame)."""
    right, left = (np.array(p.getLinkState(arm.body_id, int(j), physicsClientId=arm.client_id)[0])
                   for j in arm.finger_indices)
    axis = right - left
    return axis / np.linalg.norm(axis)


def _close_on_offset_ball(gripper: GripperConfig, offset: float, frames: int = 150, after: float = 0.0):
    """Close on a ball held still on the physical stick ``offset`` m towards the right finger.

    Returns the world's hand and its contact log (``after`` s past the grasp, if there is one), the ball's lateral
    travel before the grasp (m), the finger angles per frame, and the offset the hand felt at the first frame with a
    lone finger's touch (or None).
    """
    with CatchWorld(with_camera=False, gripper=gripper) as w:
        arm, hand = w.arm, w.hand
        grasp, axis = arm.tcp_position(), _closing_axis(arm)
        w.reset(held=lambda t: (grasp + offset * axis, np.zeros(3)))
        _settle(w, 5)
        start = float(w.scene.ball_state().position @ axis)
        hand.close(w.time)
        angles, felt, travel = [], None, 0.0
        for _ in range(frames):
            _settle(w, 1)
            angles.append(hand.finger_angles())
            if felt is None and hand.tactile_centre() is not None:
                felt = (hand.tactile_centre() - grasp, hand.tactile_centre() - w.scene.ball_state().position,
                        hand.tactile_normal())
            if hand.held_at is None:
                travel = abs(float(w.scene.ball_state().position @ axis) - start)
            else:
                break
        if after > 0.0 and hand.held_at is not None:
            _settle(w, int(np.ceil(after * 90)) + 1)
        return hand, hand.log(), travel, np.array(angles), felt, axis


def test_a_guarded_closing_stops_the_first_finger_and_pinches_an_off_centre_ball():
    hand, log, travel, angles, felt, axis = _close_on_offset_ball(GripperConfig(), 0.005)
    assert hand.held_at is not None and hand.held_at > hand.closed_at
    # the right finger met the ball first and stayed where it touched while the left one came
    touched = int(np.flatnonzero(log.links & RIGHT_FINGER)[0])
    assert not log.links[touched] & LEFT_FINGER
    frame = int((log.t[touched] - hand.closed_at) * 90)
    assert np.ptp(angles[frame + 1:-1, 0]) < 2e-3
    assert travel < 0.001
    # the lone finger felt the ball's centre: 5 mm to the right of the grasp point, where the ball is
    np.testing.assert_allclose(felt[0], 0.005 * axis, atol=1.5e-3)
    assert np.linalg.norm(felt[1]) < 1e-3
    # from the right finger towards the ball, its face turned by the finger's angle (~0.07 rad)
    np.testing.assert_allclose(felt[2], -axis, atol=0.1)
    # without the guard the first finger pushes the ball across the hand before the second arrives
    unguarded, _, pushed, *_ = _close_on_offset_ball(GripperConfig(guarded=False), 0.005)
    assert unguarded.held_at is not None and pushed > 0.003


def test_the_second_finger_touches_lightly_and_the_squeeze_then_rises_to_the_holding_force():
    light = GripperConfig()
    lever = 0.062  # m, from the finger joint to the grasp point
    full_pair = 2 * light.force / lever  # both fingers' normal force at the holding cap, N
    hand, log, *_ = _close_on_offset_ball(light, 0.005, after=light.squeeze_time + 0.03)
    held_at = hand.held_at
    # the full cap all along
    full_hand, full, *_ = _close_on_offset_ball(GripperConfig(contact_force=None), 0.005, after=0.01)
    assert held_at is not None and full_hand.held_at is not None
    both, both_full = (np.flatnonzero((g.links & (RIGHT_FINGER | LEFT_FINGER)) == (RIGHT_FINGER | LEFT_FINGER))
                       for g in (log, full))
    # the right finger met the off-centre ball first and held it; the left one arrived with the light cap:
    # its impact (the finger's own momentum) and then a light press, against the full cap's at once
    assert log.links[np.flatnonzero(log.in_contact)[0]] == RIGHT_FINGER
    assert log.normal_force[both[0]] < 0.5 * full.normal_force[both_full[0]]
    assert log.normal_force[both[2]] < 0.25 * full.normal_force[both_full[2]]
    # after the squeeze time both fingers press with the holding cap
    late = both[log.t[both] > held_at + light.squeeze_time + 1e-3]
    np.testing.assert_allclose(np.median(log.normal_force[late]), full_pair, rtol=0.25)


def test_in_the_roll_the_light_second_touch_no_longer_drags_the_ball_into_the_table():
    from dataclasses import replace

    from seds_opt.model import load_model
    from seds_opt.sim.camera import CameraConfig
    from seds_opt.sim.experiments import ExperimentConfig, catch_outcome, default_model_path, run_episode
    from seds_opt.sim.teacher import demo_arm_config

    model, arm_cfg = load_model(default_model_path()), replace(demo_arm_config(), latency_steps=2)
    outcome = {}
    for name, gripper in (("light", GripperConfig()), ("full", GripperConfig(contact_force=None))):
        cfg = ExperimentConfig(gripper=gripper, seed=0)
        with CatchWorld(arm_config=arm_cfg, camera_config=CameraConfig(seed=0), gripper=gripper) as w:
            ep = run_episode(w, "roll", "learned", cfg, model)
        outcome[name] = catch_outcome(ep)
    light, full = outcome["light"], outcome["full"]
    assert light["caught"] and full["caught"]
    # with the full cap the grasp's steps pressed the ball down (friction, the table balancing it)
    assert full["impulse_both_fingers"] > 2 * light["impulse_both_fingers"]
    assert full["impulse"] - full["horizontal_impulse"] > 2 * (light["impulse"] - light["horizontal_impulse"])


def test_a_stopped_finger_closes_again_when_the_other_sweeps_past_the_ball_s_place():
    with CatchWorld(with_camera=False, gripper=GripperConfig()) as w:
        arm, hand = w.arm, w.hand
        grasp, axis = arm.tcp_position(), _closing_axis(arm)
        w.reset(held=lambda t: (grasp + (0.005 * axis if t < 0.43 else np.array([0.0, 0.0, 0.3])), np.zeros(3)))
        hand.close(w.time)
        _settle(w, 38)
        assert hand.log().in_contact.any() and np.ptp(hand.finger_angles()) > 0.02  # one stopped, one closing
        _settle(w, 60)  # the ball was taken away: the closing finger found nothing
        assert hand.held_at is None
        assert np.all(hand.finger_angles() < -0.1)  # both closed


def test_preclosing_narrows_only_an_open_hand(world):
    hand = world.hand
    world.reset(held=lambda t: (np.array([0.45, 0.1, 0.2]), np.zeros(3)))
    hand.preclose()
    _settle(world, 45)
    np.testing.assert_allclose(hand.finger_angles(), GripperConfig().preclose_angle, atol=2e-3)
    hand.close(world.time)
    hand.preclose()  # closing already: no effect
    _settle(world, 45)
    assert np.all(hand.finger_angles() < GripperConfig().approach_angle)


def test_the_experimenter_lets_go_of_the_stick_once_the_hand_has_held_the_ball_a_while():
    gripper = GripperConfig(release_after=0.05)
    with CatchWorld(with_camera=False, gripper=gripper) as w:
        grasp = w.arm.tcp_position()
        w.reset(held=lambda t: (grasp, np.zeros(3)))
        w.hand.close(w.time)
        states = []
        for _ in range(90):
            _settle(w, 1)
            states.append((w.time, w.hand.held_at, w.scene.on_physical_stick))
        held_at = w.hand.held_at
        assert held_at is not None and w.hand.holding
        on_stick = [(t, stick) for t, _, stick in states]
        assert all(stick for t, stick in on_stick if t < held_at + 0.05 - 0.012)
        assert not any(stick for t, stick in on_stick if t > held_at + 0.05 + 0.012)


def test_a_closing_that_meets_nothing_is_a_miss_and_a_grasp_is_not():
    with CatchWorld(with_camera=False, gripper=GripperConfig()) as w:
        hand = w.hand
        w.reset(held=lambda t: (np.array([0.45, 0.3, 0.3]), np.zeros(3)))  # far from the hand
        hand.close(w.time)
        assert not hand.missed()  # still closing
        _settle(w, 120)
        assert hand.missed() and hand.held_at is None
        hand.open()
        assert not hand.missed()
    with CatchWorld(with_camera=False, gripper=GripperConfig()) as w:
        grasp = w.arm.tcp_position()
        w.reset(held=lambda t: (grasp, np.zeros(3)))
        w.hand.close(w.time)
        _settle(w, 120)
        assert w.hand.holding and not w.hand.missed()


def test_in_the_world_the_ball_has_its_weight_and_the_stretched_arm_holds_itself():
    # The scene's gravity acts on the ball alone (pybullet's is off): the arm needs no compensation forces.
    with CatchWorld(with_camera=False, gripper=GripperConfig(), q0=np.zeros(5)) as w:
        start = w.scene.ramp_point(0.5) + np.array([0.0, 0.0, 0.3])
        w.reset(release=(start, np.zeros(3)))  # at rest, 30 cm above the ramp: 10 frames of free fall
        for _ in range(10):
            w.arm.hold()
            w.advance()
        g, t = w.scene.config.gravity, w.time
        np.testing.assert_allclose(w.scene.ball_state().velocity, [0.0, 0.0, -g * t], atol=1e-12)
        np.testing.assert_allclose(w.arm.joint_positions(), 0.0, atol=1e-6)


def test_pybullet_gravity_set_on_the_world_is_a_clear_error():
    with CatchWorld(with_camera=False, gripper=GripperConfig()) as w:
        w.reset(held=lambda t: (w.arm.tcp_position() + np.array([0.0, 0.0, 0.2]), np.zeros(3)))
        w.advance()
        p.setGravity(0, 0, -9.81, physicsClientId=w.client)
        with pytest.raises(ValueError, match="SceneConfig.gravity"):
            w.advance()


def test_the_impulse_phases_script_splits_a_catch_s_impulse(capsys):
    """scripts/impulse_phases.py on one episode: its two parts are the window's, so the total lies between
    their difference and their sum, and the one-finger phase is the window but its last steps."""
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "impulse_phases.py"
    spec = importlib.util.spec_from_file_location("impulse_phases", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    assert script.main(["--experiment", "roll", "--seeds", "0"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["seeds"]
    before, both, total = row["impulse_before_both"], row["impulse_both"], row["impulse"]
    assert row["caught"] and before > 0 and both > 0
    assert abs(before - both) - 1e-12 <= total <= before + both + 1e-12
    assert 0 < row["before_both"] <= row["window"] + 1e-9 and row["closure_to_first_contact"] > 0
    with pytest.raises(SystemExit):
        script.main(["--experiment", "roll", "--workers", "0"])


@pytest.mark.slow
def test_an_episode_is_the_same_after_another_in_the_same_world_as_in_a_fresh_one():
    # pybullet orders the contact pairs as earlier steps created them unless told to sort them: the
    # roll's baseline, seed 2, then caught with 1.46 mN·s after a learned episode and 0.60 in a fresh world
    from dataclasses import replace

    from seds_opt.model import load_model
    from seds_opt.sim.camera import CameraConfig
    from seds_opt.sim.experiments import ExperimentConfig, catch_outcome, default_model_path, run_episode
    from seds_opt.sim.teacher import demo_arm_config

    cfg = ExperimentConfig(gripper=GripperConfig(), seed=2)
    arm_cfg = replace(demo_arm_config(), latency_steps=2)

    def world():
        return CatchWorld(arm_config=arm_cfg, camera_config=CameraConfig(seed=2), gripper=cfg.gripper)

    with world() as w:
        run_episode(w, "roll", "learned", cfg, load_model(default_model_path()))
        after = run_episode(w, "roll", "baseline", cfg)
    with world() as w:
        fresh = run_episode(w, "roll", "baseline", cfg)
    assert catch_outcome(after)["first_contact_time"] is not None
    np.testing.assert_array_equal(after.contact.force, fresh.contact.force)
    np.testing.assert_array_equal(after.ball_velocity, fresh.ball_velocity)


@pytest.mark.slow
def test_a_standing_baseline_closes_ahead_of_the_rolling_ball_and_catches_it():
    # closing on the present distance, the fingers (0.4 s from open to the ball) close behind a ball
    # that rolls through the open hand; predicted close_lead ahead, they close around it
    from dataclasses import replace

    from seds_opt.sim.camera import CameraConfig
    from seds_opt.sim.experiments import ExperimentConfig, catch_outcome, run_episode
    from seds_opt.sim.teacher import demo_arm_config

    arm_cfg = replace(demo_arm_config(), latency_steps=2)
    out = {}
    for lead in (0.0, GripperConfig().close_lead):
        cfg = ExperimentConfig(gripper=GripperConfig(close_lead=lead), seed=0, baseline_after_intercept="stand")
        with CatchWorld(arm_config=arm_cfg, camera_config=CameraConfig(seed=0), gripper=cfg.gripper) as w:
            ep = run_episode(w, "roll", "baseline", cfg)
        out[lead] = (catch_outcome(ep), ep)
    (late, late_ep), (ahead, ahead_ep) = out[0.0], out[GripperConfig().close_lead]
    assert not late["caught"] and ahead["caught"]
    assert late_ep.closed_at is None or ahead_ep.closed_at < late_ep.closed_at
    # the hand stood: the ball met it at its own speed, not at a pursuer's
    assert ahead["ball_speed_at_first_contact"] > 0.05
    assert ahead["relative_speed_at_first_contact"] > 0.8 * ahead["ball_speed_at_first_contact"]
