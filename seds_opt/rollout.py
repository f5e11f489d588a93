"""Vectorised integration of a dynamical system from many starts at once.

All starts advance together with one batched model evaluation per stage; each
trajectory freezes as soon as it has converged, so finished starts cost nothing and
the loop stops when all have converged or the step cap is reached. A fixed step is
used on purpose: it is what the LASA protocol prescribes (Euler, dt = 0.01 s), it
makes the output time grid common to all starts, and scipy's adaptive integrators
cannot stop individual members of a stacked system.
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
    """Integrate every start with an adaptive stiff/non-stiff solver (scipy LSODA) up to ``t_max``.

    Used by the stability certificate: learned systems can be slow far from the data and fast
    near some components, which a fixed step handles badly. A start whose integration needs more
    than ``max_evaluations`` model calls (limit cycles, chattering of unstable models) is stopped
    and counted as not converged.

    ``vectorized=True``: ``f`` takes a batch ``(m, d)``, and the starts still on their way are
    integrated as one stacked system, one batched model call per right-hand side (instead of one
    call per start). A start that reaches the tolerance or escapes ends the stacked integration
    (a terminal event: scipy cannot stop one member alone), and the others go on from there
    without it. The outcome is the same per start, and the times agree to the integrator's
    tolerance, except after a non-finite velocity: that ends every start still on its way (none
    converged), where one integration per start would fail that start alone.

    Returns
    -------
    converged : ndarray of bool, shape (n_starts,)
        ``||x(t) - xi*|| <= tol`` for some ``t <= t_max``.
    final_distance : ndarray of shape (n_starts,)
        Distance at the time of convergence (or at ``t_max``).
    time_to_converge : ndarray of shape (n_starts,)
        First time the tolerance was met (``inf`` if never).
    """
    from scipy.integrate import solve_ivp

    starts = as_2d_float(starts, "starts")
    n, d = starts.shape
    attractor = np.zeros(d) if attractor is None else as_1d_float(attractor, "attractor", length=d)
    tol = check_positive(tol, "tol")
    t_max = check_positive(t_max, "t_max")
    converged = np.zeros(n, dtype=bool)
    final = np.empty(n)
    t_conv = np.full(n, np.inf)

    class _Budget(Exception):
        pass

    calls = [0]

    def rhs(_t, x):
        calls[0] += 1
        if calls[0] > max_evaluations:
            raise _Budget
        return np.asarray(f(x.reshape(1, d)), dtype=float).ravel()

    def reached(_t, x):
        return float(np.linalg.norm(x - attractor)) - tol

    reached.terminal = True
    reached.direction = -1

    radius = escape_radius(starts, attractor)

    def escaped(_t, x):  # unstable models: stop before overflow, count as not converged
        return radius - float(np.linalg.norm(x - attractor))

    escaped.terminal = True
    if vectorized:
        return _converge_stacked(f, starts, attractor, tol, t_max, rtol, max_evaluations, radius)
    for i in range(n):
        if np.linalg.norm(starts[i] - attractor) <= tol:
            converged[i], final[i], t_conv[i] = True, float(np.linalg.norm(starts[i] - attractor)), 0.0
            continue
        calls[0] = 0
        try:
            with warnings.catch_warnings():
                # LSODA warns on repeated step failures of diverging or chattering models; the
                # outcome (not converged) is what this function reports
                warnings.simplefilter("ignore", UserWarning)
                sol = solve_ivp(rhs, (0.0, t_max), starts[i], method="LSODA", events=(reached, escaped),
                                rtol=rtol, atol=1e-3 * tol)
        except ValueError:  # the model returned non-finite velocities
            final[i] = np.inf
            continue
        except _Budget:
            final[i] = np.nan
            continue
        x_end = sol.y[:, -1]
        final[i] = float(np.linalg.norm(x_end - attractor))
        if sol.t_events[0].size:
            converged[i], t_conv[i] = True, float(sol.t_events[0][0])
    return converged, final, t_conv


def _converge_stacked(f, starts, attractor, tol, t_max, rtol, max_evaluations, radius):
    """:func:`converge_adaptive` with ``vectorized=True``: the active starts as one LSODA system."""
    from scipy.integrate import solve_ivp

    n, d = starts.shape
    converged = np.zeros(n, dtype=bool)
    final = np.linalg.norm(starts - attractor, axis=1)
    t_conv = np.full(n, np.inf)
    converged[final <= tol] = True
    t_conv[converged] = 0.0
    active = np.flatnonzero(~converged)
    state = starts.copy()
    t0 = 0.0
    calls = 0  # stacked calls since the start: each one is a model call for every active start

    class _Budget(Exception):
        pass

    while active.size and t0 < t_max:
        m = active.size

        def rhs(_t, y, m=m):
            nonlocal calls
            calls += 1
            if calls > max_evaluations:
                raise _Budget
            return np.asarray(f(y.reshape(m, d)), dtype=float).ravel()

        events = []
        for j in range(m):
            def reached(_t, y, j=j):
                return float(np.linalg.norm(y[j * d:(j + 1) * d] - attractor)) - tol

            def escaped(_t, y, j=j):
                return radius - float(np.linalg.norm(y[j * d:(j + 1) * d] - attractor))

            reached.terminal, reached.direction, escaped.terminal = True, -1, True
            events += [reached, escaped]
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # see converge_adaptive
                sol = solve_ivp(rhs, (t0, t_max), state[active].ravel(), method="LSODA", events=events,
                                rtol=rtol, atol=1e-3 * tol)
        except ValueError:  # the model returned non-finite velocities: none of these starts converged
            final[active] = np.inf
            return converged, final, t_conv
        except _Budget:
            final[active] = np.nan
            return converged, final, t_conv
        y_end = sol.y[:, -1].reshape(m, d)
        state[active] = y_end
        final[active] = np.linalg.norm(y_end - attractor, axis=1)
        t0 = float(sol.t[-1])
        done = np.zeros(m, dtype=bool)
        for j in range(m):
            if sol.t_events[2 * j].size:  # reached
                converged[active[j]], t_conv[active[j]] = True, float(sol.t_events[2 * j][0])
                at_event = sol.y_events[2 * j][0][j * d:(j + 1) * d]
                final[active[j]] = float(np.linalg.norm(at_event - attractor))
                done[j] = True
            if sol.t_events[2 * j + 1].size:  # escaped: not converged
                done[j] = True
        # starts that reach the tolerance at the very moment of another's event (symmetric starts of a
        # linear system) have no event of their own: the integration stopped at the first one
        at_tol = ~done & (final[active] <= tol * (1.0 + 1e-9)) & (sol.status == 1)
        converged[active[at_tol]], t_conv[active[at_tol]] = True, t0
        done |= at_tol
        if not done.any():  # t_max reached (or the integrator stopped): the rest did not converge
            break
        active = active[~done]
    return converged, final, t_conv
