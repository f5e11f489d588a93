"""Figures of the catching skill (paper Figs. 1-3). matplotlib is imported inside the functions.

Every ``plot_*`` function takes ``ax=None`` (or ``axes=None``; a new figure when ``None``) and
returns its artists; the data come computed (:mod:`seds_opt.catching.report`: a
:class:`~seds_opt.catching.report.CatchingStudy` and its parts), so drawing simulates nothing. The
``figure_*`` functions compose panels and write a PNG; :func:`write_figures` writes all of a study's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..plotting import _get_ax, save_figure

__all__ = [
    "plot_catch_paths",
    "plot_relative_errors",
    "write_catch_figure",
    "plot_demonstrations",
    "plot_reproductions",
    "plot_relative_mixture",
    "plot_streamline_rollouts",
    "plot_generalisation",
    "plot_catch_time_curve",
    "figure_1",
    "figure_2",
    "figure_3",
    "figure_catch_time",
    "write_figures",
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


def _path_and_error_axes(fig) -> list:
    """A path panel on the left, the two error panels stacked on the right."""
    return [fig.add_subplot(1, 2, 1), fig.add_subplot(2, 2, 2), fig.add_subplot(2, 2, 4)]


def plot_demonstrations(demos, axes=None) -> list:
    """Fig. 1's panels: demonstrated paths, and the relative errors over time (log scale).

    Parameters
    ----------
    demos : sequence of CatchDemonstration
    axes : sequence of three Axes, optional
        The paths, ``|Δx|`` and ``|Δẋ|``.
    """
    import matplotlib.pyplot as plt

    if axes is None:
        axes = _path_and_error_axes(plt.figure(figsize=(11, 4.5)))
    cmap = plt.get_cmap("viridis")
    arrays = _demo_arrays(demos)
    artists = []
    for i, (t, c, o) in enumerate(arrays):
        color = cmap(i / max(len(arrays) - 1, 1))
        artists += plot_catch_paths(t, c, o, ax=axes[0], color=color, mark_start=(i == 0))
        artists += plot_relative_errors(t, c, o, axes=axes[1:], color=color)
    axes[0].set_title(f"{len(arrays)} demonstrations: catcher (solid), object (dashed)")
    axes[1].set_title("relative position and velocity errors")
    axes[1].set_yscale("log")
    axes[2].set_yscale("log")
    return artists


def plot_reproductions(demos, reproductions, ax=None) -> list:
    """Fig. 2(a): demonstrated catcher paths and the model's reproductions, within each demonstration's time.

    Parameters
    ----------
    demos : sequence of CatchDemonstration
    reproductions : sequence of (t, catcher, object)
        :func:`~seds_opt.catching.report.reproduce_demonstrations`, one per demonstration.
    """
    ax = _get_ax(ax)
    artists = []
    for (t, c, o), (tr, cr, _) in zip(_demo_arrays(demos), reproductions, strict=True):
        artists += ax.plot(c[:, 0], c[:, 1], color="0.6", lw=2.5)
        keep = tr <= t[-1]  # the demonstration's time window
        artists += ax.plot(cr[keep, 0], cr[keep, 1], color="tab:red", lw=1.0)
        artists += ax.plot(o[:, 0], o[:, 1], "--", color="0.8", lw=0.8)
    # empty lines carry the legend, so each style is listed once
    artists += ax.plot([], [], color="0.6", lw=2.5, label="demonstrated catcher")
    artists += ax.plot([], [], color="tab:red", lw=1.0, label="reproduced by the model")
    ax.legend(fontsize="small")
    ax.set_title("(a) reproductions of the demonstrations")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    return artists


def plot_relative_mixture(model, demos, ax=None) -> list:
    """Fig. 2(a): the demonstrated relative positions with the GMM components in that plane."""
    from ..plotting import plot_gmm_ellipses
    from .demonstrations import relative_states

    ax = _get_ax(ax)
    artists = []
    for d in demos:
        X, _ = relative_states(d)
        artists += ax.plot(X[:, 0], X[:, 1], color="0.5", lw=0.8)
    artists += plot_gmm_ellipses(model, dims=(0, 1), ax=ax)
    artists += ax.plot(0, 0, "k*", ms=10)
    ax.set_title("(a) relative positions and GMM components")
    ax.set_xlabel("Δx [m]")
    ax.set_ylabel("Δy [m]")
    return artists


def plot_streamline_rollouts(streamlines, ax=None) -> list:
    """Fig. 2(b): rollouts in the ``(Δx, Δẋ)`` plane of a :class:`~seds_opt.catching.report.Streamlines`."""
    ax = _get_ax(ax)
    artists = []
    for tr in streamlines.trajectories:
        artists += ax.plot(tr[:, 0], tr[:, 2], color="tab:blue", lw=0.7)
    s, conv = streamlines.starts, streamlines.convergence
    artists += ax.plot(s[:, 0], s[:, 2], ".", color="k", ms=3)
    artists += ax.plot(0, 0, "r*", ms=10)
    ax.set_title(f"(b) streamlines from Δy = {streamlines.dy}, Δẏ = 0:\n"
                 f"{conv['converged']}/{conv['n_starts']} converge")
    ax.set_xlabel("Δx [m]")
    ax.set_ylabel("Δẋ [m/s]")
    return artists


def plot_generalisation(catches, axes=None) -> list:
    """Fig. 3's panels, one per case of :data:`~seds_opt.catching.report.GENERALISATION_CASES`.

    Parameters
    ----------
    catches : sequence of GeneralisationCatch
    axes : sequence of Axes, optional
        One per case, in that order (default: a 2 x 3 grid).
    """
    from .report import GENERALISATION_CASES

    if axes is None:
        import matplotlib.pyplot as plt

        _, axes = plt.subplots(2, 3, figsize=(14, 8.5))
    artists = []
    for ax, (case, title) in zip(np.ravel(axes), GENERALISATION_CASES.items(), strict=True):
        for c in (c for c in catches if c.case == case):
            r = c.result
            # draw until shortly after the rendezvous: afterwards both move together
            n = r.t.size if not r.rendezvous else int(np.searchsorted(r.t, r.catch_time + 0.5)) + 1
            artists += plot_catch_paths(r.t[:n], r.catcher[:n], r.object[:n], ax=ax, label=c.label)
            if r.rendezvous:
                k = int(round(r.catch_time / (r.t[1] - r.t[0])))
                artists += ax.plot(r.catcher[k, 0], r.catcher[k, 1], "kx", ms=7)
        ax.set_title(title)
        ax.legend(fontsize="x-small")
    return artists


def plot_catch_time_curve(curve: dict, ax=None) -> list:
    """Median (and spread over directions) of the catch time against object speed.

    Parameters
    ----------
    curve : dict
        :func:`~seds_opt.catching.grid.catch_time_curve`: ``speeds`` (S,), ``catch_time`` (S, D),
        ``median_catch_time`` (S,).
    """
    ax = _get_ax(ax)
    s, times = curve.speeds, curve.catch_time
    artists = [ax.fill_between(s, np.nanmin(times, axis=1), np.nanmax(times, axis=1), color="tab:blue", alpha=0.2,
                               label="range over directions")]
    artists += ax.plot(s, curve.median_catch_time, "o-", color="tab:blue", label="median")
    # by heading: an object moving away must be outrun, one crossing matched in speed, one coming
    # toward the catcher closes the gap itself
    styles = {"toward": ("tab:green", "toward the catcher"), "across": ("tab:orange", "across"),
              "away": ("tab:red", "away from the catcher")}
    for name, columns in curve.heading_classes().items():
        if columns.size:
            color, label = styles[name]
            artists += ax.plot(s, np.nanmedian(times[:, columns], axis=1), "--", color=color, lw=1.2,
                               label=f"median, heading {label} ({columns.size})")
    ax.set_xlabel("object speed [m/s]")
    ax.set_ylabel("catch time [s]")
    ax.legend(fontsize="small")
    return artists


def figure_1(demos, path) -> Path:
    """Fig. 1 (:func:`plot_demonstrations`) as a PNG."""
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(11, 4.5))
    plot_demonstrations(demos, axes=_path_and_error_axes(fig))
    return save_figure(fig, path)


def figure_2(model, demos, reproductions, streamlines, path) -> Path:
    """Fig. 2: (a) reproductions and the GMM components, (b) streamlines, as a PNG.

    Parameters
    ----------
    model : DSModel
        The 2-D catching model (4-D state).
    demos : sequence of CatchDemonstration
    reproductions : sequence of (t, catcher, object)
    streamlines : Streamlines
    path : str or os.PathLike
    """
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 5), layout="constrained")  # the titles are long
    plot_reproductions(demos, reproductions, ax=axes[0])
    plot_relative_mixture(model, demos, ax=axes[1])
    plot_streamline_rollouts(streamlines, ax=axes[2])
    return save_figure(fig, path)


def figure_3(catches, path) -> Path:
    """Fig. 3 (:func:`plot_generalisation`) as a PNG."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(14, 8.5), layout="constrained")
    plot_generalisation(catches, axes=axes)
    return save_figure(fig, path)


def figure_catch_time(curve: dict, path) -> Path:
    """Catch time against object speed (:func:`plot_catch_time_curve`) as a PNG."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    plot_catch_time_curve(curve, ax=ax)
    ax.set_title("catch time against object speed (from the demonstrated start)")
    return save_figure(fig, path)


def write_figures(study, out_dir) -> dict:
    """Figs. 1-3 and the catch-time curve of a :class:`~seds_opt.catching.report.CatchingStudy`.

    Returns
    -------
    dict
        ``"1"``, ``"2"``, ``"3"``, ``"catch-time"`` to the PNG's path in ``out_dir``.
    """
    from .report import FIGURE_FILES

    out = Path(out_dir)
    return {"1": figure_1(study.demos, out / FIGURE_FILES["1"]),
            "2": figure_2(study.model, study.demos, study.reproductions, study.streamlines, out / FIGURE_FILES["2"]),
            "3": figure_3(study.generalisation, out / FIGURE_FILES["3"]),
            "catch-time": figure_catch_time(study.catch_time_curve, out / FIGURE_FILES["catch-time"])}
