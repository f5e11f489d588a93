r"""Benchmark of the duration prediction R(xi, lambda): this package's C kernel against numpy RK4,
CasADi's virtual machine, CasADi's generated C and CVODES, against a fine-step reference, timed in
the same run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields

import numpy as np

from .._json import strict_json
from .._validation import as_1d_float, check_positive
from ..exceptions import InvalidValueError

__all__ = [
    "REFERENCE_STEP",
    "REQUIREMENT_MS",
    "MethodTiming",
    "PredictionBenchmark",
    "bench_duration_prediction",
    "benchmark_states",
    "prediction_reference",
]

#: RK4 step of the accurate prediction the error column is measured against [s]
REFERENCE_STEP = 0.001

#: the time one prediction may take so that the loop can re-predict every period [ms]
REQUIREMENT_MS = 1.0


@dataclass(frozen=True)
class MethodTiming:
    """Timing and error of one back-end in :func:`bench_duration_prediction`.

    Attributes
    ----------
    ms_per_prediction : float
        Best of the repeats, per state [ms].
    n_states : int
        States timed (the errors are over every state, but for the two peers over these).
    max_abs_error_ms, median_abs_error_ms : float
        Against RK4 at :data:`REFERENCE_STEP` [ms].
    ratio_to_fastest : float
        ``ms_per_prediction`` over the fastest back-end's.
    """

    ms_per_prediction: float
    n_states: int
    max_abs_error_ms: float
    median_abs_error_ms: float
    ratio_to_fastest: float

    def to_dict(self) -> dict:
        """JSON-ready dict of the fields."""
        return strict_json({f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(frozen=True)
class PredictionBenchmark:
    """Result of :func:`bench_duration_prediction`.

    Attributes
    ----------
    model_dims, n_components : int
        The model's state dimension and K.
    step : float
        RK4 step of the predictions [s].
    mean_predicted_time_s, max_predicted_time_s : float
        Over the start states (reference prediction) [s].
    methods : dict of str to MethodTiming
        Per back-end, in the order measured.
    build_s : dict of str to float or str
        Construction time per predictor back-end [s], or why it is unavailable.
    fastest, auto_method : str
        The fastest back-end and the one ``method="auto"`` picks.
    auto_ms_per_prediction : float
        [ms].
    requirement_ms : float
        :data:`REQUIREMENT_MS`.
    meets_requirement : bool
    speedup_auto_vs_generic : float
    timing : str
        How the times were taken.
    """

    model_dims: int
    n_components: int
    step: float
    mean_predicted_time_s: float
    max_predicted_time_s: float
    methods: dict
    build_s: dict
    fastest: str
    auto_method: str
    auto_ms_per_prediction: float
    requirement_ms: float
    meets_requirement: bool
    speedup_auto_vs_generic: float
    timing: str

    def to_dict(self) -> dict:
        """JSON-ready dict (``methods`` as nested dicts)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["methods"] = {k: m.to_dict() for k, m in self.methods.items()}
        return strict_json(out)


def _cvodes_model_time(model, step: float, chunk: int, p: float, v: float):
    """Peer: CasADi's CVODES integrator on the same sample grid, chunk by chunk (no events in CasADi)."""
    import casadi as ca

    from ..gmm import gmr_function
    from ..timing import first_crossing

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
            hit = first_crossing(a, b, lam, p, v, prev)
            if hit is not None:
                j, theta = hit
                return ((c * chunk + j - 1) + theta) * step if (j or prev is not None) else 0.0
            prev, x0 = (a[-1], b[-1]), X[:, -1]
        return horizon

    return model_time


def benchmark_states(model, n_states: int = 20, seed: int = 0) -> np.ndarray:
    """Start states of :func:`bench_duration_prediction`: random object starts and velocities, (n_states, d).

    The starts lie around 0.4 m along the second axis (the demonstrated start), in any space dimension.
    """
    rng = np.random.default_rng(seed)
    half = model.n_dims // 2
    centre = np.zeros(half)
    centre[1:2] = 0.4  # nothing to shift in 1-D
    starts = rng.uniform(-0.3, 0.3, size=(n_states, half)) + centre
    vels = rng.uniform(-0.3, 0.3, size=(n_states, half))
    return np.hstack([starts, vels])


def prediction_reference(model, states, step: float = 0.02) -> np.ndarray:
    """The reference durations the benchmark's errors are measured against, one per state (shape (n,)).

    RK4 at :data:`REFERENCE_STEP` on the model's field with the default thresholds. Not a timing: the
    timing study computes it as tasks with its other experiments (a few seconds of the benchmark's
    time otherwise), and :func:`bench_duration_prediction` takes it as ``reference``.
    """
    from ..timing import DurationPredictor, rk4_model_time

    ref = DurationPredictor(model, method="numpy", step=step)
    return np.array([rk4_model_time(ref.rhs, s, lam=1.0, step=REFERENCE_STEP, horizon=30.0, p=ref.p, v=ref.v)
                     for s in np.atleast_2d(np.asarray(states, dtype=float))])


#: Back-ends timed on a quarter of the states (at least 3): RK4 through ``DSModel.predict``, CVODES and
#: the numpy one are 10-100x slower than CasADi's and the generated C (``ms_per_prediction``, 2-core AMD EPYC).
#: The errors of the two peers are over the same quarter; the numpy back-end's over every state.
_SLOW_METHODS = ("generic", "casadi_cvodes", "numpy")


def bench_duration_prediction(model=None, *, n_states: int = 20, repeats: int = 3, seed: int = 0,
                              step: float | None = None, reference=None) -> PredictionBenchmark:
    """Time one duration prediction per back-end on the same start states.

    The states are the first relative states of catches from random object starts and velocities
    (the longest predictions of a catch). Back-ends: ``generic`` (RK4 calling ``DSModel.predict``
    per stage, the peer), ``casadi_cvodes`` (CasADi's CVODES integrator on the same sample grid,
    adaptive, a second peer), ``numpy`` (specialised single-state GMR), ``casadi`` (SX ``mapaccum``
    chunk on CasADi's virtual machine), ``casadi_c`` (the same chunk as CasADi's generated C,
    compiled) and ``c`` (this package's kernel, ``seds_opt/_kernels/duration_rk4.c``). Each
    time is the best of ``repeats`` passes over the states (the slow ``generic``, ``casadi_cvodes`` and
    ``numpy`` over the first quarter of them, at least 3), divided by their number; all
    run on one thread. Ratios are against the fastest back-end measured in the same run. The errors
    are against :func:`prediction_reference` of the states (:func:`benchmark_states`), computed here
    unless ``reference`` (its values, shape (n_states,)) is given.

    Raises
    ------
    TypeError, ValueError
        Unless ``n_states`` and ``repeats`` are integers >= 1, ``step`` is finite and > 0, and
        ``reference`` (if given) is n_states finite durations >= 0.
    """
    import subprocess

    from .._validation import check_int
    from ..catching.grid import default_catching_model
    from ..timing import PREDICTION_METHODS, DurationPredictor, prediction_step, rk4_model_time

    n_states = check_int(n_states, "n_states", minimum=1)
    repeats = check_int(repeats, "repeats", minimum=1)
    model = model or default_catching_model(2)
    step = prediction_step(model) if step is None else check_positive(step, "step")
    states = benchmark_states(model, n_states, seed)
    if reference is not None:
        reference = as_1d_float(reference, "reference", length=n_states)  # finite, one per state
        if np.any(reference < 0):
            raise InvalidValueError("reference must hold durations >= 0 (prediction_reference of the states)")
    preds = {}
    build = {}
    for method in PREDICTION_METHODS:
        t0 = time.perf_counter()
        try:
            preds[method] = DurationPredictor(model, method=method, step=step)
        except (RuntimeError, OSError, ImportError, subprocess.CalledProcessError) as exc:
            # no compiler (or CasADi cannot load the library): report and go on; input errors propagate
            build[method] = f"unavailable: {exc}"
            continue
        build[method] = time.perf_counter() - t0
    ref = preds["numpy"]  # every back-end tests the same (default) thresholds
    p, v = ref.p, ref.v

    def generic(xi):
        # the peer: RK4 through the public batch API, one state per stage
        return rk4_model_time(lambda x: model.predict(x[None])[0], xi, lam=1.0, step=step, horizon=30.0, p=p, v=v)

    cvodes = _cvodes_model_time(model, step, ref.chunk, p, v)
    truth = prediction_reference(model, states, step) if reference is None else reference
    methods = {"generic": generic, "casadi_cvodes": cvodes, **{m: p.model_time for m, p in preds.items()}}
    rows = {}
    for name, fn in methods.items():
        # the three slow back-ends (10-100x the others) on a quarter of the states: their passes were 3 s
        # of the 3.5 s this benchmark takes, on cores that must be idle meanwhile
        sub = states if name not in _SLOW_METHODS else states[: max(3, n_states // 4)]
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            vals = [fn(s) for s in sub]
            best = min(best, time.perf_counter() - t0)
        if name in preds and len(sub) < n_states:
            # a back-end (not a peer): its error over every state, as the others', in an untimed pass
            vals = vals + [fn(s) for s in states[len(sub):]]
        err = np.abs(np.array(vals) - truth[: len(vals)])
        rows[name] = {"ms_per_prediction": 1e3 * best / len(sub), "n_states": len(sub),
                      "max_abs_error_ms": 1e3 * float(err.max()), "median_abs_error_ms": 1e3 * float(np.median(err))}
    fastest = min(rows, key=lambda k: rows[k]["ms_per_prediction"])
    methods = {name: MethodTiming(**row, ratio_to_fastest=row["ms_per_prediction"] / rows[fastest]["ms_per_prediction"])
               for name, row in rows.items()}
    chosen = DurationPredictor(model, step=step).method
    auto_ms = methods[chosen].ms_per_prediction
    return PredictionBenchmark(
        model_dims=model.n_dims, n_components=model.n_components, step=step,
        mean_predicted_time_s=float(truth.mean()), max_predicted_time_s=float(truth.max()),
        methods=methods, build_s=build, fastest=fastest, auto_method=chosen, auto_ms_per_prediction=auto_ms,
        requirement_ms=REQUIREMENT_MS, meets_requirement=auto_ms <= REQUIREMENT_MS,
        speedup_auto_vs_generic=methods["generic"].ms_per_prediction / auto_ms,
        timing=f"best of {repeats} passes, single thread",
    )
