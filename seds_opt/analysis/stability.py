"""Stability analysis of a learned dynamical system, with evidence a reviewer can check.

Five parts, each reported separately and combined into one verdict:

1. the sufficient condition per component with the model's own ``P`` (``model.lyapunov``; the
   identity for classic SEDS): eigenvalues of ``P^-1/2 (A_k^T P + P A_k)/2 P^-1/2`` (of
   ``(A_k + A_k^T)/2`` when ``P = I``), the margin and the ``b_k + A_k xi*`` residual;
2. the Lyapunov function ``V = (xi - xi*)^T P (xi - xi*)``: ``V_dot = 2 (xi - xi*)^T P f(xi)`` on dense samples of
   the region that matters (the GMM's support enlarged, plus far-away shells), the worst ratio
   ``V_dot / V`` (a decay-rate bound where it is negative) and every sample with ``V_dot >= 0``;
3. the linearisation at the attractor (Jacobian by CasADi AD), its eigenvalues, the quadratic
   Lyapunov function of ``control.lyap`` (``J^T P + P J = -Q``) with its residual, and the largest
   sublevel set ``{e^T P e < c}`` on which the sampled ``d/dt (e^T P e)`` is negative;
4. rollouts from a grid over (and beyond) the region: how many converge, and the worst time;
5. models in the original toolbox's ``.mat`` layout are imported by :meth:`DSModel.from_mat`.

A model is ``stable`` in the report when the condition holds, no sample has ``V_dot >= 0`` away
from the attractor, every rollout converges and the Lyapunov residual is below ``1e-9``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._io import write_bytes, write_text
from .._validation import check_int, check_positive
from ..certify import (
    CONSISTENCY_TOLERANCE,
    _batch_field,
    certify,
    consistency_residual,
    lyapunov_rate_eigenvalues,
)
from ..exceptions import InvalidTypeError, InvalidValueError
from ..model import DSModel
from ..rollout import converge_adaptive

__all__ = ["StabilityReport", "analyze_model", "analysis_region", "write_report", "render_report",
           "attractor_jacobian", "analyze_models", "analyze_and_render", "write_stability_summary"]

LYAP_RESIDUAL_TOL = 1e-9


#: Components with a smaller prior do not widen the analysis region (see :func:`analysis_region`)
REGION_MIN_PRIOR = 0.005


def analysis_region(model: DSModel, enlarge: float = 0.5, min_prior: float = REGION_MIN_PRIOR) -> np.ndarray:
    """Box covering the GMM's input support (means +- 3 std) and the attractor, enlarged.

    Components with a prior below ``min_prior`` (0.5 % of the mixture's mass) are left out of the box
    (the heaviest component always counts). A fit can leave a component that no data needs at its
    prior's lower bound with a covariance that nothing constrains: GShape's benchmark model has one at
    prior 0.001 with a standard deviation of 113 000 mm, which made the box +-680 000 mm wide for data
    within +-110 mm, its phase portrait unreadable and its rollouts (from up to 10^6 mm) 630 s long.
    The field far away is still examined: the V_dot shells reach 1000 times the box's half-diagonal.

    Parameters
    ----------
    model : DSModel
    enlarge : float
        Fraction of the box's span added on each side.
    min_prior : float
        Smallest prior of a component that counts.

    Returns
    -------
    bounds : ndarray of shape (d, 2)
        Lower and upper bound per dimension.
    """
    d = model.n_dims
    priors = model.gmm.priors
    use = priors >= min(float(min_prior), float(priors.max()))
    mu = model.gmm.means[use, :d]
    sd = np.sqrt(np.diagonal(model.gmm.covariances[use, :d, :d], axis1=1, axis2=2))
    lo = np.minimum((mu - 3 * sd).min(0), model.attractor)
    hi = np.maximum((mu + 3 * sd).max(0), model.attractor)
    span = np.maximum(hi - lo, 1e-9)
    return np.column_stack([lo - enlarge * span, hi + enlarge * span])


def attractor_jacobian(model: DSModel) -> np.ndarray:
    """Jacobian of the learned field at the attractor, by CasADi automatic differentiation."""
    import casadi as ca

    from ..gmm import gmr_function

    # expanded to SX: for one state the scalar graph differentiates ~3x faster than the MX one
    # (31 s -> 11 s for a K = 64, d = 45 model)
    f = gmr_function(model.gmm, model.n_dims, 1).expand()
    x = ca.SX.sym("x", model.n_dims)
    jacobian = ca.Function("field_jacobian", [x], [ca.jacobian(f(x), x)])
    return np.asarray(jacobian(model.attractor))


@dataclass(frozen=True)
class StabilityReport:
    """Result of :func:`analyze_model` (see the module docstring for the five parts)."""

    stable: bool
    reasons: tuple
    sym_eigenvalues: np.ndarray  # (K, d)
    margin: float
    b_residuals: np.ndarray  # (K,)
    failing_components: tuple
    region: np.ndarray  # (d, 2)
    n_vdot_samples: int
    vdot_positive_samples: int
    vdot_positive_points: np.ndarray  # (m, d), at most 1000
    worst_vdot_ratio: float
    jacobian: np.ndarray  # (d, d)
    jacobian_eigenvalues: np.ndarray  # (d,)
    lyap_P: np.ndarray
    lyap_residual: float
    quadratic_region_level: float
    quadratic_region_radius: float
    rollout_starts: np.ndarray
    rollouts_converged: np.ndarray
    rollout_time_to_converge: np.ndarray
    rollout_tolerance: float
    extra: dict = field(default_factory=dict)

    @property
    def max_sym_eigenvalue(self) -> float:
        """Largest symmetric-part eigenvalue over all components."""
        return float(np.max(self.sym_eigenvalues))

    def to_dict(self) -> dict:
        """JSON-ready summary with the fields scripts read."""
        t = self.rollout_time_to_converge
        return {
            "stable": self.stable,
            "reasons": list(self.reasons),
            "max_sym_eigenvalue": self.max_sym_eigenvalue,
            "sym_eigenvalues": self.sym_eigenvalues.tolist(),
            "margin": self.margin,
            "max_b_residual": float(np.max(self.b_residuals)),
            "failing_components": list(self.failing_components),
            "vdot_samples": self.n_vdot_samples,
            "vdot_positive_samples": self.vdot_positive_samples,
            "worst_vdot_over_v": self.worst_vdot_ratio,
            "jacobian_eigenvalues": [[float(v.real), float(v.imag)] for v in self.jacobian_eigenvalues],
            "lyap_residual": self.lyap_residual,
            "quadratic_region_level": self.quadratic_region_level,
            "quadratic_region_radius": self.quadratic_region_radius,
            "rollouts": int(self.rollouts_converged.size),
            "rollouts_converged": int(np.sum(self.rollouts_converged)),
            "worst_time_to_converge": float(np.max(t)) if t.size else 0.0,
            "region": self.region.tolist(),
            **self.extra,
        }


def _shell_samples(rng, d, radii, n_per_radius, center):
    out = []
    for r in radii:
        u = rng.normal(size=(n_per_radius, d))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        out.append(center + r * u)
    return np.vstack(out)


def _grid(bounds: np.ndarray, n_per_dim: int) -> np.ndarray:
    axes = [np.linspace(lo, hi, n_per_dim) for lo, hi in bounds]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, bounds.shape[0])


def analyze_model(
    model: DSModel,
    *,
    margin: float = 0.0,
    region=None,
    n_samples: int = 40_000,
    n_rollouts: int = 100,
    rollout_tol: float | None = None,
    random_state: int = 0,
) -> StabilityReport:
    """Analyse the stability of ``model`` with its own Lyapunov function (see the module docstring).

    Parameters
    ----------
    model : DSModel
    margin : float
        Required ``max eig(P^-1/2 (A_k^T P + P A_k)/2 P^-1/2) <= -margin`` (0: strictly negative);
        with ``P = I`` that is ``max eig((A_k + A_k^T)/2)``.
    region : array-like of shape (d, 2), optional
        Box of interest; default :func:`analysis_region`.
    n_samples : int
        Samples of ``V_dot`` in the box (a grid in 2-D, uniform random otherwise), plus as many
        again on shells of 2, 10, 100 and 1000 times the box's half-diagonal.
    n_rollouts : int
        Rollout starts: a grid over the box enlarged by half its size (2-D and 3-D), random
        otherwise, plus far-shell starts.
    rollout_tol : float, optional
        Distance to the attractor that counts as converged (default 1e-3 times the box diagonal).
    random_state : int

    Returns
    -------
    StabilityReport
    """
    if not isinstance(model, DSModel):
        raise InvalidTypeError(f"model must be a DSModel, got {type(model).__name__}")
    margin = check_positive(margin, "margin", allow_zero=True)
    n_samples = check_int(n_samples, "n_samples", minimum=100)
    n_rollouts = check_int(n_rollouts, "n_rollouts", minimum=1)
    rng = np.random.default_rng(random_state)
    d, xs = model.n_dims, model.attractor
    bounds = analysis_region(model) if region is None else np.asarray(region, dtype=float)
    if bounds.shape != (d, 2) or not np.all(bounds[:, 1] > bounds[:, 0]):
        raise InvalidValueError(f"region must have shape ({d}, 2) with lower < upper bounds, got {bounds.tolist()}")
    reasons = []

    # 1. the condition with the model's own P
    PL = np.asarray(model.lyapunov)
    cert = certify(model, None, margin=margin)
    eigs = lyapunov_rate_eigenvalues(model.A, PL)
    reasons += list(cert.reasons)

    # 2. V = (xi - xi*)^T P (xi - xi*) on dense samples
    half_diag = 0.5 * float(np.linalg.norm(bounds[:, 1] - bounds[:, 0]))
    if d == 2:
        inner = _grid(bounds, int(np.sqrt(n_samples)))
    else:
        inner = rng.uniform(bounds[:, 0], bounds[:, 1], size=(n_samples, d))
    shells = _shell_samples(rng, d, [2 * half_diag, 10 * half_diag, 100 * half_diag, 1000 * half_diag],
                            max(1, n_samples // 4), xs)
    S = np.vstack([inner, shells])
    E = S - xs
    V = np.einsum("ni,ij,nj->n", E, PL, E)
    keep = np.sum(E * E, axis=1) > (1e-6 * half_diag) ** 2  # away from the attractor: V_dot/V well defined
    S, E, V = S[keep], E[keep], V[keep]
    F = model.predict(S)
    Vdot = 2.0 * np.einsum("ni,ij,nj->n", E, PL, F)
    ratio = Vdot / V
    pos = Vdot >= 0
    if np.any(pos):
        reasons.append(f"V_dot >= 0 at {int(pos.sum())} of {V.size} samples (worst V_dot/V = {ratio.max():.3g})")
    structure = {"structure": model.structure}
    if model.structure == "second_order":
        # consistency measured on the same samples as V_dot, not taken from the gains' form
        consistency = consistency_residual(model, S, F)
        structure.update(consistency_residual=consistency, position_gain_deviation=model.position_gain_deviation)
        if not consistency <= CONSISTENCY_TOLERANCE:
            reasons.append(f"second-order model: its position outputs differ from x_dot by {consistency:.3g} "
                           f"(relative) on the samples > {CONSISTENCY_TOLERANCE:g}")

    # 3. linearisation at the attractor and control.lyap
    import control as ct

    J = attractor_jacobian(model)
    jeig = np.linalg.eigvals(J)
    Q = np.eye(d)
    lyap_residual = float("inf")
    P = np.full((d, d), np.nan)
    level, radius = 0.0, 0.0
    if np.all(jeig.real < 0):
        P = np.asarray(ct.lyap(J.T, Q))  # python-control solves A X + X A^T + Q = 0: pass J^T
        lyap_residual = float(np.linalg.norm(J.T @ P + P @ J + Q) / np.linalg.norm(Q))
        VP = np.einsum("ni,ij,nj->n", E, P, E)
        VPdot = 2.0 * np.einsum("ni,ij,nj->n", E, P, F)
        bad = VPdot >= 0
        level = float(VP[bad].min()) if np.any(bad) else float(VP.max())
        radius = float(np.sqrt(level / np.linalg.eigvalsh(P).max()))
    else:
        reasons.append(f"the Jacobian at the attractor has eigenvalues with non-negative real part: {jeig}")
    if not lyap_residual < LYAP_RESIDUAL_TOL:
        reasons.append(f"control.lyap residual {lyap_residual:.3g} >= {LYAP_RESIDUAL_TOL:g}")

    # 4. rollouts from a grid covering the region and beyond
    wide = np.column_stack([bounds[:, 0] - 0.5 * (bounds[:, 1] - bounds[:, 0]),
                            bounds[:, 1] + 0.5 * (bounds[:, 1] - bounds[:, 0])])
    if d <= 3:
        per = max(2, int(round(n_rollouts ** (1.0 / d))))
        starts = _grid(wide, per)
    else:
        starts = rng.uniform(wide[:, 0], wide[:, 1], size=(n_rollouts, d))
    starts = np.vstack([starts, _shell_samples(rng, d, [10 * half_diag], max(4, 2 * d), xs)])
    tol = float(rollout_tol) if rollout_tol is not None else 2e-3 * half_diag
    rate = -float(np.max(eigs))
    # ||e(t)|| <= sqrt(cond P) ||e(0)|| exp(-rate t)
    p_eigs = np.linalg.eigvalsh(PL)
    reach = float(np.sqrt(p_eigs[-1] / p_eigs[0]) * np.max(np.linalg.norm(starts - xs, axis=1)))
    if rate > 0:
        t_max = 1.5 * np.log(max(reach, 1.0001 * tol) / tol) / rate
    else:  # no decay guarantee: give the system 1000 of its fastest time constants
        t_max = 1000.0 / max(float(np.max(np.abs(eigs))), 1e-9)
    with np.errstate(all="ignore"):
        # all starts advance together, one small-batch GMR per stage, as the certificate's rollouts
        # do (it agrees with predict to round-off; predict's checks cost more than its arithmetic)
        conv, _final, t_conv = converge_adaptive(_batch_field(model), starts, attractor=xs, tol=tol,
                                                 t_max=t_max, vectorized=True)
    if not np.all(conv):
        reasons.append(f"{int(np.sum(~conv))} of {conv.size} rollouts did not converge within {tol:.3g} by "
                       f"t = {t_max:.4g}")

    return StabilityReport(
        stable=not reasons,
        reasons=tuple(reasons),
        sym_eigenvalues=eigs,
        margin=margin,
        b_residuals=cert.b_residuals,
        failing_components=cert.failing_components,
        region=bounds,
        n_vdot_samples=int(V.size),
        vdot_positive_samples=int(pos.sum()),
        vdot_positive_points=S[pos][:1000],
        worst_vdot_ratio=float(ratio.max()),
        jacobian=J,
        jacobian_eigenvalues=jeig,
        lyap_P=P,
        lyap_residual=lyap_residual,
        quadratic_region_level=level,
        quadratic_region_radius=radius,
        rollout_starts=starts,
        rollouts_converged=conv,
        rollout_time_to_converge=np.where(conv, t_conv, np.inf),
        rollout_tolerance=tol,
        extra={**structure, "rollout_horizon": float(t_max),
               "lyapunov": "identity" if model.lyapunov_is_identity else PL.tolist(),
               "lyapunov_condition": float(p_eigs[-1] / p_eigs[0])},
    )


def state_axis_label(model: DSModel, i: int) -> str:
    """The label of state coordinate ``i``, with its unit when the model's metadata gives one.

    ``metadata["units"]`` is ``"<unit of xi>, <unit of xi_dot>"`` (``"mm, mm/s"`` for LASA). A
    relative-state model (``metadata["state"]`` starting ``"[x, x_dot]"``, as the catching models)
    has ``xi = [x, x_dot]``: its first half is in the first unit, its second half in the second.
    """
    units = model.metadata.get("units")
    parts = [u.strip() for u in units.split(",")] if isinstance(units, str) else []
    d = model.n_dims
    relative = str(model.metadata.get("state", "")).startswith("[x, x_dot]") and d % 2 == 0
    if relative and i >= d // 2:
        name, unit = f"x_dot{i - d // 2}", parts[1] if len(parts) > 1 else ""
    else:
        name, unit = f"x{i}", parts[0] if parts else ""
    return f"{name} [{unit}]" if unit else name


def write_report(report: StabilityReport, model: DSModel, out_dir, *, title: str = "model") -> Path:
    """Markdown report with figures (phase portrait in 2-D, projections otherwise) in ``out_dir``."""
    out = Path(out_dir)
    _write_files(out, render_report(report, model, title=title))
    return out / "report.md"


def _write_files(out: Path, files: dict) -> None:
    for name, data in files.items():
        write_bytes(out / name, data, what="figure" if name.endswith(".png") else "report")


def render_report(report: StabilityReport, model: DSModel, *, title: str = "model") -> dict:
    """The files of :func:`write_report` as ``{file name: bytes}``: ``report.md`` and its figures.

    For a worker process: the bytes travel back and the main process writes them.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from ..plotting import figure_bytes, plot_gmm_ellipses, plot_streamlines
    from ..rollout import rollout

    files = {}
    d, xs = model.n_dims, model.attractor
    figs = []
    # rollouts for the figure (fixed step on a subset of the starts)
    show = report.rollout_starts[:: max(1, report.rollout_starts.shape[0] // 40)]
    rate = max(-report.max_sym_eigenvalue, 1e-6)
    dt = min(0.05 / max(float(np.max(np.abs(report.sym_eigenvalues))), 1e-9), 0.1 / rate)
    traj = rollout(model.predict, show, attractor=xs, dt=dt, max_steps=4000, pos_tol=report.rollout_tolerance)
    pairs = [(0, 1)] if d == 2 else [(i, j) for i in range(min(d, 4)) for j in range(i + 1, min(d, 4))][:3]
    for i, j in pairs:
        fig, ax = plt.subplots(figsize=(6, 5))
        if d == 2:
            b = report.region
            plot_streamlines(model.predict, (b[0, 0], b[0, 1], b[1, 0], b[1, 1]), ax=ax, attractor=xs)
            plot_gmm_ellipses(model.gmm, dims=(0, 1), ax=ax)
            if np.all(np.isfinite(report.lyap_P)) and report.quadratic_region_level > 0:
                th = np.linspace(0, 2 * np.pi, 200)
                w, U = np.linalg.eigh(report.lyap_P)
                circ = np.column_stack([np.cos(th), np.sin(th)]) * np.sqrt(report.quadratic_region_level / w)
                ell = circ @ U.T + xs
                ax.plot(ell[:, 0], ell[:, 1], "g-", lw=1.5, label="quadratic Lyapunov region")
        for k in range(show.shape[0]):
            tr = traj.trajectory(k)
            ax.plot(tr[:, i], tr[:, j], "k-", lw=0.6, alpha=0.7)
        if report.vdot_positive_samples:
            p = report.vdot_positive_points
            ax.plot(p[:, i], p[:, j], "r.", ms=2, label="V_dot >= 0")
        ax.plot(xs[i], xs[j], "k*", ms=12)
        ax.set_xlabel(state_axis_label(model, i))
        ax.set_ylabel(state_axis_label(model, j))
        ax.set_title(f"{title}: {'stable' if report.stable else 'NOT certified'}")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=8)
        name = f"phase_{i}{j}.png"
        files[name] = figure_bytes(fig)
        figs.append(name)
    s = report.to_dict()
    lines = [f"# Stability report: {title}", "",
             f"**Verdict: {'stable' if report.stable else 'NOT certified stable'}**", ""]
    if report.reasons:
        lines += ["Reasons:", ""] + [f"- {r}" for r in report.reasons] + [""]
    PL = np.asarray(model.lyapunov)
    identity = model.lyapunov_is_identity
    v_text = "V = ‖ξ − ξ*‖²" if identity else "V = (ξ − ξ*)ᵀP(ξ − ξ*) with the model's learned P"
    matrix = "(A+Aᵀ)/2" if identity else "P^-½ (AᵀP + PA)/2 P^-½"
    lines += [f"Certified Lyapunov function: {v_text}"
              + ("" if identity else f", P = {np.round(PL, 4).tolist()} (condition number "
                                     f"{s.get('lyapunov_condition', float('nan')):.3g})") + ".", ""]
    if s.get("structure") == "second_order":
        m = d // 2
        lines += [f"Structure: second-order, A_k = [[0, I], [K_k, D_k]] over ξ = [x, ẋ] ({m} + {m}): the model's "
                  f"position outputs equal ẋ − ẋ* to {s['consistency_residual']:.2g} (largest relative difference "
                  f"on the {s['vdot_samples']} samples of §2), the stored gains' position rows differ from [0, I] "
                  f"by {s['position_gain_deviation']:.2g}.", ""]
    lines += ["## 1. Stability condition per component", "",
              f"| k | prior | eigenvalues of {matrix} | ‖b + A ξ*‖ | holds |", "|---|---|---|---|---|"]
    for k in range(model.n_components):
        ev = ", ".join(f"{v:.4g}" for v in report.sym_eigenvalues[k])
        ok = k not in report.failing_components
        holds = "yes" if ok else "**no**"
        lines.append(f"| {k} | {model.gmm.priors[k]:.3g} | {ev} | {report.b_residuals[k]:.2g} | {holds} |")
    lines += ["", f"Required margin: {report.margin:g}. Largest eigenvalue: {report.max_sym_eigenvalue:.4g}.", "",
              f"## 2. Lyapunov function {v_text}", "",
              f"{s['vdot_samples']} samples (region box and shells at 2, 10, 100, 1000 × its half-diagonal); "
              f"samples with V̇ ≥ 0: **{s['vdot_positive_samples']}**; worst V̇/V = {s['worst_vdot_over_v']:.4g}"
              + (" (a guaranteed exponential decay rate of V on the samples)." if s["worst_vdot_over_v"] < 0 else "."),
              "", "## 3. Linearisation at the attractor", "",
              f"Jacobian eigenvalues: {', '.join(f'{v:.4g}' for v in report.jacobian_eigenvalues)}. "
              f"`control.lyap` residual ‖JᵀP + PJ + I‖ = {report.lyap_residual:.3g}. "
              f"The quadratic function eᵀPe decreases on every sample with eᵀPe < {report.quadratic_region_level:.4g} "
              f"(a ball of radius {report.quadratic_region_radius:.4g} around ξ*).", "",
              "## 4. Rollouts", "",
              f"{s['rollouts_converged']} of {s['rollouts']} rollouts from a grid over the region and beyond reached "
              f"‖ξ − ξ*‖ < {report.rollout_tolerance:.3g}; worst time {s['worst_time_to_converge']:.4g}.", ""]
    lines += [f"![{f}]({f})" for f in figs] + [""]
    # the markdown first, as write_report wrote it before the figures were made in workers
    return {"report.md": "\n".join(lines).encode("utf-8"), **files}


def analyze_and_render(task: tuple) -> dict:
    """One model's analysis and its report files: the task of :func:`analyze_models`.

    Parameters
    ----------
    task : (str, DSModel)
        The model's name (its report's title) and the model.

    Returns
    -------
    result : dict
        ``summary``: :meth:`StabilityReport.summary` with the ``name``; ``files``: ``{file name: bytes}``
        of :func:`render_report`.
    """
    name, model = task
    report = analyze_model(model)
    return {"summary": {"name": name, **report.to_dict()}, "files": render_report(report, model, title=name)}


def analyze_models(models: dict, out_dir, *, progress: bool = True, runner=None, summary: bool = True,
                   label: str = "stability reports") -> list[dict]:
    """Analyse several models; one report each under ``out_dir/<name>/``, plus ``summary.md``/``.json``.

    Parameters
    ----------
    models : dict of str to DSModel
    out_dir : path-like
    progress : bool
        Progress on stderr (a bar on a terminal, a line per ~10 % otherwise) and one line per model.
    runner : seds_opt.parallel.TaskRunner, optional
        Where the analyses run, one task per model (default: serially in this process). The rows
        keep the order of ``models`` and are the same whichever runner ran them.
    summary : bool
        Also write ``summary.md`` and ``summary.json`` (:func:`write_stability_summary`); False for
        one batch of several whose rows are summarised together.
    label : str
        What the progress bar counts.

    Returns
    -------
    rows : list of dict
        The JSON summaries, each with its ``name``. A model whose analysis raised is a row with
        ``stable`` False and its ``error`` (the others are still analysed and reported).
    """
    from ..parallel import TaskFailure, TaskRunner
    from ..progress import Progress

    out = Path(out_dir)
    items = list(models.items())
    own = runner is None
    runner = TaskRunner(workers=1) if own else runner
    if len(items) > 1:
        runner.start()  # before the bar, so that the cluster's start-up does not skew its ETA
    bar = Progress(len(items), label, unit="models", quiet=not progress)
    n_done = 0

    def finished(index: int, result) -> None:
        nonlocal n_done
        n_done += 1
        name = items[index][0]
        if isinstance(result, TaskFailure):
            bar.write(f"[{n_done}/{len(items)}] {name}: analysis FAILED: {result.error_type}: {result.message}")
            return
        _write_files(out / name, result["files"])
        s = result["summary"]
        bar.write(f"[{n_done}/{len(items)}] {name}: {'stable' if s['stable'] else 'NOT stable'}, max eig "
                  f"{s['max_sym_eigenvalue']:.3g}, V_dot>=0 {s['vdot_positive_samples']}/{s['vdot_samples']}, "
                  f"lyap residual {s['lyap_residual']:.1e}, rollouts {s['rollouts_converged']}/{s['rollouts']}")

    try:
        results = runner.map(analyze_and_render, items, progress=bar, on_result=finished, on_error="return",
                             describe=lambda item: item[0])
    finally:
        bar.close()
        if own:
            runner.close()
    rows = [{"name": item[0], "stable": False, "error": f"{r.error_type}: {r.message}"}
            if isinstance(r, TaskFailure) else r["summary"] for item, r in zip(items, results, strict=True)]
    if summary:
        write_stability_summary(rows, out)
    return rows


def write_stability_summary(rows: list[dict], out_dir) -> None:
    """Write ``summary.md`` (one row per model, and the totals) and ``summary.json`` of :func:`analyze_models` rows."""
    from .._json import dumps

    out = Path(out_dir)
    analysed = [s for s in rows if "error" not in s]
    lines = ["# Stability of the models", "", "One report per model in `<name>/report.md`.", "",
             "| model | verdict | max eig (model's P) | V̇ ≥ 0 samples | worst V̇/V | control.lyap residual |"
             " quadratic region radius | rollouts converged | worst time [s] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for s in rows:
        if "error" in s:
            lines.append(f"| {s['name']} | **analysis failed**: {s['error'][:200]} | | | | | | | |")
            continue
        verdict = "stable" if s["stable"] else "**not stable**"
        lines.append(f"| [{s['name']}]({s['name']}/report.md) | {verdict} | {s['max_sym_eigenvalue']:.3g} |"
                     f" {s['vdot_positive_samples']} / {s['vdot_samples']} | {s['worst_vdot_over_v']:.3g} |"
                     f" {s['lyap_residual']:.1e} | {s['quadratic_region_radius']:.3g} |"
                     f" {s['rollouts_converged']} / {s['rollouts']} | {s['worst_time_to_converge']:.3g} |")
    if analysed:
        lines += ["", f"{sum(s['stable'] for s in rows)} of {len(rows)} models certified stable; largest "
                  f"control.lyap residual {max(s['lyap_residual'] for s in analysed):.1e}; "
                  f"{sum(s['vdot_positive_samples'] for s in analysed)} samples with V̇ ≥ 0 in all; "
                  f"{sum(s['rollouts_converged'] for s in analysed)} of {sum(s['rollouts'] for s in analysed)} "
                  "rollouts converged"
                  + (f"; the analysis of {len(rows) - len(analysed)} model(s) failed" if len(analysed) < len(rows)
                     else "") + ".", ""]
    write_text(out / "summary.md", "\n".join(lines))
    write_text(out / "summary.json", dumps(rows, indent=1))
