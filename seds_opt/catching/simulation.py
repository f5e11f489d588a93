"""Closed-loop catching in the plane (or in 3-D): object laws, the learned catcher, a baseline.

Loop design (why not feed the measured relative state straight into the model): the SEDS
condition ``(A + A^T)/2 < 0`` on the 2d x 2d gains forbids the kinematic identity
``d/dt x = x_dot`` inside the model, so the model's "velocity" output is not the state's velocity,
and closing the loop through a double integrator with only the acceleration output can be
unstable even for a certified model. Instead, as in the paper's Fig. 5, the learned system is
integrated as a **reference** and a low-level controller tracks it:

* reference relative state ``xi_r = [x_r, v_r]``, ``d/dt xi_r = f(xi_r)`` (RK4 at the control
  step, the integrator of the duration predictor), started at the first measured relative state.
  ``f`` is certified globally asymptotically stable, so ``xi_r -> 0``;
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

Both laws live in :mod:`seds_opt.catching.control` (with the observer and the tracker), shared with
the Katana experiments; this module is the point world: object laws and the plant loop.

Baseline (position-only, in the manner of Kim et al. 2010): an intercept planner. At the start it
picks the earliest catch time ``t_i`` at which a minimum-jerk move at the catcher's speed limit
reaches the object's predicted position ``o_0 + v_0 t_i``; every step it re-predicts the intercept
point from the *measured* object state and re-plans a minimum-jerk path from the plan's current
state to it, arriving **at rest** at ``t_i`` (receding horizon); from just before ``t_i`` on its
setpoint is the object's measured position at rest, which a late object drags along. It drives the
relative position to zero at the planned time without regard to the relative velocity, so an object
on time meets a standing catcher.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .._validation import as_1d_float, check_choice, check_finite, check_positive
from ..exceptions import InvalidTypeError, InvalidValueError
from ..model import DSModel
from .control import (
    ConsistentCatcher,
    Controller,
    InterceptBaseline,
    LearnedCatcher,
    ObjectObserver,
    Observation,
    TimingOutcome,
    _TimedCatcher,
    point_tracking_acceleration,
)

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


#: ``CatcherConfig.estimator`` choices (``"auto"``: :meth:`CatcherConfig.for_model`)
ESTIMATORS = ("auto", "window", "kalman")


@dataclass(frozen=True)
class CatcherConfig:
    """Catcher and loop settings (SI units).

    ``accel_window`` is the span (s) over which the object's acceleration is estimated, as the
    least-squares slope of its measured velocities; it feeds the latency compensation, the
    tracker's feed-forward and ``TimingConfig(predict_acceleration=True)``. ``None`` selects the
    earlier per-step exponential average of velocity differences, whose noise grows as the step
    shrinks: with it a braking object's catch point came out 0.43-0.46 s early under noise, with the
    0.2 s window within 30 ms (``seds-opt timing-report``, its braking table).

    ``estimator`` is the observer's (:class:`~seds_opt.catching.control.ObjectObserver`):
    ``"window"`` (the delayed sample and the window's acceleration) or ``"kalman"`` (a
    constant-acceleration Kalman filter of the position and velocity samples, white jerk of spectral
    density ``process_noise`` m^2/s^5, restarting on a manoeuvre; ``accel_window`` is then unused).
    ``"auto"`` (default, :meth:`for_model`): the Kalman filter for a second-order model, the window
    for a first-order one (and the baseline). A second-order model drives the catcher from the
    observed relative state itself, so the raw delayed velocity sample enters its acceleration:
    with the window the K 12 model's noisy Fig. 4 catches landed up to 451 ms from the target,
    with the filter within 96 ms (5 seeds, 2.5 / 3.0 / 3.5 s); the first-order reference does not
    see the sample's noise, and its results stay those of the window.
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
    estimator: str = "auto"
    process_noise: float = 1e-3

    def __post_init__(self):
        for name in ("dt", "t_max", "kp", "kv", "max_accel", "position_threshold", "velocity_threshold",
                     "contact_radius", "baseline_speed"):
            check_positive(getattr(self, name), name)
        for name in ("noise_position", "noise_velocity", "latency"):
            check_positive(getattr(self, name), name, allow_zero=True)
        if self.accel_window is not None:
            check_positive(self.accel_window, "accel_window")
        check_choice(self.estimator, "estimator", set(ESTIMATORS))
        check_positive(self.process_noise, "process_noise")

    def for_model(self, model) -> CatcherConfig:
        """This configuration with ``estimator="auto"`` resolved for ``model`` (see the class docstring).

        ``model``: a :class:`~seds_opt.model.DSModel`, a catcher built on one, or ``None`` (the
        baseline): ``"kalman"`` for a second-order model, else ``"window"``. An explicit estimator
        is returned unchanged.
        """
        if self.estimator != "auto":
            return self
        model = getattr(model, "model", model)  # a catcher built on a model
        second_order = isinstance(model, DSModel) and model.structure == "second_order"
        return replace(self, estimator="kalman" if second_order else "window")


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
    timing: TimingOutcome | None = None  # the timing loop's outcome (``simulate_catch(timing=...)`` only)

    def to_dict(self) -> dict:
        """JSON-ready summary (without the trajectories)."""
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
            out["lambda"] = self.timing.lam
            out["timing"] = self.timing.to_dict()
        return out


def simulate_catch(
    model: DSModel | Controller | None,
    object_start,
    object_velocity,
    *,
    catcher_start=None,
    law: ObjectLaw | None = None,
    config: CatcherConfig | None = None,
    timing=None,
) -> CatchResult:
    """Simulate one catch with the learned model, the position-only baseline (``model`` None) or any controller.

    The loop: an :class:`~seds_opt.catching.control.ObjectObserver` (noise, latency, acceleration
    estimate) gives the observation, the controller (:class:`~seds_opt.catching.control.LearnedCatcher`
    or :class:`~seds_opt.catching.control.InterceptBaseline`) the setpoint, and the catcher, a double
    integrator, tracks it with :func:`~seds_opt.catching.control.point_tracking_acceleration`.

    Parameters
    ----------
    model : DSModel or Controller or None
        Relative-state model over ``[x, x_dot]`` (dimension ``2 d``), run by a
        :class:`~seds_opt.catching.control.LearnedCatcher` (first order) or a
        :class:`~seds_opt.catching.control.ConsistentCatcher` (second order); ``None`` runs the
        :class:`~seds_opt.catching.control.InterceptBaseline`; a
        :class:`~seds_opt.catching.control.Controller` is run as it is (reset first).
    object_start, object_velocity : array-like of shape (d,)
    catcher_start : array-like of shape (d,), optional
        Default: the origin. The catcher starts at rest.
    law : ObjectLaw, optional
    config : CatcherConfig, optional
    timing : seds_opt.timing.TimingConfig, optional
        Catch-time or catch-point control (learned catcher only). The reference then follows the
        scaled system ``xi_r' = lambda f(xi_r)``, ``lambda`` is updated every ``timing.period`` by
        eq. (11), and the tracker uses the scaled model consistently (see
        :class:`~seds_opt.catching.control.LearnedCatcher`).

    Returns
    -------
    CatchResult
        ``catch_time`` is the first sample time at which both thresholds hold on the *physical*
        relative state (``nan`` if never, then ``rendezvous`` is False), so it is quantised to
        ``dt``; ``contact_relative_speed`` is ``|x_dot|`` when ``|x|`` first drops below the contact
        radius (the impulse per unit mass); ``catch_position`` is the object's position then.
    """
    cfg = (config or CatcherConfig()).for_model(model)
    law = law or ObjectLaw()
    o = as_1d_float(object_start, "object_start").copy()
    d = o.size
    vo = as_1d_float(object_velocity, "object_velocity", length=d).copy()
    c = np.zeros(d) if catcher_start is None else as_1d_float(catcher_start, "catcher_start", length=d).copy()
    controller = _controller(model, timing, cfg, d)
    observer = ObjectObserver(cfg.dt, latency=cfg.latency, noise_position=cfg.noise_position,
                              noise_velocity=cfg.noise_velocity, accel_window=cfg.accel_window,
                              estimator=cfg.estimator, process_noise=cfg.process_noise,
                              rng=np.random.default_rng(cfg.seed))
    vc = np.zeros(d)
    n_steps = int(np.ceil(cfg.t_max / cfg.dt))
    ts, cs, os_, refs = [], [], [], []
    contact_time, contact_speed, contact_object_speed = float("nan"), float("nan"), float("nan")
    catch_time = float("nan")
    catch_position = None
    no_reference = np.zeros(2 * d)
    t = 0.0
    for _ in range(n_steps + 1):
        om, vm, am = observer.update(o, vo)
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
        setpoint = controller.command(Observation(t, om, vm, am, c, vc))
        refs.append(no_reference if setpoint.reference is None else setpoint.reference)
        u = point_tracking_acceleration(setpoint, c, vc, kp=cfg.kp, kv=cfg.kv, max_accel=cfg.max_accel)
        # plant: catcher double integrator, object law
        c = c + vc * cfg.dt + 0.5 * u * cfg.dt**2
        vc = vc + u * cfg.dt
        o, vo, _ = law.step(o, vo, t, cfg.dt)
        t += cfg.dt
    x, xd = o - c, vo - vc
    timed = isinstance(controller, _TimedCatcher) and controller.timing_loop is not None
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
        lam=np.array(controller.lambdas) if timed else None,
        timing=controller.timing_outcome(catch_time, catch_position) if timed else None,
    )


def _controller(model, timing, cfg: CatcherConfig, d: int):
    """The learned catcher for ``model`` (with ``timing``), the baseline when ``model`` is None, or ``model`` itself."""
    if model is None or isinstance(model, Controller):
        if timing is not None:
            raise InvalidValueError("timing needs a DSModel (the learned catcher); the baseline or a given "
                                    "controller has no lambda")
        if model is None:
            return InterceptBaseline(cfg.dt, speed_limit=cfg.baseline_speed)
        model.reset()
        return model
    if not isinstance(model, DSModel):
        raise InvalidTypeError(f"model must be a DSModel, a seds_opt.catching.Controller or None, got "
                               f"{type(model).__name__}")
    if model.n_dims != 2 * d:
        raise InvalidValueError(f"the model's state dimension {model.n_dims} is not 2 x the space dimension {d}")
    # a kinematically consistent model closes the loop itself; any other is a reference to track
    catcher = ConsistentCatcher if model.structure == "second_order" else LearnedCatcher
    return catcher(model, cfg.dt, timing=timing, position_threshold=cfg.position_threshold,
                   velocity_threshold=cfg.velocity_threshold)
