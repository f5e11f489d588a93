r"""Why the catching loop converges: the cascade (certified reference + tracker), analysed.

Certifying the model is not certifying the loop. The loop of :mod:`seds_opt.catching.simulation`
integrates the reference ``xi_r' = f(xi_r)``, sets the desired catcher ``c_d = o - x_r``,
``c_d' = o' - f_x(xi_r)`` and commands ``u = o'' - a_ff + K_v (c_d' - c') + K_p (c_d - c)``. With
the feed-forward ``a_ff`` of the tracking error ``e = c_d - c`` obeys

.. math::

    \ddot e + K_v \dot e + K_p e = w, \qquad
    w = \frac{\partial f_x}{\partial \xi}(\xi_r)\, f(\xi_r) - a_{ff}.

Our loop uses ``a_ff = d/dt f_x(xi_r)`` (the change of ``f_x`` over the reference step), so
``w = 0`` up to discretisation and the closed loop is the block-triangular cascade of the certified
reference and a Hurwitz error filter (``K_p, K_v > 0``): it converges, and the physical relative
state is ``x = x_r + e``. The obvious alternative, ``a_ff = f_v(xi_r)`` (the model's acceleration
output), leaves ``w = J_x f - f_v != 0`` because SEDS cannot make ``f_v`` the derivative of ``f_x``;
``w`` still vanishes at ``xi_r = 0`` (so that loop converges too) but it drives tracking errors,
which this module measures. It also computes the naive loop (the measured relative state fed to the
model and only ``f_v`` applied to the double integrator), which can be unstable for a certified
model. Poles and gains come from python-control.

A second-order (kinematically consistent) model needs no reference: the consistent catcher
commands ``c'' = o'' - f_v(xi_hat)`` and the closed loop *is* the certified system plus bounded
disturbances from the observation (:func:`consistent_loop_analysis`: its poles, disturbance gains
and the exact noise floor of the linearised loop).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ..model import DSModel

__all__ = ["closed_loop_analysis", "CascadeLoopAnalysis", "naive_loop_poles", "consistent_loop_analysis",
           "ConsistentLoopAnalysis"]


def _field_and_jacobian(model: DSModel):
    import casadi as ca

    from ..gmm import gmr_function

    f = gmr_function(model.gmm, model.n_dims, 1)
    x = ca.MX.sym("x", model.n_dims)
    fx = f(x)
    return ca.Function("f_and_jacobian", [x], [fx, ca.jacobian(fx, x)])


def naive_loop_poles(model: DSModel) -> np.ndarray:
    """Poles of the naive loop at the attractor: the measured relative state fed to the model, and
    only its acceleration output applied, ``x'' = f_v(x, x')`` (linearised).

    Returns
    -------
    ndarray of shape (2 d,)
    """
    d = model.n_dims // 2
    J = np.asarray(_field_and_jacobian(model)(model.attractor)[1])
    A = np.block([[np.zeros((d, d)), np.eye(d)], [J[d:, :d], J[d:, d:]]])
    return np.linalg.eigvals(A)


@dataclass(frozen=True)
class CascadeLoopAnalysis:
    """:func:`closed_loop_analysis`: the reference-plus-tracker loop of the learned catcher.

    Attributes
    ----------
    kp, kv : float
        Tracker gains.
    reference_poles : ndarray of shape (2 d,)
    tracker_poles : ndarray of shape (2 d,)
    closed_loop_poles : ndarray of shape (4 d,)
        Of the linearisation ``[xi_r, e, e']`` of the loop.
    closed_loop_stable : bool
    fv_feedforward_poles : ndarray
        The loop had the feed-forward been the model's ``f_v`` (linearised).
    fv_feedforward_stable : bool
    tracker_hinf_gain, tracker_dc_gain : float
        From the mismatch ``w`` to the tracking error ``e``.
    max_mismatch : float
        Max ``|w|`` of the ``f_v`` feed-forward along the rollouts, m/s^2.
    tracking_error_bound : float
        ``tracker_hinf_gain * max_mismatch``, m.
    max_tracking_error : float
        Simulated from the error ODE, m.
    naive_loop_poles : ndarray of shape (2 d,)
    naive_loop_stable : bool
    """

    kp: float
    kv: float
    reference_poles: np.ndarray
    tracker_poles: np.ndarray
    closed_loop_poles: np.ndarray
    closed_loop_stable: bool
    fv_feedforward_poles: np.ndarray
    fv_feedforward_stable: bool
    tracker_hinf_gain: float
    tracker_dc_gain: float
    max_mismatch: float
    tracking_error_bound: float
    max_tracking_error: float
    naive_loop_poles: np.ndarray
    naive_loop_stable: bool

    def to_dict(self) -> dict:
        """JSON-ready dict (the field names as keys; the package's ``dumps`` writes complex poles)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def closed_loop_analysis(model: DSModel, kp: float = 25.0, kv: float = 10.0, *, starts=None,
                         t_max: float = 20.0, dt: float = 0.01) -> CascadeLoopAnalysis:
    """Linearised closed loop, tracker gain, and the mismatch ``w`` of the ``f_v`` feed-forward.

    Parameters
    ----------
    model : DSModel
        Relative-state model over ``[x, x_dot]`` (dimension ``2 d``).
    kp, kv : float
        Tracker gains (those of :class:`~seds_opt.catching.simulation.CatcherConfig`).
    starts : array-like of shape (n, 2 d), optional
        Reference starts for the mismatch rollouts (default: relative states of objects 0.4 m
        away in 8 directions moving at 0.3 m/s in 8 directions).

    Returns
    -------
    CascadeLoopAnalysis
    """
    import control

    from .._validation import check_positive

    kp, kv = check_positive(kp, "kp"), check_positive(kv, "kv")
    n = model.n_dims
    d = n // 2
    fj = _field_and_jacobian(model)
    J = np.asarray(fj(model.attractor)[1])
    # w is linear in xi_r near 0: w ~ (J_v - J_x J) xi_r
    W = J[d:, :] - J[:d, :] @ J
    I, Z = np.eye(d), np.zeros((d, d))
    A_track = np.block([[Z, I], [-kp * I, -kv * I]])
    A_fv = np.block([[J, np.zeros((n, n))], [np.zeros((d, n)), Z, I], [W, -kp * I, -kv * I]])
    A = np.block([[J, np.zeros((n, n))], [np.zeros((n, n)), A_track]])
    closed = control.ss(A, np.zeros((2 * n, 1)), np.eye(2 * n), np.zeros((2 * n, 1)))
    tracker = control.ss(A_track, np.vstack([Z, I]), np.hstack([I, Z]), np.zeros((d, d)))
    hinf = float(control.norm(tracker, p="inf"))
    dc = float(np.max(np.abs(np.asarray(control.dcgain(tracker)))))

    # mismatch along reference rollouts, and the error it drives (integrated with the reference)
    if starts is None:
        ang = np.radians(np.arange(0, 360, 45))
        if d == 2:
            pos = 0.4 * np.column_stack([np.cos(ang), np.sin(ang)])
            vel = 0.3 * np.column_stack([np.cos(ang + 1.0), np.sin(ang + 1.0)])
        else:
            pos = 0.4 * np.column_stack([np.cos(ang), np.sin(ang)] + [np.zeros(8)] * (d - 2))
            vel = 0.3 * np.column_stack([np.zeros(8)] * (d - 2) + [np.cos(ang), np.sin(ang)])
        starts = np.hstack([pos, vel])
    starts = np.atleast_2d(np.asarray(starts, dtype=float))
    max_w, max_e = 0.0, 0.0
    for xi0 in starts:
        xi, e, ed = xi0.copy(), np.zeros(d), np.zeros(d)
        for _ in range(int(t_max / dt)):
            f, Jx = fj(xi)
            f, Jx = np.asarray(f).ravel(), np.asarray(Jx)
            w = f[d:] - Jx[:d] @ f
            max_w = max(max_w, float(np.linalg.norm(w)))
            # semi-implicit Euler of the error filter, explicit Euler of the reference
            ed = ed + dt * (w - kp * e - kv * ed)
            e = e + dt * ed
            xi = xi + dt * f
            max_e = max(max_e, float(np.linalg.norm(e)))
    naive = naive_loop_poles(model)
    poles = control.poles(closed)
    poles_fv = np.linalg.eigvals(A_fv)
    return CascadeLoopAnalysis(
        kp=kp, kv=kv, reference_poles=np.linalg.eigvals(J), tracker_poles=control.poles(tracker),
        closed_loop_poles=poles, closed_loop_stable=bool(np.all(np.real(poles) < 0)),
        fv_feedforward_poles=poles_fv, fv_feedforward_stable=bool(np.all(np.real(poles_fv) < 0)),
        tracker_hinf_gain=hinf, tracker_dc_gain=dc, max_mismatch=max_w, tracking_error_bound=hinf * max_w,
        max_tracking_error=max_e, naive_loop_poles=naive, naive_loop_stable=bool(np.all(np.real(naive) < 0)))


@dataclass(frozen=True)
class ConsistentLoopAnalysis:
    """The loop of :class:`~seds_opt.catching.control.ConsistentCatcher`, linearised at the attractor.

    With ``c'' = o_hat'' - f_v(xi_hat)`` and the observation ``xi_hat = xi + e`` (measurement and
    latency-compensation error ``e = [e_x, e_v]``, acceleration-estimate error ``e_a = o_hat'' - o''``),
    the relative state obeys ``xi' = f(xi) + [0; f_v(xi + e) - f_v(xi)] - [0; e_a]``: the learned
    system plus bounded disturbances, linearly ``xi' = J xi + B_e e - B_a e_a`` with ``J`` the model's
    Jacobian, ``B_e = [0; J_v]`` and ``B_a = [0; I]``.

    Attributes
    ----------
    model_poles : ndarray of shape (2 d,)
        Eigenvalues of ``J`` (the certified model's linearisation): the loop's poles, noise-free.
    discrete_poles : ndarray of shape (2 d,)
        Of the sampled loop at the control step (the plant integrates ``c''`` exactly over a step).
    stable : bool
        Every continuous pole in the left half plane and every discrete one inside the unit circle.
    hinf_measurement : float
        H-infinity gain from ``e`` to the relative position ``x`` (m per m or per m/s).
    hinf_acceleration : float
        H-infinity gain from ``e_a`` to ``x`` (m per m/s^2).
    position_error_bound : float
        ``hinf_measurement |e|_max + hinf_acceleration |e_a|_max`` with the given bounds, m: the
        largest ``|x|`` bounded disturbances can sustain at the attractor in the worst case (each
        one a sinusoid at its worst frequency), so far above what noise does (the RMS below).
    stationary_position_rms : float
        RMS of ``|x|`` at rest under white measurement noise of the given standard deviations per
        sample (discrete Lyapunov equation, ``control.dlyap``), m.
    """

    model_poles: np.ndarray
    discrete_poles: np.ndarray
    stable: bool
    hinf_measurement: float
    hinf_acceleration: float
    position_error_bound: float
    stationary_position_rms: float

    def to_dict(self) -> dict:
        """JSON-ready dict (complex poles as ``[re, im]`` pairs)."""
        def pairs(z):
            return [[float(v.real), float(v.imag)] for v in np.asarray(z, dtype=complex)]

        return {"model_poles": pairs(self.model_poles), "discrete_poles": pairs(self.discrete_poles),
                "stable": self.stable, "hinf_measurement": self.hinf_measurement,
                "hinf_acceleration": self.hinf_acceleration, "position_error_bound": self.position_error_bound,
                "stationary_position_rms": self.stationary_position_rms}


def _hinf_norm(sys, J) -> float:
    """Largest singular value over frequency (``control.norm`` needs a square system; these are not).

    Dense logarithmic grid around the system's pole magnitudes, plus DC, refined around the peak.
    """
    import control

    mags = np.abs(np.linalg.eigvals(J))
    lo, hi = np.log10(max(mags.min(), 1e-6)) - 3, np.log10(max(mags.max(), 1e-6)) + 3
    omega = np.r_[0.0, np.logspace(lo, hi, 4000)]

    def largest(w):
        return np.asarray(control.singular_values_response(sys, w).frdata).real[0, 0]

    sigma = largest(omega)
    j = int(np.argmax(sigma))
    fine = np.linspace(omega[max(j - 1, 0)], omega[min(j + 1, omega.size - 1)], 400)
    return float(max(sigma.max(), largest(fine).max()))


def consistent_loop_analysis(model: DSModel, config=None, *, max_measurement_error=None,
                             max_acceleration_error=None) -> ConsistentLoopAnalysis:
    """Poles, disturbance gains and noise floor of the consistent catcher's loop (python-control).

    The noise floor is exact for the linearised loop: white measurement noise of the config's
    standard deviations per sample, delayed by the latency, estimated by the observer and brought
    forward by its latency compensation, for an object at rest at the attractor; ``control.dlyap``
    gives the stationary covariance of the loop state augmented with the estimator's state:

    * ``estimator="window"``: the delayed sample with its least-squares acceleration (a finite
      window of the same delayed velocity samples, so the errors are correlated): the augmented
      state is that window of noise samples;
    * ``estimator="kalman"``: the settled filter (:func:`~seds_opt.catching.control.steady_state_kalman`),
      whose estimation error ``eps+ = (I - K H) F eps + K n`` is the augmented state (the delay
      only shifts white noise; the manoeuvre restart, a rare event at rest, is not modelled).

    Parameters
    ----------
    model : DSModel
        ``structure="second_order"``.
    config : CatcherConfig, optional
        ``dt``, ``noise_position``, ``noise_velocity``, ``latency``, ``estimator`` and, for the window,
        ``accel_window`` (which must not be None: the exponential average is not modelled) or, for
        the Kalman filter, ``process_noise``.
    max_measurement_error : float, optional
        Bound on ``|e|`` for the error bound; default 3 times the RMS of ``e`` in the noise model.
    max_acceleration_error : float, optional
        Bound on ``|e_a|`` (m/s^2); default 3 times its RMS in the noise model.

    Returns
    -------
    ConsistentLoopAnalysis
    """
    import control

    from .._validation import check_positive
    from ..exceptions import InvalidValueError
    from .simulation import CatcherConfig

    if not isinstance(model, DSModel) or model.structure != "second_order":
        raise InvalidValueError("consistent_loop_analysis needs a DSModel with structure='second_order'")
    cfg = (CatcherConfig() if config is None else config).for_model(model)
    if cfg.estimator == "window" and cfg.accel_window is None:
        raise InvalidValueError("consistent_loop_analysis models the least-squares acceleration window; "
                                "config.accel_window is None")
    dt, sp, sv = cfg.dt, cfg.noise_position, cfg.noise_velocity
    n = model.n_dims
    m = n // 2
    J = np.asarray(_field_and_jacobian(model)(model.attractor)[1])
    J_v = J[m:, :]
    I, Z = np.eye(m), np.zeros((m, m))
    C = np.hstack([I, Z])
    G_e = control.ss(J, np.vstack([np.zeros((m, n)), J_v]), C, np.zeros((m, n)))
    G_a = control.ss(J, -np.vstack([Z, I]), C, np.zeros((m, m)))
    hinf_e, hinf_a = _hinf_norm(G_e, J), _hinf_norm(G_a, J)
    # the sampled loop: x+ = x + v dt + dt^2/2 a, v+ = v + dt a with a = f_v(mid(xi_hat)) - a_hat held
    # over the step (the plant integrates the command exactly); the catcher takes f_v at the state half
    # a step ahead, mid(xi) = xi + h [v, a0] + h^2 / 2 [a0, 0] with a0 = f_v(xi), h = dt / 2
    h = 0.5 * dt
    J_mid = J_v @ (np.eye(n) + h * J + 0.5 * h * h * np.vstack([J_v, np.zeros((m, n))]))
    B_d = np.vstack([0.5 * dt**2 * I, dt * I])
    A_d = np.block([[I, dt * I], [Z, I]]) + B_d @ J_mid
    poles_d = np.linalg.eigvals(A_d)
    delay = int(round(cfg.latency / dt))
    tau = delay * dt
    if cfg.estimator == "kalman":
        A_est, G_est, Ex, Ev, Ea = _kalman_error_model(cfg, m, tau)
    else:
        A_est, G_est, Ex, Ev, Ea = _window_error_model(cfg, m, delay)
    M = J_mid @ np.vstack([Ex, Ev]) - Ea  # the disturbance of the command
    n_est = A_est.shape[0]
    A_aug = np.block([[A_d, B_d @ M], [np.zeros((n_est, n)), A_est]])
    G_aug = np.vstack([np.zeros((n, 2 * m)), G_est])
    W = np.diag(np.r_[np.full(m, sp**2), np.full(m, sv**2)])
    rms, e_rms, a_rms = 0.0, 0.0, 0.0
    if sp > 0 or sv > 0:
        S = np.asarray(control.dlyap(A_aug, G_aug @ W @ G_aug.T))
        rms = float(np.sqrt(np.trace(S[:m, :m])))
        R = S[n:, n:]  # the estimator state's covariance
        E = np.vstack([Ex, Ev])
        e_rms = float(np.sqrt(np.trace(E @ R @ E.T)))
        a_rms = float(np.sqrt(np.trace(Ea @ R @ Ea.T)))
    e_max = 3.0 * e_rms if max_measurement_error is None else check_positive(
        max_measurement_error, "max_measurement_error", allow_zero=True)
    a_max = 3.0 * a_rms if max_acceleration_error is None else check_positive(
        max_acceleration_error, "max_acceleration_error", allow_zero=True)
    poles = np.linalg.eigvals(J)
    return ConsistentLoopAnalysis(
        model_poles=poles, discrete_poles=poles_d,
        stable=bool(np.all(poles.real < 0) and np.all(np.abs(poles_d) < 1)),
        hinf_measurement=hinf_e, hinf_acceleration=hinf_a,
        position_error_bound=hinf_e * e_max + hinf_a * a_max, stationary_position_rms=rms)


def _window_error_model(cfg, m: int, delay: int):
    """The window estimator's errors as linear maps of a register of the last noise samples.

    Returns ``(A, G, Ex, Ev, Ea)``: the register ``R_k = [n_k, n_(k-1), ...]`` (``n = [n_p, n_v]``, 2 m
    each, as long as delay + window) evolves as ``R+ = A R + G n``; ``e_x = Ex R``, ``e_v = Ev R`` and
    the acceleration estimate ``a_hat = Ea R``.
    """
    dt = cfg.dt
    I = np.eye(m)
    n_win = max(2, int(round(cfg.accel_window / dt)) + 1)
    L = delay + n_win
    k = np.arange(n_win) - 0.5 * (n_win - 1)
    weights = k[::-1] / (dt * float(k @ k))  # slope of the window, newest sample first
    tau = delay * dt
    Ex = np.zeros((m, 2 * m * L))
    Ev = np.zeros((m, 2 * m * L))
    Ea = np.zeros((m, 2 * m * L))
    for j in range(n_win):
        Ea[:, 2 * m * (delay + j) + m: 2 * m * (delay + j) + 2 * m] = weights[j] * I
    Ex[:, 2 * m * delay: 2 * m * delay + m] = I
    Ex[:, 2 * m * delay + m: 2 * m * delay + 2 * m] = tau * I
    Ex += 0.5 * tau**2 * Ea
    Ev[:, 2 * m * delay + m: 2 * m * delay + 2 * m] = I
    Ev += tau * Ea
    shift = np.eye(2 * m * L, k=-2 * m)
    new = np.vstack([np.eye(2 * m), np.zeros((2 * m * (L - 1), 2 * m))])
    return shift, new, Ex, Ev, Ea


def _kalman_error_model(cfg, m: int, tau: float):
    """The settled Kalman estimator's error ``eps = [eps_p, eps_v, eps_a]`` (m each) for an object at rest.

    Returns ``(A, G, Ex, Ev, Ea)`` with ``eps+ = A eps + G n`` and the latency-compensated errors
    ``e_x = Ex eps``, ``e_v = Ev eps``, ``e_a = Ea eps``.
    """
    from .control import steady_state_kalman, white_jerk_model

    F, _ = white_jerk_model(cfg.dt, cfg.process_noise)
    K, _ = steady_state_kalman(cfg.dt, cfg.noise_position, cfg.noise_velocity, cfg.process_noise)
    H = np.eye(2, 3)
    I = np.eye(m)
    A = np.kron((np.eye(3) - K @ H) @ F, I)
    G = np.kron(K, I)
    Ex = np.kron(np.array([[1.0, tau, 0.5 * tau**2]]), I)
    Ev = np.kron(np.array([[0.0, 1.0, tau]]), I)
    Ea = np.kron(np.array([[0.0, 0.0, 1.0]]), I)
    return A, G, Ex, Ev, Ea
