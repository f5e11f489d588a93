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
  acceleration minus the reference's acceleration, and the catcher's acceleration limit.

With exact feed-forward, the tracking error ``e = c_d - c`` obeys ``e'' + K_v e' + K_p e = 0``
(Hurwitz for ``K_p, K_v > 0``), so ``c - o = -x_r - e -> 0`` and ``c' - o' -> 0``: a cascade of a
certified GAS reference and an exponentially stable tracker. Measurement noise, latency and
unmodelled object acceleration enter as bounded disturbances of the tracker.

Baseline (position-only, in the manner of Kim et al. 2010): the catcher is driven to the object's
current position, ``c_d' = k (o_m - c)`` tracked by the same velocity loop, without regard to the
relative velocity at contact.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validation import as_1d_float, check_choice, check_positive
from ..model import DSModel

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
        if not np.isfinite(self.accel) or not np.isfinite(self.slope_deg):
            raise ValueError("accel and slope_deg must be finite")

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
    """Catcher and loop settings (SI units)."""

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
    baseline_gain: float = 3.0
    seed: int = 0

    def __post_init__(self):
        for name in ("dt", "t_max", "kp", "kv", "max_accel", "position_threshold", "velocity_threshold",
                     "contact_radius", "baseline_gain"):
            check_positive(getattr(self, name), name)
        for name in ("noise_position", "noise_velocity", "latency"):
            check_positive(getattr(self, name), name, allow_zero=True)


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

    def summary(self) -> dict:
        """JSON-ready summary."""
        return {
            "rendezvous": self.rendezvous,
            "catch_time": self.catch_time,
            "contact_time": self.contact_time,
            "contact_relative_speed": self.contact_relative_speed,
            "object_speed": self.object_speed,
            "final_position_error": self.final_position_error,
            "final_velocity_error": self.final_velocity_error,
        }


def simulate_catch(
    model: DSModel | None,
    object_start,
    object_velocity,
    *,
    catcher_start=None,
    law: ObjectLaw | None = None,
    config: CatcherConfig | None = None,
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

    Returns
    -------
    CatchResult
        ``catch_time`` is the first time both thresholds hold (``nan`` if never, then
        ``rendezvous`` is False); ``contact_relative_speed`` is ``|x_dot|`` when ``|x|`` first drops
        below the contact radius (the impulse per unit mass).
    """
    cfg = config or CatcherConfig()
    law = law or ObjectLaw()
    o = as_1d_float(object_start, "object_start").copy()
    d = o.size
    vo = as_1d_float(object_velocity, "object_velocity", length=d).copy()
    c = np.zeros(d) if catcher_start is None else as_1d_float(catcher_start, "catcher_start", length=d).copy()
    if model is not None:
        if not isinstance(model, DSModel):
            raise TypeError(f"model must be a DSModel or None, got {type(model).__name__}")
        if model.n_dims != 2 * d:
            raise ValueError(f"the model's state dimension {model.n_dims} is not 2 x the space dimension {d}")
    rng = np.random.default_rng(cfg.seed)
    vc = np.zeros(d)
    n_steps = int(np.ceil(cfg.t_max / cfg.dt))
    delay = int(round(cfg.latency / cfg.dt))
    history = []  # measured object states, for latency
    ao_est = np.zeros(d)
    prev_meas_v = None
    xi_r = None
    ts, cs, os_, refs = [], [], [], []
    contact_time, contact_speed, contact_object_speed = float("nan"), float("nan"), float("nan")
    catch_time = float("nan")
    t = 0.0
    for _ in range(n_steps + 1):
        # measurement (noisy, delayed)
        meas = (o + rng.normal(0, cfg.noise_position, d), vo + rng.normal(0, cfg.noise_velocity, d))
        history.append(meas)
        om, vm = history[max(0, len(history) - 1 - delay)]
        if prev_meas_v is not None:  # object acceleration estimate: filtered difference of velocities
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
        ts.append(t)
        cs.append(c.copy())
        os_.append(o.copy())
        if model is None:
            vd = cfg.baseline_gain * (om - c)
            u = cfg.kv * (vd - vc)
            refs.append(np.zeros(2 * d))
        else:
            if xi_r is None:
                xi_r = np.r_[om - c, vm - vc]
            f = model.predict(xi_r[None])[0]
            cd = om - xi_r[:d]
            vd = vm - f[:d]
            u = ao_est - f[d:] + cfg.kv * (vd - vc) + cfg.kp * (cd - c)
            refs.append(xi_r.copy())
            xi_r = xi_r + cfg.dt * f  # the reference integrates the learned system
        na = float(np.linalg.norm(u))
        if na > cfg.max_accel:
            u = u * (cfg.max_accel / na)
        # plant: catcher double integrator, object law
        c = c + vc * cfg.dt + 0.5 * u * cfg.dt**2
        vc = vc + u * cfg.dt
        o, vo, _ = law.step(o, vo, t, cfg.dt)
        t += cfg.dt
    x, xd = o - c, vo - vc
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
    )
