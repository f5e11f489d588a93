"""Vectorised integration of a dynamical system from many starts at once.

All starts advance together with one batched model evaluation per stage; each
trajectory freezes as soon as it has converged, so finished starts cost nothing and
the loop stops when all have converged or the step cap is reached. :func:`rollout` uses a
fixed step on purpose: it is what the LASA protocol prescribes (Euler, dt = 0.01 s) and it
makes the output time grid common to all starts. :func:`converge_adaptive` (the certificate's
rollouts) adapts each start's step on its own.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ._validation import as_1d_float, as_2d_float, check_choice, check_int, check_positive
from .exceptions import InvalidValueError

__all__ = ["RolloutResult", "rollout", "rk4_step", "converge_adaptive", "escape_radius"]


def rk4_step(f, x, h, k1=None):
    """One classical Runge-Kutta (RK4) step of ``x' = f(x)`` with step ``h``.

    The one RK4 of the package: rollouts, the timing predictor (numpy and its CasADi twin) and the
    catcher's reference all step with it. Works on numpy arrays (one state or a batch, as ``f``
    takes) and on CasADi expressions alike.

    Parameters
    ----------
    f : callable
        The vector field.
    x : ndarray or casadi expression
    h : float
        Step (for a time-scaled field ``lam f``, pass ``h = dt * lam``).
    k1 : optional
        ``f(x)``, when the caller already has it.

    Returns
    -------
    x_next : same type as ``x``
    """
    if k1 is None:
        k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


@dataclass(frozen=True)
class RolloutResult:
    """Trajectories from :func:`rollout`.

    Attributes
    ----------
    trajectories : ndarray of shape (n_starts, n_steps + 1, d)
        States on the common time grid; a converged trajectory repeats its last state.
    times : ndarray of shape (n_steps + 1,)
    n_steps : ndarray of shape (n_starts,)
        Steps taken until convergence (or the cap) per start.
    converged : ndarray of bool, shape (n_starts,)
    final_distance : ndarray of shape (n_starts,)
        ``||x_end - xi*||``.
    final_speed : ndarray of shape (n_starts,)
        ``||f(x_end)||``.
    """

    trajectories: np.ndarray
    times: np.ndarray
    n_steps: np.ndarray
    converged: np.ndarray
    final_distance: np.ndarray
    final_speed: np.ndarray

    def trajectory(self, i: int) -> np.ndarray:
        """Trajectory ``i`` up to its convergence step, shape (n_steps[i] + 1, d)."""
        return self.trajectories[i, : self.n_steps[i] + 1]

    @property
    def all_converged(self) -> bool:
        """Whether every start converged."""
        return bool(np.all(self.converged))


def escape_radius(starts, attractor) -> float:
    """Distance from the attractor beyond which a trajectory counts as escaping.

    ``max(1e8, 1e6 * farthest start)``: relative, so that data in any unit (nm or km) keeps its
    certificate, with the absolute floor the earlier fixed radius had.
    """
    starts = np.asarray(starts, dtype=float)
    farthest = float(np.max(np.linalg.norm(starts - attractor, axis=1))) if starts.size else 0.0
    return max(1e8, 1e6 * farthest)


def rollout(
    f: Callable[[np.ndarray], np.ndarray],
    starts,
    *,
    attractor=None,
    dt: float = 0.01,
    max_steps: int = 10_000,
    pos_tol: float | None = 1.0,
    vel_tol: float | None = None,
    method: str = "rk4",
    divergence_radius: float | None = None,
) -> RolloutResult:
    """Integrate ``x_dot = f(x)`` from several starts until convergence or ``max_steps``.

    Parameters
    ----------
    f : callable
        Maps states of shape (n, d) to velocities of shape (n, d).
    starts : array-like of shape (n_starts, d)
    attractor : array-like of shape (d,), optional
        Target used by the position criterion (default: origin).
    dt : float
        Fixed step in seconds.
    max_steps : int
        Step cap.
    pos_tol : float or None
        A trajectory has converged when ``||x - xi*|| <= pos_tol`` (and the velocity test,
        if given, also holds). ``None`` disables the position test.
    vel_tol : float or None
        ... and ``||f(x)|| <= vel_tol``. ``None`` disables the velocity test. At least one of
        the two tests must be enabled.
    method : {"rk4", "euler"}
    divergence_radius : float or None
        A trajectory farther than this from the attractor is frozen and counted as not converged
        (prevents overflow with unstable models). Default: :func:`escape_radius` of the starts.

    Returns
    -------
    RolloutResult
    """
    starts = as_2d_float(starts, "starts")
    n, d = starts.shape
    attractor = np.zeros(d) if attractor is None else as_1d_float(attractor, "attractor", length=d)
    dt = check_positive(dt, "dt")
    max_steps = check_int(max_steps, "max_steps")
    method = check_choice(method, "method", {"rk4", "euler"})
    if pos_tol is None and vel_tol is None:
        raise InvalidValueError("at least one of pos_tol and vel_tol must be given")
    if pos_tol is not None:
        pos_tol = check_positive(pos_tol, "pos_tol")
    if vel_tol is not None:
        vel_tol = check_positive(vel_tol, "vel_tol")
    if divergence_radius is None:
        divergence_radius = escape_radius(starts, attractor)
    else:
        divergence_radius = check_positive(divergence_radius, "divergence_radius")

    def is_done(x, v):
        ok = np.ones(x.shape[0], dtype=bool)
        if pos_tol is not None:
            ok &= np.linalg.norm(x - attractor, axis=1) <= pos_tol
        if vel_tol is not None:
            ok &= np.linalg.norm(v, axis=1) <= vel_tol
        return ok

    traj = [starts.copy()]
    x = starts.copy()
    v = np.asarray(f(x), dtype=float)
    active = ~is_done(x, v)
    diverged = np.zeros(n, dtype=bool)
    n_steps = np.zeros(n, dtype=int)
    step = 0
    with np.errstate(over="ignore", invalid="ignore"):
        while step < max_steps and np.any(active):
            idx = np.flatnonzero(active)
            xa = x[idx]
            if method == "euler":
                x_new = xa + dt * v[idx]
            else:
                x_new = rk4_step(f, xa, dt, k1=v[idx])
            bad = ~np.all(np.isfinite(x_new), axis=1) | (
                np.linalg.norm(x_new - attractor, axis=1) > divergence_radius
            )
            x_new[bad] = xa[bad]
            x = x.copy()
            x[idx] = x_new
            v_new = np.asarray(f(x_new), dtype=float)
            v[idx] = v_new
            step += 1
            n_steps[idx] = step
            diverged[idx[bad]] = True
            done = is_done(x_new, v_new) | bad
            active[idx[done]] = False
            traj.append(x)
    trajectories = np.stack(traj, axis=1)
    final = trajectories[:, -1]
    v_final = np.asarray(f(final), dtype=float)
    converged = is_done(final, v_final) & ~diverged
    return RolloutResult(
        trajectories=trajectories,
        times=dt * np.arange(trajectories.shape[1]),
        n_steps=n_steps,
        converged=converged,
        final_distance=np.linalg.norm(final - attractor, axis=1),
        final_speed=np.linalg.norm(v_final, axis=1),
    )


# Dormand & Prince (1980) 5(4) pair, "DOPRI5" (the field is autonomous, so the stage nodes are not
# needed): stage weights, the 5th-order weights (also the last stage's row: first same as last) and
# the 5th-minus-4th-order error weights
_DP_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
_DP_E = np.array([71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40])
#: Model calls a start may use in the explicit method before it counts as stiff and is integrated
#: again with LSODA: the starts of the 85 committed models needed at most 601
#: (``scripts/check_adaptive_rollouts.py``, from their demonstrations or the GMM means' box);
#: far starts that slide along a sharp gating boundary (the stability reports' outer shells) use up
#: 50 000 without arriving
EXPLICIT_BUDGET = 6000


def _hermite_basis(theta):
    """Cubic Hermite basis at fractions ``theta`` of a step, shape (4, *theta.shape): the weights of
    the step's start, its start velocity times h, its end and its end velocity times h."""
    th = np.asarray(theta, dtype=float)
    return np.stack([2 * th**3 - 3 * th**2 + 1, th**3 - 2 * th**2 + th, 3 * th**2 - 2 * th**3, th**3 - th**2])


#: fractions of a step at which the interpolant is checked for an arrival, and the basis there,
#: shape (4, n_samples, 1)
_SAMPLE_THETAS = np.arange(1, 9) / 8.0
_SAMPLE_WEIGHTS = _hermite_basis(_SAMPLE_THETAS)[:, :, None]


def converge_adaptive(
    f: Callable[[np.ndarray], np.ndarray],
    starts,
    *,
    attractor=None,
    tol: float,
    t_max: float,
    rtol: float = 1e-6,
    max_evaluations: int = 50_000,
    vectorized: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrate every start with an adaptive Runge-Kutta method until it reaches the attractor.

    Used by the stability certificate and the reports: learned systems can be slow far from the
    data and fast near some components, which a fixed step handles badly. The method is the
    Dormand-Prince 5(4) pair with local extrapolation and per-start step-size control, written
    here in numpy for two reasons: every start keeps its own step and stops on its own (scipy's
    ``solve_ivp`` can stop a stacked system only as a whole), and importing ``scipy.integrate``
    (~0.25 s, with ``scipy.optimize``) plus scipy's common modules (~0.2 s) was most of the first
    fit in a fresh process, i.e. of every ``seds-opt fit``. ``tests/test_rollout.py`` checks it
    against scipy; ``scripts/check_adaptive_rollouts.py`` does so on the 85 committed models: the
    same outcome for every start as LSODA, times to converge within 2.6 % of a tight LSODA (the
    largest where a trajectory grazes the tolerance sphere; LSODA at rtol 1e-6 differs as much).
    The models are not stiff there: it needed 2.5 % fewer model calls than LSODA in all, at most
    601 per start.

    A start still on its way after :data:`EXPLICIT_BUDGET` model calls is stiff for an explicit
    method (far from the data the gating switches sharply between components, and a trajectory that
    slides along such a boundary forces tiny steps): it is integrated again from its start with
    scipy's LSODA, which switches to BDF, within ``max_evaluations``. The fits' certificates (from
    the demonstrations' starts) do not need it; the stability reports' far shells do.

    The error is controlled on ``x - xi*`` with ``rtol`` and an absolute tolerance ``1e-3 tol``.
    The time a start first comes within ``tol`` is located inside the step by bisection on the
    cubic Hermite interpolant of the step (its ends and their velocities). A start whose
    integration needs more than ``max_evaluations`` model calls (limit cycles, chattering of
    unstable models) is stopped and counted as not converged, as is one that escapes
    (:func:`escape_radius`) or meets a non-finite velocity.

    Parameters
    ----------
    f : callable
        The vector field. ``vectorized=False``: called with one state of shape (1, d), returns
        shape (1, d) or (d,); ``True``: called with the states still on their way, shape (m, d),
        returns (m, d), one call per stage for all of them. A ``ValueError`` from ``f`` (a
        non-finite state or velocity) fails the start(s) concerned: a batch that raises is
        evaluated again one state at a time, so that only the offending starts fail.
    starts : array-like of shape (n_starts, d)
    attractor : array-like of shape (d,), optional
        Default: the origin.
    tol : float
        Distance to the attractor that counts as arrived.
    t_max : float
        Integration horizon.
    rtol : float
    max_evaluations : int
        Model calls allowed per start.
    vectorized : bool

    Returns
    -------
    converged : ndarray of bool, shape (n_starts,)
        ``||x(t) - xi*|| <= tol`` for some ``t <= t_max``.
    final_distance : ndarray of shape (n_starts,)
        Distance at the time of convergence (or at ``t_max``, or where the start escaped); ``inf``
        after a non-finite velocity, NaN when the evaluation budget ran out.
    time_to_converge : ndarray of shape (n_starts,)
        First time the tolerance was met (``inf`` if never).
    """
    starts = as_2d_float(starts, "starts")
    n, d = starts.shape
    attractor = np.zeros(d) if attractor is None else as_1d_float(attractor, "attractor", length=d)
    tol = check_positive(tol, "tol")
    t_max = check_positive(t_max, "t_max")
    rtol = check_positive(rtol, "rtol")
    max_evaluations = check_int(max_evaluations, "max_evaluations")
    field = _deviation_field(f, attractor, vectorized)
    E0, radius = starts - attractor, escape_radius(starts, attractor)
    explicit_budget = min(max_evaluations, EXPLICIT_BUDGET)
    converged, final, t_conv, exhausted = _dopri_converge(field, E0, tol, t_max, rtol, 1e-3 * tol,
                                                          explicit_budget, radius)
    stiff = np.flatnonzero(exhausted)
    if stiff.size and max_evaluations > explicit_budget:
        # stiff for an explicit method (sliding along a sharp gating boundary far from the data):
        # these starts again from the beginning with LSODA, which switches to BDF
        c, fd, tc = _lsoda_converge(field, E0[stiff], tol, t_max, rtol, 1e-3 * tol, max_evaluations, radius)
        converged[stiff], final[stiff], t_conv[stiff] = c, fd, tc
    return converged, final, t_conv


def _deviation_field(f, attractor: np.ndarray, vectorized: bool):
    """``e -> f(xi* + e)`` on a batch of deviations; rows the model refuses (ValueError) or answers
    with a non-finite velocity come back as NaN rows."""
    d = attractor.size

    def one(x):
        try:
            return np.asarray(f(x.reshape(1, d)), dtype=float).reshape(d)
        except ValueError:  # the model refused a non-finite state or produced a non-finite velocity
            return np.full(d, np.nan)

    def field(E):
        X = E + attractor
        if vectorized:
            try:
                return np.asarray(f(X), dtype=float).reshape(X.shape)
            except ValueError:
                pass  # find the rows at fault: only those starts fail
        return np.array([one(x) for x in X]).reshape(X.shape)

    return field


def _dopri_converge(field, E0, tol, t_max, rtol, atol, max_evaluations, radius):
    """:func:`converge_adaptive` on deviations ``E0`` (attractor at the origin)."""
    n, d = E0.shape
    distance = np.linalg.norm(E0, axis=1)
    converged = distance <= tol
    final = distance.copy()
    t_conv = np.where(converged, 0.0, np.inf)
    exhausted = np.zeros(n, dtype=bool)
    active = np.flatnonzero(~converged)
    if active.size == 0:
        return converged, final, t_conv, exhausted
    E = E0[active].copy()
    with np.errstate(all="ignore"):
        K1 = field(E)
        calls = np.ones(active.size, dtype=np.int64)
        h = _initial_step(field, E, K1, rtol, atol, t_max)
        calls += 1
        t = np.zeros(active.size)
        bad = ~np.all(np.isfinite(K1), axis=1)
        final[active[bad]] = np.inf
        keep = ~bad
        active, E, K1, calls, h, t = active[keep], E[keep], K1[keep], calls[keep], h[keep], t[keep]
        while active.size:
            last = h >= t_max - t  # this step ends at the horizon
            h = np.where(last, t_max - t, h)
            stages = [K1]
            for a_row in _DP_A[1:]:
                Y = E + h[:, None] * sum(a * k for a, k in zip(a_row, stages, strict=False) if a)
                stages.append(field(Y))
            E_new, K7 = Y, stages[-1]  # the last row is the 5th-order solution (first same as last)
            calls += 6
            err = h[:, None] * sum(e * k for e, k in zip(_DP_E, stages, strict=True) if e)
            scale = atol + rtol * np.maximum(np.abs(E), np.abs(E_new))
            err_norm = np.sqrt(np.mean((err / scale) ** 2, axis=1))
            non_finite = ~(np.all(np.isfinite(E_new), axis=1) & np.all(np.isfinite(K7), axis=1))
            accept = (err_norm <= 1.0) & ~non_finite
            # the usual controller: safety 0.9, growth at most 10x, shrink at most 5x per attempt
            with np.errstate(divide="ignore"):
                factor = np.where(err_norm > 0, 0.9 * err_norm ** -0.2, 10.0)
            factor = np.where(accept, np.minimum(factor, 10.0), np.clip(factor, 0.2, 1.0))
            t_new = np.where(last, t_max, t + h)
            dist_new = np.linalg.norm(E_new, axis=1)
            # a trajectory can dip within tol and leave again inside one step (slow tangential
            # approaches): look at the step's interpolant, not only at its end
            samples = (_SAMPLE_WEIGHTS[0] * E[:, None] + _SAMPLE_WEIGHTS[1] * (h[:, None] * K1)[:, None]
                       + _SAMPLE_WEIGHTS[2] * E_new[:, None] + _SAMPLE_WEIGHTS[3] * (h[:, None] * K7)[:, None])
            inside = np.linalg.norm(samples, axis=2) <= tol
            inside[:, -1] |= dist_new <= tol
            arrived = accept & inside.any(axis=1)
            done = non_finite.copy()
            final[active[non_finite]] = np.inf
            if arrived.any():
                first = np.argmax(inside[arrived], axis=1)
                lo = np.where(first > 0, _SAMPLE_THETAS[first - 1], 0.0)
                theta = _first_crossing(E[arrived], K1[arrived], E_new[arrived], K7[arrived], h[arrived], tol,
                                        lo, _SAMPLE_THETAS[first])
                idx = active[arrived]
                converged[idx] = True
                t_conv[idx] = t[arrived] + theta * h[arrived]
                final[idx] = np.linalg.norm(
                    _hermite(E[arrived], K1[arrived], E_new[arrived], K7[arrived], h[arrived], theta), axis=1)
                done |= arrived
            escaped = accept & ~arrived & (dist_new >= radius)
            timed_out = accept & ~arrived & ~escaped & last
            final[active[escaped | timed_out]] = dist_new[escaped | timed_out]
            done |= escaped | timed_out
            over_budget = ~done & (calls > max_evaluations)
            final[active[over_budget]] = np.nan
            exhausted[active[over_budget]] = True
            done |= over_budget
            t = np.where(accept, t_new, t)
            E = np.where(accept[:, None], E_new, E)
            K1 = np.where(accept[:, None], K7, K1)
            h = h * factor
            keep = ~done
            active, E, K1, calls, h, t = active[keep], E[keep], K1[keep], calls[keep], h[keep], t[keep]
    return converged, final, t_conv, exhausted


def _lsoda_converge(field, E0, tol, t_max, rtol, atol, max_evaluations, radius):
    """:func:`converge_adaptive` one start at a time with scipy's LSODA (stiff starts only)."""
    from scipy.integrate import solve_ivp

    n, d = E0.shape
    converged = np.zeros(n, dtype=bool)
    final = np.full(n, np.nan)
    t_conv = np.full(n, np.inf)

    class _Budget(Exception):
        pass

    for i in range(n):
        calls = 0

        def rhs(_t, e):
            nonlocal calls
            calls += 1
            if calls > max_evaluations:
                raise _Budget
            v = field(e.reshape(1, d)).reshape(d)
            if not np.all(np.isfinite(v)):
                raise ValueError("non-finite velocity")
            return v

        def reached(_t, e):
            return float(np.linalg.norm(e)) - tol

        def escaped(_t, e):
            return radius - float(np.linalg.norm(e))

        reached.terminal, reached.direction, escaped.terminal = True, -1, True
        try:
            with warnings.catch_warnings():
                # LSODA warns on repeated step failures of diverging or chattering models; the
                # outcome (not converged) is what this function reports
                warnings.simplefilter("ignore", UserWarning)
                sol = solve_ivp(rhs, (0.0, t_max), E0[i], method="LSODA", events=(reached, escaped),
                                rtol=rtol, atol=atol)
        except ValueError:
            final[i] = np.inf
            continue
        except _Budget:
            continue
        if sol.t_events[0].size:
            converged[i], t_conv[i] = True, float(sol.t_events[0][0])
            final[i] = float(np.linalg.norm(sol.y_events[0][0]))
        else:
            final[i] = float(np.linalg.norm(sol.y[:, -1]))
    return converged, final, t_conv


def _initial_step(field, E, K1, rtol, atol, t_max):
    """Per-start first step (Hairer, Norsett & Wanner, Solving ODEs I, II.4), at most ``t_max``."""
    scale = atol + rtol * np.abs(E)
    d0 = np.sqrt(np.mean((E / scale) ** 2, axis=1))
    d1 = np.sqrt(np.mean((K1 / scale) ** 2, axis=1))
    h0 = np.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / np.where(d1 > 0, d1, 1.0))
    h0 = np.minimum(h0, t_max)
    K2 = field(E + h0[:, None] * K1)
    d2 = np.sqrt(np.mean(((K2 - K1) / scale) ** 2, axis=1)) / h0
    big = np.maximum(d1, d2)
    h1 = np.where(big <= 1e-15, np.maximum(1e-6, 1e-3 * h0), (0.01 / np.where(big > 0, big, 1.0)) ** 0.2)
    h = np.minimum(100 * h0, h1)
    return np.where(np.isfinite(h) & (h > 0), np.minimum(h, t_max), h0)


def _hermite(E0, K0, E1, K1, h, theta):
    """Cubic Hermite interpolant of a step at fractions ``theta`` (one per row)."""
    w = _hermite_basis(theta)[:, :, None]
    h = h[:, None]
    return w[0] * E0 + w[1] * h * K0 + w[2] * E1 + w[3] * h * K1


def _first_crossing(E0, K0, E1, K1, h, tol, lo, hi):
    """Fraction of the step where the interpolant's distance to the attractor falls to ``tol``.

    Between fractions ``lo`` (outside tol) and ``hi`` (inside), one per row; 52 bisections give the
    crossing to the resolution of a double.
    """
    lo = np.array(lo, dtype=float)
    hi = np.array(hi, dtype=float)
    for _ in range(52):
        mid = 0.5 * (lo + hi)
        inside = np.linalg.norm(_hermite(E0, K0, E1, K1, h, mid), axis=1) <= tol
        hi = np.where(inside, mid, hi)
        lo = np.where(inside, lo, mid)
    return hi
