"""The catcher's loop, written once: what it observes, the controllers, and how a plant tracks them.

Every world (the 2-D/3-D point catcher of :func:`~seds_opt.catching.simulation.simulate_catch`, the
Katana arm of :func:`~seds_opt.sim.experiments.run_episode`) runs the same three pieces:

* an :class:`Observation`: the object's estimated position, velocity and acceleration and the
  catcher's state, all brought to the time at which the command acts (:func:`compensate_latency`);
  the point world gets it from :class:`ObjectObserver` (noisy, delayed samples of the true object),
  the arm from the camera's ball tracker;
* a :class:`Controller` (``reset``, ``command``): :class:`LearnedCatcher` or
  :class:`InterceptBaseline`, turning an observation into a :class:`Setpoint`, the desired catcher
  position, velocity and acceleration at that time;
* the world's plant tracking the setpoint: :func:`point_tracking_acceleration` for the point catcher
  (a double integrator with an acceleration limit), the arm's resolved-rate control for the Katana.

A new catching law is one class with ``reset`` and ``command``; both worlds run it unchanged.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, fields
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from .._validation import check_choice, check_positive
from ..exceptions import InvalidTypeError, InvalidValueError
from ..gmm import gmr_single_state
from ..model import DSModel
from ..rollout import rk4_step

__all__ = ["Observation", "Setpoint", "Controller", "ObjectObserver", "compensate_latency", "LearnedCatcher",
           "ConsistentCatcher", "InterceptBaseline", "TimingLoop", "TimingOutcome", "point_tracking_acceleration",
           "white_jerk_model", "steady_state_kalman"]

# peak speed and peak acceleration of a minimum-jerk move of length D over T: 1.875 D / T, 5.7735 D / T^2
MIN_JERK_PEAK_SPEED = 1.875
MIN_JERK_PEAK_ACCEL = 5.77


class Observation(NamedTuple):
    """What a controller knows at time ``t`` (the time at which its command acts).

    An immutable tuple (built every control step; a named tuple costs a fraction of a frozen
    dataclass there).

    Attributes
    ----------
    t : float
        Time, s.
    object_position, object_velocity, object_acceleration : ndarray of shape (d,)
        The object's estimated state, brought to ``t``.
    catcher_position, catcher_velocity : ndarray of shape (d,)
        The catcher's state at ``t``.
    """

    t: float
    object_position: np.ndarray
    object_velocity: np.ndarray
    object_acceleration: np.ndarray
    catcher_position: np.ndarray
    catcher_velocity: np.ndarray

    @property
    def relative_state(self) -> np.ndarray:
        """``[x, x_dot]`` with ``x = object - catcher``, shape (2 d,)."""
        return np.r_[self.object_position - self.catcher_position, self.object_velocity - self.catcher_velocity]


class Setpoint(NamedTuple):
    """The desired catcher motion at the observation's time.

    Attributes
    ----------
    position, velocity, acceleration : ndarray of shape (d,)
        Desired position (m), velocity (m/s) and feed-forward acceleration (m/s^2). A pure
        acceleration command is the catcher's own position and velocity with that acceleration.
    reference : ndarray of shape (2 d,) or None
        The controller's internal reference state (the learned catcher's ``xi_r``), for logging.
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    reference: np.ndarray | None = None


@runtime_checkable
class Controller(Protocol):
    """A catching law: ``reset`` before an episode, then ``command`` once per control step."""

    def reset(self) -> None:
        """Forget the previous episode."""

    def command(self, observation: Observation) -> Setpoint:
        """The setpoint for ``observation`` (called once per control step, in time order)."""


def compensate_latency(position, velocity, acceleration, tau: float):
    """Bring an object estimate ``tau`` seconds ahead at constant acceleration.

    A known latency of 20 ms at 0.6 m/s is otherwise a 12 mm position lag.

    Returns
    -------
    position, velocity : ndarray of shape (d,)
    """
    return position + velocity * tau + 0.5 * acceleration * tau**2, velocity + acceleration * tau


def point_tracking_acceleration(setpoint: Setpoint, position, velocity, *, kp: float, kv: float,
                                max_accel: float) -> np.ndarray:
    """Acceleration of a point catcher tracking ``setpoint``: ``a + K_v (v_d - v) + K_p (p_d - p)``, limited.

    The norm is capped at ``max_accel`` (the direction kept). With exact feed-forward the tracking
    error obeys ``e'' + K_v e' + K_p e = 0``.
    """
    u = setpoint.acceleration + kv * (setpoint.velocity - velocity) + kp * (setpoint.position - position)
    norm = float(np.linalg.norm(u))
    return u * (max_accel / norm) if norm > max_accel else u


#: floors of the Kalman estimator's measurement noise (m, m/s): a noise-free measurement is followed
#: to within them instead of making the innovation covariance singular
_KALMAN_NOISE_FLOOR = (1e-6, 1e-6)
#: prior std of the object's acceleration when the Kalman estimator starts or restarts, m/s^2
_KALMAN_INITIAL_ACCEL_STD = 2.0


def white_jerk_model(dt: float, process_noise: float):
    """Per-axis constant-acceleration model ``[p, v, a]`` driven by white jerk of spectral density ``q``.

    Parameters
    ----------
    dt : float
        Sample period, s.
    process_noise : float
        ``q``, m^2/s^5.

    Returns
    -------
    F : ndarray of shape (3, 3)
        Transition over ``dt``.
    Q : ndarray of shape (3, 3)
        Covariance of the jerk's effect over ``dt`` (the exact integral of ``e^(A s) B q B^T e^(A^T s)``).
    """
    dt = check_positive(dt, "dt")
    q = check_positive(process_noise, "process_noise")
    F = np.array([[1.0, dt, 0.5 * dt**2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Q = q * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6],
                      [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                      [dt**3 / 6, dt**2 / 2, dt]])
    return F, Q


def steady_state_kalman(dt: float, noise_position: float, noise_velocity: float, process_noise: float):
    """Gain and error covariance of :class:`ObjectObserver`'s Kalman estimator once it has settled.

    The discrete Riccati equation of :func:`white_jerk_model` measured in position and velocity
    (``control.dlqe``), per axis, with the estimator's noise floors.

    Returns
    -------
    gain : ndarray of shape (3, 2)
        ``K`` of the update ``x+ = x- + K (z - H x-)``.
    covariance : ndarray of shape (3, 3)
        Error covariance of the updated estimate ``[p, v, a]``.
    """
    import control

    F, Q = white_jerk_model(dt, process_noise)
    sp = max(check_positive(noise_position, "noise_position", allow_zero=True), _KALMAN_NOISE_FLOOR[0])
    sv = max(check_positive(noise_velocity, "noise_velocity", allow_zero=True), _KALMAN_NOISE_FLOOR[1])
    H, R = np.eye(2, 3), np.diag([sp**2, sv**2])
    _, P_prior, _ = control.dlqe(F, np.eye(3), H, Q, R)
    P_prior = np.asarray(P_prior)
    gain = P_prior @ H.T @ np.linalg.inv(H @ P_prior @ H.T + R)
    covariance = (np.eye(3) - gain @ H) @ P_prior
    return gain, 0.5 * (covariance + covariance.T)


class ObjectObserver:
    """The point world's object estimate: noisy samples, a latency, an estimator, latency compensation.

    Every call to :meth:`update` samples the true object with Gaussian noise, takes the sample from
    ``latency`` ago, estimates the object's state at that time and brings it to the present with
    :func:`compensate_latency` (the latency is known). Two estimators:

    * ``"window"``: the delayed sample itself, with the acceleration as the least-squares slope of
      the last ``accel_window`` seconds of measured velocities (or an exponential average);
    * ``"kalman"``: a constant-acceleration Kalman filter per axis (:func:`white_jerk_model`) fusing
      the measured position and velocity with their known noise. When an innovation is implausible
      for the model (its squared Mahalanobis distance over all axes above ``manoeuvre_chi2``: a
      sudden turn), the filter restarts at that sample, so a manoeuvre is followed within a step
      instead of the filter's smoothing time.

    The filter's smoothing is what the catcher gains: a kinematically consistent catcher feeds the
    estimate through the model's gains (stiff near the object), so the raw velocity noise reaches
    the relative acceleration unfiltered.

    Parameters
    ----------
    dt : float
        Sample period, s.
    latency : float
        Measurement delay, s (rounded to whole samples).
    noise_position, noise_velocity : float
        Standard deviations of the measurement noise, m and m/s (the Kalman filter's measurement
        model; floors of 1e-6 keep it regular without noise).
    accel_window : float or None
        ``"window"`` only: span (s) of the least-squares slope of the measured velocities that
        estimates the acceleration; ``None``: an exponential average (weight 0.1) of per-step differences.
    estimator : {"window", "kalman"}
    process_noise : float
        ``"kalman"`` only: spectral density of the white jerk, m^2/s^5 (how fast the filter lets
        the acceleration change). The default 1e-3 lets it drift by 3 cm/s^2 in a second (a rolling
        or sliding object's friction changes slowly; its events, a turn or a stop, restart the filter);
        on a validation draw of 100 scenarios (not the grid: other speeds, directions, turn time and
        noise seed) it gave the lowest median contact speed of the values tried (1e-3 to 1) for three
        catching models
        (lower values, tried on one, went on falling: the draw's laws are piecewise constant in
        acceleration, exactly the filter's model; 1e-3 stays at the physical assumption).
    manoeuvre_chi2 : float, optional
        ``"kalman"`` only: restart threshold on the innovation's squared Mahalanobis distance
        (``2 d`` degrees of freedom); default its 1 - 1e-7 quantile (38.2 in 2-D: a false restart
        once in some 28 hours at 100 Hz).
    rng : numpy.random.Generator
    """

    def __init__(self, dt: float, *, latency: float = 0.0, noise_position: float = 0.0, noise_velocity: float = 0.0,
                 accel_window: float | None = 0.2, estimator: str = "window", process_noise: float = 1e-3,
                 manoeuvre_chi2: float | None = None, rng: np.random.Generator | None = None):
        self.dt = check_positive(dt, "dt")
        self.delay = int(round(check_positive(latency, "latency", allow_zero=True) / dt))
        self.noise_position = check_positive(noise_position, "noise_position", allow_zero=True)
        self.noise_velocity = check_positive(noise_velocity, "noise_velocity", allow_zero=True)
        if accel_window is not None:
            check_positive(accel_window, "accel_window")
        self.n_window = None if accel_window is None else max(2, int(round(accel_window / dt)) + 1)
        self.estimator = check_choice(estimator, "estimator", {"window", "kalman"})
        self.process_noise = check_positive(process_noise, "process_noise")
        self.manoeuvre_chi2 = None if manoeuvre_chi2 is None else check_positive(manoeuvre_chi2, "manoeuvre_chi2")
        if self.estimator == "kalman":
            self._F, self._Q = white_jerk_model(self.dt, self.process_noise)
            self._R = np.diag([max(self.noise_position, _KALMAN_NOISE_FLOOR[0]) ** 2,
                               max(self.noise_velocity, _KALMAN_NOISE_FLOOR[1]) ** 2])
            self._P0 = np.diag([self._R[0, 0], self._R[1, 1], _KALMAN_INITIAL_ACCEL_STD**2])
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise InvalidTypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.rng = np.random.default_rng(0) if rng is None else rng
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self._history = deque(maxlen=self.delay + 1)  # the delayed sample is the oldest kept
        self._recent_v = None if self.n_window is None else deque(maxlen=self.n_window)
        self._prev_v = None
        self.acceleration = None
        self._state = None  # Kalman: (3, d), rows position, velocity, acceleration at the delayed time
        self._P = None  # (3, 3), the same for every axis
        self._n_samples = 0
        self.n_restarts = 0

    def update(self, position, velocity):
        """Sample the true object state; return the estimate ``(position, velocity, acceleration)`` now."""
        d = position.size
        if self.acceleration is None:
            self.acceleration = np.zeros(d)
        self._history.append((position + self.rng.normal(0, self.noise_position, d),
                              velocity + self.rng.normal(0, self.noise_velocity, d)))
        self._n_samples += 1
        om, vm = self._history[0]
        if self.estimator == "kalman":
            # until the latency's samples have arrived the delayed sample is still the first one: fused once
            if self._n_samples == 1 or self._n_samples > self.delay + 1:
                self._kalman_update(om, vm)
            om, vm, self.acceleration = self._state[0].copy(), self._state[1].copy(), self._state[2].copy()
        elif self.n_window is not None:
            self._recent_v.append(vm)
            if len(self._recent_v) >= 2:
                V = np.asarray(self._recent_v)
                k = np.arange(V.shape[0]) - 0.5 * (V.shape[0] - 1)
                self.acceleration = (k @ (V - V.mean(axis=0))) / (self.dt * float(k @ k))
        elif self._prev_v is not None:
            self.acceleration = 0.9 * self.acceleration + 0.1 * (vm - self._prev_v) / self.dt
        self._prev_v = vm
        om, vm = compensate_latency(om, vm, self.acceleration, self.delay * self.dt)
        return om, vm, self.acceleration

    def _kalman_update(self, pm, vm) -> None:
        """One predict-and-fuse step of the filter on the sample ``(pm, vm)`` (the first one starts it)."""
        if self._state is None:
            self._restart(pm, vm)
        else:
            F = self._F
            x = F @ self._state
            P = F @ self._P @ F.T + self._Q
            innovation = np.vstack([pm, vm]) - x[:2]  # (2, d)
            S = P[:2, :2] + self._R
            S_inv = np.linalg.inv(S)
            nis = float(np.einsum("id,ij,jd->", innovation, S_inv, innovation))
            if nis > self._manoeuvre_threshold(pm.size):
                self._restart(pm, vm)
                self.n_restarts += 1
            else:
                K = P[:, :2] @ S_inv  # (3, 2)
                self._state = x + K @ innovation
                IKH = np.eye(3)
                IKH[:, :2] -= K
                self._P = IKH @ P @ IKH.T + K @ self._R @ K.T  # Joseph form: stays symmetric positive

    @property
    def covariance(self) -> np.ndarray | None:
        """The Kalman estimator's error covariance of ``[p, v, a]`` per axis (3, 3), or None (no estimate yet)."""
        return None if self._P is None else self._P.copy()

    def _restart(self, pm, vm) -> None:
        self._state = np.vstack([pm, vm, np.zeros_like(pm)])
        self._P = self._P0.copy()

    def _manoeuvre_threshold(self, d: int) -> float:
        if self.manoeuvre_chi2 is None:
            from scipy.stats import chi2

            # a false alarm costs the filter's whole memory (at 1e-4 a step, the loop of
            # tests/test_second_order.py's noise-floor test had twice its predicted floor); a real turn at
            # the grid's slowest 0.15 m/s scores some 400
            self.manoeuvre_chi2 = float(chi2.ppf(1.0 - 1e-7, 2 * d))
        return self.manoeuvre_chi2


@dataclass(frozen=True)
class TimingOutcome:
    """What the timing loop of a :class:`LearnedCatcher` did in one episode.

    Attributes
    ----------
    lam : float
        Final temporal scaling.
    target_time : float or None
        Last desired catch time, s.
    catch_time_error : float or None
        Physical catch time minus ``target_time``, s (``nan`` without a catch).
    predicted_catch_time : float or None
        Last prediction ``T_hat`` with time left, s.
    feasible : bool
        The last prediction met the last target within half a period.
    saturated : bool
        ``lam`` ended at a bound.
    kp, kd, plant_gain0 : float
        Gains in use and the plant gain they were chosen for (``None`` with given gains).
    period, dt : float
        Timing period and control step, s.
    predictor : str
        Duration predictor's method.
    target_position : tuple or None
        Desired catch point (catch-point control), m.
    catch_position_error : float or None
        Distance of the object at the catch from ``target_position``, m.
    """

    lam: float
    target_time: float | None
    catch_time_error: float | None
    predicted_catch_time: float | None
    feasible: bool
    saturated: bool
    kp: float
    kd: float
    plant_gain0: float | None
    period: float
    dt: float
    predictor: str
    target_position: tuple | None
    catch_position_error: float | None

    def to_dict(self) -> dict:
        """JSON-ready dict (``lam`` under the key ``"lambda"``)."""
        out = {"lambda": self.lam}
        out.update({f.name: getattr(self, f.name) for f in fields(self) if f.name != "lam"})
        if self.target_position is not None:
            out["target_position"] = list(self.target_position)
        return out


class TimingLoop:
    """Eq. (11) inside a catcher: the duration predictor, the lambda controller and its period.

    Shared by :class:`LearnedCatcher` (it predicts from its reference state) and
    :class:`ConsistentCatcher` (from the observed relative state).

    Parameters
    ----------
    model : DSModel
    timing : seds_opt.timing.TimingConfig
    dt : float
        Control step, s; ``timing.period`` must be a whole multiple of it.
    position_threshold, velocity_threshold : float
        Rendezvous thresholds of the duration predictor.
    """

    def __init__(self, model: DSModel, timing, dt: float, *, position_threshold: float = 0.01,
                 velocity_threshold: float = 0.02):
        from ..timing import DurationPredictor, TimingConfig

        if not isinstance(timing, TimingConfig):
            raise InvalidTypeError(f"timing must be a seds_opt.timing.TimingConfig or None, got "
                                   f"{type(timing).__name__}")
        d = model.n_dims // 2
        if timing.target_position is not None and len(timing.target_position) != d:
            raise InvalidValueError(f"timing.target_position has {len(timing.target_position)} components, the "
                                    f"space has {d}")
        per_period = int(round(timing.period / dt))
        if per_period < 1 or abs(per_period * dt - timing.period) > 1e-9 * max(1.0, timing.period):
            raise InvalidValueError(f"timing.period ({timing.period}) must be a whole multiple of config.dt ({dt})")
        self.timing, self.dt, self.per_period = timing, dt, per_period
        self.predictor = DurationPredictor(model, position_threshold=position_threshold,
                                           velocity_threshold=velocity_threshold, step=timing.step,
                                           horizon=timing.horizon, method=timing.method)
        self.reset()

    def reset(self) -> None:
        """A fresh controller: ``lam = 1``, no target yet."""
        from ..timing import TimingController

        self.controller = TimingController(self.predictor, self.timing)
        self._step = 0
        self._target = None

    @property
    def lam(self) -> float:
        """The scaling in use (the controller's)."""
        return self.controller.lam

    @property
    def step_in_period(self) -> int:
        """The place of the next :meth:`update` in its timing period (0: it re-predicts)."""
        return self._step % self.per_period

    def _target_time(self, obs: Observation) -> float:
        from ..timing import object_arrival_time

        timing = self.timing
        if timing.target_time is not None:
            return timing.target_time
        # catch point: when the object's predicted path reaches it, from the measurement
        arrival = obs.t + object_arrival_time(obs.object_position, obs.object_velocity, timing.target_position,
                                              obs.object_acceleration if timing.predict_acceleration else None)[0]
        return arrival if self._target is None else self._target + timing.target_smoothing * (arrival - self._target)

    def update(self, obs: Observation, xi) -> float:
        """``lam`` for this step: re-predicted from state ``xi`` at every period start (until frozen)."""
        if self.step_in_period == 0 and not self.controller.frozen:
            self._target = self._target_time(obs)
            self.controller.update(obs.t, xi, self._target)
        self._step += 1
        return self.lam

    def outcome(self, catch_time: float, catch_position) -> TimingOutcome:
        """The loop's summary of the episode."""
        ctrl, timing = self.controller, self.timing
        hist = ctrl.history
        target = float(hist["target"][-1]) if hist["target"] else None
        position_error = None
        if timing.target_position is not None and catch_position is not None:
            position_error = float(np.linalg.norm(catch_position - np.asarray(timing.target_position)))
        return TimingOutcome(
            lam=float(self.lam), target_time=target,
            catch_time_error=None if target is None else float(catch_time - target),
            predicted_catch_time=None if ctrl.last_prediction is None else float(ctrl.last_prediction[0]),
            feasible=ctrl.reached_target(), saturated=ctrl.saturated(), kp=float(ctrl.kp), kd=float(ctrl.kd),
            plant_gain0=ctrl.plant_gain0, period=timing.period, dt=self.dt, predictor=ctrl.predictor.method,
            target_position=None if timing.target_position is None else tuple(timing.target_position),
            catch_position_error=position_error)


class _TimedCatcher:
    """What the learned catchers share: the model, the field, an optional :class:`TimingLoop`."""

    def __init__(self, model: DSModel, dt: float, timing, position_threshold: float, velocity_threshold: float,
                 field=None):
        if not isinstance(model, DSModel):
            raise InvalidTypeError(f"model must be a DSModel, got {type(model).__name__}")
        if model.n_dims % 2:
            raise InvalidValueError(f"model must be over a relative state [x, x_dot] of even dimension, got "
                                    f"n_dims={model.n_dims}")
        self.model = model
        self.dt = check_positive(dt, "dt")
        self.d = model.n_dims // 2
        self.timing = timing
        self.timing_loop = None if timing is None else TimingLoop(
            model, timing, self.dt, position_threshold=position_threshold, velocity_threshold=velocity_threshold)
        # the predictor's field is the same kernel; sharing it keeps the reference and the prediction equal
        if field is not None:
            if timing is not None:
                raise InvalidValueError("field and timing cannot be given together: the duration predictor "
                                        "integrates the model's own field, and the reference must follow the same")
            if not callable(field):
                raise InvalidTypeError(f"field must be callable (a state of shape (2d,) -> its rate), got {field!r}")
            self._rhs = field
        else:
            self._rhs = gmr_single_state(model.terms) if timing is None else self.timing_loop.predictor.rhs
        # a field that steps itself (one call for the RK4 step and the field at its end)
        self._rk4 = getattr(field, "rk4_step", None)
        self.lambdas = []

    @property
    def lam(self) -> float:
        """The temporal scaling in use (1 without timing)."""
        return 1.0 if self.timing_loop is None else self.timing_loop.lam

    def _reset_timing(self) -> None:
        self.lambdas = []
        if self.timing_loop is not None:
            self.timing_loop.reset()

    def _update_timing(self, obs: Observation, xi) -> float:
        if self.timing_loop is None:
            return 1.0
        lam = self.timing_loop.update(obs, xi)
        self.lambdas.append(lam)
        return lam

    def timing_outcome(self, catch_time: float, catch_position) -> TimingOutcome | None:
        """The timing loop's summary of the episode (``None`` without timing)."""
        return None if self.timing_loop is None else self.timing_loop.outcome(catch_time, catch_position)


class LearnedCatcher(_TimedCatcher):
    """The learned catcher: a reference of the learned system, tracked by the plant (the paper's Fig. 5).

    The reference relative state ``xi_r`` starts at the first observed relative state and follows
    ``xi_r' = lam f(xi_r)`` (RK4 at ``dt``; ``lam = 1`` without timing). The setpoint is
    ``c_d = o - x_r``, ``c_d' = o' - lam f_x(xi_r)`` and feed-forward ``o'' - lam (f_x(xi_r+) - f_x(xi_r)) / dt``,
    the change of the desired velocity's model part over the step (the exact derivative along the
    reference; the model's ``f_v`` is not that derivative: SEDS models over ``[x, x_dot]`` are not
    kinematically consistent). Any model works; for a second-order one :class:`ConsistentCatcher`
    closes the loop through the model itself.

    Parameters
    ----------
    model : DSModel
        Over ``[x, x_dot]``, dimension ``2 d``.
    dt : float
        Control step, s: :meth:`command` is called once per step.
    timing : seds_opt.timing.TimingConfig, optional
        Catch-time or catch-point control: ``lam`` is updated every ``timing.period`` by eq. (11),
        predicted from the reference state.
    position_threshold, velocity_threshold : float
        Rendezvous thresholds of the duration predictor (timing only).
    field : callable, optional
        ``f(xi)`` of shape (2d,) for a state of shape (2d,): the model's field evaluated another
        way, e.g. its compiled twin (``seds_opt.sim._compiled.gmr_field``, the Katana loop's);
        default :func:`~seds_opt.gmm.gmr_single_state` of the model. Not with ``timing``. If it has
        a method ``rk4_step(xi, h, f(xi)) -> (xi_next, f(xi_next))`` the reference steps with it
        (the same RK4 step as :func:`~seds_opt.rollout.rk4_step`, in one call).
    """

    def __init__(self, model: DSModel, dt: float, *, timing=None, position_threshold: float = 0.01,
                 velocity_threshold: float = 0.02, field=None):
        super().__init__(model, dt, timing, position_threshold, velocity_threshold, field)
        self.reset()

    def reset(self) -> None:
        """Start a new episode: no reference, ``lam = 1``, a fresh timing controller."""
        self.reference = None
        self._f_r = None
        self._reset_timing()

    def command(self, observation: Observation) -> Setpoint:
        """The setpoint of this step; advances the reference by ``dt``."""
        obs, d = observation, self.d
        if self.reference is None:
            self.reference = obs.relative_state
            self._f_r = self._rhs(self.reference)
        xi_r, f_r = self.reference, self._f_r
        lam = self._update_timing(obs, xi_r)
        if self._rk4 is not None:
            xi_next, f_next = self._rk4(xi_r, self.dt * lam, f_r)
        else:
            xi_next = rk4_step(self._rhs, xi_r, self.dt * lam, k1=f_r)
            f_next = self._rhs(xi_next)
        setpoint = Setpoint(position=obs.object_position - xi_r[:d],
                            velocity=obs.object_velocity - lam * f_r[:d],
                            acceleration=obs.object_acceleration - lam * (f_next[:d] - f_r[:d]) / self.dt,
                            reference=xi_r.copy())
        self.reference, self._f_r = xi_next, f_next
        return setpoint


class ConsistentCatcher(_TimedCatcher):
    """The learned system *is* the closed loop: a second-order model's acceleration drives the catcher.

    For a kinematically consistent model (``structure="second_order"``: the first half of ``f`` is
    ``x_dot`` itself) the relative state obeys ``x'' = o'' - c''``, so commanding
    ``c'' = o'' - f_v(xi)`` from the observed relative state ``xi`` makes ``xi' = f(xi)`` exactly:
    the certified system, disturbed only by the observation's noise and latency. The setpoint is the
    catcher's own state with that acceleration (no tracking feedback is needed or added).

    With timing, the loop follows the learned system on a warped clock: ``x~(t) = x(s(t))`` with
    ``s' = lam(t)``, so ``x~' = lam x'`` and ``x~'' = lam^2 x'' + lam' x' = lam^2 f_v(x~, x~' / lam)
    + (lam' / lam) x~'``. The second term keeps the model's own state ``[x~, x~' / lam]`` on the
    unscaled path whatever ``lam`` does; without it (constant-``lam`` scaling,
    :func:`seds_opt.timing.time_scaled_field`) every change of ``lam`` moves the model state, and
    the loop's gain analysis no longer holds (measured: ``lam`` jumping from 0.97 to 2.1 mid-catch).
    Each new ``lam`` is reached by a linear ramp over one timing period (a step would be an infinite
    ``lam'``), so at every period start the ramp has arrived and the duration predictor sees the
    state reached at the controller's ``lam``.

    Parameters
    ----------
    model : DSModel
        With ``structure="second_order"``.
    dt : float
        Control step, s.
    timing : seds_opt.timing.TimingConfig, optional
    position_threshold, velocity_threshold : float
        Rendezvous thresholds of the duration predictor (timing only).
    field : callable, optional
        ``f(xi)`` of shape (2d,) for a state of shape (2d,), the model's field evaluated another way
        (the Katana loop's compiled twin), as for :class:`LearnedCatcher`. Not with ``timing``.

    Raises
    ------
    ValueError
        A first-order model (its velocity output is not ``x_dot``: feeding only its acceleration
        output to the plant can be unstable even when the model is certified).
    """

    def __init__(self, model: DSModel, dt: float, *, timing=None, position_threshold: float = 0.01,
                 velocity_threshold: float = 0.02, field=None):
        if isinstance(model, DSModel) and model.structure != "second_order":
            raise InvalidValueError(f"the consistent catcher needs a model with structure='second_order', got "
                                    f"{model.structure!r} (use LearnedCatcher for first-order models)")
        super().__init__(model, dt, timing, position_threshold, velocity_threshold, field)
        self.reset()

    def reset(self) -> None:
        """Start a new episode: ``lam = 1``, a fresh timing controller."""
        self._reset_timing()
        self._ramp_from = self._ramp_to = 1.0

    def _ramped_scaling(self, obs: Observation, xi) -> tuple[float, float]:
        """``(lam, lam')`` at this step: the ramp from the last period's ``lam`` to the controller's."""
        if self.timing_loop is None:
            return 1.0, 0.0
        loop = self.timing_loop
        k = loop.step_in_period
        if k == 0:
            self._ramp_from = self._ramp_to
        # the controller's lambda, recorded as LearnedCatcher records it (it acts at period starts only)
        self._ramp_to = self._update_timing(obs, xi)
        change = self._ramp_to - self._ramp_from
        return self._ramp_from + change * k / loop.per_period, change / loop.timing.period

    def _relative_acceleration(self, xi: np.ndarray, lam: float, rate: float) -> np.ndarray:
        """``lam^2 f_v(x, x_dot / lam) + (lam' / lam) x_dot``: the warped model's relative acceleration."""
        d = self.d
        if lam == 1.0 and rate == 0.0:
            return self._rhs(xi)[d:]
        return lam * lam * self._rhs(np.r_[xi[:d], xi[d:] / lam])[d:] + (rate / lam) * xi[d:]

    def command(self, observation: Observation) -> Setpoint:
        """The catcher's own state with acceleration ``o'' - lam^2 f_v(x, x_dot / lam) - (lam' / lam) x_dot``.

        The acceleration is held over the step (the plant integrates it exactly), so it is taken at
        the state half a step ahead (the midpoint rule): the held acceleration from the step's start
        lags the model by ``O(dt)``, which moved the unscaled prediction ``t + R`` along a catch by up
        to 0.45 ms per 10 ms at a 1 ms step (K 12 closing design; 0.11 ms at 0.25 ms).
        """
        obs, d = observation, self.d
        xi = obs.relative_state
        lam, rate = self._ramped_scaling(obs, xi)
        start = self._relative_acceleration(xi, lam, rate)
        half = 0.5 * self.dt
        midpoint = np.r_[xi[:d] + half * xi[d:] + 0.5 * half * half * start, xi[d:] + half * start]
        relative_acceleration = self._relative_acceleration(midpoint, lam + half * rate, rate)
        return Setpoint(position=obs.catcher_position, velocity=obs.catcher_velocity,
                        acceleration=obs.object_acceleration - relative_acceleration, reference=xi)


def _positive_limit(value, name: str) -> float:
    """A limit: a positive float, or ``inf`` for none."""
    numeric = isinstance(value, int | float | np.floating | np.integer) and not isinstance(value, bool | np.bool_)
    v = float(value) if numeric else None
    if v is None or np.isnan(v) or v <= 0:
        raise InvalidValueError(f"{name} must be a positive number or inf (no limit), got {value!r}")
    return v



class InterceptBaseline:
    """Position-only catcher (in the manner of Kim et al. 2010): intercept the object, arriving at rest.

    At the first step it picks the earliest catch time ``t_i`` (after the first step) among
    ``intercept_times`` at which a minimum-jerk move from the catcher reaches the object's predicted
    point ``o + v t_i`` within the speed and acceleration limits and inside the workspace bounds.
    Every step it re-predicts the intercept point from the observed object and re-plans a quintic
    from the plan's current state to it, arriving at rest at ``t_i`` (receding horizon); the plan
    starts at the catcher's state and is the setpoint. Within ``hold_steps`` steps of ``t_i`` it stops
    re-planning, and what it does from there is ``after_intercept``. It drives the relative position
    to zero at the planned time without regard to the relative velocity: an object on time meets a
    standing catcher.

    Parameters
    ----------
    dt : float
        Control step, s.
    speed_limit, accel_limit : float
        Limits on the minimum-jerk move's peak speed (m/s) and peak acceleration (m/s^2).
    intercept_times : array-like of shape (n,)
        Candidate intercept times after the first step, s, increasing; the last is taken when none is
        feasible.
    lower_bound : array-like of shape (d,), optional
        Lowest admissible intercept point per axis (the workspace's near side), m.
    hold_steps : int
        Steps before ``t_i`` from which the plan is no longer re-made (the quintic's coefficients
        blow up as the horizon shrinks).
    after_intercept : {"follow", "stand"}
        From ``hold_steps`` before ``t_i`` on. ``"follow"`` (default): the setpoint is the object's
        predicted point at ``t_i``, and after ``t_i`` its measured position, with zero velocity: a
        late or early object is pursued by a position servo, which lags behind it and so moves with
        it. ``"stand"``: the setpoint is the intercept point as it was predicted ``hold_steps``
        before ``t_i``, at rest, for good: the object meets a standing catcher whenever it comes
        (Kim et al.'s intercept; the Katana experiments' baseline before the catchers shared one
        loop).
    """

    def __init__(self, dt: float, *, speed_limit: float = np.inf, accel_limit: float = np.inf,
                 intercept_times=None, lower_bound=None, hold_steps: int = 5, after_intercept: str = "follow"):
        self.dt = check_positive(dt, "dt")
        self.speed_limit = _positive_limit(speed_limit, "speed_limit")
        self.accel_limit = _positive_limit(accel_limit, "accel_limit")
        times = np.linspace(0.3, 10.0, 971) if intercept_times is None else np.asarray(intercept_times, float)
        if times.ndim != 1 or times.size == 0 or not np.all(np.isfinite(times)) or np.any(times <= 0) \
                or np.any(np.diff(times) <= 0):
            raise InvalidValueError(f"intercept_times must be a non-empty increasing vector of positive times, got "
                                    f"{intercept_times!r}")
        self.intercept_times = times
        self.lower_bound = None if lower_bound is None else np.asarray(lower_bound, dtype=float)
        self.hold_steps = int(hold_steps)
        self.after_intercept = check_choice(after_intercept, "after_intercept", {"follow", "stand"})
        self.reset()

    def reset(self) -> None:
        """Forget the plan."""
        self.intercept_time = None
        self._plan = None
        self._standing_point = None  # after_intercept="stand": the intercept point, once fixed

    def _choose_intercept_time(self, o, v, c) -> float:
        taus = self.intercept_times
        points = o[None] + np.outer(taus, v)
        dist = np.linalg.norm(points - c[None], axis=1)
        ok = (dist * MIN_JERK_PEAK_SPEED <= self.speed_limit * taus) & \
            (MIN_JERK_PEAK_ACCEL * dist <= self.accel_limit * taus**2)
        if self.lower_bound is not None:
            ok &= np.all(points >= self.lower_bound, axis=1)
        idx = np.flatnonzero(ok)
        return float(taus[idx[0]]) if idx.size else float(taus[-1])

    def command(self, observation: Observation) -> Setpoint:
        """The plan's setpoint for this step; advances the plan by ``dt``."""
        obs = observation
        o, v = obs.object_position, obs.object_velocity
        if self.intercept_time is None:
            self.intercept_time = obs.t + self._choose_intercept_time(o, v, obs.catcher_position)
            self._plan = (obs.catcher_position.copy(), obs.catcher_velocity.copy(), np.zeros_like(o))
        remaining = self.intercept_time - obs.t
        target = o + v * max(remaining, 0.0)
        if remaining <= self.hold_steps * self.dt:  # too close to re-plan: hold the intercept point
            if self.after_intercept == "stand":
                if self._standing_point is None:
                    self._standing_point = target.copy()
                target = self._standing_point
            zero = np.zeros_like(o)
            return Setpoint(position=target, velocity=zero, acceleration=zero)
        (c, vc, ac), T, dt = self._plan, remaining, self.dt
        # quintic through the plan's state (c, vc, ac) -> (target, 0, 0) over T; its jerk at s = 0
        # advances the plan by dt
        dp = target - c - vc * T - 0.5 * ac * T**2
        dv = -vc - ac * T
        da = -ac
        c3 = (10 * dp - 4 * dv * T + 0.5 * da * T**2) / T**3
        c4 = (-15 * dp + 7 * dv * T - da * T**2) / T**4
        c5 = (6 * dp - 3 * dv * T + 0.5 * da * T**2) / T**5
        a_next = ac + 6 * c3 * dt + 12 * c4 * dt**2 + 20 * c5 * dt**3
        u = 0.5 * (ac + a_next)  # the mean acceleration over the step
        # the plan advances as a double integrator under u, exactly as a point catcher does: tracking
        # it exactly leaves no feedback, and a lagging plant (the arm) tracks a smooth plan instead of
        # re-planning from its own lag
        self._plan = (c + vc * dt + 0.5 * u * dt**2, vc + u * dt, a_next)
        return Setpoint(position=c, velocity=vc, acceleration=u)
