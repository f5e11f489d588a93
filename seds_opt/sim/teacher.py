"""Scripted teacher: catching demonstrations with the simulated Katana, and the 3-D catching model.

The paper's demonstrations are kinesthetic: a person moves the arm to rendezvous with a ball rolling
down an inclined plane. Here a scripted teacher does it through the *real* arm controller
(:meth:`~seds_opt.sim.robot.KatanaArm.command`, with its joint speed, acceleration and position
limits), so every recorded TCP path is one the arm can execute. Like a person, the teacher sees
the ball: it knows the ball's true future path (the ball never collides with the arm, see
:mod:`seds_opt.sim.world`, so the path is simulated first with the arm standing still).

The demonstrated motion has the two phases of
:func:`seds_opt.catching.minimum_jerk_catch`, written for the ball top ``o(t)`` and the TCP ``c(t)``:

1. **approach**: a quintic (minimum-jerk) TCP path from rest at the start to the *pre-contact*
   state at time ``t_m``: ``c = o - x_pre``, ``c' = o' + beta x_pre``, ``c'' = o'' - beta^2 x_pre``
   with ``|x_pre| = approach_distance`` (5 cm) along the line from the start to the meeting point;
2. **closing**: ``c(t) = o(t) - x_pre exp(-beta (t - t_m))``, so the relative state follows
   ``x_dot = -beta x``: the relative speed at distance ``rho`` is ``beta rho`` (2 cm/s at the
   ball's 2 cm radius with ``beta = 1 /s``), against the ball's speed for an arrival at rest.

The velocity error is cancelled in the approach, 5 cm before contact, and the closing is slow
(``beta = 1 /s``, the 0.7 /s of the planar demonstrator in spirit): from 5 cm to the 5 mm end of a
demonstration it lasts ``ln 10 / beta = 2.3 s``. The arm has that time only if the ball is slow, so
the demonstrations release it low on the ramp (0.8-1.2 cm up the slope): it reaches the table at
0.12-0.16 m/s and rolls through the catching region at 0.05-0.11 m/s (rolling friction slows it).

Feasibility: the meeting time ``t_m`` is the earliest at which the planned TCP acceleration stays
below ``max_accel`` (0.3 m/s²) and the planned TCP speed below ``max_speed`` (0.15 m/s) over the
whole plan, and the meeting point is still at ``x >= min_meet_x`` (away from the robot base).
Both caps are what the Katana's joints deliver across the catching region *with margin*: with
0.5 m/s² and no speed cap the plan asked for 0.3 m/s, J2/J3 saturated at their speed limits, the
arm fell 1-2 cm behind the plan and overshot the ball, and the recorded closing phase met the ball at
6-11 cm/s instead of the planned 2 cm/s. With the caps the executed TCP stays within a millimetre
of the plan (:func:`record_demonstrations` raises if it does not). The TCP follows the plan with
the velocity command plus position feedback; what is recorded is the *executed* TCP path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import check_choice, check_positive
from ..catching.demonstrations import CatchDemonstration, relative_states
from ..exceptions import DemonstrationError, InvalidValueError
from .robot import ArmConfig
from .world import CatchWorld, ramp_release

__all__ = ["TeacherConfig", "DEMO_RELEASES", "record_demonstrations", "fit_catching_model", "demo_arm_config"]

#: Ramp release conditions of the shipped demonstrations: (distance up the slope m, lateral offset m,
#: initial speed down the slope m/s, initial speed across m/s). Low releases: the ball reaches the
#: table at 0.12-0.16 m/s, slow enough for a 2.3 s closing phase inside the arm's reach.
DEMO_RELEASES = tuple(
    (d, lat, s, -0.5 * lat)
    for d in (0.008, 0.012)
    for lat in (-0.06, 0.0, 0.06)
    for s in (0.0, 0.03)
)


def demo_arm_config(latency_steps: int = 0) -> ArmConfig:
    """Arm settings of the teacher and of the experiments.

    ``accel_scale = 2``: the joint accelerations the Katana's ROS driver logs (and a measured J3 of
    about 2.6 rad/s², see the project's pybullet note); ``position_gain = 6 /s`` for tighter tracking
    of the moving target.
    """
    return ArmConfig(accel_scale=2.0, position_gain=6.0, latency_steps=latency_steps)


@dataclass(frozen=True)
class TeacherConfig:
    """Parameters of the scripted teacher (see the module docstring).

    Parameters
    ----------
    approach_distance : float
        ``|x_pre|``, m.
    approach_rate : float
        ``beta`` of the closing phase, 1/s.
    end_distance : float
        A demonstration ends when ``|x|`` falls below this, m.
    max_accel : float
        Cap on the planned TCP acceleration, m/s².
    max_speed : float
        Cap on the planned TCP speed, m/s.
    min_meet_x : float
        The meeting point must lie at ``x >=`` this, m.
    duration : float
        Longest episode, s.
    max_tracking_error : float
        Largest accepted distance of the executed TCP from the plan, m.
    """

    approach_distance: float = 0.05
    approach_rate: float = 1.0
    end_distance: float = 0.005
    max_accel: float = 0.3
    max_speed: float = 0.15
    min_meet_x: float = 0.38
    duration: float = 5.0
    max_tracking_error: float = 0.002

    def __post_init__(self):
        for name in ("approach_distance", "approach_rate", "end_distance", "max_accel", "max_speed", "duration",
                     "max_tracking_error"):
            check_positive(getattr(self, name), name)
        if self.end_distance >= self.approach_distance:
            raise InvalidValueError(f"end_distance ({self.end_distance}) must be below approach_distance "
                             f"({self.approach_distance})")


def _quintic(p0, v0, a0, p1, v1, a1, T):
    """Quintic through (p0, v0, a0) at 0 and (p1, v1, a1) at T; returns ``s -> (p, v, a)``."""
    dp = p1 - p0 - v0 * T - 0.5 * a0 * T**2
    dv = v1 - v0 - a0 * T
    da = a1 - a0
    c3 = (10 * dp - 4 * dv * T + 0.5 * da * T**2) / T**3
    c4 = (-15 * dp + 7 * dv * T - da * T**2) / T**4
    c5 = (6 * dp - 3 * dv * T + 0.5 * da * T**2) / T**5

    def ev(s):
        return (p0 + v0 * s + 0.5 * a0 * s**2 + c3 * s**3 + c4 * s**4 + c5 * s**5,
                v0 + a0 * s + 3 * c3 * s**2 + 4 * c4 * s**3 + 5 * c5 * s**4,
                a0 + 6 * c3 * s + 12 * c4 * s**2 + 20 * c5 * s**3)

    return ev


def _plan(c0, O, V, A, T, cfg: TeacherConfig):
    """Planned TCP positions and velocities (n, 3) for the ball samples ``O, V, A`` (n, 3); or None."""
    n = O.shape[0]
    beta, r = cfg.approach_rate, cfg.approach_distance
    for km in range(int(0.5 / T), n):
        if O[km, 0] < cfg.min_meet_x:
            break
        u = O[km] - c0
        x_pre = r * u / np.linalg.norm(u)
        ev = _quintic(c0, np.zeros(3), np.zeros(3), O[km] - x_pre, V[km] + beta * x_pre,
                      A[km] - beta**2 * x_pre, km * T)
        s = np.arange(n) * T
        P, Vp, Ap = (np.empty((n, 3)) for _ in range(3))
        for k in range(n):
            if k <= km:
                P[k], Vp[k], Ap[k] = ev(s[k])
            else:
                e = x_pre * np.exp(-beta * (s[k] - km * T))
                P[k], Vp[k], Ap[k] = O[k] - e, V[k] + beta * e, A[k] - beta**2 * e
        # The closing phase inherits the ball's accelerations; check the TCP's over the whole plan.
        if (np.max(np.linalg.norm(Ap, axis=1)) <= cfg.max_accel and np.max(np.linalg.norm(Vp, axis=1)) <= cfg.max_speed
                and P[:, 2].min() > 0.03):
            return P, Vp
    return None


def record_demonstrations(releases=DEMO_RELEASES, *, config: TeacherConfig | None = None) -> list[CatchDemonstration]:
    """Record one teacher demonstration per ramp release.

    Parameters
    ----------
    releases : sequence of tuple of 4 float
        ``(distance, lateral, speed, lateral_speed)`` per demonstration (see :data:`DEMO_RELEASES`).
    config : TeacherConfig, optional

    Returns
    -------
    list of CatchDemonstration
        3-D; ``catcher`` the executed TCP position, ``object`` the ball's true topmost point, sampled
        at the 90 Hz control rate from the release until ``|object - catcher| < end_distance``.

    Raises
    ------
    ValueError
        If no feasible plan exists for a release (the ball is too fast for the arm).
    DemonstrationError
        If the executed TCP leaves the plan by more than ``config.max_tracking_error`` (the arm
        saturated: the recording would not be the demonstrated motion).
    """
    cfg = config or TeacherConfig()
    demos = []
    with CatchWorld(arm_config=demo_arm_config(), with_camera=False) as world:
        T = world.control_period
        n = int(round(cfg.duration / T))
        for i, rel in enumerate(releases):
            release = ramp_release(world.scene, *rel)
            world.reset(release=release)
            O, V = np.empty((n, 3)), np.empty((n, 3))
            for k in range(n):  # the ball's path, the arm standing still (they never collide)
                O[k], V[k] = world.ball_top()
                world.arm.hold()
                world.advance()
            A = np.gradient(V, T, axis=0)
            world.reset(release=release)
            c0 = world.arm.tcp_position()
            plan = _plan(c0, O, V, A, T, cfg)
            if plan is None:
                raise InvalidValueError(f"releases[{i}] = {rel}: no meeting within max_accel={cfg.max_accel} m/s² "
                                 f"before x = {cfg.min_meet_x} m (ball too fast for the arm)")
            P, Vp = plan
            C = np.empty((n, 3))
            end = n
            for k in range(n):
                C[k] = world.arm.tcp_position()
                dev = float(np.linalg.norm(C[k] - P[k]))
                if dev > cfg.max_tracking_error:
                    raise DemonstrationError(f"releases[{i}] = {rel}: the arm left the plan by {dev * 1e3:.1f} mm at "
                                       f"t = {k * T:.2f} s (limit {cfg.max_tracking_error * 1e3:.1f} mm); lower "
                                       "max_accel or max_speed")
                if np.linalg.norm(O[k] - C[k]) < cfg.end_distance:
                    end = k + 1
                    break
                world.arm.command(Vp[k], P[k])
                world.advance()
            demos.append(CatchDemonstration(np.arange(end) * T, C[:end], O[:end]))
    return demos


def fit_catching_model(demos, *, n_components: int = 4, subsample: int = 3, contact_weight: float = 0.0,
                       contact_scale: float = 0.05, max_iter: int = 3000, hessian: str = "exact", verbose: int = 0,
                       structure: str = "first_order", random_state: int = 0):
    """Fit SEDS on the 6-D relative state ``[x, x_dot]`` (``x = ball top - TCP``) of the demonstrations.

    Parameters
    ----------
    demos : sequence of CatchDemonstration
    n_components : int, optional
        K (4 as in the paper).
    subsample : int, optional
        Keep every ``subsample``-th sample (after differentiating at the full rate): 30 Hz is dense
        enough for motions lasting seconds and keeps the nonlinear program small.
    contact_weight, contact_scale : float, optional
        Sample weight ``1 + contact_weight exp(-|x| / contact_scale)``: extra weight on the samples
        near contact, where the closing phase sets the relative speed at contact (0: uniform).
    max_iter : int, optional
        IPOPT iteration cap per stage.
    hessian : {"exact", "exact-ad"}, optional
        SEDS Hessian (see :class:`seds_opt.seds.SEDS`).
    verbose : int, optional
    structure : {"first_order", "second_order"}, optional
        ``second_order``: the kinematically consistent model (``A_k = [[0, I], [K_k, D_k]]``, with
        the learned Lyapunov function it needs), which the Katana loop runs through its own
        acceleration (:class:`~seds_opt.catching.control.ConsistentCatcher`).
    random_state : int, optional
        Seed of the k-means start (:class:`seds_opt.seds.SEDS`).

    Returns
    -------
    seds_opt.seds.SEDS
        The fitted estimator (``model_``, ``certificate_``, ``result_``).
    """
    from ..seds import SEDS

    pairs = [relative_states(d, smoothing_window=7) for d in demos]
    X = np.vstack([a[::subsample] for a, _ in pairs])
    X_dot = np.vstack([b[::subsample] for _, b in pairs])
    check_positive(contact_weight, "contact_weight", allow_zero=True)
    check_positive(contact_scale, "contact_scale")
    weight = 1.0 + contact_weight * np.exp(-np.linalg.norm(X[:, :3], axis=1) / contact_scale)
    check_choice(structure, "structure", {"first_order", "second_order"})
    learned = {"lyapunov": "learned", "structure": "second_order"} if structure == "second_order" else {}
    est = SEDS(n_components, max_iter=max_iter, hessian=hessian, verbose=verbose, random_state=random_state, **learned)
    return est.fit(X, X_dot, sample_weight=weight, starts=np.array([a[0] for a, _ in pairs]))
