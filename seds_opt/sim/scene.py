"""The experiment scene in pybullet: table plane, inclined ramp, ping-pong ball and a holding stick.

Frames and conventions
----------------------
The world frame *is* the robot frame: the arm's base sits at the origin, x points away from the
base over the table, z up. The table top is the plane ``z = 0``. The catching region is roughly
``x in [0.2, 0.6]``, ``|y| < 0.4``, ``z in [0, 0.4]`` m; the default ramp lies beyond it
(``x`` from 0.75 to 1.34 m) and points downhill towards the base, so a released ball rolls down,
onto the table and through the catching region. Quaternions are pybullet's ``(x, y, z, w)``.

Ball physics
------------
Three settings make pybullet's ball roll like the analytic thin shell (measured in the project's
pybullet note: with them a 10° ramp gives exactly ``a = 3/5 g sin(theta)``):

* ``angularDamping = 0``: the default 0.04 acts quadratically in the angular rate of a multibody
  and removes about 20 % of the acceleration of a 2 cm ball;
* the hollow-shell inertia ``2/3 m r^2``, because pybullet computes the solid ``2/5 m r^2``;
* a small ``rollingFriction`` (1e-4 m by default), far below the stall value ``r tan(theta)``.

Air drag is not modelled by pybullet; :meth:`Scene.step` applies a quadratic drag force by hand
when ``SceneConfig.drag_coefficient > 0``. It applies the ball's weight too: pybullet's own gravity
is off in a scene, so that an arm in it (which cancels gravity on its links, see
:mod:`seds_opt.sim.robot`) needs no compensation forces before every step.

Holding the ball
----------------
A ball "on a stick" is moved kinematically: :meth:`Scene.hold_ball` resets its pose and velocity
(call it before every physics step) and places a thin visual-only cylinder under it, so the camera
sees the stick as in the real experiment. The stick has no collision shape, so it never pushes the
ball or the arm. :meth:`Scene.release_ball` hides the stick and lets physics take over with the
velocity of the last hold.

A kinematic hold ignores anything that touches the ball. For a physical catch the stick is instead a
compliant holder (:meth:`Scene.attach_stick`, moved by :meth:`Scene.move_stick`): the ball stays a
dynamic body carried by a force (weight and tip-acceleration feed-forward plus a soft spring-damper,
capped at ``SceneConfig.stick_max_force``), a finger that hits it pushes it, and
:meth:`Scene.release_ball` ends the force, as the experimenter lets go once the gripper holds the ball.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from .._validation import as_1d_float, check_finite, check_positive
from ..exceptions import InvalidTypeError, InvalidValueError, UnavailableError

__all__ = [
    "BALL_MASS",
    "BALL_RADIUS",
    "BallState",
    "Scene",
    "SceneConfig",
    "circle_path",
    "direct_client",
    "line_path",
]

# A regulation ball (ITTF Handbook, "The Laws of Table Tennis", 2.3 The Ball): 40 mm diameter, 2.7 g,
# and "it shall bounce up 24-26 cm when dropped from a height of 30.5 cm on to a standard steel block",
# i.e. a coefficient of restitution sqrt(h1/h0) = 0.89-0.92 against a rigid surface.
BALL_RADIUS = 0.020
"""Radius of a regulation 40 mm ping-pong ball, m (ITTF law 2.3.1)."""
BALL_MASS = 0.0027
"""Mass of a regulation ping-pong ball, kg (ITTF law 2.3.2)."""
BALL_RESTITUTION = 0.9
"""Coefficient of restitution of the ball on a rigid block, the middle of ITTF law 2.3.4's 0.89-0.92."""

# Where the hidden stick is parked: far below the table and behind the camera's far plane.
_PARKED = (0.0, 0.0, -50.0)


@dataclass(frozen=True)
class SceneConfig:
    """Geometry and physics of the scene.

    Parameters
    ----------
    physics_hz : float
        Physics rate. A multiple of the camera's 90 fps (900 Hz by default), so every camera frame
        falls exactly on a physics step.
    gravity : float
        Magnitude of gravity along ``-z``, m/s^2. It acts on the ball, the scene's one free body,
        as a force that :meth:`Scene.step` applies before every physics step; pybullet's own
        gravity is off, so an arm in the scene, which would cancel gravity on its links anyway
        (:meth:`~seds_opt.sim.robot.KatanaArm.compensate_gravity`), needs no compensation forces.
    table_size : tuple of 2 floats
        Extent of the table top in x and y, m. Kept small (about 2 m), because large triangles are
        what makes TinyRenderer slow.
    table_center : tuple of 2 floats
        x, y of the table top's centre, m.
    ramp_angle_deg : float
        Inclination of the ramp, degrees, in (0, 60).
    ramp_length, ramp_width, ramp_thickness : float
        Size of the ramp board, m (length along the slope).
    ramp_bottom : tuple of 3 floats
        Middle of the ramp's lower edge on its top surface, m. With ``z = 0`` the ramp meets the
        table and the ball rolls on; with ``z > 0`` it leaves the ramp flying.
    ramp_yaw_deg : float
        Downhill direction in the horizontal plane, degrees from +x (180: towards the robot base).
    ball_radius, ball_mass : float
        Ball size and mass (40 mm, 2.7 g).
    ball_rolling_friction : float
        Rolling-friction coefficient of the ball, m (torque arm). Must stay well below
        ``r tan(theta)`` or the ball stalls on the ramp.
    lateral_friction : float
        Lateral friction of table, ramp and ball. pybullet multiplies the two bodies' values, and
        rolling without slip on a shell needs the product >= ``0.4 tan(theta)``.
    restitution : float
        Restitution of the table and the ramp. Bullet multiplies the two bodies' coefficients, so 0
        (the default) keeps the ball from hopping at the ramp-to-table kink, which the analytic rolling
        of the scene (and the demonstrations) assume.
    ball_restitution : float
        Restitution of the ball, in [0, 1]: :data:`BALL_RESTITUTION` (ITTF). It acts against bodies
        with a restitution of their own, such as the gripper's fingers.
    stick_stiffness, stick_damping : float
        Spring (N/m) and damper (N·s/m) of the physical stick (:meth:`Scene.attach_stick`) about its
        tip, on top of the weight and tip-acceleration feed-forward. 1 N/m with critical damping
        (``2 sqrt(k m)`` = 0.104 N·s/m for the 2.7 g ball): a 3 mm push meets 3 mN.
    stick_max_force : float
        Force limit of the physical stick, N: the most the hand holding the stick applies to the ball
        (0.5 N, about 19 times the ball's weight).
    drag_coefficient : float
        Quadratic air-drag coefficient ``C_d`` applied by :meth:`Scene.step`; 0 disables drag. About
        0.5 for a sphere; drag is about 8 % of the driving force at 1 m/s.
    air_density : float
        kg/m^3.
    stick_radius, stick_length : float
        The holding stick (a visual-only cylinder hanging below a held ball), m.
    """

    physics_hz: float = 900.0
    gravity: float = 9.81
    table_size: tuple[float, float] = (2.0, 1.4)
    table_center: tuple[float, float] = (0.55, 0.0)
    ramp_angle_deg: float = 10.0
    ramp_length: float = 0.6
    ramp_width: float = 0.3
    ramp_thickness: float = 0.01
    ramp_bottom: tuple[float, float, float] = (0.75, 0.0, 0.0)
    ramp_yaw_deg: float = 180.0
    ball_radius: float = BALL_RADIUS
    ball_mass: float = BALL_MASS
    ball_rolling_friction: float = 1e-4
    lateral_friction: float = 0.5
    restitution: float = 0.0
    ball_restitution: float = BALL_RESTITUTION
    stick_stiffness: float = 1.0
    stick_damping: float = 0.104
    stick_max_force: float = 0.5
    drag_coefficient: float = 0.0
    air_density: float = 1.2
    stick_radius: float = 0.003
    stick_length: float = 0.35

    def __post_init__(self):
        check_positive(self.physics_hz, "physics_hz")
        check_positive(self.gravity, "gravity", allow_zero=True)
        for name in ("table_size", "table_center", "ramp_bottom"):
            length = 3 if name == "ramp_bottom" else 2
            object.__setattr__(self, name, tuple(as_1d_float(getattr(self, name), name, length=length).tolist()))
        for v, name in zip(self.table_size, ("table_size[0]", "table_size[1]"), strict=True):
            check_positive(v, name)
        angle = check_positive(self.ramp_angle_deg, "ramp_angle_deg")
        if angle >= 60.0:
            raise InvalidValueError(f"ramp_angle_deg must be in (0, 60) degrees, got {self.ramp_angle_deg!r}")
        check_finite(self.ramp_yaw_deg, "ramp_yaw_deg")
        for name in ("ramp_length", "ramp_width", "ramp_thickness", "ball_radius", "ball_mass", "air_density",
                     "stick_radius", "stick_length"):
            check_positive(getattr(self, name), name)
        for name in ("ball_rolling_friction", "lateral_friction", "restitution", "drag_coefficient"):
            check_positive(getattr(self, name), name, allow_zero=True)
        for name in ("restitution", "ball_restitution"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise InvalidValueError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        check_positive(self.stick_max_force, "stick_max_force")
        check_positive(self.stick_stiffness, "stick_stiffness")
        check_positive(self.stick_damping, "stick_damping", allow_zero=True)
        stall = self.ball_radius * np.tan(np.radians(self.ramp_angle_deg))
        if self.ball_rolling_friction >= stall:
            raise InvalidValueError(
                f"ball_rolling_friction={self.ball_rolling_friction!r} m would stall the ball on the ramp "
                f"(stall at r tan(theta) = {stall:.2e} m); use a value around 1e-4"
            )

    @property
    def dt(self) -> float:
        """Physics time step, s."""
        return 1.0 / self.physics_hz

    @property
    def ball_inertia(self) -> float:
        """Principal moment of inertia of the hollow shell, ``2/3 m r^2``, kg m^2."""
        return 2.0 / 3.0 * self.ball_mass * self.ball_radius**2


@dataclass(frozen=True)
class BallState:
    """True state of the ball, in the world (= robot) frame.

    Attributes
    ----------
    position : ndarray of shape (3,)
        Centre, m.
    velocity : ndarray of shape (3,)
        Linear velocity of the centre, m/s.
    angular_velocity : ndarray of shape (3,)
        rad/s.
    top : ndarray of shape (3,)
        Topmost point, ``position + r e_z``: what the detector reports.
    """

    position: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    top: np.ndarray


@contextlib.contextmanager
def direct_client() -> Iterator[int]:
    """Connect a headless pybullet client (DIRECT) and disconnect it on exit.

    Yields
    ------
    client : int
        The ``physicsClientId`` to pass on every call.
    """
    client = p.connect(p.DIRECT)
    if client < 0:
        raise UnavailableError("pybullet.connect(DIRECT) failed")
    try:
        yield client
    finally:
        p.disconnect(physicsClientId=client)


class Scene:
    """The experiment scene built in an existing pybullet client.

    Parameters
    ----------
    client : int
        ``physicsClientId`` of a connected client (for example from :func:`direct_client`).
    config : SceneConfig, optional

    Attributes
    ----------
    table_id, ramp_id, ball_id, stick_id : int
        pybullet body unique ids.
    ramp_up : ndarray of shape (3,)
        Unit vector up the slope.
    ramp_normal : ndarray of shape (3,)
        Unit normal of the ramp's top surface.
    """

    def __init__(self, client: int, config: SceneConfig | None = None):
        if isinstance(client, bool) or not isinstance(client, int | np.integer):
            raise InvalidTypeError(f"client must be a pybullet physicsClientId (int), got {client!r}")
        if not p.isConnected(physicsClientId=int(client)):
            raise InvalidValueError(f"client={client} is not a connected pybullet client")
        if config is None:
            config = SceneConfig()
        if not isinstance(config, SceneConfig):
            raise InvalidTypeError(f"config must be a SceneConfig, got {type(config).__name__}")
        self.client = int(client)
        self.config = config
        self._held = False
        #: Seconds spent inside ``stepSimulation`` so far: pybullet's own physics, apart from what
        #: this package does around each step (gravity compensation, the stick, drag, the contact log).
        self.step_time = 0.0
        # the physical stick's tip (position, velocity, acceleration), each 3 floats, or None
        self._stick: tuple | None = None
        self._stick_force = (0.0, 0.0, 0.0)
        self._extra_ids: list[int] = []
        theta = np.radians(config.ramp_angle_deg)
        yaw = np.radians(config.ramp_yaw_deg)
        downhill = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        self.ramp_up = -np.cos(theta) * downhill + np.array([0.0, 0.0, np.sin(theta)])
        self.ramp_normal = np.sin(theta) * downhill + np.array([0.0, 0.0, np.cos(theta)])
        self._build()

    # ------------------------------------------------------------------ building
    def _build(self) -> None:
        cfg, cid = self.config, self.client
        # The ball's weight is applied in step(), together with the stick's force or the drag: pybullet's
        # gravity would also pull on the arm's links, which the arm must then cancel link by link before
        # every step (nine forces and a forward-kinematics call, 0.3 ms of a 5 ms frame at 900 Hz).
        p.setGravity(0.0, 0.0, 0.0, physicsClientId=cid)
        p.setTimeStep(cfg.dt, physicsClientId=cid)
        # Sorted contact pairs: otherwise the solver's order of the pairs, and with it the outcome of a
        # contact, depends on which pairs earlier episodes in this world created (measured: the roll's
        # baseline, seed 2, took 1.46 mN·s after a learned episode in the same world and 0.60 in a
        # fresh one; sorted, 0.60 both ways, and every episode is a function of its own inputs).
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=cid)

        # Table: a thin static box (not plane.urdf, whose 30 m textured quad costs 5 ms per frame).
        half = [cfg.table_size[0] / 2, cfg.table_size[1] / 2, 0.01]
        self.table_id = self._static_box(half, [cfg.table_center[0], cfg.table_center[1], -0.01], [0, 0, 0, 1],
                                         rgba=[0.75, 0.75, 0.7, 1.0])

        # Ramp: box axes (up-slope, across, normal); the top face passes through ramp_bottom.
        across = np.cross(self.ramp_normal, self.ramp_up)
        rot = np.column_stack([self.ramp_up, across, self.ramp_normal])
        quat = Rotation.from_matrix(rot).as_quat()
        center = (np.asarray(cfg.ramp_bottom) + 0.5 * cfg.ramp_length * self.ramp_up
                  - 0.5 * cfg.ramp_thickness * self.ramp_normal)
        self.ramp_id = self._static_box([cfg.ramp_length / 2, cfg.ramp_width / 2, cfg.ramp_thickness / 2],
                                        center, quat, rgba=[0.55, 0.45, 0.35, 1.0])

        col = p.createCollisionShape(p.GEOM_SPHERE, radius=cfg.ball_radius, physicsClientId=cid)
        vis = p.createVisualShape(p.GEOM_SPHERE, radius=cfg.ball_radius, rgbaColor=[1.0, 0.55, 0.1, 1.0],
                                  physicsClientId=cid)
        self.ball_id = p.createMultiBody(baseMass=cfg.ball_mass, baseCollisionShapeIndex=col,
                                         baseVisualShapeIndex=vis, basePosition=list(self.ramp_point(0.5)),
                                         physicsClientId=cid)
        inertia = cfg.ball_inertia
        p.changeDynamics(self.ball_id, -1, linearDamping=0.0, angularDamping=0.0,
                         localInertiaDiagonal=[inertia] * 3, rollingFriction=cfg.ball_rolling_friction,
                         lateralFriction=cfg.lateral_friction, restitution=cfg.ball_restitution,
                         physicsClientId=cid)

        stick_vis = p.createVisualShape(p.GEOM_CYLINDER, radius=cfg.stick_radius, length=cfg.stick_length,
                                        rgbaColor=[0.3, 0.2, 0.1, 1.0], physicsClientId=cid)
        self.stick_id = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=-1,
                                          baseVisualShapeIndex=stick_vis, basePosition=list(_PARKED),
                                          physicsClientId=cid)

    def _static_box(self, half_extents, position, quat, *, rgba) -> int:
        cid = self.client
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half_extents), physicsClientId=cid)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half_extents), rgbaColor=list(rgba),
                                  physicsClientId=cid)
        body = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                                 basePosition=list(np.asarray(position, dtype=float)),
                                 baseOrientation=list(np.asarray(quat, dtype=float)), physicsClientId=cid)
        p.changeDynamics(body, -1, lateralFriction=self.config.lateral_friction,
                         restitution=self.config.restitution, physicsClientId=cid)
        return body

    def add_box(self, half_extents, position, quat=(0.0, 0.0, 0.0, 1.0)) -> int:
        """Add a static box (a distractor for the detector, for example).

        Parameters
        ----------
        half_extents : array-like of shape (3,)
            m.
        position : array-like of shape (3,)
            Centre, m.
        quat : array-like of shape (4,), optional
            Orientation ``(x, y, z, w)``.

        Returns
        -------
        body_id : int
        """
        half = as_1d_float(half_extents, "half_extents", length=3)
        if np.any(half <= 0):
            raise InvalidValueError(f"half_extents must be positive, got {half}")
        body = self._static_box(half, as_1d_float(position, "position", length=3),
                                as_1d_float(quat, "quat", length=4), rgba=[0.2, 0.4, 0.8, 1.0])
        self._extra_ids.append(body)
        return body

    def remove_body(self, body_id: int) -> None:
        """Remove a body added with :meth:`add_box`."""
        if body_id not in self._extra_ids:
            raise InvalidValueError(f"body_id={body_id} was not added with add_box (added: {self._extra_ids})")
        p.removeBody(body_id, physicsClientId=self.client)
        self._extra_ids.remove(body_id)

    # ------------------------------------------------------------------ geometry helpers
    def ramp_point(self, distance: float, lateral: float = 0.0) -> np.ndarray:
        """Centre of a ball resting on the ramp.

        Parameters
        ----------
        distance : float
            Distance up the slope from the lower edge, m, in ``[0, ramp_length]``.
        lateral : float, optional
            Offset across the ramp, m, within half its width.

        Returns
        -------
        centre : ndarray of shape (3,)
        """
        cfg = self.config
        distance = float(distance)
        if not 0.0 <= distance <= cfg.ramp_length:
            raise InvalidValueError(f"distance must be in [0, ramp_length={cfg.ramp_length}], got {distance!r}")
        if abs(float(lateral)) > cfg.ramp_width / 2:
            raise InvalidValueError(f"lateral must be within +-ramp_width/2 = {cfg.ramp_width / 2}, got {lateral!r}")
        across = np.cross(self.ramp_normal, self.ramp_up)
        return (np.asarray(cfg.ramp_bottom) + distance * self.ramp_up + float(lateral) * across
                + cfg.ball_radius * self.ramp_normal)

    # ------------------------------------------------------------------ ball state
    def place_ball(self, position, velocity=(0.0, 0.0, 0.0), *, rolling_normal=None) -> None:
        """Put the (free) ball at ``position`` with ``velocity``; releases any hold.

        Parameters
        ----------
        position : array-like of shape (3,)
            Centre, m.
        velocity : array-like of shape (3,), optional
            m/s.
        rolling_normal : array-like of shape (3,), optional
            Normal of the surface the ball rests on. If given, the angular velocity is set to
            ``n x v / r`` so the ball starts rolling without slip instead of sliding.
        """
        pos = as_1d_float(position, "position", length=3)
        vel = as_1d_float(velocity, "velocity", length=3)
        omega = np.zeros(3)
        if rolling_normal is not None:
            n = as_1d_float(rolling_normal, "rolling_normal", length=3)
            norm = np.linalg.norm(n)
            if norm == 0:
                raise InvalidValueError("rolling_normal must not be the zero vector")
            omega = np.cross(n / norm, vel) / self.config.ball_radius
        self._park_stick()
        p.resetBasePositionAndOrientation(self.ball_id, pos.tolist(), [0, 0, 0, 1], physicsClientId=self.client)
        p.resetBaseVelocity(self.ball_id, vel.tolist(), omega.tolist(), physicsClientId=self.client)

    def hold_ball(self, position, velocity=(0.0, 0.0, 0.0), *, show_stick: bool = True) -> None:
        """Move the ball kinematically, as if held on the stick; call before every physics step.

        Parameters
        ----------
        position : array-like of shape (3,)
            Ball centre, m.
        velocity : array-like of shape (3,), optional
            Its velocity, m/s (kept after :meth:`release_ball`).
        show_stick : bool, optional
            Also move the (visual-only) stick under the ball. Only the camera sees it, so a caller
            that holds the ball before every physics step may move it once per frame.
        """
        pos = as_1d_float(position, "position", length=3)
        vel = as_1d_float(velocity, "velocity", length=3)
        cid = self.client
        if self._stick is not None:
            self._park_stick()
        # Resetting pose *and* velocity every step cancels the one step of free fall in between.
        p.resetBasePositionAndOrientation(self.ball_id, pos.tolist(), [0, 0, 0, 1], physicsClientId=cid)
        p.resetBaseVelocity(self.ball_id, vel.tolist(), [0.0, 0.0, 0.0], physicsClientId=cid)
        if show_stick:
            self._show_stick(pos)
        self._held = True

    def _hold_kinematic(self, position, velocity) -> None:
        """:meth:`hold_ball` without the stick and the argument checks, for a trusted path before every step."""
        cid = self.client
        p.resetBasePositionAndOrientation(self.ball_id, [float(v) for v in position], [0, 0, 0, 1],
                                          physicsClientId=cid)
        p.resetBaseVelocity(self.ball_id, [float(v) for v in velocity], [0.0, 0.0, 0.0], physicsClientId=cid)

    def _show_stick(self, ball_center: np.ndarray) -> None:
        # The stick ends a hair below the ball so it never pokes above the ball's silhouette.
        stick_center = ball_center - np.array([0.0, 0.0, 0.98 * self.config.ball_radius + self.config.stick_length / 2])
        p.resetBasePositionAndOrientation(self.stick_id, stick_center.tolist(), [0, 0, 0, 1],
                                          physicsClientId=self.client)

    def attach_stick(self, position, velocity=(0.0, 0.0, 0.0)) -> None:
        """Put the ball at ``position`` on a *physical* stick: a compliant, force-limited holder.

        Unlike :meth:`hold_ball`, the ball stays a dynamic body. Before every physics step
        (:meth:`step`) the stick applies

            F = m (a_tip - g) + k (p_tip - x) + c (v_tip - v),   |F| <= stick_max_force,

        the ball's weight and the tip's acceleration as feed-forward plus a spring-damper
        (``stick_stiffness``, ``stick_damping``) to the tip, so the ball follows the tip's path
        and a gripper that pushes it sideways meets a few millinewtons, as a hand holding a stick
        gives way. Move the tip with :meth:`move_stick` before every physics step.

        Parameters
        ----------
        position : array-like of shape (3,)
            Ball centre, m.
        velocity : array-like of shape (3,), optional
            Its initial velocity, m/s.
        """
        pos = as_1d_float(position, "position", length=3)
        vel = as_1d_float(velocity, "velocity", length=3)
        self.release_ball()
        cid = self.client
        p.resetBasePositionAndOrientation(self.ball_id, pos.tolist(), [0, 0, 0, 1], physicsClientId=cid)
        p.resetBaseVelocity(self.ball_id, vel.tolist(), [0.0, 0.0, 0.0], physicsClientId=cid)
        self._stick = (pos.tolist(), vel.tolist(), [0.0, 0.0, 0.0])
        self._stick_force = (0.0, 0.0, 0.0)
        self.move_stick(pos, vel)

    def move_stick(self, position, velocity=(0.0, 0.0, 0.0), acceleration=(0.0, 0.0, 0.0), *,
                   show_stick: bool = True) -> None:
        """Set the tip of the physical stick (:meth:`attach_stick`) for the next physics step.

        Parameters
        ----------
        position, velocity, acceleration : array-like of shape (3,)
            The tip's position (m), velocity (m/s) and acceleration (m/s²).
        show_stick : bool, optional
            Also move the visual stick (see :meth:`hold_ball`).
        """
        if self._stick is None:
            raise InvalidValueError("the ball is not on the physical stick; call attach_stick first")
        pos = as_1d_float(position, "position", length=3)
        self._set_stick_tip(pos.tolist(), as_1d_float(velocity, "velocity", length=3).tolist(),
                            as_1d_float(acceleration, "acceleration", length=3).tolist())
        if show_stick:
            self._show_stick(pos)

    def _set_stick_tip(self, position: list, velocity: list, acceleration: list) -> None:
        """:meth:`move_stick` without its checks, for the world's own finite floats (3 each) before every
        physics step (the checks were 0.17-0.19 ms of a ~4 ms frame in experiments 1 and 2)."""
        self._stick = (position, velocity, acceleration)
        self._held = True

    @property
    def on_physical_stick(self) -> bool:
        """Whether the ball hangs on the compliant stick of :meth:`attach_stick`."""
        return self._stick is not None

    def stick_force(self) -> np.ndarray:
        """Force (3,) the physical stick applied in the last physics step, N (zeros without one)."""
        return np.array(self._stick_force, dtype=float)

    def _apply_stick_force(self, velocity=None) -> None:
        # Before every physics step: in scalars, as numpy's per-call overhead on 3-vectors was more
        # than half of this method's time (14-24 us a call before, 6-10 after). ``velocity``: the ball's
        # linear velocity if the caller has just read it after the previous step (nothing moved it since).
        cfg, cid = self.config, self.client
        x, v, a = self._stick
        pos = p.getBasePositionAndOrientation(self.ball_id, physicsClientId=cid)[0]
        vel = p.getBaseVelocity(self.ball_id, physicsClientId=cid)[0] if velocity is None else velocity
        m, k, c = cfg.ball_mass, cfg.stick_stiffness, cfg.stick_damping
        g = (0.0, 0.0, -cfg.gravity)
        force = [m * (a[i] - g[i]) + k * (x[i] - pos[i]) + c * (v[i] - vel[i]) for i in range(3)]
        norm = math.sqrt(force[0] * force[0] + force[1] * force[1] + force[2] * force[2])
        if norm > cfg.stick_max_force:
            scale = cfg.stick_max_force / norm
            force = [f * scale for f in force]
        self._stick_force = tuple(force)
        # External forces are cleared after each step, so the stick's force (and the ball's weight) is
        # applied every step.
        p.applyExternalForce(self.ball_id, -1, [force[0], force[1], force[2] - m * cfg.gravity], pos, p.WORLD_FRAME,
                             physicsClientId=cid)

    def release_ball(self) -> None:
        """Let go of a held ball (either stick): physics continues with its current velocity."""
        self._park_stick()

    def _park_stick(self) -> None:
        self._stick = None
        self._stick_force = (0.0, 0.0, 0.0)
        if self._held:
            p.resetBasePositionAndOrientation(self.stick_id, list(_PARKED), [0, 0, 0, 1],
                                              physicsClientId=self.client)
        self._held = False

    @property
    def is_held(self) -> bool:
        """Whether the ball is currently on the stick."""
        return self._held

    def ball_state(self) -> BallState:
        """Read the ball's true state from pybullet.

        Returns
        -------
        BallState
        """
        pos, _ = p.getBasePositionAndOrientation(self.ball_id, physicsClientId=self.client)
        vel, omega = p.getBaseVelocity(self.ball_id, physicsClientId=self.client)
        pos = np.asarray(pos, dtype=float)
        return BallState(position=pos, velocity=np.asarray(vel, dtype=float),
                         angular_velocity=np.asarray(omega, dtype=float),
                         top=pos + np.array([0.0, 0.0, self.config.ball_radius]))

    def step(self, n_steps: int = 1, *, before_step: Callable[[], None] | None = None) -> None:
        """Advance physics by ``n_steps`` steps, applying air drag to a free ball if configured.

        Parameters
        ----------
        n_steps : int, optional
            Physics steps.
        before_step : callable, optional
            Called with no arguments right before every ``stepSimulation`` (the scene's own
            world has no pybullet gravity, so an arm in it needs no ``compensate_gravity``).
        """
        if isinstance(n_steps, bool) or not isinstance(n_steps, int | np.integer) or n_steps < 1:
            raise InvalidValueError(f"n_steps must be a positive integer, got {n_steps!r}")
        if before_step is not None and not callable(before_step):
            raise InvalidTypeError(f"before_step must be callable or None, got {before_step!r}")
        for _ in range(int(n_steps)):
            if before_step is not None:
                before_step()
            self._step_once()

    def _step_once(self, velocity=None) -> None:
        """One physics step with the ball's forces (:meth:`step` without its checks, for the world's loop).

        ``velocity``: the ball's linear velocity (3 floats) as read after the previous step, if nothing
        has moved the ball since (saves reading it again for the stick's force).
        """
        cfg, cid = self.config, self.client
        if self._stick is not None:
            self._apply_stick_force(velocity)  # with the ball's weight
        elif not self._held:  # a free ball: its weight and the air's drag (a held one is reset every step)
            pos = p.getBasePositionAndOrientation(self.ball_id, physicsClientId=cid)[0]
            weight = -cfg.ball_mass * cfg.gravity
            force = [0.0, 0.0, weight]
            if cfg.drag_coefficient > 0:
                vel = p.getBaseVelocity(self.ball_id, physicsClientId=cid)[0]
                scale = -0.5 * cfg.air_density * cfg.drag_coefficient * (math.pi * cfg.ball_radius**2) * math.sqrt(
                    vel[0] * vel[0] + vel[1] * vel[1] + vel[2] * vel[2])
                force = [scale * vel[0], scale * vel[1], scale * vel[2] + weight]
            # External forces are cleared after each step, so they are re-applied every step.
            p.applyExternalForce(self.ball_id, -1, force, pos, p.WORLD_FRAME, physicsClientId=cid)
        t0 = time.perf_counter()
        p.stepSimulation(physicsClientId=cid)
        self.step_time += time.perf_counter() - t0


def line_path(start, end, duration: float) -> Callable[[float], tuple[np.ndarray, np.ndarray]]:
    """A straight stick path at constant speed, holding still at ``end`` after ``duration``.

    Parameters
    ----------
    start, end : array-like of shape (3,)
        Ball centre at ``t = 0`` and at ``t = duration``, m.
    duration : float
        s.

    Returns
    -------
    path : callable
        ``path(t) -> (position (3,), velocity (3,))``.
    """
    a = as_1d_float(start, "start", length=3)
    b = as_1d_float(end, "end", length=3)
    duration = check_positive(duration, "duration")
    vel = (b - a) / duration

    def path(t: float):
        s = min(max(float(t), 0.0), duration)
        moving = 0.0 < float(t) < duration
        return a + vel * s, (vel.copy() if moving else np.zeros(3))

    return path


def circle_path(center, radius: float, period: float, *, normal=(0.0, 1.0, 0.0),
                phase: float = 0.0) -> Callable[[float], tuple[np.ndarray, np.ndarray]]:
    """A circular stick path at constant speed.

    Parameters
    ----------
    centre : array-like of shape (3,)
        m.
    radius : float
        m.
    period : float
        s per revolution.
    normal : array-like of shape (3,), optional
        Normal of the circle's plane (default: a vertical plane facing y).
    phase : float, optional
        Starting angle, rad.

    Returns
    -------
    path : callable
        ``path(t) -> (position (3,), velocity (3,))``.
    """
    c = as_1d_float(center, "center", length=3)
    radius = check_positive(radius, "radius")
    period = check_positive(period, "period")
    n = as_1d_float(normal, "normal", length=3)
    if np.linalg.norm(n) == 0:
        raise InvalidValueError("normal must not be the zero vector")
    n = n / np.linalg.norm(n)
    helper = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    w = 2.0 * np.pi / period

    def path(t: float):
        ang = w * float(t) + phase
        pos = c + radius * (np.cos(ang) * e1 + np.sin(ang) * e2)
        vel = radius * w * (-np.sin(ang) * e1 + np.cos(ang) * e2)
        return pos, vel

    return path
