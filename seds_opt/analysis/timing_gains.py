"""The lambda timing loop as a discrete-time feedback system: gains, stability region, margins.

**Loop model.** Every controller period the law (eq. 11) reads ``T_hat_k = t_k + R(xi_k, lambda_k)``
and sets ``lambda_{k+1}``; the reference then moves one period at ``lambda_{k+1}``. The path in state
space does not depend on ``lambda``, so after the move ``R`` has dropped by exactly one period and

.. math::

    \\hat T_{k+1} - \\hat T_k = R(\\xi_k, \\lambda_{k+1}) - R(\\xi_k, \\lambda_k)
    \\approx -g_k (\\lambda_{k+1} - \\lambda_k),\\qquad
    g_k = -\\partial R / \\partial \\lambda \\approx R_k / \\lambda_k.

Linearised, the plant is the static gain ``-g`` (in increments) and the controller
``C(z) = ((k_P + k_D) z - k_D) / (z (z - 1))``; the loop ``L(z) = g C(z)`` closes through negative
feedback and the closed-loop polynomial is

.. math::

    z^2 + (g (k_P + k_D) - 1) z - g k_D.

It depends on ``g k_P`` and ``g k_D`` only. By Jury's test it is stable iff ``k_P > 0``,
``g k_D > -1`` and ``g (k_P + 2 k_D) < 2``. The plant gain ``g`` is an operating-point quantity:
largest at the start of a catch (about the remaining time over ``lambda``) and shrinking to zero
at the catch, so a gain pair is stable over the whole catch iff it is stable at the largest ``g``.

This module builds ``L`` in python-control, computes poles, margins, the stable region and root
loci, measures ``g`` along simulated catches, checks the region against closed-loop simulations,
reproduces the paper's Fig. 4, benchmarks the duration prediction, and writes the report
(``seds-opt timing-report``).
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np

from .._validation import check_positive

__all__ = [
    "closed_loop_polynomial",
    "closed_loop_poles",
    "loop_transfer",
    "control_poles",
    "loop_margins",
    "stable_region",
    "critical_gain",
    "operating_points",
    "simulate_gain_pair",
    "bench_duration_prediction",
    "fig4_catch_time",
    "fig4_catch_point",
    "write_timing_report",
    "PAPER_FIG4",
]

#: paper Fig. 4(a)-(b): desired catch time -> catch time reported in the paper [s]
PAPER_FIG4 = {2.5: 2.47, 3.0: 3.00, 3.5: 3.47}

FIG4_START = (0.0, 0.4)
FIG4_VELOCITY = (0.2, 0.0)


# ----------------------------------------------------------------------------------------------
# the linear loop
# ----------------------------------------------------------------------------------------------


def closed_loop_polynomial(g: float, kp: float, kd: float) -> np.ndarray:
    """Coefficients ``[1, g (kP + kD) - 1, -g kD]`` of the closed-loop characteristic polynomial."""
    return np.array([1.0, g * (kp + kd) - 1.0, -g * kd])


def closed_loop_poles(g: float, kp: float, kd: float) -> np.ndarray:
    """The two closed-loop poles (complex), from the polynomial."""
    return np.roots(closed_loop_polynomial(g, kp, kd)).astype(complex)


def loop_transfer(g: float, kp: float, kd: float, period: float = 0.01):
    """python-control transfer function of the open loop ``L(z) = g ((kP + kD) z - kD) / (z^2 - z)``.

    Parameters
    ----------
    g : float
        Plant gain ``-dR/dlambda`` [s] at the operating point.
    kp, kd : float
        Gains of eq. (11).
    period : float
        Controller period [s] (the sampling time of the discrete system).
    """
    import control as ct

    check_positive(period, "period")
    return ct.tf([g * (kp + kd), -g * kd], [1.0, -1.0, 0.0], period)


def control_poles(g: float, kp: float, kd: float, period: float = 0.01) -> np.ndarray:
    """Closed-loop poles of ``feedback(L, 1)`` computed by python-control."""
    import control as ct

    return np.asarray(ct.feedback(loop_transfer(g, kp, kd, period), 1).poles(), dtype=complex)


def loop_margins(g: float, kp: float, kd: float, period: float = 0.01) -> dict:
    """Gain margin (ratio), phase margin [deg] and stability margin of ``L`` (``control.stability_margins``).

    This loop's phase crossover is at the Nyquist frequency (``z = -1``, where ``L`` is real), which
    ``control.stability_margins`` (0.10.2) does not report (it returns ``gm = inf``); the gain margin
    there, ``-1 / L(-1)`` when ``L(-1) < 0``, is evaluated directly and the smaller one is kept.
    """
    import control as ct

    L = loop_transfer(g, kp, kd, period)
    with warnings.catch_warnings():
        # discrete systems: python-control notes that it falls back to a frequency-response method;
        # L's pole at z = 1 makes numpy divide by zero at DC
        warnings.simplefilter("ignore", UserWarning)
        warnings.simplefilter("ignore", RuntimeWarning)
        gm, pm, sm, wpc, wgc, _ = ct.stability_margins(L)
    at_nyquist = float(np.real(L(-1.0)))
    if at_nyquist < 0 and -1.0 / at_nyquist < gm:
        gm, wpc = -1.0 / at_nyquist, np.pi / period
    return {"gain_margin": float(gm), "phase_margin_deg": float(pm), "stability_margin": float(sm),
            "phase_crossover_rad_s": float(wpc), "gain_crossover_rad_s": float(wgc)}


def stable_region(g: float, kp_grid, kd_grid) -> np.ndarray:
    """Spectral radius of the closed loop on a (kd, kp) grid, shape (len(kd_grid), len(kp_grid)).

    Stable where it is below one. Vectorised quadratic formula (checked against python-control in
    the tests).
    """
    KP, KD = np.meshgrid(np.asarray(kp_grid, float), np.asarray(kd_grid, float))
    b = g * (KP + KD) - 1.0
    c = -g * KD
    disc = np.sqrt((b * b - 4 * c).astype(complex))
    return np.maximum(np.abs((-b + disc) / 2), np.abs((-b - disc) / 2))


def critical_gain(g: float, kd_ratio: float = 0.0, period: float = 0.01, k_max: float | None = None) -> dict:
    """Largest stable ``kP`` along the ray ``kD = kd_ratio kP``, analytically and from the root locus.

    Analytic (Jury): ``kP < 2 / (g (1 + 2 r))`` for ``r >= 0`` (the pole leaves through ``z = -1``).
    The root locus of ``g ((1 + r) z - r) / (z^2 - z)`` (python-control ``root_locus_map``) over
    ``kP`` gives the same crossing numerically.
    """
    import control as ct

    analytic = 2.0 / (g * (1.0 + 2.0 * kd_ratio)) if kd_ratio >= 0 else float("nan")
    k_max = k_max or 3.0 * (analytic if np.isfinite(analytic) else 2.0 / g)
    gains = np.linspace(0.0, k_max, 3001)[1:]
    L = ct.tf([g * (1 + kd_ratio), -g * kd_ratio], [1.0, -1.0, 0.0], period)
    rl = ct.root_locus_map(L, gains=gains)
    radius = np.max(np.abs(rl.loci), axis=1)
    out = np.flatnonzero(radius >= 1.0)
    numeric = float(gains[out[0] - 1]) if out.size and out[0] > 0 else float("nan")
    return {"analytic": analytic, "root_locus": numeric, "resolution": float(gains[1] - gains[0])}


# ----------------------------------------------------------------------------------------------
# operating points and simulation checks
# ----------------------------------------------------------------------------------------------


def _sim(model, target_time=None, target_position=None, *, velocity=FIG4_VELOCITY, start=FIG4_START, kp=None,
         kd=None, t_max=None, dt=0.001, lambda_bounds=(0.25, 3.0)):
    from ..catching.simulation import CatcherConfig, simulate_catch
    from ..timing import TimingConfig

    timing = TimingConfig(target_time=target_time, target_position=target_position, kp=kp, kd=kd,
                          lambda_min=lambda_bounds[0], lambda_max=lambda_bounds[1])
    horizon = t_max or (max(6.0, (target_time or 0.0) + 2.0))
    return simulate_catch(model, start, velocity, config=CatcherConfig(dt=dt, t_max=horizon), timing=timing)


def operating_points(model, target_time: float, *, every: int = 10, **sim_kwargs) -> dict:
    """Plant gain ``g`` along a controlled catch to ``target_time`` (default gains).

    Returns the time, remaining time ``R``, ``lambda`` and ``g = -dR/dlambda`` every ``every``
    controller periods, with the run's ``kp``, ``kd`` and largest gain ``g0``.
    """
    from ..timing import DurationPredictor

    res = _sim(model, target_time, **sim_kwargs)
    pred = DurationPredictor(model)
    idx = np.arange(0, res.t.size, int(round(res.timing["period"] / res.timing["dt"])) * every)
    rows = {"t": [], "R": [], "lambda": [], "g": []}
    for i in idx:
        lam = float(res.lam[i])
        R = pred.remaining_time(res.reference[i], lam)
        if R <= 0:
            break
        rows["t"].append(float(res.t[i]))
        rows["R"].append(R)
        rows["lambda"].append(lam)
        rows["g"].append(pred.plant_gain(res.reference[i], lam))
    return {**rows, "kp": res.timing["kp"], "kd": res.timing["kd"], "g0": res.timing["plant_gain0"],
            "catch_time": res.catch_time}


def simulate_gain_pair(model, kp: float, kd: float, target_time: float, *, n_periods: int = 8, **sim_kwargs) -> dict:
    """Run a catch with fixed gains and measure how the prediction error evolves.

    The empirical contraction ``rho_sim`` is the growth of ``|T_hat - T|`` per period over the first
    ``n_periods`` (before ``lambda`` first hits a bound), to compare with the spectral radius of the
    linear loop at the first operating point (``rho_linear_start``, lambda = 1) and at the largest
    plant gain of the catch (``rho_linear``, the verdict for the whole catch). Reversals of lambda's
    moves (larger than 0.01) in the first second count oscillation.
    """
    from ..timing import DurationPredictor, largest_plant_gain

    res = _sim(model, target_time, kp=kp, kd=kd, **sim_kwargs)
    pred = DurationPredictor(model)
    xi0 = res.reference[0]
    g0 = largest_plant_gain(pred, xi0, 0.0, target_time)
    g_start = pred.plant_gain(xi0, 1.0)
    per = int(round(res.timing["period"] / res.timing["dt"]))
    lam = res.lam[::per]
    bound_hit = np.flatnonzero(np.isclose(lam, 0.25) | np.isclose(lam, 3.0))
    n = min(n_periods, int(bound_hit[0]) if bound_hit.size else n_periods)
    # error history from the controller (recomputed from the recorded reference)
    e = np.array([res.t[i * per] + pred.remaining_time(res.reference[i * per], lam[i]) - target_time
                  for i in range(max(n, 2) + 1)])
    a0 = max(np.max(np.abs(e[:2])), 1e-15)
    a1 = max(np.max(np.abs(e[max(n - 1, 1): n + 1])), 1e-15)
    rho_sim = float((a1 / a0) ** (1.0 / max(n - 1, 1)))
    first_second = lam[: int(round(1.0 / res.timing["period"]))]
    dl = np.diff(first_second)
    # reversals of real moves only: once settled, lambda keeps correcting sub-millisecond jitter of the
    # prediction (interpolated crossing vs the 1 ms reference) by ~1e-4 per period
    dl = dl[np.abs(dl) > 1e-2]
    sign_changes = int(np.sum(np.sign(dl[1:]) * np.sign(dl[:-1]) < 0))
    rho_start = float(np.max(np.abs(closed_loop_poles(g_start, kp, kd))))
    rho_lin = float(np.max(np.abs(closed_loop_poles(g0, kp, kd))))
    return {
        "kp": kp, "kd": kd, "g_start": g_start, "g0": g0,
        "normalised": (g0 * kp, g0 * kd),
        "rho_linear": rho_lin, "rho_linear_start": rho_start, "stable_linear": rho_lin < 1.0,
        "rho_sim": rho_sim, "n_periods": int(n),
        "lambda_sign_changes_first_second": sign_changes,
        "hit_bounds": bool(bound_hit.size),
        "catch_time": res.catch_time, "catch_time_error": res.catch_time - target_time,
        "lambda": res.lam[::per].tolist(), "t": res.t[::per].tolist(),
    }


# ----------------------------------------------------------------------------------------------
# duration-prediction benchmark
# ----------------------------------------------------------------------------------------------


def _reference_model_time(rhs, xi, lam, p, v, h=0.001, horizon=30.0):
    """Accurate model time to the thresholds (RK4 at 1 ms with interpolation) for the error column."""
    from ..timing import _first_crossing

    x, prev = np.asarray(xi, float), None
    half = x.size // 2
    for i in range(int(horizon / h)):
        k1 = rhs(x)
        a, b = np.array([np.linalg.norm(x[:half])]), np.array([np.linalg.norm(k1[:half])])
        hit = _first_crossing(a, b, lam, p, v, prev)
        if hit is not None:
            return 0.0 if prev is None else (i - 1 + hit[1]) * h
        prev = (a[0], b[0])
        k2 = rhs(x + 0.5 * h * k1)
        k3 = rhs(x + 0.5 * h * k2)
        k4 = rhs(x + h * k3)
        x = x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
    return horizon


def _cvodes_model_time(model, step: float, chunk: int):
    """Peer: CasADi's CVODES integrator on the same sample grid, chunk by chunk (no events in CasADi)."""
    import casadi as ca

    from ..gmm import gmr_function
    from ..timing import _first_crossing

    d = model.n_dims
    x = ca.MX.sym("x", d)
    f = gmr_function(model.gmm, d, 1)
    grid = step * np.arange(1, chunk + 1)
    integ = ca.integrator("pred", "cvodes", {"x": x, "ode": f(x)}, 0.0, grid, {"abstol": 1e-10, "reltol": 1e-8})
    half = d // 2

    def model_time(xi, lam=1.0, horizon=30.0):
        x0, prev = np.asarray(xi, float), None
        for c in range(int(np.ceil(horizon / (step * chunk)))):
            X = np.hstack([x0[:, None], np.asarray(integ(x0=x0)["xf"])])  # (d, chunk + 1)
            a = np.linalg.norm(X[:half, :-1], axis=0)
            b = np.linalg.norm(model.predict(X[:, :-1].T)[:, :half], axis=1)
            hit = _first_crossing(a, b, lam, 0.01, 0.02, prev)
            if hit is not None:
                j, theta = hit
                return ((c * chunk + j - 1) + theta) * step if (j or prev is not None) else 0.0
            prev, x0 = (a[-1], b[-1]), X[:, -1]
        return horizon

    return model_time


def bench_duration_prediction(model=None, *, n_states: int = 20, repeats: int = 3, seed: int = 0,
                              step: float = 0.02) -> dict:
    """Time one duration prediction per back-end on the same start states; JSON-ready.

    The states are the first relative states of catches from random object starts and velocities
    (the longest predictions of a catch). Back-ends: ``generic`` (RK4 calling ``DSModel.predict``
    per stage, the peer), ``casadi_cvodes`` (CasADi's CVODES integrator on the same sample grid,
    adaptive, a second peer), ``numpy`` (specialised single-state GMR), ``casadi`` (SX ``mapaccum``
    chunk on CasADi's virtual machine), ``c`` (the same chunk as compiled generated C) and ``c``
    with shorter and longer chunks. Each
    time is the best of ``repeats`` passes over all states, divided by the number of states; all
    run on one thread. Ratios are against the fastest back-end measured in the same run.
    """
    from ..catching.grid import default_catching_model
    from ..timing import DurationPredictor

    model = model or default_catching_model(2)
    rng = np.random.default_rng(seed)
    half = model.n_dims // 2
    starts = rng.uniform(-0.3, 0.3, size=(n_states, half)) + np.r_[0.0, 0.4][:half]
    vels = rng.uniform(-0.3, 0.3, size=(n_states, half))
    states = np.hstack([starts, vels])
    preds = {}
    build = {}
    for method in ("numpy", "casadi", "c"):
        t0 = time.perf_counter()
        try:
            preds[method] = DurationPredictor(model, method=method, step=step)
        except Exception as exc:  # no compiler: report and go on with the others
            build[method] = f"unavailable: {exc}"
            continue
        build[method] = time.perf_counter() - t0
    ref_rhs = preds["numpy"].rhs

    def generic(xi):
        f = (lambda x: model.predict(x[None])[0])  # noqa: E731 - the peer: the public batch API per stage
        from ..timing import _first_crossing

        x, prev, h = np.asarray(xi, float), None, step
        for i in range(int(30.0 / h)):
            k1 = f(x)
            a, b = np.array([np.linalg.norm(x[:half])]), np.array([np.linalg.norm(k1[:half])])
            hit = _first_crossing(a, b, 1.0, 0.01, 0.02, prev)
            if hit is not None:
                return 0.0 if prev is None else (i - 1 + hit[1]) * h
            prev = (a[0], b[0])
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            k4 = f(x + h * k3)
            x = x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
        return 30.0

    cvodes = _cvodes_model_time(model, step, preds["numpy"].chunk)
    variants = {}
    if "c" in preds:  # the chunk length trades wasted steps past the crossing against call overhead
        for chunk in (16, 48):
            variants[f"c_chunk{chunk}"] = DurationPredictor(model, method="c", step=step, chunk=chunk).model_time
    truth = np.array([_reference_model_time(ref_rhs, s, 1.0, 0.01, 0.02) for s in states])
    methods = {"generic": generic, "casadi_cvodes": cvodes, **{m: p.model_time for m, p in preds.items()}, **variants}
    rows = {}
    for name, fn in methods.items():
        sub = states if name not in ("generic", "casadi_cvodes") else states[: max(3, n_states // 4)]  # slow peers
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            vals = [fn(s) for s in sub]
            best = min(best, time.perf_counter() - t0)
        err = np.abs(np.array(vals) - truth[: len(sub)])
        rows[name] = {"ms_per_prediction": 1e3 * best / len(sub), "n_states": len(sub),
                      "max_abs_error_ms": 1e3 * float(err.max()), "median_abs_error_ms": 1e3 * float(np.median(err))}
    fastest = min(rows, key=lambda k: rows[k]["ms_per_prediction"])
    for row in rows.values():
        row["ratio_to_fastest"] = row["ms_per_prediction"] / rows[fastest]["ms_per_prediction"]
    chosen = DurationPredictor(model, step=step).method
    return {
        "model_dims": model.n_dims, "n_components": model.n_components, "step": step,
        "mean_predicted_time_s": float(truth.mean()), "max_predicted_time_s": float(truth.max()),
        "methods": rows, "build_s": build, "fastest": fastest, "auto_method": chosen,
        "auto_ms_per_prediction": rows[chosen]["ms_per_prediction"],
        "requirement_ms": 1.0, "meets_requirement": rows[chosen]["ms_per_prediction"] <= 1.0,
        "speedup_auto_vs_generic": rows["generic"]["ms_per_prediction"] / rows[chosen]["ms_per_prediction"],
        "timing": f"best of {repeats} passes, single thread",
    }


# ----------------------------------------------------------------------------------------------
# Fig. 4
# ----------------------------------------------------------------------------------------------


def fig4_catch_time(model, targets=(2.5, 3.0, 3.5)):
    """Fig. 4(a)-(b): the unmodified catch, then catches at the desired times (1 ms simulation step)."""
    from ..catching.simulation import CatcherConfig, simulate_catch

    runs = [("unmodified", None, simulate_catch(model, FIG4_START, FIG4_VELOCITY,
                                                config=CatcherConfig(dt=0.001, t_max=max(targets) + 1.5)))]
    for T in targets:
        runs.append((f"T = {T:g} s", T, _sim(model, T, t_max=max(targets) + 1.5)))
    return runs


def fig4_catch_point(model, target=(0.6, 0.4), speeds=(0.15, 0.2, 0.25, 0.3)):
    """Fig. 4(c)-(d): same start, several object speeds, caught at the desired position."""
    return [(s, _sim(model, target_position=tuple(target), velocity=(s, 0.0), t_max=6.0)) for s in speeds]


# ----------------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------------


def write_timing_report(out_dir="analysis/timing", model=None, *, bench: bool = True) -> dict:
    """Write ``timing_report.md``, ``timing_report.json`` and the PNG figures into ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import control as ct
    import matplotlib.pyplot as plt

    from ..catching.grid import default_catching_model
    from ..plotting import save_figure
    from ..timing import DEFAULT_NORMALISED_GAINS

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model = model or default_catching_model(2)
    report = {}
    md = ["# Timing loop: catch-time and catch-point control (paper §3.2, Fig. 4)", "",
          "Generated by `seds-opt timing-report`. Model: the shipped 2-D catching model "
          f"(`catching_2d.json`, K = {model.n_components}). Catch time = first sample of the 1 ms "
          "simulation at which the *physical* relative state has |Δx| < 1 cm and |Δẋ| < 2 cm/s "
          "(so it is quantised to 1 ms); the controller runs every 10 ms. Gains are chosen at run time "
          "(kP = 1/g0 from the first state, below), so nothing here is tuned to one model file.", "",
          "Regenerate: `seds-opt timing-report --out analysis/timing` (this report, its JSON and PNGs); "
          "benchmark alone: `seds-opt bench timing`; tests: `pytest tests/test_timing.py`.", ""]

    # --- Fig. 4(a)-(b)
    runs = fig4_catch_time(model)
    rows = []
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for label, T, r in runs:
        dist = np.linalg.norm(r.object - r.catcher, axis=1)
        axes[0].plot(r.t, dist, label=f"{label}: caught {r.catch_time:.3f} s")
        if T is not None:
            axes[1].plot(r.t, r.lam, label=label)
            axes[0].axvline(T, ls=":", c="grey", lw=0.8)
        rows.append({"case": label, "desired": T, "paper": PAPER_FIG4.get(T), "catch_time": r.catch_time,
                     "error_ms": None if T is None else 1e3 * (r.catch_time - T),
                     "lambda": None if r.timing is None else r.timing["lambda"],
                     "kp": None if r.timing is None else r.timing["kp"],
                     "contact_relative_speed": r.contact_relative_speed})
    axes[0].set(xlabel="t [s]", ylabel="|object - catcher| [m]", title="Fig. 4(a): distance", yscale="log")
    axes[0].legend(fontsize=8)
    axes[1].set(xlabel="t [s]", ylabel="lambda", title="Fig. 4(b): temporal scaling")
    axes[1].legend(fontsize=8)
    save_figure(fig, out / "fig4ab_catch_time.png")
    report["fig4_catch_time"] = rows
    md += ["## Fig. 4(a)-(b): catch at a desired time", "",
           f"Object from {FIG4_START} m at {FIG4_VELOCITY} m/s, catcher at the origin at rest.", "",
           "| case | desired [s] | paper caught [s] | ours caught [s] | error [ms] | final λ | kP (auto) |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        desired = "-" if r["desired"] is None else f"{r['desired']:g}"
        paper = "-" if r["paper"] is None else f"{r['paper']:.2f}"
        err = "-" if r["error_ms"] is None else f"{r['error_ms']:+.1f}"
        lam = "-" if r["lambda"] is None else f"{r['lambda']:.3f}"
        kp = "-" if r["kp"] is None else f"{r['kp']:.3f}"
        md.append(f"| {r['case']} | {desired} | {paper} | {r['catch_time']:.3f} | {err} | {lam} | {kp} |")
    md += ["", "![Fig. 4(a)-(b)](fig4ab_catch_time.png)", ""]
    # targets at and beyond the lambda bounds, relative to the unmodified catch (not to one model file)
    t0 = runs[0][2].catch_time
    hard = []
    for label, T in (("fast (near lambda_max = 3)", round(0.42 * t0, 3)), ("too early", round(0.2 * t0, 3)),
                     ("too late (beyond lambda_min = 0.25)", round(5.0 * t0, 3))):
        r = _sim(model, T, t_max=min(5.0 * t0 + 1.0, max(T, 4.0 * t0) + 1.0))
        hard.append({"case": label, "desired": T, "catch_time": r.catch_time,
                     "predicted": r.timing["predicted_catch_time"], "lambda": r.timing["lambda"],
                     "reached_target": r.timing["feasible"], "saturated": r.timing["saturated"]})
    report["hard_targets"] = hard
    md += ["Targets near and beyond the λ bounds (the law clips λ; nothing diverges). 'reference' is the last "
           "prediction with time left, i.e. when the reference reached the thresholds:", "",
           "| case | desired [s] | reference [s] | physical catch [s] | final λ | reached target | λ at a bound |",
           "|---|---|---|---|---|---|---|"]
    for r in hard:
        md.append(f"| {r['case']} | {r['desired']:.3f} | {r['predicted']:.3f} | {r['catch_time']:.3f} | "
                  f"{r['lambda']:.3f} | {r['reached_target']} | {r['saturated']} |")
    md += ["", "At λ near 3 the tracker's 20 m/s² limit, not the timing loop, sets the physical catch time: it "
           "lags the reference.", ""]

    # --- Fig. 4(c)-(d)
    pruns = fig4_catch_point(model)
    prow = []
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for s, r in pruns:
        axes[0].plot(r.catcher[:, 0], r.catcher[:, 1], label=f"catcher, object {s:g} m/s")
        axes[0].plot(r.object[:, 0], r.object[:, 1], c="grey", lw=0.6)
        axes[1].plot(r.t, r.lam, label=f"{s:g} m/s")
        prow.append({"speed": s, "target_time": r.timing["target_time"], "catch_time": r.catch_time,
                     "catch_position": None if r.catch_position is None else r.catch_position.tolist(),
                     "position_error_mm": None if r.timing["catch_position_error"] is None
                     else 1e3 * r.timing["catch_position_error"], "lambda": r.timing["lambda"]})
    axes[0].plot(*pruns[0][1].timing["target_position"], "k*", ms=12, label="desired catch point")
    axes[0].set(xlabel="x [m]", ylabel="y [m]", title="Fig. 4(c): paths (grey: object)", aspect="equal",
                xlim=(-0.05, 0.8), ylim=(-0.05, 0.5))
    axes[0].legend(fontsize=7)
    axes[1].set(xlabel="t [s]", ylabel="lambda", title="Fig. 4(d): temporal scaling")
    axes[1].legend(fontsize=8)
    save_figure(fig, out / "fig4cd_catch_point.png")
    report["fig4_catch_point"] = prow
    tgt = pruns[0][1].timing["target_position"]
    md += ["## Fig. 4(c)-(d): catch at a desired position", "",
           f"Same start, object along +x at several speeds, desired catch point {tuple(tgt)} m. The target "
           "time is re-derived every period from the measured object state (closest approach of the "
           "predicted path).", "",
           "| object speed [m/s] | target time [s] | caught [s] | catch position [m] | position error [mm] | final λ |",
           "|---|---|---|---|---|---|"]
    for r in prow:
        pos = "-" if r["catch_position"] is None else "(" + ", ".join(f"{v:.4f}" for v in r["catch_position"]) + ")"
        err = "-" if r["position_error_mm"] is None else f"{r['position_error_mm']:.2f}"
        md.append(f"| {r['speed']:g} | {r['target_time']:.3f} | {r['catch_time']:.3f} | {pos} | {err} | "
                  f"{r['lambda']:.3f} |")
    md += ["", "![Fig. 4(c)-(d)](fig4cd_catch_point.png)", ""]

    # --- plant gain along catches
    fig, ax = plt.subplots(figsize=(6, 4))
    ops = {}
    for T in (2.5, 3.0, 3.5):
        op = operating_points(model, T)
        ops[T] = op
        ax.plot(op["t"], op["g"], label=f"T = {T} s (g0 = {op['g0']:.2f} s)")
        ax.plot(op["t"], np.array(op["R"]) / np.array(op["lambda"]), ":", c="grey", lw=0.8)
    ax.set(xlabel="t [s]", ylabel="plant gain g = -dR/dλ [s]", title="operating points along the catch "
           "(dotted: R/λ)")
    ax.legend(fontsize=8)
    save_figure(fig, out / "plant_gain.png")
    report["operating_points"] = {str(T): {k: v for k, v in op.items()} for T, op in ops.items()}
    g0 = ops[3.0]["g0"]
    kp0, kd0 = ops[3.0]["kp"], ops[3.0]["kd"]
    md += ["## Loop model and operating points", "",
           "Linearised loop (module docstring of `seds_opt.analysis.timing_gains`): plant = static gain "
           "−g with g = −∂R/∂λ ≈ R/λ, controller C(z) = ((kP+kD) z − kD)/(z(z−1)), closed-loop polynomial "
           "z² + (g(kP+kD) − 1) z − g kD. Stable iff kP > 0, g kD > −1, g(kP + 2kD) < 2 (Jury).", "",
           "g is largest at the start of the catch and falls to 0 at the catch:", "",
           "| target T [s] | g at start [s] | g0 used for the gains [s] | kP = 1/g0 | g at mid-catch [s] |",
           "|---|---|---|---|---|"]
    for T, op in ops.items():
        mid = op["g"][len(op["g"]) // 2] if op["g"] else float("nan")
        md.append(f"| {T} | {op['g'][0]:.3f} | {op['g0']:.3f} | {op['kp']:.3f} | {mid:.3f} |")
    md += ["", "![plant gain](plant_gain.png)", ""]

    # --- region, root locus, margins
    kp_grid = np.linspace(0.0, 3.6 / g0, 289)
    kd_grid = np.linspace(-2.0 / g0, 1.5 / g0, 281)
    rho = stable_region(g0, kp_grid, kd_grid)
    # python-control cross-check of the grid on a few points
    check_pts = [(0.5 / g0, 0.1 / g0), (1.0 / g0, 0.0), (2.5 / g0, 0.0), (1.0 / g0, 0.7 / g0), (0.3 / g0, -1.2 / g0)]
    max_dev = max(float(abs(np.max(np.abs(control_poles(g0, a, b))) - np.max(np.abs(closed_loop_poles(g0, a, b)))))
                  for a, b in check_pts)
    # pairs well inside / outside at both g(lambda = 1) and g0 (g grows by g0 / g_start while lambda
    # settles), so the first periods and the whole catch get the same verdict
    pairs = [("deadbeat at g0 (default)", 1.0, 0.0), ("inside, with D", 0.6, 0.3), ("inside, negative D", 1.2, -0.3),
             ("outside: kP too large", 3.2, 0.0), ("outside: kD too large", 0.8, 1.3),
             ("outside: kD too negative", 0.5, -1.8)]
    sims = []
    for name, a, b in pairs:
        gs = simulate_gain_pair(model, a / g0, b / g0, 3.0)
        gs["name"] = name
        sims.append(gs)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    cs = axes[0].contourf(kp_grid * g0, kd_grid * g0, np.minimum(rho, 1.5), levels=np.linspace(0, 1.5, 16),
                          cmap="viridis")
    axes[0].contour(kp_grid * g0, kd_grid * g0, rho, levels=[1.0], colors="r")
    fig.colorbar(cs, ax=axes[0], label="spectral radius at g0")
    for s in sims:
        ok = s["rho_sim"] < 1 and s["lambda_sign_changes_first_second"] < 6
        axes[0].plot(s["kp"] * g0, s["kd"] * g0, "o" if ok else "x", c="w" if ok else "r", ms=9, mew=2)
    axes[0].set(xlabel="g0 kP", ylabel="g0 kD", title="stable region (red: |z| = 1); o/x: simulations")
    for s in sims:
        ax = axes[1] if s["stable_linear"] else axes[2]
        ax.plot(s["t"], s["lambda"], label=f"{s['name']}", lw=1)
    for ax, kind in ((axes[1], "inside"), (axes[2], "outside")):
        ax.set(xlabel="t [s]", ylabel="lambda", xlim=(0, 2.5), title=f"lambda, gain pairs {kind} the region (T = 3 s)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, out / "stable_region.png")
    # root locus (P only) at g0 and at half of it
    fig, ax = plt.subplots(figsize=(7, 6))
    gains = np.linspace(0, 3.0 / g0, 601)
    for ratio, marker in ((0.0, "."), (0.3, "+"), (-0.5, "x")):
        for gg, col in ((g0, "C0"), (0.5 * g0, "C1")):
            L = ct.tf([gg * (1 + ratio), -gg * ratio], [1.0, -1.0, 0.0], 0.01)
            rl = ct.root_locus_map(L, gains=gains)
            ax.plot(rl.loci.real.ravel(), rl.loci.imag.ravel(), marker, c=col, ms=3, alpha=0.6,
                    label=f"kD = {ratio:g} kP, g = {gg:.2f} s")
    th = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(th), np.sin(th), "k", lw=0.8)
    ax.set(xlabel="Re z", ylabel="Im z", aspect="equal", xlim=(-3.2, 1.3), ylim=(-1.3, 1.3),
           title="closed-loop poles for kP in [0, 3/g0] (python-control root_locus_map)")
    ax.legend(fontsize=7, loc="lower left")
    save_figure(fig, out / "root_locus.png")
    crit = [critical_gain(g0, r) for r in (0.0, 0.3)]
    margins = {"default_at_g0": loop_margins(g0, kp0, kd0), "default_at_half_g0": loop_margins(0.5 * g0, kp0, kd0),
               "default_at_tenth_g0": loop_margins(0.1 * g0, kp0, kd0)}
    report.update({"g0": g0, "default_gains": {"kp": kp0, "kd": kd0, "normalised": DEFAULT_NORMALISED_GAINS},
                   "margins": margins, "critical_kp": crit, "python_control_vs_analytic_max_dev": max_dev,
                   "gain_pairs": [{k: v for k, v in s.items() if k not in ("lambda", "t")} for s in sims]})
    md += ["## Stable gain region, root locus, margins", "",
           f"At the largest plant gain of the T = 3 s catch, g0 = {g0:.3f} s (grid poles agree with "
           f"`control.feedback(L, 1).poles()` to {max_dev:.1e}).", "",
           "![stable region](stable_region.png)", "",
           "Simulations with fixed gains (T = 3 s; ρ_lin: spectral radius of the linear loop at g0 and at the "
           "first operating point, λ = 1; ρ_sim: measured growth of |T̂ − T| per period over the first 8 "
           "periods, before λ hits a bound; reversals: sign changes of λ's moves larger than 0.01):", "",
           "| pair | g0 kP | g0 kD | ρ_lin at g0 / at start | linear verdict | ρ_sim | λ reversals in 1st s | "
           "hit λ bounds | catch error [ms] |", "|---|---|---|---|---|---|---|---|---|"]
    for s in sims:
        md.append(f"| {s['name']} | {s['normalised'][0]:.2f} | {s['normalised'][1]:.2f} | "
                  f"{s['rho_linear']:.3f} / {s['rho_linear_start']:.3f} | "
                  f"{'stable' if s['stable_linear'] else 'UNSTABLE'} | {s['rho_sim']:.3f} | "
                  f"{s['lambda_sign_changes_first_second']} | {s['hit_bounds']} | "
                  f"{1e3 * s['catch_time_error']:+.1f} |")
    md += ["", "![root locus](root_locus.png)", "",
           f"Largest stable kP at g0 (P only): analytic 2/g0 = {crit[0]['analytic']:.4f}, root locus "
           f"{crit[0]['root_locus']:.4f}; with kD = 0.3 kP: {crit[1]['analytic']:.4f} vs {crit[1]['root_locus']:.4f}.",
           "", "Margins of the default loop (python-control `stability_margins`):", "",
           "| operating point | gain margin | phase margin [deg] |", "|---|---|---|"]
    for k, m in margins.items():
        md.append(f"| {k} | {m['gain_margin']:.2f} | {m['phase_margin_deg']:.1f} |")
    md += ["", "### The paper's claim: stable for every positive kP", "",
           "* It holds for the continuous-time law (λ' = kP (T̂ − T) gives the pole −g kP < 0 for every kP > 0) "
           "and for the sampled law near the end of a catch, where g → 0 so g kP < 2 eventually for any kP.",
           f"* It fails for the sampled law at the start of a catch: with kD = 0 the pole is z = 1 − g kP, outside "
           f"the unit circle for kP > 2/g ({2 / g0:.3f} here at g0 = {g0:.2f} s). Slow-down targets raise g as "
           "1/λ², so the limit shrinks for later targets. Outside, λ oscillates (bang-bang between its bounds) "
           "until the shrinking g re-enters the region; the bounds keep it from diverging.",
           "* With a D term the region is the triangle kP > 0, g kD > −1, g(kP + 2kD) < 2: a large positive "
           "kD destabilises even a small kP.", "",
           "Default gains: kP = 1/g0, kD = 0, with g0 computed at run time from the first state "
           "(`seds_opt.timing.largest_plant_gain`): deadbeat at g0, gain margin 2, phase margin 60°, and a "
           "real dominant pole 1 − g/g0 later in the catch (no oscillation).", ""]

    # --- benchmark
    if bench:
        b = bench_duration_prediction(model)
        report["prediction_benchmark"] = b
        md += ["## Duration prediction benchmark", "",
               f"One prediction from the first state of {b['methods']['numpy']['n_states']} random catches "
               f"(mean predicted time {b['mean_predicted_time_s']:.2f} s), RK4 step {b['step']} s, single thread; "
               "error against RK4 at 1 ms.", "",
               "| method | ms / prediction | ratio to fastest | max error [ms] |", "|---|---|---|---|"]
        for name, row in b["methods"].items():
            md.append(f"| {name} | {row['ms_per_prediction']:.3f} | {row['ratio_to_fastest']:.1f} | "
                      f"{row['max_abs_error_ms']:.3f} |")
        md += ["", f"Chosen (`method='auto'`): **{b['auto_method']}**, {b['auto_ms_per_prediction']:.3f} ms per "
               f"prediction (requirement ≤ 1 ms: {'met' if b['meets_requirement'] else 'NOT met'}).", ""]
    md += ["## Limits", "",
           "* The catch time is controlled through the *reference*; the physical catch follows it because the "
           "tracker's feed-forward is the exact change of the scaled desired velocity. When the tracker saturates "
           "(λ near 3 from far away: 20 m/s² limit) the physical catch lags the reference (table of hard "
           "targets above).",
           "* With measurement noise the simulator's per-step measurements at a 1 ms step are much noisier than a "
           "camera's at 90 Hz, and the catch-point target time inherits the velocity noise (smoothed per period, "
           "`TimingConfig.target_smoothing`); ±10 ms is shown noise-free only.",
           "* The duration prediction samples the path every 20 ms of model time and interpolates both tests "
           "linearly; a window in which both tests hold that is shorter than that and invisible in the "
           "interpolation would be missed (the benchmark's error column bounds it on random starts).", ""]
    (out / "timing_report.md").write_text("\n".join(md) + "\n")
    (out / "timing_report.json").write_text(json.dumps(report, indent=1, default=_json_default) + "\n")
    return report


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
