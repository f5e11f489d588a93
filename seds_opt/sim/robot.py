"""The simulated Katana 6M180 arm in pybullet and its resolved-rate joint-velocity control.

The arm is our own primitive-shape URDF (``seds_opt/resources/katana/katana_6m180.urdf``) carrying the
public Katana numbers: joint origins, joint position and speed limits, link masses. Five revolute arm
joints position the tool centre point (TCP); the gripper and the TCP lie on the wrist-roll axis, so the
wrist roll (J5) never moves the TCP and the position task has a two-dimensional null space.

Actuator model (why not the URDF efforts)
-----------------------------------------
The public effort limits (1.5 ... 0.01 N·m) come from a Gazebo model with gravity switched off on the
arm links; with gravity on, the stretched arm needs about 7.0 N·m at J2 and 2.9 N·m at J3, so motors
with those efforts collapse. The real Katana's geared motors run under their own position/velocity
controllers and do hold the arm. We model each joint as

* **gravity compensation**: before every physics step, :meth:`KatanaArm.compensate_gravity` applies
  ``-m_i g`` at the centre of mass of every arm link (the Gazebo model's ``turnGravityOff``, and the
  same as an exact feed-forward ``g(q)`` at the joints). The world's gravity stays on for everything
  else, and a payload or a contact still loads the servos;
* plus an **ideal velocity servo**: pybullet ``VELOCITY_CONTROL`` tracking the commanded joint velocity
  with a torque cap ``ArmConfig.max_force`` (default 30 N·m per joint, over four times the worst
  gravity torque, so the arm also holds itself if compensation is skipped).

Why both: pybullet solves the velocity motors iteratively (50 solver iterations by default), and under
the full gravity load the chain does not converge: holding the stretched arm, J3 sagged at 0.04 rad/s
(0.11 rad in 3 s) whatever the torque cap; 200 iterations still left 0.002 rad/s and cost 3x the time.
With the compensation the servo carries no static load and the drift is zero to 1e-6 rad.
Compensation forces last one physics step: :meth:`KatanaArm.step_physics` applies them, and a scene
that calls ``stepSimulation`` itself must call :meth:`KatanaArm.compensate_gravity` before each step.
The catching scene (:class:`seds_opt.sim.scene.Scene`) gets the same physics more cheaply: it turns
pybullet's gravity off and applies the ball's weight itself, so there the arm has nothing to cancel.

What pybullet does *not* enforce for velocity motors is the joint speed limit, nor any acceleration
limit: both, and soft joint position limits, are enforced here in Python by
:func:`limit_joint_velocity` before a command is sent.

Acceleration is limited per control period: consecutive commanded joint velocities differ by at most
``a_max / control_rate``. This is how the Katana's own controller defines it (KNI's
``KNI_MAX_ACCELERATION`` is in encoder ticks per (10 ms)², i.e. a velocity change per 10-ms controller
cycle); inside a period the servo reaches the new velocity within one physics step.

Conventions: positions in metres and in the world frame unless a function says "base frame"; joint
angles in radians in the URDF convention (not KNI's); quaternions ``(x, y, z, w)`` as in pybullet. Every
pybullet call passes ``physicsClientId``; this module never connects or disconnects a client. Lists,
never numpy arrays, go to ``calculateJacobian`` and ``calculateInverseDynamics`` (numpy arguments
segfault pybullet 3.2.7).
"""

from __future__ import annotations

import collections
import importlib.resources
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pybullet as p

from .._validation import as_1d_float, check_choice, check_int, check_positive
from ..exceptions import DimensionError, InputFileNotFoundError, InvalidTypeError, InvalidValueError

__all__ = [
    "ARM_JOINT_NAMES",
    "FINGER_JOINT_NAMES",
    "TCP_LINK_NAME",
    "JOINT_LOWER_LIMITS",
    "JOINT_UPPER_LIMITS",
    "JOINT_SPEED_LIMITS",
    "JOINT_ACCEL_LIMITS",
    "READY_POSE",
    "ArmConfig",
    "ArmCommand",
    "ArmState",
    "KatanaArm",
    "katana_urdf_path",
    "forward_kinematics",
    "dls_joint_velocity",
    "limit_joint_velocity",
]

N_ARM_JOINTS = 5

ARM_JOINT_NAMES = (
    "katana_motor1_pan_joint",
    "katana_motor2_lift_joint",
    "katana_motor3_lift_joint",
    "katana_motor4_lift_joint",
    "katana_motor5_wrist_roll_joint",
)
FINGER_JOINT_NAMES = ("katana_r_finger_joint", "katana_l_finger_joint")
TCP_LINK_NAME = "katana_gripper_tool_frame"

#: Joint position limits (rad), from KNI ``GetEncoderMinPos/MaxPos`` in the URDF convention.
JOINT_LOWER_LIMITS = np.array([-3.025528, -0.135228, -2.221804, -2.033309, -2.993240])
JOINT_UPPER_LIMITS = np.array([2.891097, 2.168572, 2.054223, 1.876133, 2.870985])
#: Joint speed limits (rad/s): 180 encoder ticks per 10 ms (``KNI_MAX_VELOCITY``).
JOINT_SPEED_LIMITS = np.array([2.208932, 1.190799, 1.190799, 2.208932, 2.208932])
#: Joint acceleration limits (rad/s²): 2 ticks per (10 ms)² (``KNI_MAX_ACCELERATION``), with 51200 ticks
#: per revolution on J1, J4, J5 and 94976 on J2, J3 (the tick count behind the J3 speed limit too).
#: The ROS driver's log prints twice these values; ``ArmConfig(accel_scale=2.0)`` reproduces those.
JOINT_ACCEL_LIMITS = 2.0e4 * 2.0 * np.pi / np.array([51200.0, 94976.0, 94976.0, 51200.0, 51200.0])

#: A bent, well-conditioned start pose: TCP about 0.39 m in front of and 0.27 m above the base plate,
#: gripper pointing down and forward. (The stretched zero pose is singular.)
READY_POSE = np.array([0.0, 1.3, -1.3, -1.2, 0.0])

_HALF_PI = 0.5 * np.pi
# Joint origins (xyz, rpy) of J1..J5 in their parent link and of the tool frame in the wrist-roll link,
# as in the URDF; they drive the numpy forward kinematics that cross-checks pybullet.
_JOINT_ORIGINS = (
    ((0.0, 0.0, 0.2015), (0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (_HALF_PI, 0.0, 0.0)),
    ((0.19, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((0.139, 0.0, 0.0), (np.pi, 0.0, 0.0)),
    ((0.1523, 0.0, 0.0), (_HALF_PI, 0.0, -_HALF_PI)),
)
_TCP_ORIGIN = ((0.0, 0.0, -0.1505), (0.0, _HALF_PI, 0.0))


def katana_urdf_path() -> Path:
    """Path of the packaged Katana 6M180 URDF.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    FileNotFoundError
        If the file is missing from the installation (package data not installed).
    """
    path = importlib.resources.files("seds_opt") / "resources" / "katana" / "katana_6m180.urdf"
    if not path.is_file():
        raise InputFileNotFoundError(
            f"the Katana URDF is missing at {path}; the package data 'resources/katana/*' was not installed"
        )
    # pybullet needs a real file name; a zipped install would need importlib.resources.as_file.
    return Path(str(path))


def _origin_matrix(xyz, rpy) -> np.ndarray:
    """Homogeneous transform (4, 4) of a URDF ``<origin>``: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, pt, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(pt), math.sin(pt), math.cos(y), math.sin(y)
    T = np.eye(4)
    T[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    T[:3, 3] = xyz
    return T


def _quaternion_matrix(quat) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion ``(x, y, z, w)``, in double precision."""
    x, y, z, w = quat
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


_ORIGIN_MATRICES = tuple(_origin_matrix(*o) for o in _JOINT_ORIGINS)


def _rot_z(angle: float) -> np.ndarray:
    """Homogeneous rotation (4, 4) about z."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])

_TCP_MATRIX = _origin_matrix(*_TCP_ORIGIN)


def _tool_matrix(tool_offset) -> np.ndarray:
    """Transform (4, 4) from the wrist-roll link to a point ``tool_offset`` (3,) of the TCP frame."""
    offset = np.eye(4)
    offset[:3, 3] = as_1d_float(tool_offset, "tool_offset", length=3)
    return _TCP_MATRIX @ offset


def forward_kinematics(q, tool_offset=None) -> np.ndarray:
    """TCP position (or a point fixed to the TCP frame) in the base frame, in numpy from the URDF joint origins.

    It does not touch pybullet, so it evaluates any configuration without disturbing a simulation.

    Parameters
    ----------
    q : array-like of shape (5,) or (n, 5)
        Arm joint angles (rad).
    tool_offset : array-like of shape (3,), optional
        A point in the TCP frame (m; x is the approach axis); default the TCP itself.

    Returns
    -------
    ndarray of shape (3,) or (n, 3)
        Position (m) of the TCP (or of ``tool_offset``) in the frame of ``katana_base_link``.

    Examples
    --------
    >>> (forward_kinematics([0, 0, 0, 0, 0]).round(4) + 0.0).tolist()
    [0.6318, 0.0, 0.2015]
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (N_ARM_JOINTS,) or q.ndim > 2:
        raise DimensionError(f"q must have shape (5,) or (n, 5), got {q.shape}")
    tool = _TCP_MATRIX if tool_offset is None else _tool_matrix(tool_offset)
    if q.ndim == 1:  # one configuration (the controller's Smith predictor, every period): no batch arrays
        T = _ORIGIN_MATRICES[0] @ _rot_z(q[0])
        for j in range(1, N_ARM_JOINTS):
            T = T @ _ORIGIN_MATRICES[j] @ _rot_z(q[j])
        return T[:3, :3] @ tool[:3, 3] + T[:3, 3]
    qb = np.atleast_2d(q)
    T = np.broadcast_to(np.eye(4), (qb.shape[0], 4, 4)).copy()
    for j, origin in enumerate(_ORIGIN_MATRICES):
        c, s = np.cos(qb[:, j]), np.sin(qb[:, j])
        Rz = np.zeros((qb.shape[0], 4, 4))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1] = c, -s, s, c
        Rz[:, 2, 2] = Rz[:, 3, 3] = 1.0
        T = T @ origin @ Rz
    tcp = (T @ tool)[:, :3, 3]
    return tcp[0] if q.ndim == 1 else tcp


def dls_joint_velocity(
    J, v, *, damping: float, threshold: float, nullspace_velocity=None
) -> tuple[np.ndarray, float]:
    """Damped-least-squares joint velocity for a TCP velocity, with damping that grows near singularities.

    .. math::

        \\dot q = J^T (J J^T + \\lambda^2 I)^{-1} v + (I - J^+_\\lambda J)\\, \\dot q_0,
        \\qquad
        \\lambda^2 = \\begin{cases} 0 & \\sigma_{min} \\ge \\epsilon \\\\
        \\lambda_{max}^2 \\left(1 - (\\sigma_{min}/\\epsilon)^2\\right) & \\text{otherwise}\\end{cases}

    The adaptive rule (Nakamura & Hanafusa 1986; Chiaverini 1997) leaves the exact pseudo-inverse
    wherever the arm is well conditioned, so tracking is unbiased there, and blends in damping only
    as the smallest singular value ``sigma_min`` falls below ``epsilon``, which bounds joint speeds at
    the stretched (singular) pose. The null-space projector uses the same damped inverse, so it is
    smooth across rank changes.

    Parameters
    ----------
    J : array-like of shape (3, n_joints)
        Translational Jacobian.
    v : array-like of shape (3,)
        Desired TCP velocity (m/s).
    damping : float
        ``lambda_max`` (m), the damping at an exact singularity.
    threshold : float
        ``epsilon`` (m), the singular value below which damping starts.
    nullspace_velocity : array-like of shape (n_joints,), optional
        Secondary joint velocity ``q0_dot`` projected into the null space.

    Returns
    -------
    qd : ndarray of shape (n_joints,)
    lambda_ : float
        The damping used.
    """
    J = np.asarray(J, dtype=float)
    if J.shape[0] == 3:
        fast = _dls_3(J, np.asarray(v, dtype=float), damping, threshold, nullspace_velocity)
        if fast is not None:
            return fast
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    sigma_min = s[-1]
    lam2 = 0.0 if sigma_min >= threshold else damping**2 * (1.0 - (sigma_min / threshold) ** 2)
    gain = s / (s**2 + lam2) if lam2 > 0 else np.divide(1.0, s, out=np.zeros_like(s), where=s > 1e-12)
    qd = Vt.T @ (gain * (U.T @ np.asarray(v, dtype=float)))
    if nullspace_velocity is not None:
        qd0 = np.asarray(nullspace_velocity, dtype=float)
        # J^+ J = V diag(s * gain) V^T for the damped inverse.
        qd = qd + qd0 - Vt.T @ ((s * gain) * (Vt @ qd0))
    return qd, math.sqrt(lam2)


def _smallest_eigenvalue_sym3(a00, a01, a02, a11, a12, a22) -> float:
    """Smallest eigenvalue of a symmetric 3x3 matrix (trigonometric closed form, Smith 1961)."""
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    if p1 == 0.0:
        return min(a00, a11, a22)
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0)
    # det(B / p) / 2, clipped to [-1, 1] against rounding
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)) / p**3
    r = min(max(0.5 * det, -1.0), 1.0)
    phi = math.acos(r) / 3.0
    return q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)


def _dls_3(J, v, damping, threshold, nullspace_velocity):
    """:func:`dls_joint_velocity` for a 3-row Jacobian through the 3x3 system ``(J J^T + lambda^2 I) y = ...``.

    Algebraically the same as the SVD form: ``J^T (J J^T + l^2 I)^-1 v`` is the damped inverse, and the
    null-space term ``(I - J^+ J) qd0`` folds into ``qd0 + J^T (J J^T + l^2 I)^-1 (v - J qd0)``; one
    matrix product and a cofactor solve instead of an SVD (the controller's cost per period).
    Returns None when the system is singular (the SVD form handles it).
    """
    A = J @ J.T
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = A.tolist()
    sigma_min = math.sqrt(max(_smallest_eigenvalue_sym3(a00, a01, a02, a11, a12, a22), 0.0))
    lam2 = 0.0 if sigma_min >= threshold else damping**2 * (1.0 - (sigma_min / threshold) ** 2)
    if lam2 == 0.0 and sigma_min < 1e-6:
        return None  # (near) rank-deficient without damping: the SVD form drops the null directions
    a00, a11, a22 = a00 + lam2, a11 + lam2, a22 + lam2
    if nullspace_velocity is None:
        qd0 = None
        b0, b1, b2 = v.tolist()
    else:
        qd0 = np.asarray(nullspace_velocity, dtype=float)
        b0, b1, b2 = (v - J @ qd0).tolist()
    c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0 or not math.isfinite(det):
        return None
    c11, c12, c22 = a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01
    y = np.array([(c00 * b0 + c01 * b1 + c02 * b2) / det, (c01 * b0 + c11 * b1 + c12 * b2) / det,
                  (c02 * b0 + c12 * b1 + c22 * b2) / det])
    qd = y @ J
    if qd0 is not None:
        qd += qd0
    return qd, math.sqrt(lam2)


def limit_joint_velocity(qd_des, q, qd_prev, *, lower, upper, speed, accel, dt: float) -> np.ndarray:
    """Clip joint velocities to position, speed and acceleration limits, in that order of priority.

    * Position: towards a limit the velocity is capped at the largest value from which braking by
      ``accel * dt`` per period still stops the joint at the limit: with ``d`` the remaining distance
      and ``n`` the number of full braking periods, ``v <= d / (dt (n + 1)) + n accel dt / 2`` (the
      exact discrete form of ``sqrt(2 accel d)``). The set under that curve is invariant under full
      braking, so the acceleration clip never pushes a joint past a limit. Beyond a limit only motion
      away from it is allowed.
    * Speed: ``|v| <= speed``.
    * Acceleration: ``|v - qd_prev| <= accel * dt``. It is applied last because a real drive cannot
      change its velocity faster. The change ``v - qd_prev`` is scaled by one common factor, so the
      joints keep their velocity ratios and the TCP its direction while accelerating; a joint that is
      already faster than its position cap allows is instead braked on its own, as hard as allowed.

    Parameters
    ----------
    qd_des : array-like of shape (n,)
        Desired joint velocities (rad/s).
    q : array-like of shape (n,)
        Joint positions (rad) at the time the command takes effect.
    qd_prev : array-like of shape (n,)
        The previous command (rad/s).
    lower, upper : array-like of shape (n,)
        Position limits (rad) to stay within.
    speed, accel : array-like of shape (n,)
        Speed (rad/s) and acceleration (rad/s²) limits, positive.
    dt : float
        Control period (s).

    Returns
    -------
    ndarray of shape (n,)
    """
    qd_des, qd_prev = np.asarray(qd_des, dtype=float), np.asarray(qd_prev, dtype=float)
    speed, accel = np.asarray(speed, dtype=float), np.asarray(accel, dtype=float)
    v_lo, v_up = _braking_bounds(q, lower, upper, accel, dt)
    lo, hi = np.maximum(-speed, v_lo), np.minimum(speed, v_up)
    qd = np.minimum(np.maximum(qd_des, lo), hi)  # np.clip, without its dispatch cost
    adt = accel * dt
    # Joints whose previous command lies inside the box: any step towards qd stays in the (convex) box.
    inside = (qd_prev >= lo) & (qd_prev <= hi)
    delta = qd - qd_prev
    step = np.abs(delta)
    big = inside & (step > adt)
    share = float(np.min(adt[big] / step[big])) if big.any() else 1.0
    qd = np.where(inside, qd_prev + share * delta, qd)
    return np.minimum(np.maximum(qd, qd_prev - adt), qd_prev + adt)


def _braking_bounds(q, lower, upper, accel, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocity bounds (lo <= 0 <= hi), each of shape (n,), from which the joints can still stop at the limits."""
    q, lower, upper, accel = (np.asarray(a, dtype=float) for a in (q, lower, upper, accel))
    if q.ndim == 1 and q.shape == lower.shape == upper.shape == accel.shape:
        # The controller's case (5 joints, every period): the same arithmetic in Python floats,
        # cheaper than a dozen numpy calls on 5-vectors.
        lo, hi = [], []
        sqrt, floor = math.sqrt, math.floor
        for qj, lj, uj, aj in zip(q.tolist(), lower.tolist(), upper.tolist(), accel.tolist(), strict=True):
            step = aj * dt * dt
            for d, out in ((max(qj - lj, 0.0), lo), (max(uj - qj, 0.0), hi)):
                n = float(floor(0.5 * (sqrt(1.0 + 8.0 * d / step) - 1.0)))
                out.append(d / (dt * (n + 1.0)) + 0.5 * n * aj * dt)
        return -np.array(lo), np.array(hi)
    step = accel * dt * dt  # distance lost per period of full braking
    d = np.empty((2,) + q.shape)
    np.subtract(q, lower, out=d[0])
    np.subtract(upper, q, out=d[1])
    np.maximum(d, 0.0, out=d)
    # Braking from v in [n a dt, (n+1) a dt) covers dt (n+1) (v - n a dt / 2); invert that for the distance d.
    n = np.floor(0.5 * (np.sqrt(1.0 + 8.0 * d / step) - 1.0))
    v = d / (dt * (n + 1.0)) + 0.5 * n * accel * dt
    return -v[0], v[1]


def _as_float_tuple(value, name: str, length: int) -> tuple[float, ...]:
    """``value`` (a scalar, broadcast, or a sequence of ``length``) as a tuple of floats."""
    arr = as_1d_float(value, name)
    if arr.shape == (1,):
        arr = np.repeat(arr, length)
    if arr.shape != (length,):
        raise DimensionError(f"{name} must be a number or have length {length}, got length {arr.shape[0]}")
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class ArmConfig:
    """Configuration of :class:`KatanaArm` and its resolved-rate controller.

    Parameters
    ----------
    control_rate : float
        Controller rate (Hz). The physics rate must be an integer multiple of it; 90 Hz matches the
        camera frame rate.
    position_gain : float
        ``K_p`` (1/s) of the TCP position feedback ``v_cmd = v_d + K_p (p_d - p)``.
    feedback_accel : float
        The feedback term's magnitude is capped at ``sqrt(2 feedback_accel ||p_d - p||)`` (m/s), the
        speed from which a TCP decelerating at ``feedback_accel`` (m/s²) stops on the target. Large
        errors are then closed without overshoot; below ``2 feedback_accel / K_p**2`` (6 cm by default)
        the feedback is linear.
    damping : float
        ``lambda_max`` (m) of the adaptive damped least squares.
    singular_threshold : float
        ``epsilon`` (m): damping starts when the smallest singular value of the Jacobian drops below it.
    nullspace_gain : float
        Gain (1/s) pulling the joints towards ``rest_posture`` inside the null space of the position
        task; keeps the redundant wrist pitch and the wrist roll away from their limits. 0 disables it.
    rest_posture : tuple of 5 float or None
        Posture of the null-space task (rad); ``None`` is :data:`READY_POSE`.
    speed_scale : float
        Fraction (0, 1] of the public joint speed limits ``JOINT_SPEED_LIMITS`` that may be used.
    accel_scale : float
        Multiplier of ``JOINT_ACCEL_LIMITS`` (2.0 gives the accelerations the ROS driver logs).
    limit_margin : float
        Distance (rad) inside the URDF position limits at which the controller stops each joint.
    max_tcp_speed : float or None
        Cap (m/s) on the commanded TCP speed ``||v_cmd||``; ``None`` for no cap (KNI's linear moves use 0.3).
    latency_steps : int
        Command latency in control periods: a command takes effect ``latency_steps`` periods after it
        was computed (a FIFO; 0 means the same period).
    predict_latency : bool
        Evaluate the TCP position feedback at the configuration predicted after the queued commands
        (the position limits always use the prediction). ``False`` feeds back the measured, stale TCP.
    max_force : float or tuple of 5 float
        Torque cap (N·m) of each joint's velocity servo; see the module docstring for why it is not
        the URDF effort.
    gravity_compensation : bool
        Whether :meth:`KatanaArm.step_physics` cancels gravity on the arm links before each physics step.
    gripper_opening : float
        Finger angle (rad) held by position control; positive opens, within [-0.44, 0.30].
    gripper_force : float
        Torque cap (N·m) of the finger servos.
    tool_offset : tuple of 3 float
        The point the controller moves, in the TCP frame (m; x is the approach axis, from the wrist
        towards the finger tips). ``(0, 0, 0)`` is the TCP between the finger tips; ``(-d, 0, 0)`` a
        grasp point ``d`` behind them, where a caught ball's centre sits. Every "TCP" position,
        velocity and Jacobian of :class:`KatanaArm` is this point's.
    implementation : {"compiled", "numpy"}
        :meth:`KatanaArm.command` as one compiled call (:func:`seds_opt.sim._compiled.arm_command`,
        numba, with the Jacobian from the numpy kinematics' chain) or in numpy with pybullet's
        Jacobian, the reference it is tested against (the same commands to 1e-9 rad/s); in the
        Katana experiments it also selects the learned catcher's field (its compiled twin).
    """

    control_rate: float = 90.0
    position_gain: float = 4.0
    feedback_accel: float = 0.5
    damping: float = 0.04
    singular_threshold: float = 0.04
    nullspace_gain: float = 0.5
    rest_posture: tuple[float, ...] | None = None
    speed_scale: float = 1.0
    accel_scale: float = 1.0
    limit_margin: float = 0.02
    max_tcp_speed: float | None = None
    latency_steps: int = 0
    predict_latency: bool = True
    max_force: float | tuple[float, ...] = 30.0
    gravity_compensation: bool = True
    gripper_opening: float = 0.0
    gripper_force: float = 2.0
    tool_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    implementation: str = "compiled"
    _max_force: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        check_positive(self.control_rate, "control_rate")
        check_positive(self.position_gain, "position_gain", allow_zero=True)
        check_positive(self.feedback_accel, "feedback_accel")
        check_positive(self.damping, "damping", allow_zero=True)
        check_positive(self.singular_threshold, "singular_threshold")
        check_positive(self.nullspace_gain, "nullspace_gain", allow_zero=True)
        if not 0.0 < check_positive(self.speed_scale, "speed_scale") <= 1.0:
            raise InvalidValueError(f"speed_scale must be in (0, 1] (a fraction of the public limits), got "
                                    f"{self.speed_scale}")
        check_positive(self.accel_scale, "accel_scale")
        half_range = 0.5 * float(np.min(JOINT_UPPER_LIMITS - JOINT_LOWER_LIMITS))
        if not 0.0 <= check_positive(self.limit_margin, "limit_margin", allow_zero=True) < half_range:
            raise InvalidValueError(f"limit_margin must be in [0, {half_range:.3f}) rad, got {self.limit_margin}")
        if self.max_tcp_speed is not None:
            check_positive(self.max_tcp_speed, "max_tcp_speed")
        check_int(self.latency_steps, "latency_steps", minimum=0)
        if self.rest_posture is not None:
            object.__setattr__(self, "rest_posture", _as_float_tuple(self.rest_posture, "rest_posture", N_ARM_JOINTS))
        forces = _as_float_tuple(self.max_force, "max_force", N_ARM_JOINTS)
        if min(forces) <= 0:
            raise InvalidValueError(f"max_force must be positive, got {self.max_force}")
        object.__setattr__(self, "_max_force", forces)
        if not -0.44 <= float(self.gripper_opening) <= 0.30:
            raise InvalidValueError(f"gripper_opening must be in [-0.44, 0.30] rad, got {self.gripper_opening}")
        check_positive(self.gripper_force, "gripper_force")
        object.__setattr__(self, "tool_offset", tuple(as_1d_float(self.tool_offset, "tool_offset", length=3).tolist()))
        if max(abs(v) for v in self.tool_offset) > 0.2:
            raise InvalidValueError(f"tool_offset must lie within 0.2 m of the TCP, got {self.tool_offset}")
        if not isinstance(self.predict_latency, bool):
            raise InvalidTypeError(f"predict_latency must be a bool, got {self.predict_latency!r}")
        if not isinstance(self.gravity_compensation, bool):
            raise InvalidTypeError(f"gravity_compensation must be a bool, got {self.gravity_compensation!r}")
        check_choice(self.implementation, "implementation", {"compiled", "numpy"})

    @property
    def control_period(self) -> float:
        """Control period (s), ``1 / control_rate``."""
        return 1.0 / self.control_rate

    @property
    def joint_max_force(self) -> np.ndarray:
        """Servo torque cap per arm joint (N·m), shape (5,)."""
        return np.array(self._max_force)


class ArmState(NamedTuple):
    """What :meth:`KatanaArm.state` reads of the arm at one instant (world frame).

    Attributes
    ----------
    q : ndarray of shape (5,)
        Arm joint positions, rad.
    tcp : ndarray of shape (3,)
        The controlled point (:meth:`KatanaArm.tcp_position`), m.
    tcp_velocity : ndarray of shape (3,)
        Its velocity, m/s.
    orientation : tuple of 4 float
        The TCP frame's quaternion ``(x, y, z, w)``.
    """

    q: np.ndarray
    tcp: np.ndarray
    tcp_velocity: np.ndarray
    orientation: tuple


@dataclass(frozen=True)
class ArmCommand:
    """One control step of :meth:`KatanaArm.command` (all in the world frame).

    Attributes
    ----------
    v_cmd : ndarray of shape (3,) or None
        TCP velocity sent to the inverse kinematics (m/s), after feedback and the TCP speed cap;
        ``None`` for direct joint commands.
    qd_desired : ndarray of shape (5,)
        Joint velocity from the limit-aware damped least squares (rad/s), before the speed and
        acceleration limits; for direct joint commands, the requested velocity.
    qd_commanded : ndarray of shape (5,)
        After the speed, position and acceleration limits: what enters the latency FIFO.
    qd_applied : ndarray of shape (5,)
        What the servos track during this period (the command from ``latency_steps`` periods ago).
    damping : float
        Damping ``lambda`` used (m); 0 away from singularities.
    """

    v_cmd: np.ndarray | None
    qd_desired: np.ndarray
    qd_commanded: np.ndarray
    qd_applied: np.ndarray
    damping: float


class KatanaArm:
    """A Katana 6M180 in a pybullet world, with a latency-delayed, limit-respecting resolved-rate controller.

    Parameters
    ----------
    client_id : int
        Id of a connected pybullet client (``pybullet.connect(pybullet.DIRECT)``). Its fixed time step
        must divide the control period.
    config : ArmConfig, optional
    base_position : array-like of shape (3,)
        World position of ``katana_base_link`` (the bottom of the base plate).
    base_orientation : array-like of shape (4,)
        World orientation quaternion ``(x, y, z, w)`` of the base.
    q0 : array-like of shape (5,), optional
        Initial arm configuration; default :data:`READY_POSE`.

    Attributes
    ----------
    body_id : int
    joint_indices : ndarray of int, shape (5,)
        pybullet joint indices of J1..J5.
    finger_indices : ndarray of int, shape (2,)
        pybullet joint indices of the right and left finger (held at ``config.gripper_opening``).
    tcp_link_index : int
    base_position : ndarray of shape (3,)
    base_rotation : ndarray of shape (3, 3)
        World rotation of the base frame, so that ``p_world = base_rotation @ p_base + base_position``.
    lower_limits, upper_limits : ndarray of shape (5,)
        URDF position limits (rad), read from the loaded body.
    soft_lower_limits, soft_upper_limits : ndarray of shape (5,)
        The limits the controller stops at, ``limit_margin`` inside.
    speed_limits, accel_limits : ndarray of shape (5,)
        Enforced speed (rad/s) and acceleration (rad/s²) limits, after scaling.

    Examples
    --------
    >>> import pybullet
    >>> cid = pybullet.connect(pybullet.DIRECT)
    >>> pybullet.setTimeStep(1 / 900, physicsClientId=cid)
    >>> pybullet.setGravity(0, 0, -9.81, physicsClientId=cid)
    >>> arm = KatanaArm(cid)
    >>> target = arm.tcp_position() + [0.05, 0.0, 0.0]
    >>> for _ in range(180):
    ...     _ = arm.command([0.0, 0.0, 0.0], target)
    ...     arm.step_physics()
    >>> bool(np.linalg.norm(arm.tcp_position() - target) < 1e-3)
    True
    >>> pybullet.disconnect(cid)
    """

    def __init__(
        self,
        client_id: int,
        *,
        config: ArmConfig | None = None,
        base_position=(0.0, 0.0, 0.0),
        base_orientation=(0.0, 0.0, 0.0, 1.0),
        q0=None,
    ):
        if isinstance(client_id, bool) or not isinstance(client_id, int | np.integer):
            raise InvalidTypeError(f"client_id must be an int (a pybullet client id), got {client_id!r}")
        if not p.isConnected(physicsClientId=int(client_id)):
            raise InvalidValueError(f"client_id {client_id} is not a connected pybullet client; call "
                                    f"pybullet.connect first")
        config = ArmConfig() if config is None else config
        if not isinstance(config, ArmConfig):
            raise InvalidTypeError(f"config must be an ArmConfig, got {type(config).__name__}")
        self.client_id = int(client_id)
        self.config = config
        base_position = as_1d_float(base_position, "base_position", length=3)
        base_orientation = as_1d_float(base_orientation, "base_orientation", length=4)
        norm = float(np.linalg.norm(base_orientation))
        if not 0.5 < norm < 2.0:
            raise InvalidValueError(f"base_orientation must be a unit quaternion (x, y, z, w), got norm {norm:.3g}")
        self._check_time_step()

        self.body_id = p.loadURDF(
            str(katana_urdf_path()),
            basePosition=base_position.tolist(),
            baseOrientation=(base_orientation / norm).tolist(),
            useFixedBase=True,
            # Without this flag pybullet ignores the URDF inertias and recomputes them.
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=self.client_id,
        )
        cid = self.client_id
        names, movable = {}, []
        for j in range(p.getNumJoints(self.body_id, physicsClientId=cid)):
            info = p.getJointInfo(self.body_id, j, physicsClientId=cid)
            names[info[1].decode()] = j
            names[info[12].decode()] = j
            if info[2] != p.JOINT_FIXED:
                movable.append(j)
        self.joint_indices = np.array([names[n] for n in ARM_JOINT_NAMES])
        self._joint_list = self.joint_indices.tolist()  # (pybullet's argument, every period)
        self.finger_indices = np.array([names[n] for n in FINGER_JOINT_NAMES])
        self.tcp_link_index = names[TCP_LINK_NAME]
        # calculateJacobian/InverseDynamics take every movable joint (fingers too), in index order.
        self._movable = np.array(movable)
        self._arm_cols = np.searchsorted(self._movable, self.joint_indices)
        self._finger_cols = np.searchsorted(self._movable, self.finger_indices)

        info = [p.getJointInfo(self.body_id, int(j), physicsClientId=cid) for j in self.joint_indices]
        self.lower_limits = np.array([i[8] for i in info])
        self.upper_limits = np.array([i[9] for i in info])
        self.soft_lower_limits = self.lower_limits + config.limit_margin
        self.soft_upper_limits = self.upper_limits - config.limit_margin
        self.speed_limits = config.speed_scale * np.array([i[11] for i in info])
        self.accel_limits = config.accel_scale * JOINT_ACCEL_LIMITS
        self._max_force = config.joint_max_force.tolist()
        self._tool = None if not any(config.tool_offset) else np.array(config.tool_offset)
        self._tool_list = list(config.tool_offset)
        self._rest = READY_POSE.copy() if config.rest_posture is None else np.asarray(config.rest_posture)
        self.base_position = base_position
        self.base_rotation = _quaternion_matrix(base_orientation / norm)
        self._zero_arm = [0.0] * N_ARM_JOINTS
        self._weights = self.speed_limits / np.max(self.speed_limits)
        self._kernels = None
        if config.implementation == "compiled":
            from . import _compiled  # numba: loaded only by an arm that uses it

            _compiled.warm_up()
            self._kernels = _compiled
            self._origins = np.array(_ORIGIN_MATRICES)
            self._tool_frame = _TCP_MATRIX if self._tool is None else _tool_matrix(self._tool)
            max_speed = np.inf if config.max_tcp_speed is None else config.max_tcp_speed
            self._gains = np.array([config.position_gain, config.feedback_accel, max_speed, config.damping,
                                    config.singular_threshold, config.nullspace_gain, config.control_period])
        n_links = p.getNumJoints(self.body_id, physicsClientId=cid)
        self._links = list(range(n_links))
        self._link_masses = np.array([p.getDynamicsInfo(self.body_id, j, physicsClientId=cid)[0] for j in self._links])
        self._gravity_seen: tuple | None = None
        self._gravity_forces: list = []
        self.reset(READY_POSE if q0 is None else q0)

    # ------------------------------------------------------------------ state

    def _check_time_step(self) -> int:
        dt = p.getPhysicsEngineParameters(physicsClientId=self.client_id)["fixedTimeStep"]
        ratio = self.config.control_period / dt
        n = round(ratio)
        if n < 1 or abs(ratio - n) > 1e-6 * ratio:
            raise InvalidValueError(
                f"the physics rate {1 / dt:.6g} Hz is not an integer multiple of config.control_rate "
                f"{self.config.control_rate:.6g} Hz; set pybullet.setTimeStep or ArmConfig(control_rate=...)"
            )
        return n

    @property
    def n_substeps(self) -> int:
        """Physics steps per control period, from the client's current time step."""
        return self._check_time_step()

    def reset(self, q=None) -> None:
        """Teleport the arm to ``q`` at rest and clear the controller (latency FIFO, last command).

        Parameters
        ----------
        q : array-like of shape (5,), optional
            Joint angles (rad) within the URDF limits; default :data:`READY_POSE`.
        """
        q = as_1d_float(READY_POSE if q is None else q, "q", length=N_ARM_JOINTS)
        if np.any(q < self.lower_limits) or np.any(q > self.upper_limits):
            bad = int(np.argmax((q < self.lower_limits) | (q > self.upper_limits)))
            raise InvalidValueError(
                f"q[{bad}] = {q[bad]:.4f} is outside the joint limits "
                f"[{self.lower_limits[bad]:.4f}, {self.upper_limits[bad]:.4f}]"
            )
        cid = self.client_id
        for j, qj in zip(self.joint_indices, q, strict=True):
            p.resetJointState(self.body_id, int(j), float(qj), 0.0, physicsClientId=cid)
        for j in self.finger_indices:
            p.resetJointState(self.body_id, int(j), float(self.config.gripper_opening), 0.0, physicsClientId=cid)
        for j in self.finger_indices:
            p.setJointMotorControl2(
                self.body_id,
                int(j),
                p.POSITION_CONTROL,
                targetPosition=float(self.config.gripper_opening),
                force=float(self.config.gripper_force),
                maxVelocity=0.718834,
                physicsClientId=cid,
            )
        self._fifo = collections.deque([np.zeros(N_ARM_JOINTS)] * self.config.latency_steps)
        self._last_commanded = np.zeros(N_ARM_JOINTS)
        self._send(np.zeros(N_ARM_JOINTS))

    @property
    def last_commanded_velocity(self) -> np.ndarray:
        """Joint velocities (5,) of the latest command after the limits (before the latency FIFO)."""
        return self._last_commanded.copy()

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Arm joint positions (rad) and velocities (rad/s), each of shape (5,)."""
        states = p.getJointStates(self.body_id, self._joint_list, physicsClientId=self.client_id)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def joint_positions(self) -> np.ndarray:
        """Arm joint positions (rad), shape (5,)."""
        return self.joint_state()[0]

    def joint_velocities(self) -> np.ndarray:
        """Arm joint velocities (rad/s), shape (5,)."""
        return self.joint_state()[1]

    def _tcp_link_state(self, velocity: bool):
        return p.getLinkState(
            self.body_id,
            self.tcp_link_index,
            computeLinkVelocity=int(velocity),
            computeForwardKinematics=1,
            physicsClientId=self.client_id,
        )

    def tcp_position(self) -> np.ndarray:
        """Position of the controlled point (the TCP plus ``config.tool_offset``) in the world (m), shape (3,).

        Read from the centre of mass of the tool-frame link, which the URDF puts at the link origin:
        the COM is returned in double precision, the link-frame position only float32-rounded.
        """
        state = self._tcp_link_state(False)
        if self._tool is None:
            return np.array(state[0])
        return np.array(state[0]) + _quaternion_matrix(state[1]) @ self._tool

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Controlled point (3,) and TCP orientation quaternion ``(x, y, z, w)`` (4,).

        The TCP frame's x axis is the approach axis.
        """
        state = self._tcp_link_state(False)
        if self._tool is None:
            return np.array(state[0]), np.array(state[1])
        return np.array(state[0]) + _quaternion_matrix(state[1]) @ self._tool, np.array(state[1])

    def tcp_velocity(self) -> np.ndarray:
        """Linear velocity of the controlled point in the world (m/s), shape (3,)."""
        return self._tcp_from_link(self._tcp_link_state(True))[1]

    def tcp_state(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`tcp_position` and :meth:`tcp_velocity` (each (3,)) from one query of the link's state."""
        return self._tcp_from_link(self._tcp_link_state(True))[:2]

    def _tcp_from_link(self, state) -> tuple[np.ndarray, np.ndarray, tuple]:
        # The controlled point, its velocity and the frame's quaternion from a link state with velocity.
        if self._tool is None:
            return np.array(state[0]), np.array(state[6]), state[1]
        ax, ay, az = (_quaternion_matrix(state[1]) @ self._tool).tolist()
        wx, wy, wz = state[7]
        # omega x arm in floats: np.cross's own products and differences, without its ~10 µs of dispatch
        return np.array(state[0]) + (ax, ay, az), np.array(state[6]) + (wy * az - wz * ay, wz * ax - wx * az,
                                                                        wx * ay - wy * ax), state[1]

    def state(self) -> ArmState:
        """The joint positions and the TCP's pose and velocity (:class:`ArmState`) from one query of each.

        What a control loop reads once per period and hands to :meth:`command` (``state=``) and
        :meth:`hold`, instead of each querying pybullet again between two physics steps.
        """
        states = p.getJointStates(self.body_id, self._joint_list, physicsClientId=self.client_id)
        tcp, tcp_velocity, orientation = self._tcp_from_link(self._tcp_link_state(True))
        return ArmState(np.array([s[0] for s in states]), tcp, tcp_velocity, orientation)

    def _all_positions(self, q=None) -> list[float]:
        states = p.getJointStates(self.body_id, self._movable.tolist(), physicsClientId=self.client_id)
        q_all = [float(s[0]) for s in states]
        if q is not None:
            for col, qj in zip(self._arm_cols, as_1d_float(q, "q", length=N_ARM_JOINTS), strict=True):
                q_all[col] = float(qj)
        return q_all

    def jacobian(self, q=None) -> np.ndarray:
        """Translational Jacobian of the TCP, ``d p_tcp / d q``, in world axes.

        Parameters
        ----------
        q : array-like of shape (5,), optional
            Arm configuration; default the current one. The simulation state is not changed.

        Returns
        -------
        ndarray of shape (3, 5)
        """
        q_all = self._all_positions(q)
        zeros = [0.0] * len(q_all)
        # Python lists only (numpy arguments segfault); localPosition is in the link frame, whose origin
        # is the TCP (the link's inertial frame is not rotated, so its axes are the link's).
        lin, _ = p.calculateJacobian(
            self.body_id, self.tcp_link_index, self._tool_list, q_all, zeros, zeros, physicsClientId=self.client_id
        )
        # For a fixed base pybullet returns the Jacobian in the *base* axes (checked against finite
        # differences with a yawed base), not in world axes.
        return self.base_rotation @ np.asarray(lin)[:, self._arm_cols]

    def gravity_torques(self, q=None) -> np.ndarray:
        """Joint torques (N·m) that hold the arm still against gravity at ``q`` (default: current), shape (5,)."""
        q_all = self._all_positions(q)
        zeros = [0.0] * len(q_all)
        tau = p.calculateInverseDynamics(self.body_id, q_all, zeros, zeros, physicsClientId=self.client_id)
        return np.asarray(tau)[self._arm_cols]

    # ---------------------------------------------------------------- control

    def resolved_rate(self, v_d, p_d=None, *, q=None, tcp=None) -> tuple[np.ndarray, np.ndarray, float]:
        """Joint velocity for a desired TCP velocity, aware of the position limits (no side effects).

        Damped least squares (:func:`dls_joint_velocity`) in joint rates weighted by the speed limits
        (``J W u = v``, ``qd = W u``, ``W = diag(speed_limits) / max(speed_limits)``), plus the
        null-space posture term. A joint
        whose share would run it into a soft position limit faster than it can brake is frozen at its
        braking bound and the task is re-solved with the other joints (one joint at a time, as in the
        saturation-in-the-null-space scheme of Flacco et al. 2012), so the redundancy carries on
        moving the TCP instead of the clipped joint silently stalling the task.

        Parameters
        ----------
        v_d : array-like of shape (3,)
            Desired TCP velocity (m/s), world frame.
        p_d : array-like of shape (3,), optional
            Desired TCP position (m); adds the feedback ``K_p (p_d - p)``.
        q : array-like of shape (5,), optional
            Configuration to linearise at and to check the limits at; default the current one.
        tcp : array-like of shape (3,), optional
            TCP position for the feedback; default the current one.

        Returns
        -------
        qd : ndarray of shape (5,)
            Joint velocity (rad/s) within the braking bounds, before the speed and acceleration limits.
        v_cmd : ndarray of shape (3,)
            The TCP velocity that was resolved.
        damping : float
        """
        cfg = self.config
        v_cmd = as_1d_float(v_d, "v_d", length=3).copy()
        q = self.joint_positions() if q is None else as_1d_float(q, "q", length=N_ARM_JOINTS)
        if p_d is not None:
            p_now = self.tcp_position() if tcp is None else as_1d_float(tcp, "tcp", length=3)
            error = as_1d_float(p_d, "p_d", length=3) - p_now
            feedback = cfg.position_gain * error
            # Cap the correction at the speed from which the TCP can still stop on the target: a linear
            # gain asks for more than the acceleration-limited joints can brake from, and overshoots.
            dist = math.sqrt(float(error @ error))  # = np.linalg.norm
            cap = math.sqrt(2.0 * cfg.feedback_accel * dist)
            if cfg.position_gain * dist > cap:
                feedback *= cap / (cfg.position_gain * dist)
            v_cmd += feedback
        if cfg.max_tcp_speed is not None:
            speed = math.sqrt(float(v_cmd @ v_cmd))
            if speed > cfg.max_tcp_speed:
                v_cmd *= cfg.max_tcp_speed / speed
        J = self.jacobian(q)
        qd0 = cfg.nullspace_gain * (self._rest - q)
        lo, hi = _braking_bounds(
            q, self.soft_lower_limits, self.soft_upper_limits, self.accel_limits, cfg.control_period
        )
        frozen = np.zeros(N_ARM_JOINTS, dtype=bool)
        qd_frozen = np.zeros(N_ARM_JOINTS)
        # Solve for speed-normalised joint rates u = qd / w: each joint's share grows with its speed
        # limit, so the slow J2 and J3 are not asked for as many rad/s as J1 and J4.
        w = self._weights
        # No joint frozen (the usual case): the first pass of the loop below without its masking.
        u, lam = dls_joint_velocity(J * w, v_cmd, damping=cfg.damping, threshold=cfg.singular_threshold,
                                    nullspace_velocity=qd0 / w)
        qd = u * w
        excess = np.maximum(qd - hi, lo - qd)
        if float(excess.max()) <= 1e-12:
            return np.minimum(np.maximum(qd, lo), hi), v_cmd, lam  # (np.clip)
        for _ in range(N_ARM_JOINTS):
            Jf = np.where(frozen, 0.0, J) * w
            u, lam = dls_joint_velocity(
                Jf,
                v_cmd - J[:, frozen] @ qd_frozen[frozen],
                damping=cfg.damping,
                threshold=cfg.singular_threshold,
                nullspace_velocity=np.where(frozen, 0.0, qd0) / w,
            )
            qd = u * w
            qd[frozen] = qd_frozen[frozen]
            excess = np.where(frozen, 0.0, np.maximum(qd - hi, lo - qd))
            worst = int(np.argmax(excess))
            if excess[worst] <= 1e-12:
                break
            frozen[worst] = True
            qd_frozen[worst] = min(max(qd[worst], lo[worst]), hi[worst])
        return np.clip(qd, lo, hi), v_cmd, lam

    def command(self, v_d, p_d=None, *, state: ArmState | None = None) -> ArmCommand:
        """Run one control period: resolve ``v_d`` (+ position feedback), limit, delay, send to the servos.

        Call once per control period, then advance the world by :attr:`n_substeps` physics steps
        (:meth:`step_physics`, or the scene's own loop with :meth:`compensate_gravity`).

        Parameters
        ----------
        v_d : array-like of shape (3,)
            Desired TCP velocity (m/s), world frame, at the current time.
        p_d : array-like of shape (3,), optional
            Desired TCP position (m) at the current time (when the state is read), for the feedback
            term. With ``latency_steps > 0`` the command acts later, so a reference known in advance
            should be passed ``latency_steps`` periods ahead to avoid a lag of ``latency_steps * T * v_d``.
        state : ArmState, optional
            The arm as :meth:`state` read it since the last physics step (the same numbers the
            command would query); default: queried now.

        Returns
        -------
        ArmCommand
        """
        q, measured_tcp = self._measured(state)
        q_at_apply = self._position_at_apply(q)
        if self._kernels is not None:
            out = self._command_compiled(v_d, p_d, q_at_apply, measured_tcp)
            if out is not None:
                return out
        tcp = measured_tcp
        if self._fifo and self.config.predict_latency:
            # Feed back where the TCP will be once the queued commands have run (a Smith predictor on
            # our own, known, commands), so the latency does not enter the position loop.
            tcp = self.base_rotation @ forward_kinematics(q_at_apply, self._tool) + self.base_position
        qd, v_cmd, lam = self.resolved_rate(v_d, p_d, q=q_at_apply, tcp=tcp)
        # Scale the whole vector (not per joint) so the TCP keeps its direction when a joint saturates.
        ratio = float(np.max(np.abs(qd) / self.speed_limits))
        qd_des = qd / ratio if ratio > 1.0 else qd
        return self._limit_and_send(qd, qd_des, q_at_apply, v_cmd, lam)

    def _measured(self, state: ArmState | None) -> tuple[np.ndarray, np.ndarray | None]:
        """Joint positions (5,) and the measured TCP (3,) of ``state``, or queried now (TCP: None, read on use)."""
        if state is None:
            return self.joint_positions(), None
        if not isinstance(state, ArmState):
            raise InvalidTypeError(f"state must be an ArmState (KatanaArm.state()), got {type(state).__name__}")
        return state.q, state.tcp

    def _command_compiled(self, v_d, p_d, q_at_apply, measured_tcp=None) -> ArmCommand | None:
        """:meth:`command` from ``q_at_apply`` on as one compiled call; None where the numpy code must solve
        (an undamped singular Jacobian, its SVD form)."""
        v_d = as_1d_float(v_d, "v_d", length=3)
        has_target = p_d is not None
        p_d = as_1d_float(p_d, "p_d", length=3) if has_target else v_d
        # the feedback's TCP: where the queued commands take it (the kinematics at q_at_apply), or the
        # measured (stale) one, as in resolved_rate
        measured = has_target and not (self._fifo and self.config.predict_latency)
        if measured and measured_tcp is None:
            measured_tcp = self.tcp_position()
        qd, qd_cmd, v_cmd, lam, ok = self._kernels.arm_period(  # (without a measured TCP, v_d holds its place)
            q_at_apply, v_d, p_d, has_target, measured_tcp if measured else v_d, measured, self._origins,
            self._tool_frame, self.base_rotation, self.base_position, self._gains, self._rest, self._weights,
            self.soft_lower_limits, self.soft_upper_limits, self.speed_limits, self.accel_limits,
            self._last_commanded)
        if not ok:
            return None
        self._last_commanded = qd_cmd
        return ArmCommand(v_cmd, qd, qd_cmd, self._queue_and_send(qd_cmd), lam)

    def command_joint_velocity(self, qd, *, state: ArmState | None = None) -> ArmCommand:
        """Send a joint velocity (rad/s, shape (5,)) through the same limits and latency as :meth:`command`
        (``state`` as there)."""
        qd = as_1d_float(qd, "qd", length=N_ARM_JOINTS)
        return self._limit_and_send(qd, qd, self._position_at_apply(self._measured(state)[0]), None, 0.0)

    def hold(self, *, state: ArmState | None = None) -> ArmCommand:
        """Command zero joint velocity (the arm brakes within its acceleration limits; ``state`` as in
        :meth:`command`)."""
        return self.command_joint_velocity(self._zero_arm, state=state)

    def tcp_at_apply(self, state: ArmState | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The TCP's position, and the latest command's TCP velocity, when a command computed now takes effect.

        With ``latency_steps > 0`` the queued commands still run first: the position is the
        kinematics at the joint positions they reach (the Smith predictor of :meth:`command`). The
        velocity is the latest command's joint velocities through the Jacobian where that command
        was resolved (one period before), i.e. the TCP velocity it was sent to realise: the same
        joint rates one period on, through the Jacobian there, differ by the arm's curvature (7 %
        of a commanded acceleration over 30 periods, measured). A controller that commands an
        acceleration on top of the catcher's own velocity
        (:class:`~seds_opt.catching.control.ConsistentCatcher`, through
        :func:`seds_opt.sim.experiments.catcher_state_at_apply`) needs this, not the measured
        velocity, which lags its own commands by the latency.

        Parameters
        ----------
        state : ArmState, optional
            The arm as :meth:`state` read it this period; default: queried now.

        Returns
        -------
        position, velocity : ndarray of shape (3,)
        """
        q, _ = self._measured(state)
        q_at_apply = self._position_at_apply(q)
        resolved_at = q_at_apply - self.config.control_period * self._last_commanded
        if self._kernels is not None:  # the compiled command's own kinematics (pybullet's Jacobian costs ~0.1 ms)
            frames = (self._origins, self._tool_frame, self.base_rotation, self.base_position)
            position, _ = self._kernels.arm_kinematics(q_at_apply, *frames)
            _, jacobian = self._kernels.arm_kinematics(resolved_at, *frames)
            return position, jacobian @ self._last_commanded
        position = self.base_rotation @ forward_kinematics(q_at_apply, self._tool) + self.base_position
        return position, self.jacobian(resolved_at) @ self._last_commanded

    def _position_at_apply(self, q) -> np.ndarray:
        """Joint positions (5,) when a command computed now takes effect, after the queued commands ran."""
        if not self._fifo:
            return q
        total = self._fifo[0]
        for queued in itertools.islice(self._fifo, 1, None):  # in order, as np.sum(..., axis=0) adds them
            total = total + queued
        return q + self.config.control_period * total

    def _limit_and_send(self, qd_raw, qd_des, q_at_apply, v_cmd, lam) -> ArmCommand:
        T = self.config.control_period
        qd_cmd = limit_joint_velocity(
            qd_des,
            q_at_apply,
            self._last_commanded,
            lower=self.soft_lower_limits,
            upper=self.soft_upper_limits,
            speed=self.speed_limits,
            accel=self.accel_limits,
            dt=T,
        )
        self._last_commanded = qd_cmd
        return ArmCommand(v_cmd, np.asarray(qd_raw, dtype=float), qd_cmd, self._queue_and_send(qd_cmd), lam)

    def _queue_and_send(self, qd_cmd) -> np.ndarray:
        """Put a command into the latency FIFO and send the one whose time has come (returned)."""
        if self._fifo:
            self._fifo.append(qd_cmd)
            applied = self._fifo.popleft()
        else:
            applied = qd_cmd
        self._send(applied)
        return applied

    def _send(self, qd) -> None:
        p.setJointMotorControlArray(
            self.body_id,
            self._joint_list,
            p.VELOCITY_CONTROL,
            targetVelocities=np.asarray(qd, dtype=float).tolist(),
            forces=self._max_force,
            physicsClientId=self.client_id,
        )

    def compensate_gravity(self) -> None:
        """Cancel gravity on every arm link for the next physics step (see the module docstring).

        pybullet clears external forces after each ``stepSimulation``, so call this exactly once before
        every step: forces applied twice before one step add up.
        """
        cid = self.client_id
        params = p.getPhysicsEngineParameters(physicsClientId=cid)
        g = (params["gravityAccelerationX"], params["gravityAccelerationY"], params["gravityAccelerationZ"])
        if g != self._gravity_seen:  # the forces -m_i g as lists, rebuilt only when the world's gravity changes
            self._gravity_seen = g
            self._gravity_forces = [(-np.asarray(g) * m).tolist() for m in self._link_masses]
        if g == (0.0, 0.0, 0.0):  # nothing to cancel (a Scene applies its gravity to the ball alone)
            return
        states = p.getLinkStates(self.body_id, self._links, computeForwardKinematics=1, physicsClientId=cid)
        body, frame = self.body_id, p.WORLD_FRAME
        for j, state, force in zip(self._links, states, self._gravity_forces, strict=True):
            p.applyExternalForce(body, j, force, state[0], frame, physicsClientId=cid)

    def step_physics(self, n_steps: int | None = None) -> None:
        """Advance the whole world by ``n_steps`` physics steps (default one control period).

        Applies the gravity compensation before each step if ``config.gravity_compensation``. A scene
        with other bodies may instead step the world itself (calling :meth:`compensate_gravity` before
        each step); the arm keeps its command until the next :meth:`command`.
        """
        n = self.n_substeps if n_steps is None else check_int(n_steps, "n_steps", minimum=0)
        for _ in range(n):
            if self.config.gravity_compensation:
                self.compensate_gravity()
            p.stepSimulation(physicsClientId=self.client_id)
