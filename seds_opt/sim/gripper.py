"""The Katana's gripper as a catching hand: contact with the ball, closing, holding, and the impulse exchanged.

Contact model
-------------
The ball collides with the gripper body (the "palm") and the two fingers; every other arm link stays
filtered out, as before the hand existed: the forearm or the wrist touching the ball is not a catch,
and the controller never aims them at it. The fingers are the URDF's revolute finger joints, driven by
pybullet position servos with a torque cap and the Katana's finger speed limit, so a closing finger
stops where the ball resists it and squeezes with a bounded force (:attr:`GripperConfig.force`); the
finger that arrives second comes with a light cap (:attr:`GripperConfig.contact_force`), and the
holding squeeze is reached :attr:`GripperConfig.squeeze_time` after the grasp.

Guarded closing
---------------
A ball that sits a few millimetres off the hand's centre meets one finger first, and that finger,
closing on, would push it across the hand against the stick or the table until the other arrived:
in the earlier closing this push was most of a gentle catch's impulse (2.4 of 2.4 mN·s in experiment
1, seed 0). So the first finger to touch the ball alone stops where it is, and the two squeeze once
both touch (or once the other has closed past where the ball would be without meeting it). The
stopped finger's contact point, plus the ball's radius along the contact normal, is where the ball
is (a tactile measurement, :meth:`Hand.tactile_centre`), which the catcher uses to move the grasp
point onto it while the camera, the ball hidden by the fingers, cannot.

Measured, not inferred
----------------------
:meth:`Hand.record` runs after every physics step and reads ``getContactPoints`` between the ball and
the arm: for each contact point the normal force along ``contactNormalOnB`` (from the hand towards the
ball) and the two friction forces along their directions. Their sum is the force the hand applied to
the ball during that step, and its sum times the step is the impulse (pybullet reports each contact
force as the constraint impulse of the step divided by the step). :class:`ContactLog` keeps one row per
physics step, with the ball's velocity and the physical stick's force, so the impulse can be checked
against the ball's change of momentum.

Geometry (the packaged URDF)
----------------------------
The fingers are 85 mm long, 10 mm thick and 20 mm wide boxes whose inner faces are 40 mm apart at
angle 0: exactly the ball's diameter. The TCP lies between the finger tips, and a caught ball's centre
sits :attr:`GripperConfig.grasp_depth` behind them and :attr:`GripperConfig.grasp_height` below their
mid-plane: that grasp point is the one the catcher steers (``ArmConfig.tool_offset``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from .._validation import check_positive
from ..exceptions import InvalidTypeError, InvalidValueError

__all__ = ["GripperConfig", "ContactLog", "Hand", "FINGER_SPEED_LIMIT", "RIGHT_FINGER", "LEFT_FINGER", "PALM"]

#: Finger speed limit (rad/s), 180 encoder ticks per 10 ms as for the arm joints (URDF ``velocity``).
FINGER_SPEED_LIMIT = 0.718834
#: Finger angle range of the URDF (rad); positive opens.
FINGER_LIMITS = (-0.44, 0.30)
#: Bits of :attr:`ContactLog.links`: which part of the hand touched the ball in a step.
RIGHT_FINGER, LEFT_FINGER, PALM = 1, 2, 4
_ZERO = (0.0, 0.0, 0.0)
#: How far past the mirror of a stopped finger's angle the other may close before the stopped one
#: closes too, rad (0.03 rad is about 2 mm at the grasp point).
_PAST_MARGIN = 0.03


@dataclass(frozen=True)
class GripperConfig:
    """The catching hand: finger servo, grasp point, closing rule and contact materials.

    Parameters
    ----------
    open_angle : float
        Finger angle while waiting for the ball, rad (positive opens; at most 0.30, the URDF limit).
        At 0.30 the finger tips are 91 mm apart, leaving 25 mm on each side of the 40 mm ball.
    close_angle : float
        Target angle of a closing finger, rad. It lies beyond the angle at which the fingers touch
        the ball (about 0), so a closed finger presses on the ball with its torque cap.
    force : float
        Torque cap of each finger servo while the hand is open and once it holds the ball, N·m
        (the closing's is ``contact_force``). The default 0.05 N·m squeezes the ball with about
        0.8 N per finger at the grasp point (60-65 mm from the finger joint), thirty times the
        ball's weight, far below what dents a ping-pong ball.
    speed : float
        Finger speed while closing in on the ball, rad/s (default the URDF's limit, 0.72 rad/s).
    preclose_angle : float
        A velocity-matching catcher's fingers close to this angle during the entry, once the ball's
        centre is between them (the pre-grasp offset below ``grasp_depth``), rad: at 0.15 about 9 mm
        of clearance is left on each side of a centred ball, and the closing that follows, blind
        because the fingers hide the ball from the camera, is 0.13 s instead of 0.33 s. Equal to
        ``open_angle``: no pre-closing.
    approach_angle : float
        Where the fast closing stops, rad: at 0.06 the inner faces are still about 4 mm from a
        centred ball on each side. From there the fingers close at ``contact_speed``.
    contact_speed : float
        Finger speed after ``approach_angle``, rad/s (default the full 0.72 rad/s, 4.7 cm/s at the
        grasp point). Measured on the three experiments, seeds 0-5, learned catcher: at full speed it
        held the ball in 18 of 18 runs; at 0.3 rad/s the longer closing left a ball on the wobbling
        stick of experiment 1 time to drift off the grasp point (5 of 6 held), and the first finger
        pushed it against the stick longer (impulse 0.4-6.1 mN·s against 0.1-2.4).
    grasp_depth : float
        Where a caught ball's centre sits: this far behind the finger tips along the approach axis, m.
    grasp_height : float
        ... and this far below the fingers' mid-plane (along the TCP frame's -z, up in the catching
        poses), m. The fingers' flat inner faces touch a sphere at its equator whenever the centre
        lies within their 10 mm half-width, so a grasp point below the mid-plane still pinches the
        ball level, and lifts the fingers' lower edges off the table when the ball rolls on it.
    close_distance, close_speed : float
        The closing rule: close when the *estimated* distance between the ball's centre and the
        grasp point is below ``close_distance`` (m) and, for a velocity-matching catcher, the
        estimated relative speed is below ``close_speed`` (m/s). Both must be positive.
    close_lead : float
        A position-only catcher (the baseline) closes early: when the ball's estimated position
        ``close_lead`` s ahead, along the estimated relative velocity, is within ``close_distance``
        of the grasp point, so that the fingers, which need about 0.4 s from ``open_angle`` to a
        centred ball, close around it as it arrives (0: on the present distance, and a ball that
        rolls through the open hand at 9 cm/s has left it before the fingers get there). Measured
        with the standing baseline (``after_intercept="stand"``), noise and 20 ms latency, seeds
        0-11: 0 / 0.25 / 0.3 / 0.35 / 0.4 s caught 3 / 8 / 8 / 9 / 4 of 12 in experiment 1 and
        0 / 12 / 12 / 12 / 12 of 12 rolling balls; the following baseline (the default) caught 5
        and 12 of 12 at 0, 11 and 12 at 0.35 s (experiment 2: 12 of 12 following, none standing,
        at every lead). Chosen on the catches, a real catch attempt, not on the impulse. A
        velocity-matching catcher closes on the present state (its relative speed is below
        ``close_speed`` then).
    finger_friction : float
        Lateral friction coefficient of the fingers and the palm (pybullet multiplies it with the
        ball's ``lateral_friction``).
    finger_restitution : float
        Restitution of the fingers and the palm, in [0, 1] (pybullet multiplies it with the ball's).
    guarded : bool
        Guarded closing (default True): a finger that touches the ball before the other stops where
        it is and waits, and both squeeze once both touch. Without it the first finger pushes the
        ball across the hand, against the stick or the table, until the second one arrives.
    centring_time : float
        Tactile centring while a guarded closing waits (0 turns it off), s. The finger that stopped on
        the ball knows where the ball is (:meth:`Hand.tactile_centre`): the catcher then shifts the
        grasp point within about this time onto that centre along the finger's face (along the
        approach axis and up or down), instead of following the camera's estimate, which coasts
        while the fingers hide the ball, and meeting the ball off the fingers' middle. Across the
        hand the other finger closes the gap; moving the hand across as well added its speed to
        that finger's impact (experiment 2, seeds 0-11: median impulse 0.29 mN·s against 0.08).
    contact_force : float or None
        Torque cap of the finger still closing once the other has stopped on the ball (a guarded
        closing; both fingers from the closing in an unguarded one), until both hold it, N·m (None:
        ``force``); the stopped finger holds with ``force``. The default 0.005 N·m presses with about
        0.08 N at the grasp point, three times the ball's weight. Why a light second touch: a
        rotary finger's face is offset from its pivot, so it slides along its own length as it
        closes, and in the physics step in which the second finger arrives that slide drags the ball
        by Coulomb friction, friction times the normal force (the finger's speed hardly enters):
        along the approach axis, which in the roll points down into the table. With the full cap
        that step was most of the roll's impulse (about 0.6 N for one step; it scaled with the pads'
        friction: 0.37 / 0.65 / 1.17 mN·s at half / once / twice the default, learned catcher, seeds
        0-5). Learned catcher, noise and 20 ms latency, median impulse over seeds 0-11 / 12-23, full
        cap against this: roll 0.68 / 0.80 against 0.19 / 0.32 mN·s, experiment 1 0.21 / 0.25
        against 0.21 / 0.26, experiment 2 0.08 / 0.08 against 0.10 / 0.07, every ball caught both
        ways. Lightening both fingers from the closing on instead let the stick push the stopped
        finger open (experiment 1, seeds 12-23: one ball dropped, median 0.32).
    squeeze_time : float
        After the grasp the cap rises linearly from ``contact_force`` to ``force`` in this time, s
        (0: at once), while both fingers already hold the ball and nothing slides.
    release_after : float
        The experimenter lets go of the stick once both fingers have held the ball this long without
        a break, s (0: at the first physics step in which both touch it, a touch that may be a bounce).
    hold_time : float
        How long after the gripper closes the ball must still be in the hand to count as caught, s.
    pregrasp_distance : float
        A velocity-matching catcher first meets the ball this far in front of the grasp point (m),
        along the approach axis made horizontal, and only then draws it in between the fingers along
        that line: the fingers never sweep into the ball from the side. 0 aims at the grasp point
        from the start.
    entry_time : float
        How long the pre-grasp offset takes to shrink to zero once the ball is matched in front of
        the hand, s: a minimum-jerk profile, so the ball arrives at the grasp point with no relative
        velocity of the offset's making (peak 1.875 ``pregrasp_distance / entry_time``, 9.4 cm/s).
    """

    open_angle: float = 0.30
    close_angle: float = -0.25
    preclose_angle: float = 0.15
    force: float = 0.05
    speed: float = FINGER_SPEED_LIMIT
    approach_angle: float = 0.06
    contact_speed: float = FINGER_SPEED_LIMIT
    grasp_depth: float = 0.012
    grasp_height: float = 0.006
    close_distance: float = 0.012
    close_speed: float = 0.05
    close_lead: float = 0.35
    finger_friction: float = 1.0
    finger_restitution: float = 0.5
    guarded: bool = True
    centring_time: float = 0.04
    contact_force: float | None = 0.005
    squeeze_time: float = 0.05
    release_after: float = 0.05
    hold_time: float = 1.0
    pregrasp_distance: float = 0.05
    entry_time: float = 1.0

    def __post_init__(self):
        lo, hi = FINGER_LIMITS
        for name in ("open_angle", "close_angle", "approach_angle", "preclose_angle"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
                raise InvalidTypeError(f"{name} must be a number (rad), got {value!r}")
            if not lo <= float(value) <= hi:
                raise InvalidValueError(f"{name} must be within the finger limits [{lo}, {hi}] rad, got {value!r}")
        if not self.close_angle < self.open_angle:
            raise InvalidValueError(f"close_angle ({self.close_angle}) must be below open_angle ({self.open_angle}): "
                                    "positive angles open the fingers")
        if not self.close_angle <= self.approach_angle <= self.open_angle:
            raise InvalidValueError(f"approach_angle ({self.approach_angle}) must lie between close_angle "
                                    f"({self.close_angle}) and open_angle ({self.open_angle})")
        if not self.approach_angle <= self.preclose_angle <= self.open_angle:
            raise InvalidValueError(f"preclose_angle ({self.preclose_angle}) must lie between approach_angle "
                                    f"({self.approach_angle}) and open_angle ({self.open_angle})")
        check_positive(self.force, "force")
        if self.contact_force is not None:
            check_positive(self.contact_force, "contact_force")
            if self.contact_force > self.force:
                raise InvalidValueError(f"contact_force ({self.contact_force!r}) must not exceed force "
                                        f"({self.force!r}): the squeeze rises from it")
        check_positive(self.squeeze_time, "squeeze_time", allow_zero=True)
        for name in ("speed", "contact_speed"):
            check_positive(getattr(self, name), name)
            if getattr(self, name) > FINGER_SPEED_LIMIT + 1e-12:
                raise InvalidValueError(f"{name} must not exceed the finger speed limit {FINGER_SPEED_LIMIT} rad/s, "
                                        f"got {getattr(self, name)!r}")
        check_positive(self.grasp_depth, "grasp_depth", allow_zero=True)
        if self.grasp_depth > 0.085:
            raise InvalidValueError(f"grasp_depth must be within the 85 mm fingers, got {self.grasp_depth!r} m")
        if not abs(float(self.grasp_height)) < 0.01:
            raise InvalidValueError(f"grasp_height must be within the fingers' 10 mm half-width, got "
                                    f"{self.grasp_height!r} m")
        check_positive(self.close_distance, "close_distance")
        check_positive(self.close_speed, "close_speed")
        check_positive(self.close_lead, "close_lead", allow_zero=True)
        check_positive(self.finger_friction, "finger_friction", allow_zero=True)
        if not 0.0 <= check_positive(self.finger_restitution, "finger_restitution", allow_zero=True) <= 1.0:
            raise InvalidValueError(f"finger_restitution must be in [0, 1], got {self.finger_restitution!r}")
        if not isinstance(self.guarded, bool | np.bool_):
            raise InvalidTypeError(f"guarded must be a bool, got {self.guarded!r}")
        check_positive(self.centring_time, "centring_time", allow_zero=True)
        check_positive(self.release_after, "release_after", allow_zero=True)
        check_positive(self.hold_time, "hold_time")
        check_positive(self.pregrasp_distance, "pregrasp_distance", allow_zero=True)
        if self.pregrasp_distance > 0.3:
            raise InvalidValueError(f"pregrasp_distance must be at most 0.3 m, got {self.pregrasp_distance!r}")
        check_positive(self.entry_time, "entry_time")

    def pregrasp_offset(self, elapsed: float | None) -> tuple[float, float]:
        """The pre-grasp offset (m) and its rate (m/s), ``elapsed`` s after the entry began (None: not yet)."""
        s0 = float(self.pregrasp_distance)
        if elapsed is None:
            return s0, 0.0
        tau = max(float(elapsed) / self.entry_time, 0.0)
        if tau >= 1.0:  # exactly zero: the catcher then aims at the grasp point itself
            return 0.0, 0.0
        shape = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
        rate = 30.0 * tau**2 * (1.0 - tau) ** 2 / self.entry_time
        return s0 * (1.0 - shape), -s0 * rate

    @property
    def tool_offset(self) -> tuple[float, float, float]:
        """The grasp point in the TCP frame (m), for ``ArmConfig.tool_offset``."""
        return (-float(self.grasp_depth), 0.0, -float(self.grasp_height))


@dataclass(frozen=True)
class ContactLog:
    """Hand-ball contact, one row per physics step (after the step).

    Attributes
    ----------
    t : ndarray of shape (m,)
        Time at the end of each physics step, s.
    force : ndarray of shape (m, 3)
        Net force of the hand on the ball during the step, N (world frame).
    normal_force : ndarray of shape (m,)
        Sum of the contact points' normal-force magnitudes, N (a squeeze shows here, not in ``force``).
    links : ndarray of int, shape (m,)
        Bit mask of the parts in contact: :data:`RIGHT_FINGER`, :data:`LEFT_FINGER`, :data:`PALM`.
    ball_velocity : ndarray of shape (m, 3)
        The ball's velocity after the step, m/s.
    other_force : ndarray of shape (m, 3)
        Net contact force of everything else (the table, the ramp) on the ball, N.
    stick_force : ndarray of shape (m, 3)
        Force of the physical stick on the ball during the step, N (zeros when free).
    dt : float
        Physics step, s.
    mass : float
        Ball mass, kg.
    """

    t: np.ndarray
    force: np.ndarray
    normal_force: np.ndarray
    links: np.ndarray
    ball_velocity: np.ndarray
    other_force: np.ndarray
    stick_force: np.ndarray
    dt: float
    mass: float

    @property
    def in_contact(self) -> np.ndarray:
        """Whether any part of the hand touched the ball in each step (m,), bool."""
        return self.links != 0

    def intervals(self) -> list[tuple[float, float]]:
        """Contact intervals ``(start, end)`` in s: runs of consecutive steps in contact."""
        c = self.in_contact.astype(np.int8)
        if not c.size:
            return []
        edges = np.diff(np.r_[0, c, 0])
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
        return [(float(self.t[a]) - self.dt, float(self.t[b])) for a, b in zip(starts, ends, strict=True)]

    def _window(self, start: float, end: float) -> np.ndarray:
        # A step belongs to [start, end] when it ends inside it.
        return (self.t > start + 1e-12) & (self.t <= end + 1e-12)

    def impulse(self, start: float = -np.inf, end: float = np.inf) -> np.ndarray:
        """Impulse of the hand on the ball over ``[start, end]`` (3,), N·s."""
        w = self._window(start, end)
        return self.force[w].sum(axis=0) * self.dt

    def impulse_by_fingers(self, start: float = -np.inf, end: float = np.inf) -> tuple[np.ndarray, np.ndarray, float]:
        """:meth:`impulse` over ``[start, end]`` split by the fingers on the ball.

        Returns
        -------
        before_both, both : ndarray of shape (3,)
            The impulse (N·s) of the steps in which fewer than both fingers touch the ball (one finger,
            or the palm) and of those in which both do; they add up to :meth:`impulse`.
        one_finger_time : float
            How long the first kind of steps lasted, s.
        """
        w = self._window(start, end)
        both = w & ((self.links & (RIGHT_FINGER | LEFT_FINGER)) == (RIGHT_FINGER | LEFT_FINGER))
        before = w & ~both
        return self.force[before].sum(axis=0) * self.dt, self.force[both].sum(axis=0) * self.dt, \
            float(before.sum() * self.dt)

    def peak_force(self, start: float = -np.inf, end: float = np.inf) -> float:
        """Largest net contact force over ``[start, end]``, N (0 without contact)."""
        w = self._window(start, end)
        return float(np.linalg.norm(self.force[w], axis=1).max()) if w.any() else 0.0

    def peak_normal_force(self, start: float = -np.inf, end: float = np.inf) -> float:
        """Largest summed normal force over ``[start, end]``, N (includes the squeeze of a grasp)."""
        w = self._window(start, end)
        return float(self.normal_force[w].max()) if w.any() else 0.0

    def momentum_balance(self, start: float, end: float, gravity=(0.0, 0.0, -9.81)) -> np.ndarray:
        """Impulse of every recorded force plus gravity over ``[start, end]`` (3,), N·s.

        The hand, the table and ramp, the stick and gravity: without air drag this equals
        :meth:`momentum_change` over the same window, which checks the logged contact forces.
        """
        w = self._window(start, end)
        total = (self.force[w] + self.other_force[w] + self.stick_force[w]).sum(axis=0) * self.dt
        return total + self.mass * np.asarray(gravity, dtype=float) * self.dt * int(w.sum())

    def momentum_change(self, start: float, end: float) -> np.ndarray:
        """The ball's change of momentum between the steps ending at ``start`` and ``end`` (3,), kg·m/s.

        Raises
        ------
        ValueError
            If the log does not cover both times.
        """
        idx = np.searchsorted(self.t, [start - 1e-12, end - 1e-12])
        if idx[0] >= self.t.size or idx[1] >= self.t.size:
            raise InvalidValueError(f"the log ({self.t[0] if self.t.size else None}-"
                                    f"{self.t[-1] if self.t.size else None} s) does not cover [{start}, {end}]")
        return self.mass * (self.ball_velocity[idx[1]] - self.ball_velocity[idx[0]])


class Hand:
    """The gripper of a :class:`~seds_opt.sim.robot.KatanaArm` that touches, closes on and holds the ball.

    Parameters
    ----------
    arm : KatanaArm
        Built with ``ArmConfig(gripper_opening=config.open_angle, gripper_force=config.force)`` so
        that resetting the arm opens the hand.
    ball_id : int
        pybullet body of the ball.
    config : GripperConfig, optional
    ball_mass : float
        kg, for :class:`ContactLog`.
    ball_radius : float, optional
        m, for :meth:`tactile_centre` (default: the ball's collision sphere).

    Attributes
    ----------
    link_bits : dict of int to int
        pybullet link index -> :data:`RIGHT_FINGER`, :data:`LEFT_FINGER` or :data:`PALM`.
    closed_at : float or None
        Time of the last :meth:`close`, s.
    held_at : float or None
        End of the first physics step after that closure in which both fingers touched the ball, s:
        the grasp.
    """

    def __init__(self, arm, ball_id: int, config: GripperConfig | None = None, *, ball_mass: float,
                 ball_radius: float | None = None):
        config = GripperConfig() if config is None else config
        if not isinstance(config, GripperConfig):
            raise InvalidTypeError(f"config must be a GripperConfig, got {type(config).__name__}")
        self.arm, self.ball_id, self.config = arm, int(ball_id), config
        self.ball_mass = check_positive(ball_mass, "ball_mass")
        cid = arm.client_id
        if ball_radius is None:  # a sphere's collision shape: dimensions[0] is its radius
            ball_radius = p.getCollisionShapeData(self.ball_id, -1, physicsClientId=cid)[0][3][0]
        self.ball_radius = check_positive(ball_radius, "ball_radius")
        self._dt = p.getPhysicsEngineParameters(physicsClientId=cid)["fixedTimeStep"]
        parts = {}
        for j in range(p.getNumJoints(arm.body_id, physicsClientId=cid)):
            parts[p.getJointInfo(arm.body_id, j, physicsClientId=cid)[12].decode()] = j
        self.link_bits = {parts["katana_r_finger_link"]: RIGHT_FINGER, parts["katana_l_finger_link"]: LEFT_FINGER,
                          parts["katana_gripper_link"]: PALM}
        # pybullet's link index is its joint's: the finger joints by their contact bit.
        self._finger_joint = {RIGHT_FINGER: parts["katana_r_finger_link"], LEFT_FINGER: parts["katana_l_finger_link"]}
        for link in range(-1, p.getNumJoints(arm.body_id, physicsClientId=cid)):
            p.setCollisionFilterPair(arm.body_id, self.ball_id, link, -1, int(link in self.link_bits),
                                     physicsClientId=cid)
        for link in self.link_bits:
            p.changeDynamics(arm.body_id, link, lateralFriction=config.finger_friction,
                             restitution=config.finger_restitution, physicsClientId=cid)
        self.reset()

    def reset(self) -> None:
        """Clear the contact log and forget a closure (the arm's own reset opens the fingers)."""
        self.closed_at: float | None = None
        self.held_at: float | None = None
        self._held_since: float | None = None  # start of the current run of steps with both fingers on the ball
        self._phase = "open"
        self._rows: list[tuple] = []
        self.last_ball_velocity: tuple | None = None  # the ball's linear velocity read by the last record()
        self._last_bits = 0
        # (point on the finger, normal towards the ball) of a lone finger's last contact in the frame
        # being simulated, and in the last whole frame (what the catcher reads)
        self._touch = self._felt = None
        self._stopped = 0  # fingers a guarded closing holds where they touched the ball (bits)
        self._stopped_angle = 0.0
        self._cap = float(self.config.force)  # the finger servos' torque cap now (N·m)

    def _servo(self, angle: float, speed: float, fingers: int = RIGHT_FINGER | LEFT_FINGER,
               cap: float | None = None) -> None:
        cap = self._cap if cap is None else float(cap)
        for bit, j in self._finger_joint.items():
            if not bit & fingers:
                continue
            p.setJointMotorControl2(self.arm.body_id, int(j), p.POSITION_CONTROL, targetPosition=float(angle),
                                    force=cap, maxVelocity=float(speed), physicsClientId=self.arm.client_id)

    def _command(self, angle: float, speed: float) -> None:
        # Drive the fingers a guarded closing does not hold.
        self._servo(angle, speed, (RIGHT_FINGER | LEFT_FINGER) & ~self._stopped)

    def close(self, t: float) -> None:
        """Start closing the fingers at time ``t`` (s): fast to ``approach_angle``, then slowly (:meth:`update`)."""
        self._stopped = 0
        cap = self.config.contact_force  # a guarded closing lightens only the second finger (_guard)
        self._cap = float(self.config.force if cap is None or self.config.guarded else cap)
        self._command(self.config.approach_angle, self.config.speed)
        self._phase = "approach"
        self.closed_at = float(t)
        self.held_at = None

    def preclose(self) -> None:
        """Narrow an open hand to ``config.preclose_angle`` (the ball is between the fingers, not yet held)."""
        if self._phase == "open":
            self._command(self.config.preclose_angle, self.config.speed)
            self._phase = "preclosed"

    def open(self) -> None:
        """Open the fingers to ``config.open_angle``."""
        self._stopped = 0
        self._cap = float(self.config.force)
        self._command(self.config.open_angle, self.config.speed)
        self._phase = "open"
        self.closed_at = self.held_at = None

    def update(self) -> None:
        """Once per control period: switch a closing hand to its slow contact phase at ``approach_angle``."""
        self._felt, self._touch = self._touch, None
        # A finger stopped on the ball means the ball is within reach: the other goes on slowly.
        if self._phase == "approach" and (
                self._stopped or self.touching
                or float(self.finger_angles().max()) <= self.config.approach_angle + 2e-3):
            self._command(self.config.close_angle, self.config.contact_speed)
            self._phase = "contact"

    def _guard(self, bits: int) -> None:
        # Guarded closing, after every physics step: a finger that touches the ball alone stops and
        # stays stopped (a bouncing contact must not restart it); both squeeze once both touch, or
        # once the other finger touches the ball alone (it left the stopped one: pinch it now).
        fingers = bits & (RIGHT_FINGER | LEFT_FINGER)
        # Or the other finger closed past where the ball the stopped one touched would be (the mirror
        # angle, faces a ball's diameter apart) without meeting it: the ball moved off towards the
        # stopped finger, which must close too.
        if fingers == RIGHT_FINGER | LEFT_FINGER or (fingers and self._stopped and fingers != self._stopped) or (
                self._stopped and not fingers and self._phase == "contact" and self._past_centre()):
            self._stopped = 0
            self._command(self.config.close_angle, self.config.contact_speed)
            self._phase = "squeeze"
        elif fingers and not self._stopped:
            self._stopped = fingers
            self._stopped_angle = p.getJointState(self.arm.body_id, self._finger_joint[fingers],
                                                  physicsClientId=self.arm.client_id)[0]
            # The stopped finger holds the ball where it is with the full cap (a weak one would let
            # the stick push it open); the other arrives with the light touch.
            self._servo(self._stopped_angle, self.config.speed, fingers, cap=self.config.force)
            if self.config.contact_force is not None:
                self._cap = float(self.config.contact_force)
                self._command(*self._goal())

    def missed(self) -> bool:
        """Whether the last closing met nothing: both fingers closed (within 0.02 rad of ``close_angle``)
        with no grasp and nothing touching the ball now; the ball is not between them."""
        if self.closed_at is None or self.held_at is not None or self._last_bits or \
                self._phase not in ("contact", "squeeze"):
            return False
        return float(self.finger_angles().max()) <= self.config.close_angle + 0.02

    def _raise_cap(self, t: float) -> None:
        # After the grasp the squeeze rises from the light touch to the holding force.
        c = self.config
        rise = 1.0 if c.squeeze_time == 0.0 else min(1.0, (float(t) - self.held_at) / c.squeeze_time)
        self._cap = float(c.contact_force + (c.force - c.contact_force) * rise)
        self._command(*self._goal())

    def _goal(self) -> tuple[float, float]:
        # Where a closing finger is driven in this phase, and how fast (rad, rad/s).
        if self._phase == "approach":
            return self.config.approach_angle, self.config.speed
        return self.config.close_angle, self.config.contact_speed

    def _past_centre(self) -> bool:
        moving = self._finger_joint[(RIGHT_FINGER | LEFT_FINGER) & ~self._stopped]
        angle = p.getJointState(self.arm.body_id, moving, physicsClientId=self.arm.client_id)[0]
        return angle < -self._stopped_angle - _PAST_MARGIN

    def finger_angles(self) -> np.ndarray:
        """Right and left finger angles (2,), rad."""
        states = p.getJointStates(self.arm.body_id, self.arm.finger_indices.tolist(),
                                  physicsClientId=self.arm.client_id)
        return np.array([s[0] for s in states])

    def record(self, t: float, stick_force=None) -> None:
        """Log the hand-ball contact of the physics step that just ended at ``t`` (s).

        While a guarded closing (:attr:`GripperConfig.guarded`) waits for both fingers, this also
        stops a finger that touches the ball alone, so the reaction comes within one physics step.
        """
        guarding = self.config.guarded and self._phase in ("approach", "contact")
        if self._cap < self.config.force and self.held_at is not None and self._phase == "squeeze":
            self._raise_cap(t)
        cid = self.arm.client_id
        contacts = p.getContactPoints(bodyA=self.ball_id, physicsClientId=cid)
        velocity = p.getBaseVelocity(self.ball_id, physicsClientId=cid)[0]
        self.last_ball_velocity = velocity  # (the world hands it to the next step's stick force)
        stick = _ZERO if stick_force is None else stick_force
        if not contacts:  # most steps: nothing touches the ball (the log turns rows into arrays once)
            self._rows.append((t, _ZERO, 0.0, 0, velocity, _ZERO, stick))
            self._last_bits = 0
            self._held_since = None
            if guarding and self._stopped:
                self._guard(0)
            return
        # In scalars: every step with the ball on the table or in the hand lands here, and numpy's
        # per-call overhead on 3-vectors was most of this method's time.
        hx = hy = hz = ox = oy = oz = 0.0
        normal = 0.0
        bits = 0
        arm_id = self.arm.body_id
        touch, pressed = None, 0.0
        for c in contacts:
            # contactNormalOnB points from B to the ball (A). The friction directions are those of the
            # force on B: the ball feels minus them (the per-step momentum balance in the tests holds
            # to 1e-7 with this sign and fails by 20 % with the other).
            n, f1, d1, f2, d2 = c[9], c[10], c[11], c[12], c[13]
            fx = n * c[7][0] - f1 * d1[0] - f2 * d2[0]
            fy = n * c[7][1] - f1 * d1[1] - f2 * d2[1]
            fz = n * c[7][2] - f1 * d1[2] - f2 * d2[2]
            # A point within the collision margin but not pressed (normal force 0) is not a contact.
            bit = self.link_bits.get(c[4], 0) if c[2] == arm_id and n > 0.0 else 0
            if bit:
                bits |= bit
                normal += n
                hx, hy, hz = hx + fx, hy + fy, hz + fz
                if bit != PALM and n > pressed:
                    touch, pressed = (c[6], c[7]), n
            else:  # the table, the ramp
                ox, oy, oz = ox + fx, oy + fy, oz + fz
        self._rows.append((t, (hx, hy, hz), normal, bits, velocity, (ox, oy, oz), stick))
        self._last_bits = bits
        if self.holding:
            if self._held_since is None:
                self._held_since = float(t)
            if self.held_at is None and self.closed_at is not None:
                self.held_at = float(t)
        else:
            self._held_since = None
        if guarding:
            self._guard(bits)
            # Only the stopped finger's touch measures where the ball is: a closing finger moves it.
            if self._stopped and (bits & (RIGHT_FINGER | LEFT_FINGER)) == self._stopped:
                self._touch = touch

    def tactile_centre(self) -> np.ndarray | None:
        """The ball's centre as the stopped finger of a guarded closing feels it (3,), m, or None.

        The fingers' pads sense where they are touched (a tactile array): the contact point plus
        the ball's radius along the contact normal is the ball's centre. None unless that finger,
        alone, touched the ball in the last control period.
        """
        if self._felt is None:
            return None
        return np.asarray(self._felt[0]) + self.ball_radius * np.asarray(self._felt[1])

    def tactile_normal(self) -> np.ndarray | None:
        """The contact normal of :meth:`tactile_centre`'s touch (3,), unit, from the finger towards the
        ball (across the hand), or None when :meth:`tactile_centre` is."""
        return None if self._felt is None else np.asarray(self._felt[1], dtype=float)

    @property
    def touching(self) -> int:
        """Bit mask of the parts in contact with the ball in the last recorded step."""
        return self._last_bits

    def held_for(self, t: float) -> float:
        """How long both fingers have touched the ball without a break, up to the step ending at ``t`` (s)."""
        return 0.0 if self._held_since is None else float(t) - self._held_since + self._dt

    @property
    def holding(self) -> bool:
        """Whether both fingers touched the ball in the last recorded step."""
        return (self._last_bits & (RIGHT_FINGER | LEFT_FINGER)) == (RIGHT_FINGER | LEFT_FINGER)

    def log(self) -> ContactLog:
        """The contact log so far."""
        dt = p.getPhysicsEngineParameters(physicsClientId=self.arm.client_id)["fixedTimeStep"]
        if not self._rows:
            return ContactLog(np.zeros(0), np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=int), np.zeros((0, 3)),
                              np.zeros((0, 3)), np.zeros((0, 3)), dt, self.ball_mass)
        t, force, normal, bits, vel, other, stick = zip(*self._rows, strict=True)
        return ContactLog(np.array(t, dtype=float), np.array(force, dtype=float), np.array(normal, dtype=float),
                          np.array(bits, dtype=int), np.array(vel, dtype=float), np.array(other, dtype=float),
                          np.array(stick, dtype=float), dt, self.ball_mass)
