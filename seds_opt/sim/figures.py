"""Figures of the Katana experiments (PNG, matplotlib imported lazily, Agg backend).

Each ``plot_*`` function draws one panel from logged :class:`~seds_opt.sim.experiments.Episode`
objects, takes ``ax=None`` (a new figure when ``None``) and returns its artists;
:func:`plot_experiment` composes the six panels of one experiment and writes the PNG.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..plotting import _get_ax

__all__ = ["plot_positions", "plot_velocities", "plot_paths", "plot_reference", "plot_errors", "plot_contact_force",
           "plot_experiment"]

_AXES = "xyz"
_COLORS = ("C0", "C1", "C2")


def _titles() -> dict:
    from .experiments import REVERSAL_TIME

    return {"1": "Experiment 1: ball on a stick, constant direction, noisy hand (cf. Fig. 7)",
            "2": f"Experiment 2: far start, x-velocity reversed at t = {REVERSAL_TIME:g} s (cf. Fig. 8)",
            "roll": "Ball rolling down the 10° ramp"}


def _catcher(episode) -> str:
    """What the episode's ``tcp`` is: the TCP, or the grasp point of a physical catch."""
    return "grasp point" if episode.contact is not None else "TCP"


def plot_positions(episode, ax=None) -> list:
    """Ball top (solid) and TCP (dashed) positions over time, per axis.

    Parameters
    ----------
    episode : Episode
        ``t`` (n,), ``ball`` and ``tcp`` (n, 3).
    """
    ax = _get_ax(ax)
    artists = []
    catcher = _catcher(episode)
    for i, lab in enumerate(_AXES):
        artists += ax.plot(episode.t, episode.ball[:, i], color=_COLORS[i], label=f"ball {lab}")
        artists += ax.plot(episode.t, episode.tcp[:, i], "--", color=_COLORS[i], label=f"{catcher} {lab}")
    ball = "ball centre" if episode.contact is not None else "ball top"
    ax.set(xlabel="t [s]", ylabel="position [m]", title=f"positions ({ball}, {catcher})")
    ax.legend(fontsize=7, ncol=2)
    return artists


def plot_velocities(episode, ax=None) -> list:
    """The tracker's ball velocity (faint) and the TCP velocity (dashed) over time, per axis."""
    ax = _get_ax(ax)
    artists = []
    for i, lab in enumerate(_AXES):
        artists += ax.plot(episode.t, episode.estimate_velocity[:, i], color=_COLORS[i], alpha=0.45, lw=0.8,
                           label=f"ball {lab} (tracker)")
        artists += ax.plot(episode.t, episode.tcp_velocity[:, i], "--", color=_COLORS[i],
                           label=f"{_catcher(episode)} {lab}")
    ax.set(xlabel="t [s]", ylabel="velocity [m/s]", title=f"velocities (measured ball, {_catcher(episode)})")
    ax.legend(fontsize=7, ncol=2)
    return artists


def plot_paths(learned, baseline=None, dims=(0, 1), ax=None) -> list:
    """Ball and TCP paths projected on two axes (``dims``), with the baseline's TCP if given."""
    ax = _get_ax(ax)
    i, j = dims
    artists = ax.plot(learned.ball[:, i], learned.ball[:, j], color="k", label="ball")
    catcher = _catcher(learned)
    artists += ax.plot(learned.tcp[:, i], learned.tcp[:, j], color="C3", label=f"{catcher}, learned")
    if baseline is not None:
        artists += ax.plot(baseline.tcp[:, i], baseline.tcp[:, j], color="C7", ls=":", label=f"{catcher}, baseline")
    artists += ax.plot(*learned.tcp[0, [i, j]], "o", color="C3")
    artists += ax.plot(*learned.ball[0, [i, j]], "o", color="k")
    view = "top view" if tuple(dims) == (0, 1) else "side view" if tuple(dims) == (0, 2) else "view"
    ax.set(xlabel=f"{_AXES[i]} [m]", ylabel=f"{_AXES[j]} [m]", title=f"paths, {view} ({_AXES[i]}-{_AXES[j]})")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7)
    return artists


def plot_reference(episode, ax=None, *, observed: bool = False) -> list:
    """The model's variables (n, 6) over time, converging to 0.

    ``observed=False``: the reference ``xi_r`` a first-order model integrates; ``True``: the
    observed relative state a second-order model is evaluated at (its own state).
    """
    ax = _get_ax(ax)
    suffix = "" if observed else "_r"
    artists = [ax.plot(episode.t, episode.reference[:, i], color=f"C{i}", label=f"{name}{suffix}")[0]
               for i, name in enumerate(("x", "y", "z", "ẋ", "ẏ", "ż"))]
    artists.append(ax.axhline(0, color="k", lw=0.5))
    title = "model state ξ (observed relative state) → 0" if observed else "model variables ξ_r (reference) → 0"
    ax.set(xlabel="t [s]", ylabel="[m], [m/s]", title=title)
    ax.legend(fontsize=7, ncol=2)
    return artists


def plot_errors(learned, baseline, cfg, ax=None) -> list:
    """True ``|Δx|`` and ``|Δẋ|`` (log scale) with the rendezvous thresholds and the rendezvous time."""
    ax = _get_ax(ax)
    artists = ax.semilogy(learned.t, learned.position_error, color="C3", label="|Δx| learned (position)")
    artists += ax.semilogy(learned.t, learned.velocity_error, color="C3", ls="--", label="|Δẋ| learned (speed)")
    if baseline is not None:
        artists += ax.semilogy(baseline.t, baseline.position_error, color="C7", label="|Δx| baseline (position)")
        artists += ax.semilogy(baseline.t, baseline.velocity_error, color="C7", ls="--",
                               label="|Δẋ| baseline (speed)")
    artists.append(ax.axhline(cfg.position_threshold, color="C3", lw=0.6, ls=":"))
    artists.append(ax.axhline(cfg.velocity_threshold, color="C0", lw=0.6, ls=":"))
    catch = learned.first_rendezvous(cfg)
    if np.isfinite(catch):
        artists.append(ax.axvline(catch, color="C2", lw=0.8, label=f"rendezvous {catch:.2f} s"))
    ax.set(xlabel="t [s]", ylabel="[m], [m/s]", title="relative position / speed (true)")
    ax.legend(fontsize=7)
    return artists


def plot_contact_force(learned, baseline=None, ax=None) -> list:
    """The hand's net contact force on the ball |F| per physics step (a physical catch), learned and baseline.

    The closure (dotted) and the grasp (dash-dotted) of each catcher are marked; the force after the
    grasp carries the ball's weight (26 mN) and brakes it with the arm.

    Parameters
    ----------
    learned, baseline : Episode
        With a contact log (``episode.contact``); ``baseline`` may be None.
    """
    ax = _get_ax(ax)
    artists = []
    for ep, color, label in ((learned, "C3", "learned"), (baseline, "C7", "baseline")):
        if ep is None or ep.contact is None:
            continue
        log = ep.contact
        artists += ax.plot(log.t, 1e3 * np.linalg.norm(log.force, axis=1), color=color, lw=0.8, label=label)
        if ep.closed_at is not None:
            artists.append(ax.axvline(ep.closed_at, color=color, lw=0.8, ls=":"))
        if ep.grasped_at is not None:
            artists.append(ax.axvline(ep.grasped_at, color=color, lw=0.8, ls="-."))
    # symlog: a catch's tens of mN and a collision's spike of several N on one axis
    ax.set_yscale("symlog", linthresh=10.0)
    ax.set_ylim(bottom=0.0)
    ax.set(xlabel="t [s]", ylabel="|F| hand on ball [mN] (linear below 10)",
           title="contact force (dotted: gripper closes, dash-dotted: both fingers hold)")
    ax.legend(fontsize=7)
    return artists


def plot_experiment(name: str, learned, baseline, cfg, path, *, observed_state: bool = False) -> Path:
    """:func:`experiment_figure` written to ``path`` (PNG); returns the path."""
    from ..plotting import save_figure

    figure = experiment_figure(name, learned, baseline, cfg, observed_state=observed_state)
    return save_figure(figure, Path(path), dpi=110)


def experiment_figure(name: str, learned, baseline, cfg, *, observed_state: bool = False):
    """Six panels: positions, velocities, two path views, the model's variables, relative errors.

    A physical catch adds a seventh, the contact force against time (:func:`plot_contact_force`).

    Parameters
    ----------
    name : str
        Experiment name.
    learned, baseline : seds_opt.sim.experiments.Episode
        ``baseline`` may be None.
    cfg : seds_opt.sim.experiments.ExperimentConfig
    observed_state : bool
        The learned catcher ran a second-order model at the observed relative state (its panel is
        that state, not a reference; :func:`plot_reference`).

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .experiments import REVERSAL_TIME

    physical = learned.contact is not None
    fig, ax = plt.subplots(3 if physical else 2, 3, figsize=(15, 12.5 if physical else 8.5), squeeze=False)
    plot_positions(learned, ax=ax[0, 0])
    plot_velocities(learned, ax=ax[0, 1])
    plot_paths(learned, baseline, (0, 1), ax=ax[0, 2])
    plot_paths(learned, baseline, (0, 2), ax=ax[1, 0])
    plot_reference(learned, ax=ax[1, 1], observed=observed_state)
    plot_errors(learned, baseline, cfg, ax=ax[1, 2])
    if physical:
        for a in ax[2, 1:]:
            a.remove()
        gs = ax[2, 0].get_gridspec()
        ax[2, 0].remove()
        plot_contact_force(learned, baseline, ax=fig.add_subplot(gs[2, :]))
    if name == "2":
        for a in (ax[0, 0], ax[0, 1], ax[1, 1], ax[1, 2]):
            a.axvline(REVERSAL_TIME, color="k", lw=0.6, ls="-.")
    fig.suptitle(_titles().get(name, name))
    fig.tight_layout()
    return fig
