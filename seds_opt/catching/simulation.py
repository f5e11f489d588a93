"""Closed-loop catching in the plane (or in 3-D): object laws, the learned catcher, a baseline.

Loop design (why not feed the measured relative state straight into the model): the SEDS
condition ``(A + A^T)/2 < 0`` on the 2d x 2d gains forbids the kinematic identity
``d/dt x = x_dot`` inside the model, so the model's "velocity" output is not the state's velocity,
and closing the loop through a double integrator with only the acceleration output can be
unstable even for a certified model. Instead, as in the paper's Fig. 5, the learned system is
integrated as a **reference** and a low-level controller tracks it:

* reference relative state ``xi_r = [x_r, v_r]``, ``d/dt xi_r = f(xi_r)``, started at the first
  measured relative state. ``f`` is certified globally asymptotically stable, so ``xi_r -> 0``;
* desired catcher motion from the *measured* object: ``c_d = o_m - x_r``,
  ``c_d' = o_m' - f_x(xi_r)`` (``f_x`` the model's position-rate output);
* tracker ``c'' = a_ff + K_v (c_d' - c') + K_p (c_d - c)`` with ``a_ff`` the object's estimated
  acceleration minus ``d/dt f_x(xi_r)`` (the change of ``f_x`` over the reference step — not the
  model's acceleration output ``f_v``, which is not that derivative), and the catcher's
  acceleration limit.

With exact feed-forward, the tracking error ``e = c_d - c`` obeys ``e'' + K_v e' + K_p e = 0``
(Hurwitz for ``K_p, K_v > 0``), so ``c - o = -x_r - e -> 0`` and ``c' - o' -> 0``: a cascade of a
certified GAS reference and an exponentially stable tracker. Measurement noise, latency and
unmodelled object acceleration enter as bounded disturbances of the tracker.

Baseline (position-only, in the manner of Kim et al. 2010): an intercept planner. At the start it
picks the earliest catch time ``t_i`` at which a minimum-jerk move at the catcher's speed limit
reaches the object's predicted position ``o_0 + v_0 t_i``; every step it re-predicts the intercept
point from the *measured* object state and re-plans a minimum-jerk path from the catcher's current
state to it, arriving **at rest** at ``t_i`` (receding horizon), then holds it. It drives the
relative position to zero at the planned time without regard to the relative velocity, so the
object meets a standing catcher.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .._validation import as_1d_float, check_choice, check_finite, check_positive
from ..exceptions import InvalidTypeError, InvalidValueError
from ..model import DSModel
from ..rollout import rk4_step
from ..timing import object_arrival_time

__all__ = ["ObjectLaw", "CatcherConfig", "CatchResult", "simulate_catch", "LAWS"]

LAWS = ("constant", "rest", "turn", "accelerate", "brake", "uphill")
G = 9.81


@dataclass(frozen=True)
class ObjectLaw:
    """How the object moves.

    Parameters
    ----------
    kind : {"constant", "rest", "turn", "accelerate", "brake", "uphill"}
        ``constant`` velocity; ``rest``; ``turn``: velocity switches to ``turn_velocity`` at
        ``turn_time``; ``accelerate``: constant acceleration ``accel`` along the initial direction
        (rolling downhill); ``brake``: friction deceleration ``friction * g`` until it stops;
        ``uphill``: deceleration ``g sin(slope) + friction g`` along the motion (strong braking,
        it stops; it does not roll back).
    """

    kind: str = "constant"
    turn_time: float = 1.0
    turn_velocity: tuple = (0.0, 0.2)
    accel: float = 0.1
    friction: float = 0.01
    slope_deg: float = 5.0

    def __post_init__(self):
        check_choice(self.kind, "law", set(LAWS))
        check_positive(self.turn_time, "turn_time", allow_zero=True)
        check_positive(self.friction, "friction", allow_zero=True)
        check_finite(self.accel, "accel")
        check_finite(self.slope_deg, "slope_deg")

    def step(self, p, v, t, dt):
        """Advance the object by ``dt`` from position ``p`` and velocity ``v`` at time ``t``."""
        speed = float(np.linalg.norm(v))
        direction = v / speed if speed > 1e-12 else np.zeros_like(v)
        a = np.zeros_like(v)
        if self.kind == "rest":
            return p, np.zeros_like(v), a
        if self.kind == "turn" and t < self.turn_time <= t + dt:
            v = as_1d_float(self.turn_velocity, "turn_velocity", length=v.size).copy()
        elif self.kind == "accelerate":
            a = self.accel * direction
        elif self.kind in ("brake", "uphill"):
            dec = self.friction * G + (G * np.sin(np.radians(self.slope_deg)) if self.kind == "uphill" else 0.0)
            if speed <= dec * dt:
                return p + 0.5 * v * dt, np.zeros_like(v), np.zeros_like(v)
            a = -dec * direction
        return p + v * dt + 0.5 * a * dt**2, v + a * dt, a


@dataclass(frozen=True)
class CatcherConfig:
    """Catcher and loop settings (SI units).

    ``accel_window`` is the span (s) over which the object's acceleration is estimated, as the
    least-squares slope of its measured velocities; it feeds the latency compensation, the
    tracker's feed-forward and ``TimingConfig(predict_acceleration=True)``. ``None`` selects the
    earlier per-step exponential average of velocity differences, whose noise grows as the step
    shrinks: with it a braking object's catch point came out 0.43-0.46 s early under noise, with the
    0.2 s window within 30 ms (``seds-opt timing-report``, its braking table).
    """

    dt: float = 0.01
    t_max: float = 20.0
    kp: float = 25.0
    kv: float = 10.0
    max_accel: float = 20.0
    position_threshold: float = 0.01
    velocity_threshold: float = 0.02
    contact_radius: float = 0.02
    noise_position: float = 0.0
    noise_velocity: float = 0.0
    latency: float = 0.0
    baseline_speed: float = 1.0
    accel_window: float | None = 0.2
    seed: int = 0

    def __post_init__(self):
        for name in ("dt", "t_max", "kp", "kv", "max_accel", "position_threshold", "velocity_threshold",
                     "contact_radius", "baseline_speed"):
            check_positive(getattr(self, name), name)
        for name in ("noise_position", "noise_velocity", "latency"):
            check_positive(getattr(self, name), name, allow_zero=True)
        if self.accel_window is not None:
            check_positive(self.accel_window, "accel_window")


@dataclass(frozen=True)
class CatchResult:
    """One simulated catch."""

    rendezvous: bool
    catch_time: float
    contact_time: float
    contact_relative_speed: float
    object_speed: float  # at contact (at the end if there was no contact)
    final_position_error: float
    final_velocity_error: float
    t: np.ndarray = field(repr=False)
    catcher: np.ndarray = field(repr=False)
    object: np.ndarray = field(repr=False)
    reference: np.ndarray = field(repr=False)
    catch_position: np.ndarray | None = None  # object position at ``catch_time`` (None without a catch)
    lam: np.ndarray | None = field(default=None, repr=False)  # temporal scaling per sample (timing only)
    timing: dict | None = None  # timing-loop summary (``simulate_catch(timing=...)`` only)

    def summary(self) -> dict:
        """JSON-ready summary."""
        out = {
            "rendezvous": self.rendezvous,
            "catch_time": self.catch_time,
            "contact_time": self.contact_time,
            "contact_relative_speed": self.contact_relative_speed,
            "object_speed": self.object_speed,
            "final_position_error": self.final_position_error,
            "final_velocity_error": self.final_velocity_error,
            "catch_position": None if self.catch_position is None else self.catch_position.tolist(),
        }
        if self.timing is not None:
            out["lambda"] = self.timing["lambda"]
            out["timing"] = self.timing
        return out


def _intercept_time(o, v, c, speed_limit, t_min=0.3, t_max=10.0):
    """Earliest ``tau`` with ``|o + v tau - c| <= speed_limit tau / 1.875`` (min-jerk peak speed)."""
    taus = np.linspace(t_min, t_max, 971)
    dist = np.linalg.norm(o[None] + np.outer(taus, v) - c[None], axis=1)
    ok = np.flatnonzero(dist * 1.875 <= speed_limit * taus)
    return float(taus[ok[0]]) if ok.size else t_max


def _intercept_command(target, c, vc, ac, remaining, cfg):
    """Acceleration command of a receding-horizon minimum-jerk move to ``target``, arriving at rest.

    Returns the acceleration to apply over the next step and the planned acceleration (the plan's
    state, since the plant is a double integrator).
    """
    if remaining <= 5 * cfg.dt:  # too close to re-plan: hold the intercept point
        return cfg.kp * (target - c) - cfg.kv * vc, np.zeros_like(c)
    T = remaining
    # quintic through (c, vc, ac) -> (target, 0, 0) over T; its jerk at s = 0 advances the plan by dt
    dp = target - c - vc * T - 0.5 * ac * T**2
    dv = -vc - ac * T
    da = -ac
    c3 = (10 * dp - 4 * dv * T + 0.5 * da * T**2) / T**3
    c4 = (-15 * dp + 7 * dv * T - da * T**2) / T**4
    c5 = (6 * dp - 3 * dv * T + 0.5 * da * T**2) / T**5
    s = cfg.dt
    a_next = ac + 6 * c3 * s + 12 * c4 * s**2 + 20 * c5 * s**3
    return 0.5 * (ac + a_next), a_next


def simulate_catch(
    model: DSModel | None,
    object_start,
    object_velocity,
    *,
    catcher_start=None,
    law: ObjectLaw | None = None,
    config: CatcherConfig | None = None,
    timing=None,
) -> CatchResult:
    """Simulate one catch with the learned model (or the position-only baseline if ``model`` is None).

    Parameters
    ----------
    model : DSModel or None
        Relative-state model over ``[x, x_dot]`` (dimension ``2 d``); ``None`` runs the baseline.
    object_start, object_velocity : array-like of shape (d,)
    catcher_start : array-like of shape (d,), optional
        Default: the origin. The catcher starts at rest.
    law : ObjectLaw, optional
    config : CatcherConfig, optional
    timing : seds_opt.timing.TimingConfig, optional
        Catch-time or catch-point control (learned catcher only). The reference then follows the
        scaled system ``xi_r' = lambda f(xi_r)`` (RK4 at ``dt``, so that it matches the duration
        prediction), ``lambda`` is updated every ``timing.period`` by eq. (11), and the tracker uses
        the scaled model consistently: desired velocity ``c_d' = o_m' - lambda f_x(xi_r)`` and
        feed-forward the change of ``lambda f_x(xi_r)`` over the step (the exact derivative of the
        desired velocity, not ``f_v``: the model's two halves are not kinematically consistent, and
        the mismatch would delay the physical catch against the predicted one). ``None`` (default)
        leaves the loop exactly as described above.

    Returns
    -------
    CatchResult
        ``catch_time`` is the first sample time at which both thresholds hold on the *physical*
        relative state (``nan`` if never, then ``rendezvous`` is False), so it is quantised to
        ``dt``; ``contact_relative_speed`` is ``|x_dot|`` when ``|x|`` first drops below the contact
        radius (the impulse per unit mass); ``catch_position`` is the object's position then.
    """
    cfg = config or CatcherConfig()
    law = law or ObjectLaw()
    o = as_1d_float(object_start, "object_start").copy()
    d = o.size
    vo = as_1d_float(object_velocity, "object_velocity", length=d).copy()
    c = np.zeros(d) if catcher_start is None else as_1d_float(catcher_start, "catcher_start", length=d).copy()
    if model is not None:
        if not isinstance(model, DSModel):
            raise InvalidTypeError(f"model must be a DSModel or None, got {type(model).__name__}")
        if model.n_dims != 2 * d:
            raise InvalidValueError(f"the model's state dimension {model.n_dims} is not 2 x the space dimension {d}")
    controller = None
    if timing is not None:
        if model is None:
            raise InvalidValueError("timing needs the learned catcher (model is None: the baseline has no lambda)")
        controller, rhs, per_period = _timing_setup(model, timing, cfg, d)
        lam, target = 1.0, None
        lams = []
    rng = np.random.default_rng(cfg.seed)
    vc = np.zeros(d)
    n_steps = int(np.ceil(cfg.t_max / cfg.dt))
    delay = int(round(cfg.latency / cfg.dt))
    history = []  # measured object states, for latency
    ao_est = np.zeros(d)
    prev_meas_v = None
    # the object's acceleration: least-squares slope of the measured velocities over the last
    # accel_window seconds (independent of the step; None: the old per-step EMA of differences)
    n_window = None if cfg.accel_window is None else max(2, int(round(cfg.accel_window / cfg.dt)) + 1)
    recent_v = None if n_window is None else deque(maxlen=n_window)
    xi_r = None
    intercept_time, ac = None, np.zeros(d)  # baseline: planned catch time, last acceleration
    ts, cs, os_, refs = [], [], [], []
    contact_time, contact_speed, contact_object_speed = float("nan"), float("nan"), float("nan")
    catch_time = float("nan")
    catch_position = None
    t = 0.0
    for step in range(n_steps + 1):
        # measurement (noisy, delayed)
        meas = (o + rng.normal(0, cfg.noise_position, d), vo + rng.normal(0, cfg.noise_velocity, d))
        history.append(meas)
        om, vm = history[max(0, len(history) - 1 - delay)]
        if n_window is not None:
            recent_v.append(vm)
            if len(recent_v) >= 2:
                V = np.asarray(recent_v)
                k = np.arange(V.shape[0]) - 0.5 * (V.shape[0] - 1)
                ao_est = (k @ (V - V.mean(axis=0))) / (cfg.dt * float(k @ k))
        elif prev_meas_v is not None:  # object acceleration estimate: filtered difference of velocities
            ao_est = 0.9 * ao_est + 0.1 * (vm - prev_meas_v) / cfg.dt
        prev_meas_v = vm
        # the latency is known: bring the delayed measurement to the present with the measured
        # velocity and acceleration (a 20 ms delay at 0.6 m/s is otherwise a 12 mm position lag)
        tau = delay * cfg.dt
        om, vm = om + vm * tau + 0.5 * ao_est * tau**2, vm + ao_est * tau
        # physical relative state and events
        x, xd = o - c, vo - vc
        if np.isnan(contact_time) and np.linalg.norm(x) < cfg.contact_radius:
            contact_time, contact_speed = t, float(np.linalg.norm(xd))
            contact_object_speed = float(np.linalg.norm(vo))
        if np.isnan(catch_time) and np.linalg.norm(x) < cfg.position_threshold and \
                np.linalg.norm(xd) < cfg.velocity_threshold:
            catch_time = t
            catch_position = o.copy()
        ts.append(t)
        cs.append(c.copy())
        os_.append(o.copy())
        if model is None:
            if intercept_time is None:
                intercept_time = _intercept_time(om, vm, c, cfg.baseline_speed)
            u, ac = _intercept_command(om + vm * max(intercept_time - t, 0.0), c, vc, ac, intercept_time - t, cfg)
            refs.append(np.zeros(2 * d))
        elif controller is not None:
            if xi_r is None:
                xi_r = np.r_[om - c, vm - vc]
                f_r = rhs(xi_r)
            if step % per_period == 0 and not controller.frozen:
                if timing.target_time is not None:
                    target = timing.target_time
                else:  # catch point: when the object's predicted path reaches it, from the measurement
                    arrival = t + object_arrival_time(om, vm, timing.target_position,
                                                      ao_est if timing.predict_acceleration else None)[0]
                    target = arrival if target is None else target + timing.target_smoothing * (arrival - target)
                lam = controller.update(t, xi_r, target)
            xi_next = rk4_step(rhs, xi_r, cfg.dt * lam)  # x' = lam f(x)
            f_next = rhs(xi_next)
            cd = om - xi_r[:d]
            vd = vm - lam * f_r[:d]
            a_ref = lam * (f_next[:d] - f_r[:d]) / cfg.dt
            u = ao_est - a_ref + cfg.kv * (vd - vc) + cfg.kp * (cd - c)
            refs.append(xi_r.copy())
            lams.append(lam)
            xi_r, f_r = xi_next, f_next
        else:
            if xi_r is None:
                xi_r = np.r_[om - c, vm - vc]
                f_r = model.predict(xi_r[None])[0]
            xi_next = xi_r + cfg.dt * f_r  # the reference integrates the learned system
            f_next = model.predict(xi_next[None])[0]
            cd = om - xi_r[:d]
            vd = vm - f_r[:d]
            # feed-forward: the change of the desired velocity's model part over the step, i.e. the
            # exact derivative of f_x along the reference; the model's f_v is not that derivative
            a_ref = (f_next[:d] - f_r[:d]) / cfg.dt
            u = ao_est - a_ref + cfg.kv * (vd - vc) + cfg.kp * (cd - c)
            refs.append(xi_r.copy())
            xi_r, f_r = xi_next, f_next
        na = float(np.linalg.norm(u))
        if na > cfg.max_accel:
            u = u * (cfg.max_accel / na)
        # plant: catcher double integrator, object law
        c = c + vc * cfg.dt + 0.5 * u * cfg.dt**2
        vc = vc + u * cfg.dt
        o, vo, _ = law.step(o, vo, t, cfg.dt)
        t += cfg.dt
    x, xd = o - c, vo - vc
    timing_summary = None
    if controller is not None:
        hist = controller.history
        timing_summary = {
            "lambda": float(lam),
            "target_time": float(hist["target"][-1]) if hist["target"] else None,
            "catch_time_error": float(catch_time - hist["target"][-1]) if hist["target"] else None,
            "predicted_catch_time": (None if controller.last_prediction is None
                                     else float(controller.last_prediction[0])),
            "feasible": controller.reached_target(),
            "saturated": controller.saturated(),
            "kp": float(controller.kp),
            "kd": float(controller.kd),
            "plant_gain0": controller.plant_gain0,
            "period": timing.period,
            "dt": cfg.dt,
            "predictor": controller.predictor.method,
            "target_position": None if timing.target_position is None else list(timing.target_position),
            "catch_position_error": (float(np.linalg.norm(catch_position - np.asarray(timing.target_position)))
                                     if timing.target_position is not None and catch_position is not None
                                     else None),
        }
    return CatchResult(
        rendezvous=not np.isnan(catch_time),
        catch_time=catch_time,
        contact_time=contact_time,
        contact_relative_speed=contact_speed,
        object_speed=contact_object_speed if not np.isnan(contact_object_speed) else float(np.linalg.norm(vo)),
        final_position_error=float(np.linalg.norm(x)),
        final_velocity_error=float(np.linalg.norm(xd)),
        t=np.array(ts),
        catcher=np.array(cs),
        object=np.array(os_),
        reference=np.array(refs),
        catch_position=catch_position,
        lam=None if controller is None else np.array(lams),
        timing=timing_summary,
    )


def _timing_setup(model, timing, cfg, d):
    """Predictor, controller and controller period (in steps) of the timing loop; checks the arguments."""
    from ..timing import DurationPredictor, TimingConfig, TimingController

    if not isinstance(timing, TimingConfig):
        raise InvalidTypeError(f"timing must be a seds_opt.timing.TimingConfig or None, got {type(timing).__name__}")
    if timing.target_position is not None and len(timing.target_position) != d:
        raise InvalidValueError(f"timing.target_position has {len(timing.target_position)} components, the "
                                f"space has {d}")
    per_period = int(round(timing.period / cfg.dt))
    if per_period < 1 or abs(per_period * cfg.dt - timing.period) > 1e-9 * max(1.0, timing.period):
        raise InvalidValueError(f"timing.period ({timing.period}) must be a whole multiple of config.dt ({cfg.dt})")
    predictor = DurationPredictor(model, position_threshold=cfg.position_threshold,
                                  velocity_threshold=cfg.velocity_threshold, step=timing.step,
                                  horizon=timing.horizon, method=timing.method)
    return TimingController(predictor, timing), predictor.rhs, per_period
