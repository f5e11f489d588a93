"""The paper's catching experiments (§4, Figs. 5-8) with the simulated Katana, camera and detector.

Control loop (the paper's Fig. 5), once per 90 fps camera frame
----------------------------------------------------------------
camera (noisy 160x120 depth) → :class:`~seds_opt.sim.detection.BallDetector` (background removal,
region growing, the most ball-like region, its top) → :class:`~seds_opt.sim.detection.BallTracker`
(a constant-velocity Kalman filter, :data:`EXPERIMENT_TRACKER`: position ``o_m``, velocity ``o_m'``,
acceleration ``a_m = 0``)
→ relative state → learned model → desired TCP velocity and acceleration → damped-least-squares
resolved-rate control with joint position, speed and acceleration limits
(:meth:`~seds_opt.sim.robot.KatanaArm.command`) → a command FIFO of ``latency`` → the arm.

As in :mod:`seds_opt.catching.simulation`, the learned system ``f`` over ``xi = [x, x_dot]``
(``x = ball top - TCP``) is integrated as a **reference** ``xi_r`` started at the first tracked
relative state, and the arm tracks

* the desired TCP position ``c_d = o_m - x_r`` and velocity ``c_d' = o_m' - f_x(xi_r)``,
* with the desired acceleration ``a_d = a_m - f_v(xi_r)`` used as a half-period feed-forward on the
  velocity (the servo holds a velocity over the period; aiming at its middle removes the lag).

``arm.command(c_d' + T/2 a_d, c_d)`` adds the position feedback ``K_p (c_d - c)``. The known command
latency ``tau`` (rounded up to whole 11.1 ms control periods: 20 ms → 22.2 ms) is compensated by
evaluating everything ``tau`` ahead: the ball is predicted with the tracker's velocity and
acceleration, and the reference clock runs ``tau`` ahead of the measurements; the arm itself feeds
back its predicted TCP (a Smith predictor on its own commands).

Rendezvous: ``|Δx| < 1.5 cm`` and ``|Δẋ| < 5 cm/s`` on the *true* relative state. 1.5 cm is three
quarters of the ball's 2 cm radius: the ball's centre is then inside the gripper's 4 cm finger gap;
5 cm/s is about twice the tracker's velocity error in these scenes (1-2.4 cm/s median, see
:data:`EXPERIMENT_TRACKER`), which the TCP inherits through the velocity feed-forward: a tighter
threshold would be met only by chance. (It is also the teacher's closing speed ``beta |x|`` at
5 cm, where its velocity error is cancelled.)
The relative speed at contact is ``|Δẋ|`` when
``|Δx|`` first falls below the ball radius (2 cm).

Baseline (position-only, as in :mod:`seds_opt.catching.simulation`): from the same tracked state
it picks the earliest intercept time at which a rest-to-rest minimum-jerk move stays within the
teacher's TCP acceleration (0.5 m/s²), then every frame re-aims the move at the ball's predicted
position at that time and arrives **at rest**; a ball on time runs into a standing gripper. From
just before that time on it follows the ball's measured position with a position servo (a late ball
is pursued, and the lagging servo moves with it; ``ExperimentConfig.baseline_after_intercept``
``"follow"``, the default since the catchers share one loop) or stands where it planned to meet it
(``"stand"``, as it did before).

Experiments (:data:`EXPERIMENTS`)
---------------------------------
``"1"``: ball on the stick moved in a constant direction from the demonstrated start (where the
demonstrations' ball is released), 0.1 m/s, with a noisy hand (an Ornstein-Uhlenbeck velocity
perturbation, 2 cm/s std, 0.3 s correlation time) (Fig. 7). ``"2"``: starts far from the
demonstrations (the ball beside and above the gripper) and the stick's x-velocity reverses at
``t = 5 s`` (Fig. 8). ``"roll"``: the ball rolls down the 10° ramp from a release not in the
demonstrations (1 cm up the slope, 3 cm to the side, pushed at 1.5 cm/s down and 1 cm/s across;
the demonstrations release at 0.8 and 1.2 cm, 0 and ±6 cm, 0 and 3 cm/s).
The stick's 0.1 m/s is the speed of the demonstrations' ball as it enters the catching region.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .._format import format_number
from .._io import write_bytes, write_text
from .._validation import check_choice, check_int, check_positive
from ..catching.control import (
    ConsistentCatcher,
    Controller,
    InterceptBaseline,
    LearnedCatcher,
    Observation,
    Setpoint,
    compensate_latency,
)
from ..exceptions import InputFileNotFoundError, InvalidTypeError, InvalidValueError
from ..model import DSModel, load_model
from . import _compiled  # numba (the sim extra): the loop's defaults are compiled, so a missing numba says so here
from .camera import CameraConfig
from .detection import BallTracker, TrackerConfig
from .gripper import ContactLog, GripperConfig
from .robot import JOINT_LOWER_LIMITS, JOINT_UPPER_LIMITS
from .teacher import TeacherConfig, demo_arm_config
from .world import CatchWorld, ramp_release

__all__ = ["EXPERIMENTS", "EXPERIMENT_TRACKER", "REVERSAL_TIME", "ExperimentConfig", "arm_occlusion", "Episode",
           "run_episode", "run_experiment", "run_experiments", "experiment_task", "by_experiment",
           "default_model_path", "KATANA_MODELS", "summarize",
           "KatanaStudy", "katana_study", "katana_report_text", "write_report", "catch_outcome", "physical_report_text",
           "PHYSICAL_STICK_LIFT", "PHYSICAL_EXTRA_TIME"]

EXPERIMENTS = ("1", "2", "roll")
"""Experiment names."""

EXPERIMENT_TRACKER = TrackerConfig(model="cv", process_noise=0.01)
"""Tracker of the experiments: constant velocity, white-acceleration density ``q = 0.01 m²/s³``.

What the ball does between detections, in these scenes: on the table it rolls at constant velocity
(rolling friction takes 0.015 m/s², a slow bias); on the stick it moves at constant velocity plus an
Ornstein-Uhlenbeck perturbation whose velocity increments have the density ``2 sigma² / tau =
2.7e-3 m²/s³`` (2 cm/s, 0.3 s); the 10° ramp (1 m/s²) lasts the first 0.1-0.2 s only. ``q`` is
about four times the stick's density, to leave room for the ramp exit and experiment 2's reversal.
The detection module's default (constant acceleration, ``q = 30 m²/s⁵``) follows a ball falling or
on the ramp without lag, but passes the detector's noise into the velocity: replaying the logged
detections of the three experiments, its velocity error was 27-49 mm/s median (80-190 mm/s 90th
percentile, the higher values while the gripper partly hides the ball) against 9-24 mm/s
(20-48 mm/s) for this one. The arm inherits that error through the velocity feed-forward.
"""

PHYSICAL_EXTRA_TIME = 1.5
"""Seconds a physical catch's episodes run beyond the rendezvous experiments' (the entry and the closing)."""

PHYSICAL_STICK_LIFT = 0.03
"""How much higher experiment 1 holds the ball in a physical catch, m: its vertical wobble (half the
horizontal 2 cm/s, 0.3 s correlation) drifts it by about 1 cm over the episode."""

# With ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX pybullet packs the link into the bits above 24; masking keeps the
# body id whichever way the mask was rendered.
_OBJECT_MASK = (1 << 24) - 1


#: the packaged Katana catching models per structure (``seds_opt/resources``)
KATANA_MODELS = {"first_order": "katana_catching_3d.json", "second_order": "katana_catching_3d_second_order.json"}


def default_model_path(structure: str = "first_order") -> Path:
    """A packaged 3-D Katana catching model: the first-order default, or the second-order one.

    ``first_order`` (``katana_catching_3d.json``): the learned reference tracked by the arm, the
    experiments' default. ``second_order`` (``katana_catching_3d_second_order.json``): the
    kinematically consistent model, whose acceleration drives the arm, fitted on demonstrations of
    a teacher closing at 1.5 /s (``python scripts/fit_katana_model.py --structure second_order
    --approach-rate 1.5``).
    """
    import importlib.resources

    check_choice(structure, "structure", set(KATANA_MODELS))
    path = Path(str(importlib.resources.files("seds_opt") / "resources" / KATANA_MODELS[structure]))
    if not path.is_file():
        raise InputFileNotFoundError(f"the Katana catching model is missing at {path}; run scripts/fit_katana_model.py")
    return path


@dataclass(frozen=True)
class ExperimentConfig:
    """Settings of an experiment.

    Parameters
    ----------
    latency : float
        Command latency, s (rounded up to whole control periods).
    noise : bool
        Camera depth noise and dropout on.
    seed : int
        Seed of the camera noise and of the stick's velocity noise.
    gui : bool
        pybullet GUI mode (needs a display).
    model : str or Path or None
        Model file; ``None`` for the packaged one.
    position_threshold, velocity_threshold : float
        Rendezvous thresholds on ``|Δx|`` (m) and ``|Δẋ|`` (m/s).
    contact_radius : float
        ``|Δx|`` at which the contact speed is taken, m (the ball radius).
    hold_after : float
        Seconds the episode goes on after the rendezvous (experiments 1 and roll), s.
    t_max : float or None
        Episode length cap, s; ``None``: 6 s (1), 9 s (2), 4.5 s (roll).
    warmup_frames : int
        Tracked frames before the controller starts (the velocity estimate settles).
    baseline : bool
        Also run the position-only baseline on the same scenario.
    baseline_after_intercept : {"follow", "stand"}
        What the baseline does from just before its planned intercept on
        (:class:`~seds_opt.catching.control.InterceptBaseline`'s ``after_intercept``): follow the
        ball's measured position with a position servo (default), or stand at the intercept point.
    stick_speed : float
        Speed of the stick in experiment 1, m/s.
    stick_noise : float
        Std of the stick's velocity perturbation in experiment 1, m/s.
    self_filter : bool
        Remove the arm's own pixels from the depth image before detection.
    tracker : TrackerConfig
        The ball tracker; default :data:`EXPERIMENT_TRACKER`.
    max_occlusion : float
        A detection whose predicted silhouette is covered by the arm's own pixels (the self-filter's
        mask) by more than this fraction is not given to the tracker (see :func:`arm_occlusion`):
        more than half of the ball hidden by the gripper. 1 disables the test.
    closing_max_occlusion : float
        :attr:`max_occlusion` while the gripper closes (a physical catch): the fingers around the ball
        hide part of it and pull the sphere fit off its centre. Measured on experiment 1, seeds 0-5: with
        0.2 the learned catcher held the ball in 6 of 6 runs; freezing the ball's estimate at the closure
        instead (constant velocity) let the stick's wobble carry the ball off the grasp point in 2 of 6.
    gripper : GripperConfig or None
        A physical catch (see :func:`run_episode`): contact between the ball and the hand, the
        physical stick, and the gripper closing on the ball. ``None``: the rendezvous only, with
        the arm passing through the ball.
    """

    latency: float = 0.02
    noise: bool = True
    seed: int = 0
    gui: bool = False
    model: str | Path | None = None
    position_threshold: float = 0.015
    velocity_threshold: float = 0.05
    contact_radius: float = 0.02
    hold_after: float = 0.3
    t_max: float | None = None
    warmup_frames: int = 8
    baseline: bool = True
    baseline_after_intercept: str = "follow"
    stick_speed: float = 0.1
    stick_noise: float = 0.02
    self_filter: bool = True
    tracker: TrackerConfig = field(default_factory=lambda: EXPERIMENT_TRACKER)
    max_occlusion: float = 0.5
    closing_max_occlusion: float = 0.2
    gripper: GripperConfig | None = None

    def __post_init__(self):
        check_positive(self.latency, "latency", allow_zero=True)
        for name in ("noise", "gui", "baseline", "self_filter"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidTypeError(f"{name} must be a bool, got {getattr(self, name)!r}")
        check_int(self.seed, "seed", minimum=0)
        check_choice(self.baseline_after_intercept, "baseline_after_intercept", {"follow", "stand"})
        for name in ("position_threshold", "velocity_threshold", "contact_radius", "stick_speed"):
            check_positive(getattr(self, name), name)
        for name in ("hold_after", "stick_noise"):
            check_positive(getattr(self, name), name, allow_zero=True)
        if self.t_max is not None:
            check_positive(self.t_max, "t_max")
        check_int(self.warmup_frames, "warmup_frames", minimum=1)
        if self.model is not None and not isinstance(self.model, str | Path):
            raise InvalidTypeError(f"model must be a path or None, got {type(self.model).__name__}")
        for name in ("max_occlusion", "closing_max_occlusion"):
            if not 0.0 < float(getattr(self, name)) <= 1.0:
                raise InvalidValueError(f"{name} must be in (0, 1], got {getattr(self, name)!r}")
        if not isinstance(self.tracker, TrackerConfig):
            raise InvalidTypeError(f"tracker must be a TrackerConfig, got {type(self.tracker).__name__}")
        if self.gripper is not None and not isinstance(self.gripper, GripperConfig):
            raise InvalidTypeError(f"gripper must be a GripperConfig or None, got {type(self.gripper).__name__}")


@dataclass
class Episode:
    """Log of one episode, one row per control period (90 Hz).

    Attributes
    ----------
    controller : str
        ``"learned"``, ``"baseline"`` or the class name of another controller.
    t : ndarray of shape (n,)
    tcp, tcp_velocity : ndarray of shape (n, 3)
    ball, ball_velocity : ndarray of shape (n, 3)
        True ball top and velocity.
    estimate, estimate_velocity : ndarray of shape (n, 3)
        Tracker output (NaN before a track exists).
    detection : ndarray of shape (n, 3)
        Raw detections (NaN when missed).
    occlusion : ndarray of shape (n,)
        Fraction of the detection's silhouette hidden by the arm (NaN when missed).
    reference : ndarray of shape (n, 6)
        The model's reference ``xi_r`` (NaN before the start; baseline: NaN).
    q, qd_command : ndarray of shape (n, 5)
        Joint positions (rad) and the commanded joint velocities (rad/s).
    render_ms, sensor_ms, detect_ms, control_ms, physics_ms : ndarray of shape (n,)
        Wall-clock milliseconds per frame of: rendering (pybullet's ``getCameraImage`` alone); the
        image's conversion and compositing with the static layer, the sensor model (noise, dropout)
        and the self-filter; detection; tracking, the model and the arm's resolved-rate command; pybullet's
        physics steps (``stepSimulation`` alone).
    world_ms : ndarray of shape (n,) or None
        Our own work around the physics steps, ms per frame: the ball's weight with the stick's
        force or the drag, and the contact log.
    wall_time : float
        Wall-clock seconds of the loop.
    cpu_time : float
        CPU seconds of this process in the loop (``time.process_time``): what one core spent,
        whatever else shares the machine.
    contact : ContactLog or None
        A physical catch: the hand-ball contact of every physics step. In a physical catch ``ball``,
        ``estimate`` and ``detection`` are the ball's *centre* (the detector's top minus the radius)
        and ``tcp`` is the grasp point; otherwise the ball's top and the TCP.
    closed_at : float or None
        When the gripper was told to close, s.
    grasped_at : float or None
        The grasp: the end of the first physics step with both fingers on the ball after the
        closure, s (:attr:`~seds_opt.sim.gripper.Hand.held_at`).
    caught : bool or None
        Both fingers still on the ball ``hold_time`` after the closure (None without a gripper).
    missed_closures : int
        Closings that met nothing (both fingers closed, no grasp): the hand opened and the catcher
        tried again; ``closed_at`` is then the last closing's.
    """

    controller: str
    t: np.ndarray
    tcp: np.ndarray
    tcp_velocity: np.ndarray
    ball: np.ndarray
    ball_velocity: np.ndarray
    estimate: np.ndarray
    estimate_velocity: np.ndarray
    detection: np.ndarray
    occlusion: np.ndarray
    reference: np.ndarray
    q: np.ndarray
    qd_command: np.ndarray
    render_ms: np.ndarray
    sensor_ms: np.ndarray
    detect_ms: np.ndarray
    control_ms: np.ndarray
    physics_ms: np.ndarray
    wall_time: float
    cpu_time: float
    speed_limits: np.ndarray = field(repr=False)
    accel_limits: np.ndarray = field(repr=False)
    control_period: float = 1.0 / 90.0
    world_ms: np.ndarray | None = None
    contact: ContactLog | None = field(default=None, repr=False)
    closed_at: float | None = None
    grasped_at: float | None = None
    caught: bool | None = None
    missed_closures: int = 0

    @property
    def position_error(self) -> np.ndarray:
        """``|Δx|`` (n,), m."""
        return np.linalg.norm(self.ball - self.tcp, axis=1)

    @property
    def velocity_error(self) -> np.ndarray:
        """``|Δẋ|`` (n,), m/s."""
        return np.linalg.norm(self.ball_velocity - self.tcp_velocity, axis=1)

    def first_rendezvous(self, cfg: ExperimentConfig, after: float = -1.0) -> float:
        """First time after ``after`` with both errors below the thresholds, s (NaN if never)."""
        ok = (self.position_error < cfg.position_threshold) & (self.velocity_error < cfg.velocity_threshold)
        idx = np.flatnonzero(ok & (self.t > after))
        return float(self.t[idx[0]]) if idx.size else float("nan")

    def contact_speed(self, cfg: ExperimentConfig) -> float:
        """``|Δẋ|`` when ``|Δx|`` first falls below the contact radius, m/s (NaN without contact)."""
        idx = np.flatnonzero(self.position_error < cfg.contact_radius)
        return float(self.velocity_error[idx[0]]) if idx.size else float("nan")

    def joint_limit_violation(self) -> float:
        """Largest excursion of a joint beyond its URDF position limit, rad (0 if none)."""
        over = np.maximum(self.q - JOINT_UPPER_LIMITS, JOINT_LOWER_LIMITS - self.q)
        return float(max(over.max(), 0.0))

    def speed_ratio(self) -> float:
        """Largest commanded joint speed as a fraction of its limit."""
        return float(np.max(np.abs(self.qd_command) / self.speed_limits))

    def accel_ratio(self) -> float:
        """Largest commanded joint acceleration as a fraction of its limit (the first period from rest)."""
        acc = np.abs(np.diff(self.qd_command, axis=0, prepend=0.0)) / self.control_period
        return float(np.max(acc / self.accel_limits))


def arm_occlusion(det, arm_mask: np.ndarray, intrinsics, radius: float) -> float:
    """Fraction of a detected ball's silhouette covered by the arm's pixels.

    The silhouette is the ellipse of the fitted sphere (semi-axes ``fx r / z`` and ``fy r / z``
    pixels around its projected centre). Arm pixels inside it are arm surface *in front of* the ball
    (the renderer keeps the nearer surface), so the ball is partly hidden there and the sphere fit
    sees only part of its cap. Measured over the three experiments (learned catcher): 44 of the 46
    detections off by more than 8 mm were partly hidden; the 90th percentile of the error was 3.2 mm
    unoccluded, 6.5 mm with 10-50 % hidden and 10 mm with more than half hidden. With more than half
    of the ball hidden the tracker coasts instead (:attr:`ExperimentConfig.max_occlusion`).

    Parameters
    ----------
    det : Detection
    arm_mask : ndarray of shape (H, W), bool
    intrinsics : CameraIntrinsics
    radius : float
        Ball radius, m.

    Returns
    -------
    float
        In [0, 1].
    """
    H, W = arm_mask.shape
    uc, vc = float(det.pixel[0]), float(det.pixel[1])
    rx, ry = intrinsics.fx * radius / det.depth, intrinsics.fy * radius / det.depth
    u0, u1 = max(int(np.floor(uc - rx)), 0), min(int(np.ceil(uc + rx)) + 1, W)
    v0, v1 = max(int(np.floor(vc - ry)), 0), min(int(np.ceil(vc + ry)) + 1, H)
    if u0 >= u1 or v0 >= v1:
        return 0.0
    vv, uu = np.ogrid[v0:v1, u0:u1]
    inside = ((uu - uc) / rx) ** 2 + ((vv - vc) / ry) ** 2 <= 1.0
    n = int(inside.sum())
    return float(arm_mask[v0:v1, u0:u1][inside].sum()) / n if n else 0.0


# ---------------------------------------------------------------------------- scenarios
def _ou_path(start, velocity, duration: float, dt: float, noise: float, tau: float, rng,
             reversal_time: float | None = None):
    """Stick path ``t -> (centre, velocity)`` at constant velocity plus an Ornstein-Uhlenbeck perturbation."""
    n = int(math.ceil(duration / dt)) + 2
    base = np.tile(np.asarray(velocity, dtype=float), (n, 1))
    if reversal_time is not None:
        base[np.arange(n) * dt >= reversal_time, 0] *= -1.0
    pert = np.zeros((n, 3))
    if noise > 0:
        a = math.exp(-dt / tau)
        drive = noise * math.sqrt(1 - a * a) * rng.standard_normal((n, 3))
        drive[:, 2] *= 0.5  # a hand moving a stick horizontally wobbles less vertically
        for k in range(1, n):
            pert[k] = a * pert[k - 1] + drive[k]
    vel = base + pert
    pos = np.asarray(start, dtype=float) + np.vstack([np.zeros(3), np.cumsum(vel[:-1] * dt, axis=0)])

    def path(t: float):
        k = min(max(int(round(float(t) / dt)), 0), n - 1)
        return pos[k], vel[k]

    return path


def _scenario(name: str, world: CatchWorld, cfg: ExperimentConfig, t_max: float):
    """``reset`` keyword arguments of the scenario (a fresh stick path each call, same seed)."""
    rng = np.random.default_rng(cfg.seed + 1000)
    dt = world.scene.config.dt
    if name == "1":  # from the demonstrations' release point, along the demonstrated rolling direction
        start = ramp_release(world.scene, 0.01)[0]
        if world.hand is not None:
            # A ball that touches the table would be dragged over it by a physical stick (a kinematic
            # one passes through): lift it clear of the table and of the stick's vertical wobble.
            start = start + np.array([0.0, 0.0, PHYSICAL_STICK_LIFT])
        direction = np.array([-1.0, 0.12, 0.0])
        velocity = cfg.stick_speed * direction / np.linalg.norm(direction)
        return {"held": _ou_path(start, velocity, t_max + 1.0, dt, cfg.stick_noise, 0.3, rng)}
    if name == "2":  # beside and above the gripper, moving away sideways; vx reverses at REVERSAL_TIME
        start = (0.36, -0.22, 0.22)
        return {"held": _ou_path(start, (0.03, 0.025, 0.0), t_max + 1.0, dt, 0.0, 0.3, rng,
                                 reversal_time=REVERSAL_TIME)}
    return {"release": ramp_release(world.scene, 0.01, 0.03, 0.015, -0.01)}


# ---------------------------------------------------------------------------- controllers
def _compiled_occlusion(det, arm_mask: np.ndarray, intrinsics, radius: float) -> float:
    """:func:`arm_occlusion` by its compiled twin (:func:`seds_opt.sim._compiled.occlusion`)."""
    depth = det.depth
    return _compiled.occlusion(arm_mask, float(det.pixel[0]), float(det.pixel[1]), intrinsics.fx * radius / depth,
                     intrinsics.fy * radius / depth)


def _self_filter(enabled: bool, compiled: bool):
    """``f(depth, seg, arm_id) -> (arm_mask, depth)``: the arm's pixels, and the depth with them invalid
    (``enabled``) or as it is."""
    if enabled and compiled:
        return lambda depth, seg, arm_id: _compiled.self_filter(depth, seg, arm_id, _OBJECT_MASK)

    def numpy_filter(depth, seg, arm_id):
        arm_mask = (seg & _OBJECT_MASK) == arm_id
        return arm_mask, (np.where(arm_mask, 0.0, depth) if enabled else depth)

    return numpy_filter


class _FrameReadout:
    """The loop's sensor reading of one frame: the pixels its detector searches first, the rest on a miss.

    :meth:`read` reads out (noise, dropout, range) the detector's read-out window of a frame rendered
    without compositing (``Camera.render_buffer(composite=False)``), or the whole frame, with the
    robot's own pixels invalid (``exclude``, the self-filter); :meth:`read_rest` the rest of the same
    frame after a miss; :meth:`occlusion` the fraction of a detection's silhouette the robot covers.
    The pixels are independent, so what the detector sees is distributed as one full readout.

    With the compiled camera the window is read in two compiled passes over its pixels around the
    camera's random draws (in ``Camera.apply_sensor_model``'s order: the same reading), into frames
    kept from one call to the next (only the last window is cleared: no pass over the whole frame);
    the frame :meth:`read` returns is overwritten by the next call. Otherwise (the numpy camera, or
    edge dropout, which looks past the window) each step is the camera's own, on the whole frame.
    """

    def __init__(self, camera, body_id: int, *, exclude: bool = True, noise: bool = True):
        self.camera, self.body_id, self.exclude, self.noise = camera, int(body_id), exclude, noise
        cfg = camera.config
        self._kernels = camera._kernels if cfg.edge_dropout_prob == 0 else None
        self._filter = _self_filter(exclude, camera.config.implementation == "compiled")
        shape = (cfg.height, cfg.width)
        self._z, self._raw = np.full(shape, np.nan), np.full(shape, cfg.invalid_value)
        self._depth = self._raw.copy()
        self._window = None  # the window of the last compiled read: the persistent frames' only read pixels
        self._compiled_read = False  # whether the last read was one (its window's reading is in self._raw)
        self._frame = self._mask = self._partial = None

    def read(self, buffer: np.ndarray, seg: np.ndarray, window=None) -> np.ndarray:
        """The reading (H, W) of ``window`` ``(v0, v1, u0, u1)`` of a frame (invalid elsewhere), or of all of it."""
        cam, k = self.camera, self._kernels
        self._frame, self._mask = (buffer, seg), None
        window = window if self.noise else None
        self._compiled_read = not (window is None or k is None or buffer.dtype != np.float32
                                   or not buffer.flags.c_contiguous)
        if not self._compiled_read:
            cam.composite(buffer, seg)
            if window is None:
                z = cam.true_depth(buffer)
                raw = cam.apply_sensor_model(z) if self.noise else np.where(z >= cam.config.far * (1 - 1e-6), 0.0, z)
            else:
                raw = cam.apply_sensor_model(cam.true_depth(buffer), window=window)
            self._partial = raw
            self._mask, depth = self._filter(raw, seg, self.body_id)
            return depth
        cfg = cam.config
        v0, v1, u0, u1 = cam._check_window(window)
        if self._window is not None:  # the last window back to unread
            a0, a1, b0, b1 = self._window
            self._z[a0:a1, b0:b1] = np.nan
            self._raw[a0:a1, b0:b1] = cfg.invalid_value
            self._depth[a0:a1, b0:b1] = cfg.invalid_value
        self._window = (v0, v1, u0, u1)
        static = cam._static or (buffer, seg)  # (without a static layer: composited with itself, unchanged)
        valid, n_valid = k.window_depth(buffer, seg, static[0], static[1], cam._static is None, cfg.near, cfg.far,
                                        cam._z_min, cam._z_max, v0, v1, u0, u1, self._z)
        noise = cam._window_noise(valid, n_valid)
        k.window_reading(self._z, valid, noise, v0, u0, cfg.noise_std_at_1m, cfg.noise_exponent, cfg.noise_floor,
                         cfg.invalid_value, seg, self.body_id, _OBJECT_MASK, self.exclude, self._raw, self._depth)
        return self._depth

    def read_rest(self, window) -> np.ndarray:
        """The whole frame of the last :meth:`read` of ``window``: the rest read out now, the window kept."""
        cam = self.camera
        buffer, seg = self._frame
        cam.composite(buffer, seg)
        raw = cam.complete_sensor_model(cam.true_depth(buffer), self._raw if self._compiled_read else self._partial,
                                        window)
        self._compiled_read = False
        self._mask, depth = self._filter(raw, seg, self.body_id)
        return depth

    def occlusion(self, det, radius: float) -> float:
        """:func:`arm_occlusion` of ``det`` in the last frame read (the robot's pixels over its silhouette)."""
        if self._mask is not None:
            if self.camera.config.implementation == "compiled":
                return _compiled_occlusion(det, self._mask, self.camera.intrinsics, radius)
            return arm_occlusion(det, self._mask, self.camera.intrinsics, radius)
        # a window read built no mask: the compositing per pixel of the silhouette instead
        buffer, seg = self._frame
        static = self.camera._static or (buffer, seg)
        K, depth = self.camera.intrinsics, det.depth
        return self._kernels.body_occlusion(buffer, seg, static[0], static[1], self.body_id, _OBJECT_MASK,
                                            float(det.pixel[0]), float(det.pixel[1]), K.fx * radius / depth,
                                            K.fy * radius / depth)


def _catch_controller(kind: str, model: DSModel | None, T: float, compiled: bool = False,
                      after_intercept: str = "follow") -> Controller:
    """The shared catching laws (:mod:`seds_opt.catching.control`) with the arm's period and limits
    (``compiled``: the learned field's compiled twin, with the arm's compiled control period;
    ``after_intercept``: the baseline's, :class:`~seds_opt.catching.control.InterceptBaseline`). A
    second-order model drives the arm through its own acceleration (:class:`ConsistentCatcher`), a
    first-order one as a tracked reference (:class:`LearnedCatcher`)."""
    if kind == "learned":
        catcher = ConsistentCatcher if model.structure == "second_order" else LearnedCatcher
        return catcher(model, T, field=_compiled.gmr_field(model.terms) if compiled else None)
    # the intercept must lie in front of the arm (x >= 0.3 m), reached within the teacher's acceleration
    return InterceptBaseline(T, accel_limit=TeacherConfig().max_accel, intercept_times=np.arange(0.3, 6.0, T),
                             lower_bound=(0.3, -np.inf, -np.inf), after_intercept=after_intercept)


def catcher_state_at_apply(arm, state, last_acceleration) -> tuple[np.ndarray, np.ndarray]:
    """The TCP's position and velocity when a command computed now acts, for an acceleration-commanding catcher.

    :meth:`~seds_opt.sim.robot.KatanaArm.tcp_at_apply`: where the queued commands take the TCP (the
    measured velocity lags them by the latency, and the loop's gain with it). Each command is the
    period's mean velocity, ``v + T a / 2`` for a period that starts at ``v`` (:func:`_arm_command`),
    so the velocity the next period starts at is the latest command's plus ``T a / 2`` of its
    acceleration; taking the command itself as the velocity, the arm realised half the acceleration
    asked (measured along a Katana catch).

    Parameters
    ----------
    arm : KatanaArm
    state : ArmState
        The arm as read this period.
    last_acceleration : ndarray of shape (3,)
        The acceleration of the latest setpoint sent (m/s^2).

    Returns
    -------
    position, velocity : ndarray of shape (3,)
    """
    position, mean_velocity = arm.tcp_at_apply(state)
    return position, mean_velocity + 0.5 * arm.config.control_period * np.asarray(last_acceleration, dtype=float)


def _arm_command(arm, setpoint: Setpoint, T: float, state) -> None:
    """Track a setpoint with the arm's resolved-rate control: the mean velocity over the period, and its position
    (``state``: the arm's :class:`~seds_opt.sim.robot.ArmState` of this period)."""
    arm.command(setpoint.velocity + 0.5 * T * setpoint.acceleration, setpoint.position, state=state)


# ---------------------------------------------------------------------------- episode
def run_episode(world: CatchWorld, name: str, controller: str | Controller, cfg: ExperimentConfig,
                model: DSModel | None = None, *, t_max: float | None = None, stop_on: str | None = None) -> Episode:
    """Run one episode of experiment ``name`` with the ``"learned"`` or ``"baseline"`` controller, or any other.

    Parameters
    ----------
    world : CatchWorld
        With a camera; its arm's ``latency_steps`` sets the latency.
    name : {"1", "2", "roll"}
    controller : {"learned", "baseline"} or Controller
        ``"learned"``: :class:`~seds_opt.catching.control.LearnedCatcher` of ``model``;
        ``"baseline"``: :class:`~seds_opt.catching.control.InterceptBaseline` within the arm's
        workspace and the teacher's acceleration; a :class:`~seds_opt.catching.control.Controller`
        runs as it is (reset first), its observations at the time its command acts.
    cfg : ExperimentConfig
    model : DSModel, optional
        Required for ``"learned"``.
    t_max : float, optional
        Overrides the experiment's episode length.
    stop_on : {"rendezvous", "contact"}, optional
        The event after which the episode runs ``cfg.hold_after`` more (not in experiment 2).
        Default: ``"contact"`` for the baseline (it does not match velocities), else ``"rendezvous"``.
        In a physical catch it is the closing rule instead: ``"rendezvous"`` closes the gripper when
        the estimated distance *and* relative speed are below the gripper's thresholds,
        ``"contact"`` on the distance alone, predicted ``gripper.close_lead`` ahead.

    Returns
    -------
    Episode

    Notes
    -----
    A physical catch (``world`` built with a gripper): the catcher steers the grasp point onto the
    ball's centre (a velocity-matching catcher first in front of the mouth, then draws the ball in,
    narrowing the fingers to ``preclose_angle`` once the ball is between them); once the closing rule
    holds (from the tracked, latency-compensated estimates, and in experiment 2 only after the
    reversal) the fingers close while the catcher keeps tracking (the tracker ignores detections the
    fingers hide more than ``cfg.closing_max_occlusion`` of, and a track lost meanwhile is not
    restarted: the catcher coasts on the last estimate until the grasp; while it coasts, and once the
    ball is held, the detector searches only around the coasting estimate, or the grasp point, and
    does not search the whole frame on a miss). A guarded closing stops the
    first finger to touch the ball, and its touch shifts the grasp point onto the ball
    (:meth:`~seds_opt.sim.gripper.Hand.tactile_centre`, ``centring_time``). Once both fingers
    hold the ball the arm brakes to rest within its limits, and once they have held it for
    ``release_after`` the experimenter lets go of the stick; a closing that meets nothing (both
    fingers shut, no grasp) opens the hand again, and the catcher tries again. The episode ends
    ``hold_time`` after the closure, and the ball is caught if both fingers still hold it then.
    """
    check_choice(name, "name", set(EXPERIMENTS))
    if isinstance(controller, Controller):
        ctrl, label = controller, type(controller).__name__
        ctrl.reset()
    else:
        check_choice(controller, "controller", {"learned", "baseline"})
        if controller == "learned" and not isinstance(model, DSModel):
            raise InvalidTypeError(f"model must be a DSModel for the learned controller, got {type(model).__name__}")
        if controller == "learned" and model.n_dims != 6:
            raise InvalidValueError(f"model must be over the 6-D relative state [x, x_dot], got n_dims={model.n_dims}")
        ctrl, label = None, controller
    stop_on = check_choice(stop_on or ("contact" if label == "baseline" else "rendezvous"), "stop_on",
                           {"rendezvous", "contact"})
    if world.camera is None:
        raise InvalidValueError("world has no camera (build it with with_camera=True)")
    hand = world.hand
    t_max = _t_max(name, cfg, physical=hand is not None) if t_max is None else check_positive(t_max, "t_max")
    # A physical catch aims at the ball's centre (where the grasp point must be), the detector sees its top.
    top_to_aim = np.array([0.0, 0.0, world.scene.config.ball_radius if hand is not None else 0.0])
    close_after = REVERSAL_TIME if name == "2" else 0.0
    grasped_at = caught = None
    # The pre-grasp offset (along the approach axis) of a velocity-matching catcher, and whether it shrinks yet.
    pregrasp = hand.config.pregrasp_distance if hand is not None and stop_on == "rendezvous" else 0.0
    entry_start = None  # when the pre-grasp offset began to shrink
    centring = centring_goal = np.zeros(3)  # tactile correction of the aim while the fingers close (m)
    T = world.control_period
    tau = world.arm.config.latency_steps * T
    world.reset(**_scenario(name, world, cfg, t_max))
    tracker = BallTracker(cfg.tracker)
    ctrl = ctrl or _catch_controller(label, model, T, compiled=world.arm.config.implementation == "compiled",
                                     after_intercept=cfg.baseline_after_intercept)
    own_state_at_apply = isinstance(ctrl, ConsistentCatcher)
    last_acceleration = np.zeros(3)  # of the latest setpoint (an acceleration-commanding catcher's)
    # A physical catch may close until t_max and then needs hold_time to tell whether the ball stays.
    n = int(round((t_max + (hand.config.hold_time if hand is not None else 0.0)) / T))
    rows = {k: np.full((n, d), np.nan) for k, d in (
        ("tcp", 3), ("tcp_velocity", 3), ("ball", 3), ("ball_velocity", 3), ("estimate", 3),
        ("estimate_velocity", 3), ("detection", 3), ("reference", 6), ("q", 5), ("qd_command", 5),
        ("render_ms", 1), ("sensor_ms", 1), ("detect_ms", 1), ("control_ms", 1), ("physics_ms", 1), ("world_ms", 1),
        ("occlusion", 1))}
    tracked = 0
    started = False
    last = vel_last = None
    coasting = False  # on the last estimate, until the grasp (a track lost while the fingers close)
    missed = 0  # closings that met nothing, re-opened
    stop_at = None
    camera, detector = world.camera, world.detector
    detector.reset()  # no window from the previous episode
    readout = _FrameReadout(camera, world.arm.body_id, exclude=cfg.self_filter, noise=cfg.noise)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    k = 0
    for k in range(n):
        t = k * T
        top, rows["ball_velocity"][k] = world.ball_top()
        rows["ball"][k] = top - top_to_aim
        arm_state = world.arm.state()  # once a frame: what the entry direction and the arm command use
        rows["tcp"][k], rows["tcp_velocity"][k], rows["q"][k] = arm_state.tcp, arm_state.tcp_velocity, arm_state.q
        t0 = time.perf_counter()
        rendering = camera.render_call_time
        # (composited with the static layer where it is read: the readout's)
        buffer, seg = camera.render_buffer(segmentation=True, composite=False)
        rendering = camera.render_call_time - rendering  # pybullet's; the rest of the sensor model is ours
        # The detector searches a window around the tracker's prediction: only those pixels are read
        # out (given noise and dropout) now, the rest of the frame only if the ball is not there.
        # Robot self-filter: the arm's own pixels are invalid, so a gripper next to the ball is
        # neither merged into the ball's region nor mistaken for it. (A real system renders its
        # model at the measured joint angles; the renderer's segmentation gives the same mask.)
        predicted = tracker.predict(t)
        # While the loop does not use what the camera sees (it coasts on its last estimate as the fingers
        # close, or the ball is held), the detector looks where the ball is believed to be (the coasting
        # estimate, the grasp point) and a miss there stays a miss: the whole frame holds nothing it needs.
        looking = not coasting and grasped_at is None
        if not looking:
            predicted = (rows["tcp"][k] if grasped_at is not None else last[0] + vel_last * (t - last[2])) \
                + top_to_aim
        roi = detector.readout_window(predicted) if cfg.noise else None
        depth = readout.read(buffer, seg, roi)
        t2 = time.perf_counter()
        det = detector.detect(depth, predicted=predicted, window_only=roi is not None)
        if det is None and roi is not None and looking:  # not in the window: read the rest, search it all
            depth = readout.read_rest(roi)
            detector.reset()
            det = detector.detect(depth)
        if det is not None:
            rows["occlusion"][k] = readout.occlusion(det, detector.config.ball_radius)
        t3 = time.perf_counter()
        rows["render_ms"][k], rows["sensor_ms"][k], rows["detect_ms"][k] = 1e3 * rendering, \
            1e3 * (t2 - t0 - rendering), 1e3 * (t3 - t2)
        if det is not None:
            rows["detection"][k] = det.position - top_to_aim
        # The closing fingers hide part of the ball and bias the sphere fit: a stricter test while they close.
        gate = cfg.max_occlusion if hand is None or hand.closed_at is None else cfg.closing_max_occlusion
        use = det is not None and rows["occlusion"][k] <= gate
        pos, vel = tracker.update(t, det.position if use else None)
        if pos is not None:
            pos = pos - top_to_aim
        acc = tracker.acceleration
        tracked = tracked + 1 if pos is not None else 0
        # A track lost while the fingers close would restart from the few detections they let through
        # (biased, with a velocity from two of them): coast on the old one until the grasp instead.
        if hand is not None and hand.closed_at is not None and last is not None and (pos is None or tracked == 1):
            coasting = True
        if (pos is None or coasting) and last is not None:
            # The gripper over the ball can hide it for longer than the tracker coasts; keep the loop
            # going on a constant-velocity extrapolation of the last estimate instead of stopping the arm.
            pos, vel, acc = last[0] + vel_last * (t - last[2]), vel_last, np.zeros(3)
        felt = None if hand is None or hand.closed_at is None or grasped_at is not None else hand.tactile_centre()
        if felt is not None and pos is not None:
            # The stopped finger feels where the ball is, which the camera no longer sees: that is the estimate
            # (the velocity stays the estimate's), and the coasting goes on from it.
            pos = felt
            if coasting:
                last = (pos, vel_last, t)
        if pos is not None:
            rows["estimate"][k], rows["estimate_velocity"][k] = pos, vel
        if grasped_at is None and (tracked >= cfg.warmup_frames or (pos is not None and started)):
            if tracked:
                last, vel_last = (pos, vel, t), vel
            started = True
            # the command acts tau later: bring the ball's estimate and the TCP to that time
            o_p, v_p = compensate_latency(pos, vel, acc, tau)
            tcp, tcp_v = rows["tcp"][k], rows["tcp_velocity"][k]  # read this frame, before the physics step
            now_p, now_v = tcp, tcp_v  # the catcher's state now, brought to t + tau below
            if own_state_at_apply:
                at_apply_p, now_v = catcher_state_at_apply(world.arm, arm_state, last_acceleration)
                now_p = at_apply_p - now_v * tau
            aim = None
            if pregrasp > 0.0:
                # Aim at a point in front of the mouth; once matched there, draw the ball in along the axis.
                axis = _entry_direction(arm_state.orientation)
                pregrasp, rate = hand.config.pregrasp_offset(None if entry_start is None else t + tau - entry_start)
                aim = now_p + pregrasp * axis
                aim_v = now_v + rate * axis
                obs = Observation(t + tau, o_p, v_p, acc, aim + aim_v * tau, aim_v)
                if entry_start is None and t >= close_after and _closing_rule(obs, hand.config, velocity=True):
                    entry_start = t + tau
                if entry_start is not None and pregrasp <= hand.config.grasp_depth:
                    hand.preclose()  # the ball's centre is between the fingers: narrow them
            else:
                obs = Observation(t + tau, o_p, v_p, acc, now_p + now_v * tau, now_v)
            setpoint = ctrl.command(obs)
            last_acceleration = setpoint.acceleration
            if aim is not None:  # the arm steers the grasp point: shift the setpoint back by the offset
                setpoint = setpoint._replace(position=setpoint.position - pregrasp * axis,
                                             velocity=setpoint.velocity + (now_v - aim_v))
            if hand is not None and hand.closed_at is not None and hand.config.centring_time > 0.0:
                # Tactile centring: the stopped finger tells where the ball is, which the coasting
                # estimate no longer does, and the grasp point moves there along the finger's face
                # faster than the model's closing would take it (the model's own reference still sits
                # a few mm off the ball). Across the hand the fingers close the gap themselves: moving
                # the hand across too adds its speed to the second finger's impact.
                if felt is not None:  # felt (above) from where the grasp point is, shifted by `centring` already
                    error, normal = felt - tcp, hand.tactile_normal()
                    centring_goal = centring + error - (error @ normal) * normal
                step = (centring_goal - centring) * -math.expm1(-T / hand.config.centring_time)
                centring = centring + step
                setpoint = setpoint._replace(position=setpoint.position + centring,
                                             velocity=setpoint.velocity + step / T)
            if setpoint.reference is not None:
                rows["reference"][k] = setpoint.reference
            _arm_command(world.arm, setpoint, T, arm_state)
            cmd = world.arm.last_commanded_velocity
            may_close = hand is not None and hand.closed_at is None and pregrasp <= 0.0 and close_after <= t < t_max
            if may_close and _closing_rule(obs, hand.config, velocity=stop_on == "rendezvous"):
                hand.close(t)
        else:  # before the track settles, and once the ball is in the hand: brake to rest
            cmd = world.arm.hold(state=arm_state).qd_commanded
        rows["qd_command"][k] = cmd
        t4 = time.perf_counter()
        stepping = world.scene.step_time
        world.advance()
        stepping = world.scene.step_time - stepping
        rows["control_ms"][k], rows["physics_ms"][k] = 1e3 * (t4 - t3), 1e3 * stepping
        rows["world_ms"][k] = 1e3 * (time.perf_counter() - t4 - stepping)
        if hand is not None:
            if grasped_at is None and hand.held_at is not None:
                grasped_at = hand.held_at  # the physics step of the grasp; the arm brakes from the next frame
            elif grasped_at is None and hand.missed():
                # The fingers closed on nothing (the ball left the hand while they closed): open them and
                # catch again, a velocity-matching catcher from in front of the mouth as at first.
                hand.open()
                missed += 1
                pregrasp = hand.config.pregrasp_distance if stop_on == "rendezvous" else 0.0
                entry_start, coasting = None, False
                centring = centring_goal = np.zeros(3)
            if hand.closed_at is not None and t + T >= hand.closed_at + hand.config.hold_time - 1e-9:
                caught = hand.holding
                break
            continue
        if stop_at is None and name != "2":
            dx = np.linalg.norm(rows["ball"][k] - rows["tcp"][k])
            dv = np.linalg.norm(rows["ball_velocity"][k] - rows["tcp_velocity"][k])
            hit = (dx < cfg.position_threshold and dv < cfg.velocity_threshold) if stop_on == "rendezvous" \
                else dx < cfg.contact_radius
            if hit:
                stop_at = t + cfg.hold_after
        if stop_at is not None and t >= stop_at:
            break
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    m = k + 1
    data = {key: (v[:m, 0] if v.shape[1] == 1 else v[:m]) for key, v in rows.items()}
    physical = {}
    if hand is not None:
        physical = {"contact": hand.log(), "closed_at": hand.closed_at, "grasped_at": grasped_at,
                    "caught": bool(caught), "missed_closures": missed}
    return Episode(controller=label, t=np.arange(m) * T, wall_time=wall, cpu_time=cpu,
                   speed_limits=world.arm.speed_limits, accel_limits=world.arm.accel_limits, control_period=T,
                   **data, **physical)


def _entry_direction(orientation) -> np.ndarray:
    """Unit vector (3,) along which a ball enters the open hand: the approach axis made horizontal.

    Any direction across the fingers' planes (normal to the TCP frame's y axis) slides the ball
    between them without touching; the horizontal one keeps the hand at the ball's height, so a
    ball on the table is entered from the front, not from above or (impossibly) from below. A
    gripper pointing straight down enters along its axis.
    """
    # the first column of the TCP frame's rotation, from its quaternion (x, y, z, w), in floats
    x, y, z, w = orientation
    ax, ay, az = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + z * w), 2.0 * (x * z - y * w)
    norm = math.sqrt(ax * ax + ay * ay)
    return np.array([ax / norm, ay / norm, 0.0]) if norm > 0.2 else np.array([ax, ay, az])


def _closing_rule(obs: Observation, gripper: GripperConfig, *, velocity: bool) -> bool:
    """Whether the estimated relative state lets the gripper close: near the grasp point and slow
    (``velocity``, a velocity-matching catcher), or near it ``gripper.close_lead`` s ahead (a
    position-only catcher, whose fingers must be closing before the ball arrives)."""
    dx = obs.object_position - obs.catcher_position
    dv = obs.object_velocity - obs.catcher_velocity
    if not velocity:
        ahead = dx + gripper.close_lead * dv
        return float(ahead @ ahead) < gripper.close_distance ** 2
    if float(dx @ dx) >= gripper.close_distance ** 2:
        return False
    return float(dv @ dv) < gripper.close_speed ** 2


def _t_max(name: str, cfg: ExperimentConfig, *, physical: bool = False) -> float:
    if cfg.t_max is not None:
        return float(cfg.t_max)
    # A physical catch also draws the ball into the hand (about 1 s) before it may close.
    return {"1": 6.0, "2": 9.0, "roll": 4.5}[name] + (PHYSICAL_EXTRA_TIME if physical else 0.0)


# ---------------------------------------------------------------------------- summaries and report
REVERSAL_TIME = 5.0
"""Time of experiment 2's x-velocity reversal, s (the scenario's; the summary's ``reversal_time``)."""


def _finite(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v[np.isfinite(v)]


def _median(v):
    v = _finite(v)
    return float(np.median(v)) if v.size else None


def _p95(v):
    v = _finite(v)
    return float(np.percentile(v, 95)) if v.size else None


def _num(x: float):
    return None if not np.isfinite(x) else float(x)


def _first_contact(ep: Episode, cfg: ExperimentConfig) -> int | None:
    """Index of the first frame with ``|Δx|`` below the contact radius (None without contact)."""
    idx = np.flatnonzero(ep.position_error < cfg.contact_radius)
    return int(idx[0]) if idx.size else None


def _breakdown(ep: Episode) -> dict:
    """Mean wall-clock milliseconds per frame of each stage of the loop (``other``: logging, Python)."""
    names = ("render", "sensor", "detect", "control", "physics") + (("world",) if ep.world_ms is not None else ())
    stages = {name: float(np.mean(getattr(ep, f"{name}_ms"))) for name in names}
    stages["other"] = 1e3 * ep.wall_time / ep.t.size - sum(stages.values())
    stages["frame"] = 1e3 * ep.wall_time / ep.t.size
    stages["budget"] = 1e3 * ep.control_period
    # The yardstick: our own per-frame work (sensor model, detection, tracking, model, arm command, and what
    # we do around each physics step) against pybullet's on the same frames (rendering, stepSimulation).
    theirs = stages["render"] + stages["physics"]
    ours = stages["sensor"] + stages["detect"] + stages["control"] + stages.get("world", 0.0)
    stages["ours"], stages["pybullet"] = ours, theirs
    stages["ours_over_pybullet"] = ours / theirs if theirs else None
    # The catcher's own pipeline as the issue lists it (sensor, detection, tracking and control), without
    # the simulation of the scene around the physics steps (the experimenter's stick, the contact log)
    pipeline = stages["sensor"] + stages["detect"] + stages["control"]
    stages["pipeline"] = pipeline
    stages["pipeline_over_pybullet"] = pipeline / theirs if theirs else None
    return stages


def _after_rendezvous(learned: Episode, catch: float) -> dict:
    if not np.isfinite(catch):
        return {"median_velocity_error_after_rendezvous": None, "median_position_error_after_rendezvous": None}
    after = learned.t >= catch
    return {"median_velocity_error_after_rendezvous": float(np.median(learned.velocity_error[after])),
            "median_position_error_after_rendezvous": float(np.median(learned.position_error[after]))}


def _after_reversal(learned: Episode, cfg: ExperimentConfig) -> dict:
    """Experiment 2: the largest errors after the reversal, and when the rendezvous holds again."""
    after = learned.t > REVERSAL_TIME
    ok = (learned.position_error < cfg.position_threshold) & (learned.velocity_error < cfg.velocity_threshold)
    bad_after = np.flatnonzero(after & ~ok)
    regain = np.flatnonzero(after & ok & (np.arange(learned.t.size) > (bad_after[0] if bad_after.size else 0)))
    return {"reversal_time": REVERSAL_TIME,
            "max_position_error_after_reversal": float(learned.position_error[after].max()) if after.any() else None,
            "max_velocity_error_after_reversal": float(learned.velocity_error[after].max()) if after.any() else None,
            "rendezvous_after_reversal": float(learned.t[regain[0]]) if regain.size else None}


def catch_outcome(ep: Episode, gravity: float = 9.81) -> dict:
    """What happened between the hand and the ball in a physical catch (JSON-ready; see :func:`summarize`).

    The catch window runs from the first hand-ball contact to the grasp (both fingers on the ball),
    or to the episode's end without one. ``impulse`` is the norm of the hand's contact impulse over
    that window, from pybullet's contact points; ``momentum_change`` is the ball's, over the same
    window, and ``momentum_balance_error`` the norm of their mismatch once the table, the stick and
    gravity are added (a check of the logged forces). ``weight_impulse`` is ``m g`` times the
    window: what carrying the ball's weight for that long would add to ``impulse``.
    ``horizontal_impulse`` is the impulse's horizontal part, which neither the weight nor a table
    under the ball enters. ``impulse_before_both_fingers`` and ``impulse_both_fingers`` split the
    window's physics steps into those in which fewer than both fingers touch the ball (one finger, or
    the palm) and those in which both do (each the norm of its summed impulse); ``one_finger_time`` is
    how long the first of them lasted, s.
    """
    log = ep.contact
    if log is None:
        raise InvalidValueError("the episode has no contact log (run it in a world with a gripper)")
    intervals = log.intervals()
    out = {"caught": bool(ep.caught), "closed_at": ep.closed_at, "grasped_at": ep.grasped_at,
           "missed_closures": int(ep.missed_closures),
           "contacts": len(intervals),
           "bounces": sum(1 for _, end in intervals if ep.closed_at is None or end < ep.closed_at)}
    if not intervals:
        return {**out, "first_contact_time": None, "impulse": None, "horizontal_impulse": None,
                "impulse_before_both_fingers": None, "impulse_both_fingers": None, "one_finger_time": None,
                "momentum_change": None,
                "momentum_balance_error": None, "weight_impulse": None, "peak_contact_force": None,
                "peak_normal_force": None, "ball_speed_at_first_contact": None,
                "relative_speed_at_first_contact": None}
    start = intervals[0][0]
    end = ep.grasped_at if ep.grasped_at is not None else float(log.t[-1])
    end = max(end, start + log.dt)
    k = min(int(np.searchsorted(ep.t, start, side="right")) - 1, ep.t.size - 1)
    change = log.momentum_change(start, end)
    balance = log.momentum_balance(start, end, gravity=(0.0, 0.0, -gravity))
    impulse = log.impulse(start, end)
    before_both, both, one_finger = log.impulse_by_fingers(start, end)
    return {**out, "first_contact_time": start,
            "impulse": float(np.linalg.norm(impulse)),
            "horizontal_impulse": float(np.linalg.norm(impulse[:2])),
            "impulse_before_both_fingers": float(np.linalg.norm(before_both)),
            "impulse_both_fingers": float(np.linalg.norm(both)), "one_finger_time": one_finger,
            "momentum_change": float(np.linalg.norm(change)),
            "momentum_balance_error": float(np.linalg.norm(change - balance)),
            "weight_impulse": float(log.mass * gravity * (end - start)),
            "peak_contact_force": log.peak_force(start, end),
            "peak_normal_force": log.peak_normal_force(),
            "ball_speed_at_first_contact": float(np.linalg.norm(ep.ball_velocity[max(k, 0)])),
            "relative_speed_at_first_contact": float(ep.velocity_error[max(k, 0)])}


def summarize(name: str, learned: Episode, baseline: Episode | None, cfg: ExperimentConfig, latency: float) -> dict:
    """JSON summary of an experiment (see :func:`run_experiment`).

    Parameters
    ----------
    name : {"1", "2", "roll"}
    learned, baseline : Episode
        ``baseline`` may be None.
    cfg : ExperimentConfig
        Its thresholds define rendezvous and contact; they are repeated under ``settings``.
    latency : float
        The command latency applied (``cfg.latency`` rounded up to whole control periods), s.
    """
    catch = learned.first_rendezvous(cfg)
    det_err = np.linalg.norm(learned.detection - learned.ball, axis=1)
    episodes = [learned] + ([baseline] if baseline is not None else [])
    contact = _first_contact(learned, cfg)
    baseline_contact = None if baseline is None else _first_contact(baseline, cfg)
    duration = float(learned.t[-1] + learned.control_period)
    out = {
        "experiment": name,
        "rendezvous": bool(np.isfinite(catch)),
        "catch_time": _num(catch),
        "final_position_error": float(learned.position_error[-1]),
        "final_velocity_error": float(learned.velocity_error[-1]),
        "contact_relative_speed": _num(learned.contact_speed(cfg)),
        "baseline_contact_relative_speed": None if baseline is None else _num(baseline.contact_speed(cfg)),
        "baseline_contact_time": None if baseline_contact is None else float(baseline.t[baseline_contact]),
        "ball_speed_at_contact": None if contact is None else float(np.linalg.norm(learned.ball_velocity[contact])),
        "detection_median_error": _median(det_err),
        "detection_p95_error": _p95(det_err),
        "detection_rate": float(np.mean(np.isfinite(learned.detection[:, 0]))),
        "detection_ms_per_frame": float(np.median(learned.detect_ms)),
        "render_ms_per_frame": float(np.median(learned.render_ms)),
        "realtime_factor": duration / learned.wall_time,
        "realtime_factor_cpu": duration / max(learned.cpu_time, 1e-9),
        "time_breakdown_ms_per_frame": _breakdown(learned),
        "max_joint_limit_violation": max(e.joint_limit_violation() for e in episodes),
        "max_joint_speed_ratio": max(e.speed_ratio() for e in episodes),
        "max_joint_accel_ratio": max(e.accel_ratio() for e in episodes),
        "duration": duration,
        "settings": {"latency_s": latency, "latency_requested_s": cfg.latency, "noise": cfg.noise, "seed": cfg.seed,
                     "position_threshold": cfg.position_threshold, "velocity_threshold": cfg.velocity_threshold,
                     "contact_radius": cfg.contact_radius, "control_rate_hz": 1.0 / learned.control_period,
                     "baseline_after_intercept": cfg.baseline_after_intercept},
        **_after_rendezvous(learned, catch),
    }
    if name == "2":
        out.update(_after_reversal(learned, cfg))
    if learned.contact is not None:
        # Once the gripper closes it hides the ball: the detector's record is the approach's.
        before = learned.t < (learned.closed_at if learned.closed_at is not None else np.inf)
        out["detection_rate_before_closure"] = float(np.mean(np.isfinite(learned.detection[before, 0])))
        out["detection_median_error_before_closure"] = _median(det_err[before])
        out["catch"] = {"learned": catch_outcome(learned)}
        if baseline is not None and baseline.contact is not None:
            out["catch"]["baseline"] = catch_outcome(baseline)
            for key in ("impulse", "horizontal_impulse"):
                a, b = out["catch"]["learned"][key], out["catch"]["baseline"][key]
                out["catch"][f"{key}_ratio"] = a / b if a is not None and b else None
        g = cfg.gripper
        out["settings"]["gripper"] = {"grasp_depth": g.grasp_depth, "grasp_height": g.grasp_height,
                                      "close_distance": g.close_distance, "close_speed": g.close_speed,
                                      "close_lead": g.close_lead, "force_Nm": g.force, "hold_time": g.hold_time,
                                      "pregrasp_distance": g.pregrasp_distance, "guarded": g.guarded,
                                      "centring_time": g.centring_time, "preclose_angle": g.preclose_angle,
                                      "release_after": g.release_after, "contact_force_Nm": g.contact_force,
                                      "squeeze_time": g.squeeze_time}
    return out


def run_experiment(name: str, *, config: ExperimentConfig | None = None, out_dir=None) -> dict:
    """Run one experiment (learned catcher, and the baseline) and return its JSON summary.

    Parameters
    ----------
    name : {"1", "2", "roll"}
    config : ExperimentConfig, optional
    out_dir : str or Path, optional
        Where to write the figure ``katana_<name>.png`` (none if omitted).

    Returns
    -------
    dict
        See :func:`experiment_task`.
    """
    summary, png = experiment_task((name, config, out_dir is not None))
    if png is not None:
        summary["figure"] = str(write_bytes(Path(out_dir) / f"katana_{name}.png", png, what="figure"))
    return summary


def run_experiments(names, configs, *, out_dir=None, runner=None, quiet: bool = False) -> list[dict]:
    """Several experiments (``names[i]`` with ``configs[i]``) as tasks on ``runner`` (default: serially here).

    Each task builds its own pybullet world; the figures come back as PNG bytes and are written
    here as ``katana_<name>.png`` (``katana_<name>_seed<S>.png`` when a name repeats in one folder).
    ``out_dir`` is one folder for all, or a sequence of one per experiment (None: no figures).
    """
    from ..parallel import TaskRunner

    names, configs = list(names), list(configs)
    if len(names) != len(configs):
        raise InvalidValueError(f"names and configs must have the same length, got {len(names)} and {len(configs)}")
    if out_dir is None or isinstance(out_dir, (str, os.PathLike)):
        folders = [out_dir] * len(names)
    else:
        folders = list(out_dir)
        if len(folders) != len(names):
            raise InvalidValueError(f"out_dir must be one folder or one per experiment ({len(names)}), "
                                    f"got {len(folders)}")
    tasks = [(name, cfg, folder is not None) for name, cfg, folder in zip(names, configs, folders, strict=True)]
    runner = TaskRunner(workers=1) if runner is None else runner  # a serial runner starts nothing
    results = runner.map(experiment_task, tasks, label="Katana experiments", unit="experiments", quiet=quiet,
                         cost=_simulated_time)
    placed = list(zip(names, [None if f is None else Path(f) for f in folders], strict=True))
    repeated = {p for p in placed if placed.count(p) > 1}
    out = []
    for (name, cfg, _), folder, (summary, png) in zip(tasks, folders, results, strict=True):
        if png is not None:
            stem = f"katana_{name}" + (f"_seed{cfg.seed}" if (name, Path(folder)) in repeated else "")
            summary["figure"] = str(write_bytes(Path(folder) / f"{stem}.png", png, what="figure"))
        out.append(summary)
    return out


def by_experiment(names, summaries) -> dict:
    """``{name: [summary, ...]}`` of :func:`run_experiments`' ``summaries`` (one per ``names[i]``), each
    experiment's in run order (its seeds), the experiments in their first appearance's order."""
    names, summaries = list(names), list(summaries)
    return {name: [s for n, s in zip(names, summaries, strict=True) if n == name] for name in dict.fromkeys(names)}


def _simulated_time(task) -> float:
    """At most how many seconds an :func:`experiment_task` simulates: what its run time scales with."""
    try:
        name, config, _ = task
    except (TypeError, ValueError):
        return 0.0
    cfg = config or ExperimentConfig()
    if name not in EXPERIMENTS or not isinstance(cfg, ExperimentConfig):
        return 0.0  # the task itself reports what is wrong with it
    physical = cfg.gripper is not None
    episode = _t_max(name, cfg, physical=physical) + (cfg.gripper.hold_time if physical else 0.0)
    return episode * (2 if cfg.baseline else 1)


def experiment_task(task) -> tuple[dict, bytes | None]:
    """One experiment as a task: ``(name, config or None, figure: bool)`` -> ``(summary, PNG bytes or None)``.

    Returns
    -------
    summary : dict
        ``rendezvous``, ``catch_time`` (s), ``final_position_error`` (m), ``final_velocity_error``
        (m/s), ``contact_relative_speed`` and ``baseline_contact_relative_speed`` (m/s),
        ``detection_median_error`` (m), ``detection_ms_per_frame``, ``realtime_factor`` (simulated
        over wall time of the learned episode, rendering included), ``max_joint_limit_violation``
        (rad), and more (see :func:`summarize`).
    """
    name, config, figure = task
    check_choice(name, "name", set(EXPERIMENTS))
    cfg = config or ExperimentConfig()
    if not isinstance(cfg, ExperimentConfig):
        raise InvalidTypeError(f"config must be an ExperimentConfig, got {type(cfg).__name__}")
    model = load_model(default_model_path() if cfg.model is None else cfg.model)
    if model.n_dims != 6:
        raise InvalidValueError(f"config.model must be a model over the 6-D relative state, got n_dims={model.n_dims}")
    arm_cfg = demo_arm_config()
    T = arm_cfg.control_period
    steps = int(math.ceil(cfg.latency / T - 1e-9))
    arm_cfg = replace(arm_cfg, latency_steps=steps)
    with CatchWorld(arm_config=arm_cfg, camera_config=CameraConfig(seed=cfg.seed), gui=cfg.gui,
                    gripper=cfg.gripper) as world:
        learned = run_episode(world, name, "learned", cfg, model)
        baseline = run_episode(world, name, "baseline", cfg) if cfg.baseline else None
    summary = summarize(name, learned, baseline, cfg, steps * T)
    png = None
    if figure:
        from ..plotting import figure_bytes
        from .figures import experiment_figure

        png = figure_bytes(experiment_figure(name, learned, baseline, cfg,
                                             observed_state=model.structure == "second_order"), dpi=110)
    return summary, png


@dataclass(frozen=True)
class KatanaStudy:
    """The Katana experiments of one configuration: what ``katana.json`` and ``katana.md`` show.

    Attributes
    ----------
    config : ExperimentConfig
    summaries : dict of str to dict
        Experiment name to its :func:`summarize` (with ``figure`` when figures were written).
    """

    config: ExperimentConfig
    summaries: dict

    def to_dict(self) -> dict:
        """Experiment name to summary (JSON-ready)."""
        return dict(self.summaries)


def katana_study(names=EXPERIMENTS, config: ExperimentConfig | None = None, *, out_dir=None) -> KatanaStudy:
    """Run the experiments ``names`` (:func:`run_experiment`, figures into ``out_dir`` if given)."""
    cfg = config or ExperimentConfig()
    return KatanaStudy(cfg, {name: run_experiment(name, config=cfg, out_dir=out_dir) for name in names})


def _fmt(v, scale: float = 1.0, spec: str = ".1f") -> str:
    return format_number(v, spec, scale=scale)


def katana_report_text(results, *, command: str) -> str:
    """The markdown of ``katana.md``: every number from the summaries, the settings from their ``settings``.

    Parameters
    ----------
    results : KatanaStudy or dict of str to dict
        Experiment name to :func:`run_experiment` summary, all with the same settings.
    command : str
        The command line quoted in the report.
    """
    results = results.to_dict() if isinstance(results, KatanaStudy) else dict(results)
    f = _fmt
    st = next(iter(results.values()))["settings"]
    frame_ms = 1e3 / st["control_rate_hz"]
    noise = "on" if st["noise"] else "off"
    lines = [
        "# Katana catching experiments in pybullet (issue 6)",
        "",
        f"Generated by `{command}`. Camera noise {noise}, command latency {f(st['latency_s'], 1e3)} ms "
        f"({f(st['latency_requested_s'], 1e3, 'g')} ms rounded up to whole {frame_ms:.1f} ms control periods), "
        f"rendezvous when |Δx| < {f(st['position_threshold'], 1e2, 'g')} cm and "
        f"|Δẋ| < {f(st['velocity_threshold'], 1e2, 'g')} cm/s (true state). Contact speed: "
        f"|Δẋ| when |Δx| first drops below the ball's {f(st['contact_radius'], 1e2, 'g')} cm radius. Baseline: "
        f"position-only intercept arriving at rest, {_after_intercept_text(st)}. Realtime factor: simulated "
        "time / time of the learned episode, rendering and detection included, on wall-clock time and on "
        "this process's CPU time (one core; the machine may be shared).",
        "",
        "| experiment | rendezvous | catch time [s] | final \\|Δx\\| [mm] | final \\|Δẋ\\| [mm/s] | contact speed "
        "learned [m/s] | contact speed baseline [m/s] | detection median error [mm] | detection [ms/frame] | "
        "render [ms/frame] | realtime factor wall / CPU | max joint-limit violation [rad] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        lines.append(
            f"| {name} | {'yes' if r['rendezvous'] else 'no'} | {f(r['catch_time'], 1, '.2f')} | "
            f"{f(r['final_position_error'], 1e3)} | {f(r['final_velocity_error'], 1e3)} | "
            f"{f(r['contact_relative_speed'], 1, '.3f')} | {f(r['baseline_contact_relative_speed'], 1, '.3f')} | "
            f"{f(r['detection_median_error'], 1e3)} | {f(r['detection_ms_per_frame'], 1, '.2f')} | "
            f"{f(r['render_ms_per_frame'], 1, '.2f')} | {f(r['realtime_factor'], 1, '.2f')} / "
            f"{f(r.get('realtime_factor_cpu'), 1, '.2f')} | {r['max_joint_limit_violation']:.3g} |")
    lines += ["", f"Wall-clock time per {frame_ms:.1f} ms frame of the learned episode, mean [ms]:", "",
              "| experiment | render (getCameraImage) | image conversion, sensor model + self-filter | detection | "
              "tracking + model + arm command | "
              "physics (stepSimulation) | around the steps (the ball's forces, contact log) | other (logging) | "
              "frame | ours / pybullet | sensor to control / pybullet |", "|" + "---|" * 11]
    for name, r in results.items():
        b = r.get("time_breakdown_ms_per_frame") or {}
        lines.append(f"| {name} | " + " | ".join(f(b.get(k), 1, ".2f") for k in (
            "render", "sensor", "detect", "control", "physics", "world", "other", "frame", "ours_over_pybullet",
            "pipeline_over_pybullet")) + " |")
    lines += ["", "Ours: every stage but pybullet's (render, physics) and the logging; sensor to control: the "
                  "catcher's own pipeline (image conversion and sensor model, detection, tracking, model and arm "
                  "command), without the work around the physics steps, which simulates the scene (the "
                  "experimenter's stick) and logs the contacts."]
    lines += ["", "After the rendezvous (learned): median |Δẋ| " + ", ".join(
        f"{n} {f(r.get('median_velocity_error_after_rendezvous'), 1e3)} mm/s" for n, r in results.items()) + "."]
    if "2" in results:
        r = results["2"]
        lines += ["", f"Experiment 2 after the reversal at {r['reversal_time']:g} s: largest |Δx| "
                  f"{f(r['max_position_error_after_reversal'], 1e3)} mm, largest |Δẋ| "
                  f"{f(r['max_velocity_error_after_reversal'], 1e3)} mm/s, rendezvous again at "
                  f"{f(r['rendezvous_after_reversal'], 1, '.2f')} s."]
    lines += ["", "Figures: " + ", ".join(f"`katana_{n}.png`" for n in results), ""]
    return "\n".join(lines)


def _after_intercept_text(settings: dict) -> str:
    # Summaries written before the option existed ran the default.
    if settings.get("baseline_after_intercept", "follow") == "stand":
        return "then standing at the intercept point"
    return "then following the ball's measured position"


def physical_report_text(results, *, command: str) -> str:
    """The markdown of ``katana_physical.md``: the physical catch per experiment and seed, learned against baseline.

    Parameters
    ----------
    results : dict of str to dict or to list of dict
        Experiment name to one :func:`run_experiment` summary or a list of them (one per seed), run
        with a gripper (each has ``catch``).
    command : str
        The command line quoted in the report.
    """
    rows = [(name, r) for name, rs in results.items() for r in (rs if isinstance(rs, list) else [rs])]
    if not rows or any("catch" not in r for _, r in rows):
        raise InvalidValueError("physical_report_text needs summaries of a physical catch "
                                "(ExperimentConfig(gripper=...))")
    f = _fmt
    st = rows[0][1]["settings"]
    g = st["gripper"]
    lines = [
        "# The Katana catches the ball in pybullet: contact, grasp and impulse (issue 14)",
        "",
        f"Generated by `{command}`. Camera noise {'on' if st['noise'] else 'off'}, command latency "
        f"{f(st['latency_s'], 1e3)} ms. The ball collides with the gripper's palm and fingers; the catcher steers a "
        f"grasp point {f(g['grasp_depth'], 1e3, 'g')} mm behind the finger tips onto the ball's centre, and the "
        f"gripper closes when the estimated distance is below {f(g['close_distance'], 1e3, 'g')} mm (learned: and "
        f"the relative speed below {f(g['close_speed'], 1e2, 'g')} cm/s; the learned catcher first meets the ball "
        f"{f(g['pregrasp_distance'], 1e2, 'g')} cm in front of the mouth and draws it in; baseline: the distance "
        f"predicted {f(g.get('close_lead'), 1e3, 'g')} ms ahead, so that its fingers close around a ball that is "
        "still arriving). "
        + ("Guarded closing, both catchers: the first finger to touch the ball stops, its touch moves the grasp "
           "point onto the ball, and both squeeze once both touch. " if g.get("guarded") else "")
        + (f"The finger still closing once the other has stopped on the ball arrives with a torque cap of "
           f"{f(g['contact_force_Nm'], 1e3, 'g')} mN·m; both squeeze with {f(g['force_Nm'], 1e3, 'g')} mN·m "
           f"{f(g['squeeze_time'], 1e3, 'g')} ms after the grasp. " if g.get("contact_force_Nm") is not None else "")
        + f"Baseline: position-only intercept arriving at rest, {_after_intercept_text(st)}. "
        + f"Caught: both fingers "
        f"still on the ball {f(g['hold_time'], 1, 'g')} s after the closure. Impulse: the hand's contact impulse "
        "(pybullet's normal and friction forces, every physics step) from the first contact to the grasp (the "
        "physics step in which both fingers touch the ball); horizontal: its horizontal part, free of the ball's "
        "weight; before both fingers / with both: the same over the steps in which fewer than both fingers touch "
        "the ball and over those in which both do (`python scripts/impulse_phases.py` splits any seed's). "
        "Momentum check: the "
        "largest mismatch between the ball's change of momentum and the impulse of every force on it.",
        "",
        "| experiment | seed | caught learned / baseline | impulse learned / baseline [mN·s] | ratio | "
        "horizontal impulse learned / baseline [mN·s] | ratio | learned impulse before both fingers / with "
        "both [mN·s] (one-finger time [ms]) | peak force learned / baseline [N] | "
        "relative speed at first contact learned / baseline [cm/s] | ball speed at first contact learned "
        "[cm/s] | bounces learned / baseline |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    yes = {True: "yes", False: "no"}
    worst_balance = 0.0
    caught = {"learned": 0, "baseline": 0}
    missed = {"learned": 0, "baseline": 0}
    for name, r in rows:
        c = r["catch"]
        L, B = c["learned"], c.get("baseline") or {}
        for key, o in (("learned", L), ("baseline", B)):
            caught[key] += bool(o.get("caught"))
            missed[key] += int(o.get("missed_closures") or 0)
            if o.get("momentum_balance_error") is not None:
                worst_balance = max(worst_balance, o["momentum_balance_error"])
        lines.append(
            f"| {name} | {r['settings']['seed']} | {yes[L['caught']]} / {yes.get(B.get('caught'), '–')} | "
            f"{f(L['impulse'], 1e3, '.2f')} / {f(B.get('impulse'), 1e3, '.2f')} | "
            f"{f(c.get('impulse_ratio'), 1, '.2f')} | "
            f"{f(L['horizontal_impulse'], 1e3, '.2f')} / {f(B.get('horizontal_impulse'), 1e3, '.2f')} | "
            f"{f(c.get('horizontal_impulse_ratio'), 1, '.2f')} | "
            f"{f(L.get('impulse_before_both_fingers'), 1e3, '.2f')} / {f(L.get('impulse_both_fingers'), 1e3, '.2f')} "
            f"({f(L.get('one_finger_time'), 1e3, '.0f')}) | {f(L['peak_contact_force'], 1, '.3f')} / "
            f"{f(B.get('peak_contact_force'), 1, '.3f')} | {f(L['relative_speed_at_first_contact'], 1e2, '.2f')} / "
            f"{f(B.get('relative_speed_at_first_contact'), 1e2, '.2f')} | "
            f"{f(L['ball_speed_at_first_contact'], 1e2, '.1f')} | {L['bounces']} / {B.get('bounces', '–')} |")
    n = len(rows)
    rates = [r["detection_rate_before_closure"] for _, r in rows if "detection_rate_before_closure" in r]
    errors = [r["detection_median_error_before_closure"] for _, r in rows
              if r.get("detection_median_error_before_closure") is not None]
    lines += ["", f"Caught: learned {caught['learned']}/{n}, baseline {caught['baseline']}/{n}. Closings that met "
              f"nothing and were re-opened for another try: learned {missed['learned']}, baseline "
              f"{missed['baseline']}. Largest momentum mismatch {worst_balance:.1e} kg·m/s."]
    if rates and errors:
        lines[-1] += (f" Detection before the closure (the closed hand hides the ball): rate "
                      f"{100 * min(rates):.1f}-{100 * max(rates):.1f} %, median error "
                      f"{1e3 * min(errors):.2f}-{1e3 * max(errors):.2f} mm.")
    lines += ["",
              "Wall-clock time per frame of the learned episodes, mean [ms] (ours: the image's conversion, the sensor "
              "model, detection, tracking, model and arm command, and our work around each physics step: the "
              "ball's weight with the stick's force, the contact log; pybullet: getCameraImage and stepSimulation; "
              "the compiled kernels are loaded before the first frame):", "",
              "| experiment | seed | ours | pybullet | ours / pybullet | sensor to control (without the stick and the "
              "contact log) | sensor to control / pybullet | frame |", "|---|---|---|---|---|---|---|---|"]
    for name, r in rows:
        b = r.get("time_breakdown_ms_per_frame") or {}  # (_breakdown's stages and ratios)
        lines.append(f"| {name} | {r['settings']['seed']} | " + " | ".join(f(b.get(k), 1, ".2f") for k in (
            "ours", "pybullet", "ours_over_pybullet", "pipeline", "pipeline_over_pybullet", "frame")) + " |")
    lines.append("")
    return "\n".join(lines)


def write_report(results, path, *, command: str | None = None) -> Path:
    """Write :func:`katana_report_text` of ``results`` (a :class:`KatanaStudy` or name to summary) to ``path``.

    Returns
    -------
    Path
    """
    path = Path(path)
    command = command or f"seds-opt katana --experiment all --out {path.parent}"
    write_text(path, katana_report_text(results, command=command))
    return path
