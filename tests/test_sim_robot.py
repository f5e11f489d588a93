"""Tests of the simulated Katana 6M180 (seds_opt.sim.robot): URDF, kinematics, resolved-rate control, limits."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

p = pytest.importorskip("pybullet")

from seds_opt.exceptions import DimensionError  # noqa: E402
from seds_opt.sim.robot import (  # noqa: E402
    ARM_JOINT_NAMES,
    JOINT_ACCEL_LIMITS,
    JOINT_LOWER_LIMITS,
    JOINT_SPEED_LIMITS,
    JOINT_UPPER_LIMITS,
    READY_POSE,
    ArmConfig,
    KatanaArm,
    forward_kinematics,
    katana_urdf_path,
    limit_joint_velocity,
)

PHYSICS_RATE = 900.0
# pybullet's velocity motors track their target only up to about 5e-5 rad/s at constant speed and
# 7e-4 rad/s right after a velocity step (measured; more solver iterations do not change it), so the
# *measured* joint velocities are held to the limits within this tolerance; commands are held exactly.
SERVO_TOL = 1e-3



def _urdf_joints() -> dict:
    """Joints of the packaged URDF read from the file itself: name to type, parent, child, origin, axis, limit."""
    import xml.etree.ElementTree as ET

    joints = {}
    for j in ET.parse(katana_urdf_path()).getroot().iter("joint"):
        origin, axis, limit = j.find("origin"), j.find("axis"), j.find("limit")
        joints[j.get("name")] = {
            "type": j.get("type"), "parent": j.find("parent").get("link"), "child": j.find("child").get("link"),
            "xyz": np.array([float(v) for v in origin.get("xyz").split()]),
            "rpy": np.array([float(v) for v in origin.get("rpy").split()]),
            "axis": None if axis is None else np.array([float(v) for v in axis.get("xyz").split()]),
            "limit": None if limit is None else {k: float(limit.get(k)) for k in ("lower", "upper", "velocity")},
        }
    return joints


def _urdf_chain(tip: str = "katana_gripper_tool_frame") -> list[dict]:
    """The joints from the base link to ``tip``, base first."""
    by_child = {j["child"]: j for j in _urdf_joints().values()}
    chain, link = [], tip
    while link in by_child:
        chain.append(by_child[link])
        link = by_child[link]["parent"]
    return chain[::-1]


def _urdf_fk(q) -> np.ndarray:
    """TCP position from the URDF's own origins and axes (scipy rotations, independent of seds_opt's FK)."""
    from scipy.spatial.transform import Rotation

    T, k = np.eye(4), 0
    for j in _urdf_chain():
        step = np.eye(4)
        # URDF rpy: fixed-axis roll, pitch, yaw, i.e. R = Rz Ry Rx (scipy's extrinsic "xyz")
        step[:3, :3] = Rotation.from_euler("xyz", j["rpy"]).as_matrix()
        step[:3, 3] = j["xyz"]
        T = T @ step
        if j["type"] == "revolute":
            turn = np.eye(4)
            turn[:3, :3] = Rotation.from_rotvec(j["axis"] * q[k]).as_matrix()
            T, k = T @ turn, k + 1
    assert k == 5
    return T[:3, 3]


@pytest.fixture
def client():
    """A DIRECT pybullet client at 900 Hz with gravity, disconnected afterwards."""
    cid = p.connect(p.DIRECT)
    p.setTimeStep(1.0 / PHYSICS_RATE, physicsClientId=cid)
    p.setGravity(0.0, 0.0, -9.81, physicsClientId=cid)
    yield cid
    p.disconnect(physicsClientId=cid)


def _yaw_quaternion(yaw: float):
    return (0.0, 0.0, np.sin(0.5 * yaw), np.cos(0.5 * yaw))


# ----------------------------------------------------------------------------- URDF


def test_urdf_is_packaged_and_has_the_reference_joints(client):
    path = katana_urdf_path()
    assert path.is_file() and path.name == "katana_6m180.urdf"
    arm = KatanaArm(client)
    infos = [p.getJointInfo(arm.body_id, int(j), physicsClientId=client) for j in arm.joint_indices]
    assert [i[1].decode() for i in infos] == list(ARM_JOINT_NAMES)
    assert all(i[2] == p.JOINT_REVOLUTE for i in infos)
    n_revolute = sum(
        p.getJointInfo(arm.body_id, j, physicsClientId=client)[2] == p.JOINT_REVOLUTE
        for j in range(p.getNumJoints(arm.body_id, physicsClientId=client))
    )
    assert n_revolute == 5 + 2  # five arm joints and the two fingers
    # the module's limit constants are the file's, and pybullet loaded the same file
    limits = [_urdf_joints()[name]["limit"] for name in ARM_JOINT_NAMES]
    constants = {"lower": JOINT_LOWER_LIMITS, "upper": JOINT_UPPER_LIMITS, "velocity": JOINT_SPEED_LIMITS}
    for key, constant in constants.items():
        np.testing.assert_array_equal(constant, [lim[key] for lim in limits], err_msg=key)
    np.testing.assert_array_equal(arm.lower_limits, JOINT_LOWER_LIMITS)
    np.testing.assert_array_equal(arm.upper_limits, JOINT_UPPER_LIMITS)
    np.testing.assert_array_equal([i[11] for i in infos], JOINT_SPEED_LIMITS)
    np.testing.assert_allclose(arm.speed_limits, JOINT_SPEED_LIMITS)
    # 2 ticks/(10 ms)^2 converted: 2.454 rad/s^2 for 51200 ticks/rev, 1.323 for 94976.
    np.testing.assert_allclose(JOINT_ACCEL_LIMITS, [2.4544, 1.3231, 1.3231, 2.4544, 2.4544], atol=1e-4)
    # The URDF masses were taken over (beyond J2: 2.65 kg in the reference).
    masses = [p.getDynamicsInfo(arm.body_id, j, physicsClientId=client)[0] for j in range(1, 9)]
    assert sum(masses) == pytest.approx(2.65, abs=0.01)


# ----------------------------------------------------------------------- kinematics


def test_forward_kinematics_is_the_urdf_chain():
    rng = np.random.default_rng(4)
    for q in rng.uniform(JOINT_LOWER_LIMITS, JOINT_UPPER_LIMITS, size=(25, 5)):
        np.testing.assert_allclose(forward_kinematics(q), _urdf_fk(q), atol=1e-12)


def test_reach_is_the_sum_of_the_urdf_segments():
    # The lift joints J2-J4 (and the roll J5) share one plane; stretched (q = 0), the segments from the
    # J2 axis to the tool frame line up, so the TCP lies at their summed length, the farthest it gets.
    chain = _urdf_chain()
    shoulder = chain[0]["xyz"] + chain[1]["xyz"]  # the J2 axis: pan offset, then J2's own origin
    segments = sum(float(np.linalg.norm(j["xyz"])) for j in chain[2:])
    assert segments > 0.5  # a reach, not a sum of empty offsets
    reach = np.linalg.norm(forward_kinematics(np.zeros(5)) - shoulder)
    assert reach == pytest.approx(segments, abs=1e-12)
    q = np.random.default_rng(5).uniform(JOINT_LOWER_LIMITS, JOINT_UPPER_LIMITS, size=(500, 5))
    assert np.max(np.linalg.norm(forward_kinematics(q) - shoulder, axis=1)) <= segments + 1e-12


def test_forward_kinematics_matches_reference_poses(client):
    # Stretched zero pose: tool frame at (0.6318, 0, 0.2015); arm straight up: z = 0.8333.
    np.testing.assert_allclose(forward_kinematics(np.zeros(5)), [0.6318, 0.0, 0.2015], atol=1e-12)
    np.testing.assert_allclose(forward_kinematics([0, np.pi / 2, 0, 0, 0]), [0.0, 0.0, 0.8333], atol=1e-12)
    arm = KatanaArm(client)
    arm.reset(np.zeros(5))
    np.testing.assert_allclose(arm.tcp_position(), [0.6318, 0.0, 0.2015], atol=1e-12)
    arm.reset([0, np.pi / 2, 0, 0, 0])
    np.testing.assert_allclose(arm.tcp_position(), [0.0, 0.0, 0.8333], atol=1e-12)
    # Pan by 90 degrees turns the stretched arm onto +y; the wrist roll never moves the TCP.
    np.testing.assert_allclose(forward_kinematics([np.pi / 2, 0, 0, 0, 1.0]), [0.0, 0.6318, 0.2015], atol=1e-12)


def test_pybullet_tcp_equals_numpy_fk_with_a_moved_base(client):
    base, yaw = np.array([0.3, -0.2, 0.1]), 0.7
    arm = KatanaArm(client, base_position=base, base_orientation=_yaw_quaternion(yaw))
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    np.testing.assert_allclose(arm.base_rotation, R, atol=1e-15)
    rng = np.random.default_rng(0)
    qs = rng.uniform(arm.lower_limits, arm.upper_limits, size=(20, 5))
    batch = forward_kinematics(qs)
    assert batch.shape == (20, 3)
    for q, tcp_base in zip(qs, batch, strict=True):
        arm.reset(q)
        np.testing.assert_allclose(arm.joint_positions(), q, atol=1e-12)
        np.testing.assert_allclose(arm.tcp_position(), R @ tcp_base + base, atol=1e-10)


def test_jacobian_matches_finite_differences(client):
    yaw = -0.4
    arm = KatanaArm(client, base_position=(0.1, 0.2, 0.0), base_orientation=_yaw_quaternion(yaw))
    R = arm.base_rotation
    rng = np.random.default_rng(1)
    eps = 1e-6
    for _ in range(10):
        q = rng.uniform(arm.soft_lower_limits, arm.soft_upper_limits)
        q_before = arm.joint_positions()
        J = arm.jacobian(q)
        assert J.shape == (3, 5)
        # Evaluating at another configuration leaves the simulation untouched.
        np.testing.assert_array_equal(arm.joint_positions(), q_before)
        J_fd = np.column_stack(
            [R @ (forward_kinematics(q + eps * e) - forward_kinematics(q - eps * e)) / (2 * eps) for e in np.eye(5)]
        )
        np.testing.assert_allclose(J, J_fd, atol=1e-8)
        # The TCP lies on the wrist-roll axis.
        np.testing.assert_allclose(J[:, 4], 0.0, atol=1e-12)
    # At the current state, J q_dot is the TCP velocity pybullet reports.
    arm.reset(READY_POSE)
    for _ in range(20):
        arm.command_joint_velocity([0.3, -0.2, 0.25, 0.4, 0.1])
        arm.step_physics()
    q, qd = arm.joint_state()
    np.testing.assert_allclose(arm.tcp_velocity(), arm.jacobian() @ qd, atol=1e-9)


# -------------------------------------------------------------------------- control


def test_arm_holds_itself_against_gravity(client):
    arm = KatanaArm(client)
    arm.reset(np.zeros(5))  # stretched: the largest gravity load
    tau = arm.gravity_torques()
    assert tau[1] == pytest.approx(7.0, abs=0.3)  # far above the public 0.6 N·m effort of J2
    assert np.all(np.abs(tau) < arm.config.joint_max_force)
    for _ in range(90):
        arm.hold()
        arm.step_physics()
    np.testing.assert_allclose(arm.joint_positions(), 0.0, atol=1e-6)


def test_resolved_rate_reaches_a_target_point(client):
    arm = KatanaArm(client)
    start = arm.tcp_position()
    target = start + np.array([0.08, -0.06, -0.05])
    errors = []
    for _ in range(270):  # 3 s
        arm.command(np.zeros(3), target)
        arm.step_physics()
        errors.append(np.linalg.norm(arm.tcp_position() - target))
    assert errors[-1] < 1e-3, errors[-1]
    # No overshoot to speak of: the error shrinks to the target, never grows past 5 mm once below it.
    first = int(np.argmax(np.array(errors) < 5e-3))
    assert max(errors[first:]) < 6e-3


def test_resolved_rate_tracks_a_moving_reference(client):
    arm = KatanaArm(client)
    center = arm.tcp_position() + np.array([0.0, 0.05, 0.0])
    radius, omega, T = 0.05, 2.0, arm.config.control_period
    errors = []
    for k in range(360):  # 4 s, a circle at 0.1 m/s in the x-y plane, starting on it
        t = k * T  # the reference at the time the state is measured
        p_d = center + radius * np.array([np.sin(omega * t), -np.cos(omega * t), 0.0])
        v_d = radius * omega * np.array([np.cos(omega * t), np.sin(omega * t), 0.0])
        errors.append(np.linalg.norm(arm.tcp_position() - p_d))
        arm.command(v_d, p_d)
        arm.step_physics()
    errors = np.array(errors)
    # The start from rest costs a little lag (acceleration limit); after 1 s the error is sub-millimetre.
    assert errors[90:].max() < 1e-3, errors[90:].max()
    assert np.sqrt(np.mean(errors[90:] ** 2)) < 5e-4


def test_limits_are_never_exceeded(client):
    config = ArmConfig(nullspace_gain=0.0)
    arm = KatanaArm(client, config=config)
    T, n_sub = config.control_period, arm.n_substeps
    tol = 1e-9
    rng = np.random.default_rng(3)
    prev_qd = prev_cmd = np.zeros(5)
    n_at_limit = 0
    for k in range(450):  # 5 s of deliberately abusive commands
        if k < 150:
            # Joint velocities far beyond the limits, switching sign every 0.3 s, driving into the limits.
            if k % 27 == 0:
                qd_des = rng.choice([-1.0, 1.0], size=5) * 5.0
            cmd = arm.command_joint_velocity(qd_des)
        elif k < 300:
            cmd = arm.command(np.zeros(3), [0.0, 0.0, -0.5])  # unreachable: through the floor
        else:
            cmd = arm.command(rng.normal(size=3) * 3.0)  # random, huge TCP velocities
        assert np.all(np.abs(cmd.qd_commanded) <= arm.speed_limits + tol)
        assert np.all(np.abs(cmd.qd_commanded - prev_cmd) <= arm.accel_limits * T + tol)
        prev_cmd = cmd.qd_commanded
        for _ in range(n_sub):
            arm.compensate_gravity()
            p.stepSimulation(physicsClientId=client)
            q, qd = arm.joint_state()
            assert np.all(q >= arm.soft_lower_limits - 1e-4), (k, q - arm.soft_lower_limits)
            assert np.all(q <= arm.soft_upper_limits + 1e-4), (k, arm.soft_upper_limits - q)
            assert np.all((q > arm.lower_limits) & (q < arm.upper_limits))
            assert np.all(np.abs(qd) <= arm.speed_limits + SERVO_TOL), (k, qd)
        # The servo reached the command up to its tracking error, so the measured change of velocity
        # over the period is within the limit too.
        np.testing.assert_allclose(qd, cmd.qd_applied, atol=SERVO_TOL)
        assert np.all(np.abs(qd - prev_qd) <= arm.accel_limits * T + SERVO_TOL), k
        prev_qd = qd
        n_at_limit += int(np.any(np.minimum(q - arm.soft_lower_limits, arm.soft_upper_limits - q) < 0.01))
    assert n_at_limit > 20  # the episode did push joints up to their limits


def test_limiter_stops_a_joint_at_its_limit():
    # From rest towards a far goal: accelerate, cruise at the speed limit, brake onto the limit, stop.
    dt, a, v, upper = 1 / 90, 1.3, 1.2, 1.5
    q, qd, peak = 0.0, 0.0, 0.0
    for _ in range(400):
        new = limit_joint_velocity([10.0], [q], [qd], lower=[-1.0], upper=[upper], speed=[v], accel=[a], dt=dt)[0]
        assert abs(new - qd) <= a * dt + 1e-12
        assert abs(new) <= v
        qd, peak = new, max(peak, new)
        q += qd * dt
        assert q <= upper + 1e-12
    assert peak == pytest.approx(v)
    assert q == pytest.approx(upper, abs=1e-9) and abs(qd) < 1e-9
    # Joints keep their velocity ratio while accelerating.
    out = limit_joint_velocity(
        [1.0, 0.5], [0.0, 0.0], [0.0, 0.0], lower=[-2, -2], upper=[2, 2], speed=[2, 2], accel=[1.0, 1.0], dt=0.01
    )
    np.testing.assert_allclose(out, [0.01, 0.005])


def test_latency_delays_the_response_by_the_configured_steps(client):
    def response(latency):
        arm = KatanaArm(client, config=ArmConfig(latency_steps=latency))
        out = []
        for _ in range(12):
            arm.command_joint_velocity([0.5, 0.0, 0.0, 0.0, 0.0])
            arm.step_physics()
            out.append(arm.joint_velocities()[0])
        p.removeBody(arm.body_id, physicsClientId=client)
        return np.array(out)

    v0, v3 = response(0), response(3)
    assert v0[0] > 0
    np.testing.assert_array_equal(v3[:3], 0.0)
    np.testing.assert_allclose(v3[3:], v0[:-3], atol=1e-9)


def test_the_tcp_at_apply_is_where_the_queued_commands_take_it(client):
    # what a command computed now meets: the TCP after the queued commands ran, moving at the latest one
    arm = KatanaArm(client, config=ArmConfig(latency_steps=3))
    rng = np.random.default_rng(0)
    predicted, states = [], []
    for _ in range(40):
        predicted.append(arm.tcp_at_apply())  # before the command, as the catcher's loop asks
        arm.command(rng.uniform(-0.1, 0.1, 3))
        arm.step_physics()
        states.append((arm.tcp_position(), arm.tcp_velocity()))
    errors = []
    for k in range(10, 38):
        # the 3 queued commands run in periods k, k + 1 and k + 2; the last of them moves the TCP then
        (position, velocity), (p_true, v_true) = predicted[k], states[k + 2]
        errors.append((np.linalg.norm(position - p_true), np.linalg.norm(velocity - v_true)))
    errors = np.array(errors)
    # the servos follow their command within the period (measured: 1.7 um and 0.04 mm/s, the velocity
    # the command was resolved for against the TCP's a period on); the measured velocity, 3 periods
    # behind, is off by up to 17 mm/s
    assert errors[:, 0].max() < 1e-5 and errors[:, 1].max() < 1e-3, errors.max(axis=0)
    lagging = max(np.linalg.norm(states[k - 1][1] - states[k + 2][1]) for k in range(10, 38))
    assert errors[:, 1].max() < 0.1 * lagging
    p.removeBody(arm.body_id, physicsClientId=client)
    # without latency it is the measured state (the kinematics' position, at rest)
    arm = KatanaArm(client, config=ArmConfig(latency_steps=0))
    position, velocity = arm.tcp_at_apply()
    np.testing.assert_allclose(position, arm.tcp_position(), atol=1e-12)
    np.testing.assert_allclose(velocity, arm.tcp_velocity(), atol=1e-12)
    p.removeBody(arm.body_id, physicsClientId=client)


def test_the_tcp_at_apply_is_the_same_compiled_and_in_numpy(client):
    out = {}
    for implementation in ("compiled", "numpy"):
        arm = KatanaArm(client, config=ArmConfig(latency_steps=2, implementation=implementation))
        rng, states = np.random.default_rng(4), []
        for _ in range(15):
            states.append(arm.tcp_at_apply())
            arm.command(rng.uniform(-0.1, 0.1, 3))
            arm.step_physics()
        out[implementation] = np.array([np.r_[p_, v_] for p_, v_ in states])
        p.removeBody(arm.body_id, physicsClientId=client)
    np.testing.assert_allclose(out["compiled"], out["numpy"], atol=1e-9)


def test_an_acceleration_commanded_on_the_state_at_apply_is_realised(client):
    # the consistent catcher's plant: each period the state its commands reach plus an acceleration;
    # the TCP must then accelerate at that rate, not at half of it
    from seds_opt.catching.control import Setpoint
    from seds_opt.sim.experiments import _arm_command, catcher_state_at_apply

    a = np.array([0.05, -0.03, 0.02])
    slopes = {}
    for half_step in (True, False):
        arm = KatanaArm(client, config=ArmConfig(latency_steps=2))
        T, last, velocities = arm.config.control_period, np.zeros(3), []
        for _ in range(60):
            state = arm.state()
            position, velocity = catcher_state_at_apply(arm, state, last if half_step else np.zeros(3))
            _arm_command(arm, Setpoint(position, velocity, a), T, state)
            last = a
            arm.step_physics()
            velocities.append(arm.tcp_velocity())
        p.removeBody(arm.body_id, physicsClientId=client)
        v = np.array(velocities)
        slopes[half_step] = (v[50] - v[20]) / (30 * T)
    np.testing.assert_allclose(slopes[True], a, rtol=0.02)  # measured within 0.8 %
    np.testing.assert_allclose(slopes[False], 0.5 * a, rtol=0.05)  # the command alone as the velocity


def test_latency_compensated_position_loop_still_converges(client):
    arm = KatanaArm(client, config=ArmConfig(latency_steps=4))
    target = arm.tcp_position() + np.array([0.0, 0.06, 0.04])
    for _ in range(270):
        arm.command(np.zeros(3), target)
        arm.step_physics()
    assert np.linalg.norm(arm.tcp_position() - target) < 1e-3


def test_episode_runs_faster_than_real_time(client):
    arm = KatanaArm(client)
    target = arm.tcp_position() + np.array([0.05, 0.05, 0.0])
    t0 = time.perf_counter()
    for _ in range(90):  # 1 s simulated
        arm.command(np.zeros(3), target)
        arm.step_physics()
    assert time.perf_counter() - t0 < 1.0


# ------------------------------------------------------------------ bad arguments


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"control_rate": 0}, ValueError, "control_rate"),
        ({"latency_steps": -1}, ValueError, "latency_steps"),
        ({"latency_steps": 1.5}, TypeError, "latency_steps"),
        ({"speed_scale": 1.5}, ValueError, "speed_scale"),
        ({"limit_margin": 2.0}, ValueError, "limit_margin"),
        ({"max_force": (1.0, 2.0)}, DimensionError, "max_force"),
        ({"max_force": -1.0}, ValueError, "max_force"),
        ({"rest_posture": (0.0,) * 4}, DimensionError, "rest_posture"),
        ({"gripper_opening": 1.0}, ValueError, "gripper_opening"),
        ({"gravity_compensation": "yes"}, TypeError, "gravity_compensation"),
    ],
)
def test_bad_config_raises(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        ArmConfig(**kwargs)


def test_config_is_frozen_and_normalises_forces():
    cfg = ArmConfig(max_force=12.0)
    np.testing.assert_array_equal(cfg.joint_max_force, [12.0] * 5)
    with pytest.raises(AttributeError):
        cfg.latency_steps = 2


def test_bad_arm_arguments_raise(client):
    with pytest.raises(TypeError, match="client_id"):
        KatanaArm("0")
    with pytest.raises(ValueError, match="client_id 999"):
        KatanaArm(999)
    with pytest.raises(TypeError, match="config"):
        KatanaArm(client, config={"latency_steps": 1})
    with pytest.raises(DimensionError, match="base_position"):
        KatanaArm(client, base_position=(0.0, 0.0))
    with pytest.raises(ValueError, match="base_orientation"):
        KatanaArm(client, base_orientation=(0.0, 0.0, 0.0, 0.0))
    arm = KatanaArm(client)
    with pytest.raises(ValueError, match=r"q\[1\]"):
        arm.reset([0.0, 3.0, 0.0, 0.0, 0.0])
    with pytest.raises(DimensionError, match="v_d"):
        arm.command([0.0, 0.0])
    with pytest.raises(DimensionError, match="p_d"):
        arm.command([0.0, 0.0, 0.0], [1.0])
    with pytest.raises(ValueError, match="qd"):
        arm.command_joint_velocity([np.nan] * 5)
    with pytest.raises(DimensionError, match="q must"):
        forward_kinematics(np.zeros(4))


def test_physics_rate_must_be_a_multiple_of_the_control_rate(client):
    p.setTimeStep(1.0 / 240.0, physicsClientId=client)
    with pytest.raises(ValueError, match="control_rate"):
        KatanaArm(client)
    KatanaArm(client, config=ArmConfig(control_rate=80.0))  # 240 = 3 x 80 is fine


def test_sim_package_import_does_not_load_pybullet():
    code = "import sys, seds_opt.sim; print('pybullet' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("tool", [(0.0, 0.0, 0.0), (-0.012, 0.004, 0.0)])
def test_tcp_state_is_tcp_position_and_tcp_velocity(client, tool):
    from seds_opt.sim.robot import ArmConfig

    arm = KatanaArm(client, config=ArmConfig(tool_offset=tool))
    arm.command_joint_velocity([0.3, -0.2, 0.4, 0.5, -0.6])
    for _ in range(30):
        p.stepSimulation(physicsClientId=client)
    position, velocity = arm.tcp_state()
    np.testing.assert_array_equal(position, arm.tcp_position())
    np.testing.assert_array_equal(velocity, arm.tcp_velocity())
    assert np.linalg.norm(velocity) > 1e-3  # moving: the velocity is compared, not two zeros
    state = arm.state()  # the loop's one read a period: the same numbers
    np.testing.assert_array_equal(state.tcp, position)
    np.testing.assert_array_equal(state.tcp_velocity, velocity)
    np.testing.assert_array_equal(state.q, arm.joint_positions())
    np.testing.assert_array_equal(state.orientation, arm.tcp_pose()[1])


@pytest.mark.parametrize("implementation", ["compiled", "numpy"])
@pytest.mark.parametrize("latency_steps", [0, 2])
def test_command_from_a_state_read_once_equals_the_command_that_reads_it(client, implementation, latency_steps):
    """Two worlds alike, one arm commanded from ``state()`` read before the command, the other querying
    pybullet itself: the same joint commands, period after period, moving and braking."""
    from seds_opt.sim.robot import ArmConfig

    cfg = ArmConfig(implementation=implementation, latency_steps=latency_steps, predict_latency=latency_steps == 0)
    other = p.connect(p.DIRECT)
    try:
        p.setTimeStep(1.0 / PHYSICS_RATE, physicsClientId=other)
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=other)
        arms = [KatanaArm(cid, config=cfg) for cid in (client, other)]
        rng = np.random.default_rng(4)
        for k in range(60):
            state = arms[0].state()
            v, target = rng.normal(0.0, 0.1, 3), state.tcp + 0.01 * rng.normal(size=3)
            if k % 20 == 19:
                a, b = arms[0].hold(state=state), arms[1].hold()
            else:
                a, b = arms[0].command(v, target, state=state), arms[1].command(v, target)
            np.testing.assert_array_equal(a.qd_commanded, b.qd_commanded)
            for arm in arms:
                arm.step_physics()
        assert np.abs(arms[0].joint_velocities()).max() > 0.05  # it moved: commands were compared, not zeros
        with pytest.raises(TypeError, match="state must be an ArmState"):
            arms[0].command(np.zeros(3), state=(np.zeros(5), np.zeros(3)))
    finally:
        p.disconnect(physicsClientId=other)
