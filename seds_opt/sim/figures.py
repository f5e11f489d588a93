"""Figures of the Katana experiments (PNG, matplotlib imported lazily, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._io import save_figure

__all__ = ["plot_experiment"]

_TITLES = {"1": "Experiment 1: ball on a stick, constant direction, noisy hand (cf. Fig. 7)",
           "2": "Experiment 2: far start, x-velocity reversed at t = 5 s (cf. Fig. 8)",
           "roll": "Ball rolling down the 10° ramp"}


def plot_experiment(name: str, learned, baseline, cfg, path) -> Path:
    """Six panels: positions, velocities, two path views, the model's variables, relative errors.

    Parameters
    ----------
    name : str
        Experiment name.
    learned, baseline : seds_opt.sim.experiments.Episode
        ``baseline`` may be None.
    cfg : seds_opt.sim.experiments.ExperimentConfig
    path : str or Path
        PNG file.

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    e = learned
    fig, ax = plt.subplots(2, 3, figsize=(15, 8.5))
    colors = ("C0", "C1", "C2")
    for i, lab in enumerate("xyz"):
        ax[0, 0].plot(e.t, e.ball[:, i], color=colors[i], label=f"ball {lab}")
        ax[0, 0].plot(e.t, e.tcp[:, i], "--", color=colors[i], label=f"TCP {lab}")
        ax[0, 1].plot(e.t, e.estimate_velocity[:, i], color=colors[i], alpha=0.45, lw=0.8,
                      label=f"ball {lab} (tracker)")
        ax[0, 1].plot(e.t, e.tcp_velocity[:, i], "--", color=colors[i], label=f"TCP {lab}")
    ax[0, 0].set(xlabel="t [s]", ylabel="position [m]", title="positions (ball top, TCP)")
    ax[0, 1].set(xlabel="t [s]", ylabel="velocity [m/s]", title="velocities (measured ball, TCP)")
    for a in ax[0, :2]:
        a.legend(fontsize=7, ncol=2)
    for a, (i, j), lab in ((ax[0, 2], (0, 1), "top view (x-y)"), (ax[1, 0], (0, 2), "side view (x-z)")):
        a.plot(e.ball[:, i], e.ball[:, j], color="k", label="ball")
        a.plot(e.tcp[:, i], e.tcp[:, j], color="C3", label="TCP, learned")
        if baseline is not None:
            a.plot(baseline.tcp[:, i], baseline.tcp[:, j], color="C7", ls=":", label="TCP, baseline")
        a.plot(*e.tcp[0, [i, j]], "o", color="C3")
        a.plot(*e.ball[0, [i, j]], "o", color="k")
        a.set(xlabel="xyz"[i] + " [m]", ylabel="xyz"[j] + " [m]", title=f"paths, {lab}")
        a.set_aspect("equal", adjustable="datalim")
        a.legend(fontsize=7)
    for i in range(6):
        ax[1, 1].plot(e.t, e.reference[:, i], color=f"C{i}", label=("x", "y", "z", "ẋ", "ẏ", "ż")[i] + "_r")
    ax[1, 1].axhline(0, color="k", lw=0.5)
    ax[1, 1].set(xlabel="t [s]", ylabel="[m], [m/s]", title="model variables ξ_r (reference) → 0")
    ax[1, 1].legend(fontsize=7, ncol=2)
    a = ax[1, 2]
    a.semilogy(e.t, e.position_error, color="C3", label="|Δx| learned (position)")
    a.semilogy(e.t, e.velocity_error, color="C3", ls="--", label="|Δẋ| learned (speed)")
    if baseline is not None:
        a.semilogy(baseline.t, baseline.position_error, color="C7", label="|Δx| baseline (position)")
        a.semilogy(baseline.t, baseline.velocity_error, color="C7", ls="--", label="|Δẋ| baseline (speed)")
    a.axhline(cfg.position_threshold, color="C3", lw=0.6, ls=":")
    a.axhline(cfg.velocity_threshold, color="C0", lw=0.6, ls=":")
    catch = e.first_rendezvous(cfg)
    if np.isfinite(catch):
        a.axvline(catch, color="C2", lw=0.8, label=f"rendezvous {catch:.2f} s")
    a.set(xlabel="t [s]", ylabel="[m], [m/s]", title="relative position / speed (true)")
    a.legend(fontsize=7)
    if name == "2":
        for a in (ax[0, 0], ax[0, 1], ax[1, 1], ax[1, 2]):
            a.axvline(5.0, color="k", lw=0.6, ls="-.")
    fig.suptitle(_TITLES.get(name, name))
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)
    return path
