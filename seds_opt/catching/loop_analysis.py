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
"""

from __future__ import annotations

import numpy as np

from ..model import DSModel

__all__ = ["closed_loop_analysis", "naive_loop_poles"]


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


def closed_loop_analysis(model: DSModel, kp: float = 25.0, kv: float = 10.0, *, starts=None,
                         t_max: float = 20.0, dt: float = 0.01) -> dict:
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
    dict
        ``reference_poles`` (2 d,), ``tracker_poles`` (2 d,), ``closed_loop_poles`` (4 d,) of the
        linearisation ``[xi_r, e, e']`` of our loop, ``closed_loop_stable``; for the ``f_v``
        feed-forward: ``fv_feedforward_poles`` and ``fv_feedforward_stable`` (linearised),
        ``tracker_hinf_gain`` and ``tracker_dc_gain`` from ``w`` to ``e``, ``max_mismatch`` (max
        ``|w|`` over the rollouts), the bound ``tracking_error_bound = tracker_hinf_gain *
        max_mismatch`` and ``max_tracking_error`` simulated from the error ODE; ``naive_loop_poles``
        and ``naive_loop_stable``.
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
    return {
        "kp": kp,
        "kv": kv,
        "reference_poles": np.linalg.eigvals(J),
        "tracker_poles": control.poles(tracker),
        "closed_loop_poles": poles,
        "closed_loop_stable": bool(np.all(np.real(poles) < 0)),
        "fv_feedforward_poles": poles_fv,
        "fv_feedforward_stable": bool(np.all(np.real(poles_fv) < 0)),
        "tracker_hinf_gain": hinf,
        "tracker_dc_gain": dc,
        "max_mismatch": max_w,
        "tracking_error_bound": hinf * max_w,
        "max_tracking_error": max_e,
        "naive_loop_poles": naive,
        "naive_loop_stable": bool(np.all(np.real(naive) < 0)),
    }
