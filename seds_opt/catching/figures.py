"""Figures of the catching skill (paper Figs. 1-3). matplotlib is imported inside the functions.

Every ``plot_*`` function takes ``ax=None`` (a new figure when ``None``) and returns its artists;
the ``figure_*`` functions compose panels and write a PNG.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..exceptions import InvalidValueError
from ..plotting import _get_ax, save_figure

__all__ = [
    "plot_catch_paths",
    "plot_relative_errors",
    "write_catch_figure",
    "figure_1",
    "figure_2",
    "figure_3",
    "plot_catch_time_curve",
    "reproduce_demonstrations",
    "streamline_starts",
    "streamline_convergence",
]


def _relative(t, catcher, obj):
    x = obj - catcher
    xd = np.gradient(x, t, axis=0) if t.size > 2 else np.zeros_like(x)
    return np.linalg.norm(x, axis=1), np.linalg.norm(xd, axis=1)


def plot_catch_paths(t, catcher, obj, ax=None, *, label: str | None = None, color=None, mark_start=True) -> list:
    """Paths of catcher (solid) and object (dashed) in the plane.

    Parameters
    ----------
    t : ndarray of shape (T,)
    catcher, obj : ndarray of shape (T, d)
        Positions; the first two coordinates are drawn.
    """
    ax = _get_ax(ax)
    artists = ax.plot(catcher[:, 0], catcher[:, 1], "-", color=color, lw=1.5, label=label)
    color = artists[0].get_color()
    artists += ax.plot(obj[:, 0], obj[:, 1], "--", color=color, lw=1.0)
    if mark_start:
        artists += ax.plot(catcher[0, 0], catcher[0, 1], "o", color=color, ms=4)
        artists += ax.plot(obj[0, 0], obj[0, 1], "s", color=color, ms=4, mfc="none")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    return artists


def plot_relative_errors(t, catcher, obj, axes=None, *, label: str | None = None, color=None) -> list:
    """``|x|`` and ``|x_dot|`` (x = object - catcher) over time, on two axes.

    Parameters
    ----------
    axes : sequence of two Axes, optional
    """
    if axes is None:
        import matplotlib.pyplot as plt

        _, axes = plt.subplots(2, 1, sharex=True, figsize=(5, 4))
    dist, speed = _relative(np.asarray(t), np.asarray(catcher), np.asarray(obj))
    artists = axes[0].plot(t, dist, color=color, label=label)
    artists += axes[1].plot(t, speed, color=artists[0].get_color())
    axes[0].set_ylabel("|Δx| [m]")
    axes[1].set_ylabel("|Δẋ| [m/s]")
    axes[1].set_xlabel("t [s]")
    return artists


def write_catch_figure(result, path) -> Path:
    """One simulated catch (a :class:`~seds_opt.catching.simulation.CatchResult`): paths and errors."""
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(10, 4))
    ax_path = fig.add_subplot(1, 2, 1)
    ax_err = [fig.add_subplot(2, 2, 2), fig.add_subplot(2, 2, 4)]
    plot_catch_paths(result.t, result.catcher, result.object, ax=ax_path, label="catcher / object")
    plot_relative_errors(result.t, result.catcher, result.object, axes=ax_err)
    for ax in ax_err:
        if np.isfinite(result.contact_time):
            ax.axvline(result.contact_time, color="0.6", lw=0.8, ls=":")
        if result.rendezvous:
            ax.axvline(result.catch_time, color="k", lw=0.8, ls="--")
    ax_path.set_title(f"rendezvous at {result.catch_time:.2f} s" if result.rendezvous else "no rendezvous")
    return save_figure(fig, path)


# --------------------------------------------------------------------------- paper figures
def _demo_arrays(demos):
    return [(np.asarray(d.t), np.asarray(d.catcher), np.asarray(d.object)) for d in demos]


def figure_1(demos, path) -> Path:
    """Fig. 1: demonstrated paths, and the relative position and velocity errors over time.

    Parameters
    ----------
    demos : sequence of CatchDemonstration
    path : str or os.PathLike
        Output PNG.
    """
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(11, 4.5))
    ax_path = fig.add_subplot(1, 2, 1)
    ax_err = [fig.add_subplot(2, 2, 2), fig.add_subplot(2, 2, 4)]
    cmap = plt.get_cmap("viridis")
    arrays = _demo_arrays(demos)
    for i, (t, c, o) in enumerate(arrays):
        color = cmap(i / max(len(arrays) - 1, 1))
        plot_catch_paths(t, c, o, ax=ax_path, color=color, mark_start=(i == 0))
        plot_relative_errors(t, c, o, axes=ax_err, color=color)
    ax_path.set_title(f"{len(arrays)} demonstrations: catcher (solid), object (dashed)")
    ax_err[0].set_title("relative position and velocity errors")
    ax_err[1].set_yscale("log")
    ax_err[0].set_yscale("log")
    return save_figure(fig, path)


def reproduce_demonstrations(model, demos, *, dt: float = 0.01, t_max: float | None = None):
    """Roll the model out from each demonstration's first relative state.

    Parameters
    ----------
    t_max : float, optional
        Length of the rollouts (default: the longest demonstration).

    Returns
    -------
    list of (t, catcher, object)
        The reproduced catcher ``object - x_r`` along the demonstration's object path (continued at
        its last velocity past the demonstration's end).
    """
    if t_max is None:
        t_max = max(float(d.t[-1]) for d in demos)
    from ..rollout import rollout
    from .demonstrations import relative_states

    out = []
    starts = np.array([relative_states(d)[0][0] for d in demos])
    res = rollout(model.predict, starts, dt=dt, max_steps=int(t_max / dt), pos_tol=1e-3, vel_tol=None)
    for i, d in enumerate(demos):
        xr = res.trajectory(i)
        t = np.arange(xr.shape[0]) * dt
        v_end = (d.object[-1] - d.object[-2]) / (d.t[-1] - d.t[-2])
        obj = np.array([np.interp(t, d.t, d.object[:, k]) for k in range(d.n_dims)]).T
        late = t > d.t[-1]
        obj[late] = d.object[-1] + np.outer(t[late] - d.t[-1], v_end)
        out.append((t, obj - xr[:, : d.n_dims], obj))
    return out


def streamline_starts(model, *, dy: float = -0.4, n: int = 9, x_range=None, xdot_range=None) -> np.ndarray:
    """Starts on a meshgrid of ``dx`` and ``dx_dot`` with ``dy`` fixed and ``dy_dot = 0`` (Fig. 2(b)).

    Returns
    -------
    ndarray of shape (n * n, 4)
    """
    if model.n_dims != 4:
        raise InvalidValueError(f"streamlines are defined for the 2-D catching model (4-D state), got {model.n_dims}-D")
    x_range = x_range or (-0.4, 0.4)
    xdot_range = xdot_range or (-0.6, 0.6)
    gx, gv = np.meshgrid(np.linspace(*x_range, n), np.linspace(*xdot_range, n))
    return np.column_stack([gx.ravel(), np.full(gx.size, dy), gv.ravel(), np.zeros(gx.size)])


def streamline_convergence(model, starts, *, tol: float = 1e-3, t_max: float = 200.0) -> dict:
    """Integrate every start (LSODA) and count those reaching ``|xi| <= tol``."""
    from ..rollout import converge_adaptive

    converged, final, t_conv = converge_adaptive(model.predict, starts, tol=tol, t_max=t_max)
    return {"n_starts": int(len(starts)), "converged": int(converged.sum()), "tolerance": tol, "t_max": t_max,
            "max_final_distance": float(final.max()), "max_time_to_converge": float(np.max(t_conv))}


def figure_2(model, demos, path, *, dy: float = -0.4, n: int = 9) -> tuple[Path, dict]:
    """Fig. 2: (a) demonstrations and reproductions with the GMM ellipses; (b) streamlines.

    (b) starts on a meshgrid of ``dx`` and ``dx_dot`` with ``dy`` fixed and ``dy_dot = 0``; the
    returned dict counts how many converge to ``xi* = 0``.
    """
    import matplotlib.pyplot as plt

    from ..plotting import plot_gmm_ellipses
    from ..rollout import rollout

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    for (t, c, o), (tr, cr, _) in zip(_demo_arrays(demos), reproduce_demonstrations(model, demos), strict=True):
        axes[0].plot(c[:, 0], c[:, 1], color="0.6", lw=2.5)
        keep = tr <= t[-1]  # the demonstration's time window
        axes[0].plot(cr[keep, 0], cr[keep, 1], color="tab:red", lw=1.0)
        axes[0].plot(o[:, 0], o[:, 1], "--", color="0.8", lw=0.8)
    axes[0].plot([], [], color="0.6", lw=2.5, label="demonstrated catcher")
    axes[0].plot([], [], color="tab:red", lw=1.0, label="reproduced by the model")
    axes[0].legend(fontsize="small")
    axes[0].set_title("(a) reproductions of the demonstrations")
    axes[0].set_xlabel("x [m]")
    axes[0].set_ylabel("y [m]")
    axes[0].set_aspect("equal", adjustable="datalim")
    # the mixture in the relative position plane, with the demonstrated relative states
    from .demonstrations import relative_states

    for d in demos:
        X, _ = relative_states(d)
        axes[1].plot(X[:, 0], X[:, 1], color="0.5", lw=0.8)
    plot_gmm_ellipses(model, dims=(0, 1), ax=axes[1])
    axes[1].plot(0, 0, "k*", ms=10)
    axes[1].set_title("(a) relative positions and GMM components")
    axes[1].set_xlabel("Δx [m]")
    axes[1].set_ylabel("Δy [m]")
    starts = streamline_starts(model, dy=dy, n=n)
    conv = streamline_convergence(model, starts)
    res = rollout(model.predict, starts, dt=0.01, max_steps=3000, pos_tol=1e-3)
    for i in range(len(starts)):
        tr = res.trajectory(i)
        axes[2].plot(tr[:, 0], tr[:, 2], color="tab:blue", lw=0.7)
    axes[2].plot(starts[:, 0], starts[:, 2], ".", color="k", ms=3)
    axes[2].plot(0, 0, "r*", ms=10)
    axes[2].set_title(f"(b) streamlines from Δy = {dy}, Δẏ = 0: {conv['converged']}/{conv['n_starts']} converge")
    axes[2].set_xlabel("Δx [m]")
    axes[2].set_ylabel("Δẋ [m/s]")
    return save_figure(fig, path), conv


GENERALISATION_CASES = (
    ("slower and faster objects", "speeds"),
    ("object at rest", "rest"),
    ("sudden turn at t = 1 s", "turn"),
    ("accelerating (downhill, 0.1 m/s²)", "accelerate"),
    ("braking (friction 0.01)", "brake"),
    ("strongly braking (uphill 5°)", "uphill"),
)


def figure_3(model, path, *, config=None, object_start=(0.0, 0.4)) -> tuple[Path, list[dict]]:
    """Fig. 3: generalisation — object speeds, at rest, sudden turn, accelerating, braking, uphill.

    Returns the path and one summary per simulated catch.
    """
    import matplotlib.pyplot as plt

    from .simulation import ObjectLaw, simulate_catch

    fig, axes = plt.subplots(2, 3, figsize=(14, 8.5))
    rows = []
    for ax, (title, case) in zip(axes.ravel(), GENERALISATION_CASES, strict=True):
        if case == "speeds":
            runs = [(f"{s:.2f} m/s", np.array([s, 0.0]), ObjectLaw("constant")) for s in (0.1, 0.3, 0.5, 0.6)]
        elif case == "rest":
            runs = [("at rest", np.zeros(2), ObjectLaw("rest"))]
        elif case == "turn":
            runs = [(f"turn to {ang}°", np.array([0.2, 0.0]),
                     ObjectLaw("turn", turn_time=1.0, turn_velocity=(0.2 * np.cos(np.radians(ang)),
                                                                     0.2 * np.sin(np.radians(ang)))))
                    for ang in (90, -90, 180)]
        else:
            runs = [(f"{case} from {s} m/s", np.array([s, 0.1]), ObjectLaw(case)) for s in (0.2, 0.4)]
        for label, v, law in runs:
            r = simulate_catch(model, object_start, v, law=law, config=config)
            # draw until shortly after the rendezvous: afterwards both move together
            n = r.t.size if not r.rendezvous else int(np.searchsorted(r.t, r.catch_time + 0.5)) + 1
            plot_catch_paths(r.t[:n], r.catcher[:n], r.object[:n], ax=ax, label=label)
            if r.rendezvous:
                k = int(round(r.catch_time / (r.t[1] - r.t[0])))
                ax.plot(r.catcher[k, 0], r.catcher[k, 1], "kx", ms=7)
            rows.append({"case": case, "label": label, **r.to_dict()})
        ax.set_title(title)
        ax.legend(fontsize="x-small")
    return save_figure(fig, path), rows


def plot_catch_time_curve(curve: dict, ax=None) -> list:
    """Median (and spread over directions) of the catch time against object speed."""
    ax = _get_ax(ax)
    s, times = curve["speeds"], curve["catch_time"]
    artists = [ax.fill_between(s, np.nanmin(times, axis=1), np.nanmax(times, axis=1), color="tab:blue", alpha=0.2,
                               label="range over directions")]
    artists += ax.plot(s, curve["median_catch_time"], "o-", color="tab:blue", label="median")
    ax.set_xlabel("object speed [m/s]")
    ax.set_ylabel("catch time [s]")
    ax.legend(fontsize="small")
    return artists
