"""The catching world: scene, Katana arm and (optionally) the depth camera in one pybullet client.

:class:`CatchWorld` owns the client and advances everything by one control period at a time, so
that the ball's weight (the scene's gravity acts on the ball alone, so the arm needs no gravity
compensation) and the stick's force are applied exactly once before every physics step, and a ball
held on the stick is re-posed before every step too.

Two contact models:

* **No contact** (``gripper=None``): the arm never collides with the ball (``setCollisionFilterPair``
  on every link) and a held ball moves kinematically. This tests the *rendezvous* of the paper
  (matched position and velocity): the relative speed when the two first come within the contact
  radius (:attr:`ExperimentConfig.contact_radius` in :mod:`seds_opt.sim.experiments`) is what a
  grasp would have to absorb.
* **A physical catch** (``gripper=GripperConfig(...)``): the ball collides with the gripper's palm and
  fingers (:class:`~seds_opt.sim.gripper.Hand`), a held ball hangs on the compliant physical
  stick (:meth:`~seds_opt.sim.scene.Scene.attach_stick`) until both fingers hold it, the arm
  steers the grasp point (``ArmConfig.tool_offset``), and every physics step's contact forces are
  logged.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import pybullet as p
from scipy.optimize import least_squares

from .._validation import as_1d_float
from ..exceptions import InvalidTypeError, InvalidValueError, UnavailableError
from .camera import Camera, CameraConfig
from .detection import BallDetector, DetectorConfig
from .gripper import GripperConfig, Hand
from .robot import JOINT_LOWER_LIMITS, JOINT_UPPER_LIMITS, READY_POSE, ArmConfig, KatanaArm, forward_kinematics
from .scene import Scene, SceneConfig

__all__ = ["CatchWorld", "HeldPath", "solve_ik", "CATCH_START_TCP"]

#: TCP start position (m) of every episode: in front of the base, above the table, between the ramp's
#: foot (x = 0.75 m) and the robot, so the arm can meet a ball rolling towards it.
CATCH_START_TCP = (0.45, 0.0, 0.16)

HeldPath = Callable[[float], tuple[np.ndarray, np.ndarray]]
"""``path(t) -> (centre (3,), velocity (3,))`` of a ball held on the stick."""


def solve_ik(target, *, q_rest=None) -> np.ndarray:
    """Joint angles placing the TCP at ``target`` (base = world frame), closest to a rest posture.

    Bounded least squares on the numpy forward kinematics with a small posture term, so the
    redundant wrist pitch takes the rest posture's value as far as the position allows.

    Parameters
    ----------
    target : array-like of shape (3,)
        TCP position (m).
    q_rest : array-like of shape (5,), optional
        Preferred posture; default :data:`~seds_opt.sim.robot.READY_POSE`.

    Returns
    -------
    q : ndarray of shape (5,)

    Raises
    ------
    ValueError
        If ``target`` is out of reach (residual above 1 mm).
    """
    target = as_1d_float(target, "target", length=3)
    q_rest = READY_POSE if q_rest is None else as_1d_float(q_rest, "q_rest", length=5)
    margin = 0.05
    lo, hi = JOINT_LOWER_LIMITS + margin, JOINT_UPPER_LIMITS - margin

    def residual(q, w):
        return np.r_[forward_kinematics(q) - target, w * (q - q_rest)]

    # The posture term picks the redundant solution; a second, nearly unweighted pass removes its bias.
    sol = least_squares(residual, np.clip(q_rest, lo, hi), bounds=(lo, hi), args=(0.01,), xtol=1e-12, ftol=1e-12)
    sol = least_squares(residual, sol.x, bounds=(lo, hi), args=(1e-5,), xtol=1e-14, ftol=1e-14)
    err = float(np.linalg.norm(forward_kinematics(sol.x) - target))
    if err > 1e-3:
        raise InvalidValueError(f"target={target.tolist()} is out of the arm's reach "
                                f"(closest TCP {err * 1e3:.1f} mm away)")
    return sol.x


@dataclass(frozen=True)
class _Rates:
    n_sub: int
    T: float


class CatchWorld:
    """Scene + arm (+ camera and detector) in a fresh pybullet client.

    Parameters
    ----------
    arm_config : ArmConfig, optional
        Control rate must equal the camera frame rate (one detection per control period).
    scene_config : SceneConfig, optional
    camera_config : CameraConfig or None, optional
        ``None`` builds no camera (the teacher does not need one).
    detector_config : DetectorConfig, optional
        Default: matched to the camera's noise model.
    q0 : array-like of shape (5,), optional
        Arm start posture; default the IK solution for :data:`CATCH_START_TCP`.
    gui : bool, optional
        Connect in pybullet GUI mode instead of DIRECT.
    with_camera : bool, optional
        Build the camera and the detector.
    gripper : GripperConfig or None, optional
        A physical catch (see the module docstring); ``None``: no contact between arm and ball.
        It sets the arm's finger opening, finger force and tool offset.

    Attributes
    ----------
    client : int
    scene : Scene
    arm : KatanaArm
    camera : Camera or None
    detector : BallDetector or None
    hand : Hand or None
        The catching hand when ``gripper`` is given.
    q0 : ndarray of shape (5,)
    """

    def __init__(self, *, arm_config: ArmConfig | None = None, scene_config: SceneConfig | None = None,
                 camera_config: CameraConfig | None = None, detector_config: DetectorConfig | None = None,
                 q0=None, gui: bool = False, with_camera: bool = True, gripper: GripperConfig | None = None):
        if not isinstance(gui, bool):
            raise InvalidTypeError(f"gui must be a bool, got {gui!r}")
        if gripper is not None and not isinstance(gripper, GripperConfig):
            raise InvalidTypeError(f"gripper must be a GripperConfig or None, got {type(gripper).__name__}")
        arm_config = arm_config or ArmConfig()
        if gripper is not None:
            arm_config = replace(arm_config, gripper_opening=gripper.open_angle, gripper_force=gripper.force,
                                 tool_offset=gripper.tool_offset)
        scene_config = scene_config or SceneConfig()
        if with_camera:
            camera_config = camera_config or CameraConfig()
            if abs(camera_config.fps - arm_config.control_rate) > 1e-9:
                raise InvalidValueError(f"arm_config.control_rate ({arm_config.control_rate} Hz) must equal the camera "
                                 f"frame rate camera_config.fps ({camera_config.fps} Hz)")
        self.q0 = solve_ik(CATCH_START_TCP) if q0 is None else as_1d_float(q0, "q0", length=5)
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        if self.client < 0:
            raise UnavailableError("pybullet.connect failed" + (" (GUI mode needs a display)" if gui else ""))
        try:
            self.scene = Scene(self.client, scene_config)
            self.arm = KatanaArm(self.client, config=arm_config, q0=self.q0)
            self.hand = None
            if gripper is not None:
                self.hand = Hand(self.arm, self.scene.ball_id, gripper, ball_mass=self.scene.config.ball_mass,
                                 ball_radius=self.scene.config.ball_radius)
            else:
                for link in range(-1, p.getNumJoints(self.arm.body_id, physicsClientId=self.client)):
                    p.setCollisionFilterPair(self.arm.body_id, self.scene.ball_id, link, -1, 0,
                                             physicsClientId=self.client)
            self._rates = _Rates(self.arm.n_substeps, arm_config.control_period)
            self.camera = self.detector = None
            if with_camera:
                self.camera = Camera(self.client, camera_config)
                if not gui:  # render the table and the ramp once (a GUI must keep showing them)
                    self.camera.freeze_static([self.scene.table_id, self.scene.ramp_id])
                self.scene.place_ball((0.0, 0.0, -5.0))  # out of view: the empty scene (arm at its start)
                background = self.camera.capture_background(9)
                detector_config = detector_config or DetectorConfig(
                    noise_std_at_1m=camera_config.noise_std_at_1m, noise_exponent=camera_config.noise_exponent,
                    noise_floor=camera_config.noise_floor)
                self.detector = BallDetector(self.camera.intrinsics, self.camera.T_robot_camera, background,
                                             detector_config)
                # where every episode's camera noise starts (reset): the catchers compared in one world
                # meet the same noise (common random numbers), and no episode depends on those before it
                self._noise_start = copy.deepcopy(self.camera.rng.bit_generator.state)
        except BaseException:
            p.disconnect(physicsClientId=self.client)
            raise
        self.time = 0.0
        self._held: HeldPath | None = None

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        if self.client is not None and p.isConnected(physicsClientId=self.client):
            p.disconnect(physicsClientId=self.client)
        self.client = None

    def __enter__(self) -> CatchWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def control_period(self) -> float:
        """Control (and camera frame) period, s."""
        return self._rates.T

    def reset(self, *, held: HeldPath | None = None, release=None) -> None:
        """Start an episode: arm at ``q0`` at rest, clock at 0, ball held on ``held`` or released, and the
        camera's noise from where it started after the background (every episode from the same draws).

        Parameters
        ----------
        held : callable, optional
            Stick path ``path(t) -> (centre, velocity)``.
        release : tuple, optional
            ``(centre (3,), velocity (3,))`` of a free ball rolling on the ramp (rolling without slip).
        """
        if (held is None) == (release is None):
            raise InvalidValueError("give exactly one of held (a stick path) or release (centre, velocity)")
        self.arm.reset(self.q0)
        self.time = 0.0
        self._held = held
        if self.camera is not None:
            self.camera.rng.bit_generator.state = copy.deepcopy(self._noise_start)
        if self.hand is not None:
            self.hand.reset()
        if held is not None:
            if self.hand is not None:
                self.scene.attach_stick(*held(0.0))
            else:
                self.scene.hold_ball(*held(0.0))
        else:
            center, velocity = release
            self.scene.place_ball(center, velocity, rolling_normal=self.scene.ramp_normal)

    def advance(self) -> None:
        """Advance the world by one control period (the arm keeps the command last sent).

        Raises
        ------
        InvalidValueError
            pybullet's gravity was set on this world's client: the scene applies its own
            (``SceneConfig.gravity``) to the ball, and the arm has no compensation for pybullet's.
        """
        params = p.getPhysicsEngineParameters(physicsClientId=self.client)
        g = (params["gravityAccelerationX"], params["gravityAccelerationY"], params["gravityAccelerationZ"])
        if g != (0.0, 0.0, 0.0):
            raise InvalidValueError(f"pybullet's gravity on this world's client is {g}: the scene applies "
                                    "SceneConfig.gravity to the ball itself and keeps pybullet's at zero (the arm "
                                    "is not compensated for it); give CatchWorld(scene_config=SceneConfig(gravity="
                                    "...)) instead of calling pybullet.setGravity")
        dt = self.scene.config.dt
        if self.hand is not None:
            self._advance_physical(dt)
            return
        for i in range(self._rates.n_sub):
            if self._held is not None:  # the stick itself is shown once per frame, below
                self.scene._hold_kinematic(*self._held(self.time + i * dt))
            self.scene._step_once()  # the scene's gravity pulls on the ball alone: the arm needs no compensation
        self.time += self._rates.T
        if self._held is not None:  # pose the ball where the path says for the next frame
            self.scene.hold_ball(*self._held(self.time))

    def _advance_physical(self, dt: float) -> None:
        scene, hand, held = self.scene, self.hand, self._held
        # the path at the start of the next step, carried over (each step needs it at both ends)
        ahead = held(self.time) if scene.on_physical_stick else None
        velocity = None  # the ball's, read by the contact log after each step: the next step's stick needs it
        for i in range(self._rates.n_sub):
            on_stick = scene.on_physical_stick
            end = self.time + (i + 1) * dt
            if on_stick:  # the tip's state over this step: the path's, with its acceleration (in floats)
                tip, tip_v = ahead
                ahead = held(end)
                v0, v1 = tip_v.tolist(), ahead[1].tolist()
                scene._set_stick_tip(tip.tolist(), v0, [(v1[j] - v0[j]) / dt for j in range(3)])
            scene._step_once(velocity)
            hand.record(end, scene._stick_force if on_stick else None)
            velocity = hand.last_ball_velocity
            # The experimenter lets go once both fingers have held the ball for release_after.
            if on_stick and hand.holding and hand.held_for(end) >= hand.config.release_after - 1e-9:
                self.release()
        hand.update()
        self.time += self._rates.T
        if scene.on_physical_stick:  # the camera sees the stick where its tip is at the frame
            scene._show_stick(self._held(self.time)[0])

    def release(self) -> None:
        """The experimenter lets go of the stick (a physical catch: the gripper holds the ball)."""
        self._held = None
        self.scene.release_ball()

    def ball_top(self) -> tuple[np.ndarray, np.ndarray]:
        """True topmost point of the ball (3,) and its velocity (3,), the quantities the detector estimates."""
        s = self.scene.ball_state()
        return s.top, s.velocity

    def tcp_state(self) -> tuple[np.ndarray, np.ndarray]:
        """TCP position (3,) and velocity (3,)."""
        return self.arm.tcp_state()


def ramp_release(scene: Scene, distance: float, lateral: float = 0.0, speed: float = 0.0,
                 lateral_speed: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Centre and velocity of a ball released on the ramp.

    Parameters
    ----------
    scene : Scene
    distance : float
        Up the slope from the lower edge, m.
    lateral : float, optional
        Across the ramp, m (positive towards +y for the default ramp).
    speed : float, optional
        Initial speed down the slope, m/s.
    lateral_speed : float, optional
        Initial speed across the ramp, m/s.

    Returns
    -------
    centre, velocity : ndarray of shape (3,) each
    """
    across = np.cross(scene.ramp_normal, scene.ramp_up)
    velocity = -float(speed) * scene.ramp_up + float(lateral_speed) * across
    if not math.isfinite(float(np.sum(velocity))):
        raise InvalidValueError("speed and lateral_speed must be finite")
    return scene.ramp_point(distance, lateral), velocity
