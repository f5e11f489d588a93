"""Catch-time and catch-point control by temporal scaling of the learned system (paper §3.2).

The learned relative-state system ``xi_dot = f(xi)`` has no clock. Multiplying its output by a
positive factor ``lambda`` (eq. 12) gives ``xi_dot = lambda f(xi)``: the same path in state space,
travelled ``lambda`` times faster, so the stability certificate of ``f`` still holds for any
``lambda(t) >= lambda_min > 0``. The factor is set by the update law (eq. 11)

.. math::

    \\lambda_{k+1} = \\lambda_k + k_P (\\hat T_k - T) + k_D (\\hat T_k - \\hat T_{k-1}),\\qquad \\lambda_0 = 1,

where ``T`` is the desired catch time and ``T_hat_k = t_k + R(xi_k, lambda_k)`` the predicted one:
elapsed time plus the time the scaled model still needs to reach the rendezvous thresholds.

**Duration prediction.** ``R`` is found by forward integration of the *unscaled* model with a fixed
RK4 step ``h`` from the current reference state, sampling ``|x|`` and ``|f_x(xi)|`` (the position and
the model's position-rate output, which is what the catcher realises as relative velocity). With
``lambda`` held, the scaled system crosses the thresholds at the first ``s`` with ``|x(s)| < p`` and
``lambda |f_x(xi(s))| < v``; the crossing is linearly interpolated between samples and
``R = s* / lambda``. The velocity test depends on ``lambda``, so ``R`` is not exactly ``s*/lambda``
for one fixed ``s*``. Three interchangeable back-ends integrate the model: a specialised numpy
loop, a CasADi SX ``mapaccum`` chunk run by CasADi's virtual machine, the same chunk as CasADi's
generated C compiled with the system C compiler (``casadi_c``, cached per model), and a C kernel of
our own (``c``, ``seds_opt/_kernels/duration_rk4.c``, compiled once per model shape) that steps until
the crossing and leaves out components whose responsibility is below a double's resolution.
``method="auto"`` picks ``c`` when a compiler works (``seds-opt bench timing`` measures them against
each other).

**Bounds and infeasible targets.** ``lambda`` is clipped to ``[lambda_min, lambda_max]``. Since
``lambda`` itself is the integrator state of the law, clipping it is the anti-windup: a target that
is too early (or already past) saturates at ``lambda_max`` and the catch happens as fast as allowed;
one that is too late saturates at ``lambda_min`` and the catch happens at ``R(lambda_min)``. Neither
diverges, and :class:`TimingController` reports the target as infeasible. Once the reference is
inside the thresholds (``R = 0``) the law has no authority left and ``lambda`` is frozen.

**Catch point.** For a desired catch position, the target time is when the object's predicted path
(constant acceleration from its measured state) passes closest to it, recomputed every period.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass

import numpy as np

from ._validation import as_1d_float, check_choice, check_finite, check_int, check_positive
from .exceptions import DimensionError, InvalidTypeError, InvalidValueError, UnavailableError
from .gmm import casadi_gmr_of_terms, gmr_single_state, single_state_arrays
from .model import DSModel
from .rollout import rk4_step

__all__ = [
    "TimingConfig",
    "DurationPredictor",
    "time_scaled_field",
    "prediction_step",
    "TimingController",
    "lambda_update",
    "default_gains",
    "largest_plant_gain",
    "object_arrival_time",
    "choose_catch_point",
    "CatchPointChoice",
    "auto_catch_point",
    "AUTO_CATCH_POINT_MAX_LAMBDA",
    "first_crossing",
    "PREDICTION_METHODS",
]

PREDICTION_METHODS = ("numpy", "casadi", "casadi_c", "c")


def _check_lambda_bounds(value) -> tuple[float, float]:
    """``(lambda_min, lambda_max)`` as floats after checking ``0 < lambda_min <= lambda_max`` (both finite)."""
    try:
        lo, hi = value
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"lambda_bounds must be a pair (lambda_min, lambda_max), got {value!r}") from exc
    lo = check_positive(lo, "lambda_bounds[0] (lambda_min)")
    hi = check_positive(hi, "lambda_bounds[1] (lambda_max)")
    if lo > hi:
        raise InvalidValueError(f"lambda_bounds must satisfy lambda_min <= lambda_max, got {value!r}")
    return lo, hi


# ----------------------------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TimingConfig:
    """Settings of the timing loop (SI units).

    Parameters
    ----------
    target_time : float, optional
        Desired catch time ``T > 0`` [s] measured from the start of the catch.
    target_position : tuple of float, optional
        Desired catch position (object frame of the world, at least one coordinate); the target time is derived from the
        object's predicted path every period. Exactly one of ``target_time`` and
        ``target_position`` must be given.
    kp, kd : float, optional
        Gains of the update law [1/s per s of error]. ``None`` chooses them at run time from the
        loop analysis (:func:`default_gains`): the largest plant gain ``g_max`` of the catch is
        computed from the first state (at ``lambda = 1`` and at the scaling that meets the target)
        and ``kP = 1 / g_max``, ``kD = 0``: at the equilibrium a real pole ``1 - g* / g_max`` in
        ``[0, 1)`` with a gain margin of at least 2 (see ``seds_opt.analysis.timing_loop``). A given
        ``kp`` must be > 0 (the loop is unstable for ``kp <= 0``); ``kd`` may be negative (stable for
        ``g kD > -1``).
    lambda_min, lambda_max : float
        Bounds of the temporal scaling; ``lambda_min > 0`` keeps the scaled system stable.
    period : float
        Controller period [s] (the camera period is 11.1 ms; the simulation's ``dt`` must divide it).
    step : float, optional
        RK4 step of the duration prediction in the model's own time [s], at most ``horizon``.
        ``None``: :func:`prediction_step` of the model.
    horizon : float
        Longest prediction in the model's own time [s]; a state that has not reached the thresholds
        by then is predicted to need ``horizon``.
    method : {"auto", "numpy", "casadi", "casadi_c", "c"}
        Back-end of the duration prediction (:class:`DurationPredictor`).
    target_smoothing : float
        Catch point only: first-order filter of the derived target time per period,
        ``T <- T + a (T_measured - T)`` (1 = none). With the deadbeat default gains the loop passes
        target noise straight to lambda; velocity noise of 0.01 m/s on a 0.2 m/s object moves the
        arrival time by ~0.15 s per sample.
    predict_acceleration : bool
        Catch point only: predict the object's path with its estimated acceleration (braking or
        rolling objects) instead of at constant measured velocity. Off by default: the simulator's
        estimate is a filtered difference of velocity measurements, far too noisy at a 1 ms step for
        a path prediction unless the measurements are noise-free.
    """

    target_time: float | None = None
    target_position: tuple | None = None
    kp: float | None = None
    kd: float | None = None
    lambda_min: float = 0.25
    lambda_max: float = 3.0
    period: float = 0.01
    step: float | None = None
    horizon: float = 30.0
    method: str = "auto"
    target_smoothing: float = 0.2
    predict_acceleration: bool = False

    @property
    def lambda_bounds(self) -> tuple[float, float]:
        """``(lambda_min, lambda_max)``: the one pair the loop analysis and the controller share."""
        return (self.lambda_min, self.lambda_max)

    def __post_init__(self):
        if (self.target_time is None) == (self.target_position is None):
            raise InvalidValueError("give exactly one of target_time and target_position")
        if self.target_time is not None:
            object.__setattr__(self, "target_time", check_positive(self.target_time, "target_time"))
        if self.target_position is not None:
            if np.ndim(self.target_position) == 0:
                raise DimensionError(f"target_position must be a sequence of coordinates, got the scalar "
                                     f"{self.target_position!r}")
            position = as_1d_float(self.target_position, "target_position")
            if position.size == 0:
                raise DimensionError("target_position must have at least one coordinate, got an empty sequence")
            object.__setattr__(self, "target_position", tuple(position.tolist()))
        if self.kp is not None:
            kp = check_finite(self.kp, "kp")
            if kp <= 0:  # Jury: the sampled loop is unstable for every kp <= 0 (timing_loop docstring)
                raise InvalidValueError(f"kp must be > 0 (the loop is unstable for kp <= 0; None chooses it "
                                 f"automatically), got {self.kp!r}")
            object.__setattr__(self, "kp", kp)
        if self.kd is not None:  # negative kd is stable for g kd > -1 (timing_loop docstring): finite only
            object.__setattr__(self, "kd", check_finite(self.kd, "kd"))
        check_positive(self.lambda_min, "lambda_min")
        check_positive(self.lambda_max, "lambda_max")
        if not self.lambda_min <= 1.0 <= self.lambda_max:
            raise InvalidValueError(f"need lambda_min <= 1 <= lambda_max (lambda_0 = 1), got "
                             f"[{self.lambda_min}, {self.lambda_max}]")
        for name in ("period", "horizon"):
            check_positive(getattr(self, name), name)
        if self.step is not None and check_positive(self.step, "step") > self.horizon:
            raise InvalidValueError(f"step ({self.step}) must not exceed horizon ({self.horizon})")
        check_choice(self.method, "method", {"auto", *PREDICTION_METHODS})
        check_positive(self.target_smoothing, "target_smoothing")
        if self.target_smoothing > 1:
            raise InvalidValueError(f"target_smoothing must be in (0, 1], got {self.target_smoothing}")
        if not isinstance(self.predict_acceleration, bool):
            raise InvalidTypeError(f"predict_acceleration must be a bool, got {self.predict_acceleration!r}")


# ----------------------------------------------------------------------------------------------
# the update law
# ----------------------------------------------------------------------------------------------


#: ``(lambda_min, lambda_max)`` of :class:`TimingConfig`'s defaults, for the functions that take bounds alone
DEFAULT_LAMBDA_BOUNDS = (TimingConfig.lambda_min, TimingConfig.lambda_max)


def lambda_update(lam: float, t_hat: float, t_hat_prev: float, target: float, kp: float, kd: float,
                  lambda_min: float = 0.0, lambda_max: float = np.inf) -> float:
    """One step of eq. (11), clipped to the bounds.

    Parameters
    ----------
    lam : float
        Current scaling ``lambda_k``.
    t_hat, t_hat_prev : float
        Predicted catch times ``T_hat_k`` and ``T_hat_{k-1}`` [s].
    target : float
        Desired catch time ``T`` [s].
    kp, kd : float
        Gains.
    lambda_min, lambda_max : float
        Bounds; ``lambda_k`` itself is the law's integrator, so clipping it is the anti-windup.

    Returns
    -------
    float
        ``clip(lam + kp (t_hat - target) + kd (t_hat - t_hat_prev), lambda_min, lambda_max)``.

    Examples
    --------
    >>> lambda_update(1.0, 3.0, 3.2, 2.5, kp=0.2, kd=0.5)
    1.0
    """
    new = lam + kp * (t_hat - target) + kd * (t_hat - t_hat_prev)
    return float(min(max(new, lambda_min), lambda_max))


# ----------------------------------------------------------------------------------------------
# duration prediction
# ----------------------------------------------------------------------------------------------


def _casadi_chunk(model: DSModel, h: float, n_steps: int):
    """CasADi Function ``x0 -> (X, N)``: ``n_steps`` RK4 steps of size ``h`` of the model.

    ``X`` (2d, n_steps) holds the states after each step, ``N`` (2, n_steps) the norms ``|x|`` and
    ``|f_x|`` at the state *before* each step (so column j of N is at time ``j h``).
    """
    import casadi as ca

    terms = model.terms
    K, d = terms.mean_in.shape
    half = d // 2
    X = ca.SX.sym("x", d)

    fs = ca.Function("rhs", [X], [casadi_gmr_of_terms(terms, X)])
    k1 = fs(X)
    x_next = rk4_step(fs, X, h, k1=k1)
    norms = ca.vertcat(ca.norm_2(X[:half]), ca.norm_2(k1[:half]))
    step = ca.Function("rk4_step", [X], [x_next, norms]).expand()
    return step.mapaccum("predict_chunk", n_steps)


def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return name
    return None


#: flags of the compiled C (the kernel and CasADi's generated chunk); ``-march=native`` because it is
#: compiled where it runs. It lets the compiler fuse multiply-adds, so the C equals numpy and CasADi's
#: Function to round-off (1e-14 relative, tested) rather than bit for bit; measured with the generated
#: chunk on the K 12 model (2-core AMD EPYC), ``seds-opt bench timing``: 1.00 ms median per prediction
#: (0.91-1.07 over seven runs, one at 2.01), 1.04-1.12 ms without the fusion (``-ffp-contract=off``),
#: 1.10 ms with ``-O3`` alone
_NATIVE = ("-march=native",)
_CFLAGS = ("-O3", *_NATIVE)


def _cache_folder() -> str:
    """The per-user folder of compiled prediction code (created if missing)."""
    cache = os.path.join(tempfile.gettempdir(), f"seds_opt_timing_{os.getuid() if hasattr(os, 'getuid') else 0}")
    os.makedirs(cache, exist_ok=True)
    return cache


def _compile_into_place(cc: str, source: str, lib: str, defines=()) -> None:
    """Compile C ``source`` into the shared library ``lib`` with :data:`_CFLAGS` (without ``-march=native``
    where the compiler lacks it), under a temporary name renamed into place: concurrent runs never
    load half a file."""
    tmp_lib = f"{lib[:-3]}.{os.getpid()}.so"
    command = [cc, *_CFLAGS, *defines, "-shared", "-fPIC", source, "-o", tmp_lib, "-lm"]
    if subprocess.run(command, capture_output=True).returncode != 0:
        # a compiler without -march=native (the code runs where it is compiled, so native is safe)
        subprocess.run([a for a in command if a not in _NATIVE], check=True, capture_output=True)
    os.replace(tmp_lib, lib)


def _compiled_chunk(model: DSModel, h: float, n_steps: int):
    """The chunk Function as CasADi's generated C, compiled once per model and step into a cache folder."""
    import casadi as ca

    cc = _compiler()
    if cc is None:
        raise UnavailableError("no C compiler found (set CC or install cc/gcc)")
    key = hashlib.sha256()
    for arr in (model.gmm.priors, model.gmm.means, model.gmm.covariances, model.attractor):
        key.update(np.ascontiguousarray(arr).tobytes())
    # the structure changes the kernel (second order: exact position rows), not the stored mixture
    key.update(f"{h!r}-{n_steps}-{ca.__version__}-{model.structure}-{' '.join(_CFLAGS)}".encode())
    cache = _cache_folder()
    stem = os.path.join(cache, "chunk_" + key.hexdigest()[:16])
    lib = stem + ".so"
    if not os.path.exists(lib):
        fn = _casadi_chunk(model, h, n_steps)
        tmp_name = f"{os.path.basename(stem)}_{os.getpid()}.c"
        gen = ca.CodeGenerator(tmp_name, {"with_header": False})
        gen.add(fn)
        gen.generate(cache + os.sep)  # written into the cache folder, never the working directory
        _compile_into_place(cc, os.path.join(cache, tmp_name), lib)
    return _CompiledChunk(lib, model.n_dims, n_steps)


class _CompiledChunk:
    """The compiled chunk called through ``ctypes`` into preallocated arrays.

    The same generated C that ``casadi.external`` would load, without CasADi's Python call layer:
    that layer (argument conversion, DM outputs, their conversion back to numpy) cost about as much
    as the 128 RK4 steps themselves. Called like the CasADi Function, ``x0 -> (X, N)``, it returns
    numpy views of its own buffers, overwritten by the next call: one instance serves one loop.
    """

    def __init__(self, path: str, d: int, n_steps: int):
        import ctypes

        self._lib = ctypes.CDLL(path)
        # casadi_int is long long; a narrower one would fill the low bytes of these zeroed 64-bit ints
        sizes = [ctypes.c_longlong() for _ in range(4)]
        self._lib.predict_chunk_work.restype = ctypes.c_int
        self._lib.predict_chunk_work(*[ctypes.byref(v) for v in sizes])
        n_arg, n_res, n_iw, n_w = (int(v.value) for v in sizes)
        self._x = np.zeros(d)
        # CasADi's dense outputs are column-major: (2d, n) is numpy's (n, 2d) in C order
        self._states = np.zeros((n_steps, d))
        self._norms = np.zeros((n_steps, 2))
        self._w = np.zeros(max(n_w, 1))
        self._iw = np.zeros(max(n_iw, 1), dtype=np.int64)
        self._arg = (ctypes.c_void_p * max(n_arg, 1))()
        self._res = (ctypes.c_void_p * max(n_res, 1))()
        self._arg[0] = self._x.ctypes.data
        self._res[0] = self._states.ctypes.data
        self._res[1] = self._norms.ctypes.data
        self._call = self._lib.predict_chunk
        self._call.restype = ctypes.c_int
        self._call.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        self._args = (ctypes.addressof(self._arg), ctypes.addressof(self._res), self._iw.ctypes.data,
                      self._w.ctypes.data, 0)

    def __call__(self, x0):
        self._x[:] = np.asarray(x0, dtype=float).reshape(-1)
        if self._call(*self._args):
            raise RuntimeError("the compiled duration predictor failed")
        return self._states.T, self._norms.T


#: the C kernel of :class:`DurationPredictor`'s ``c`` back-end (shipped with the package)
_KERNEL_SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_kernels", "duration_rk4.c")


@functools.cache
def _kernel_library(cc: str, n_dims: int, n_components: int, second_order: bool) -> str:
    """The kernel's shared library for one model shape, compiled into the cache folder if missing.

    One library per shape and source: the model's numbers are arguments, not constants of the code.
    Looked up once per process and shape (a grid builds a predictor per catch).
    """
    with open(_KERNEL_SOURCE, "rb") as fh:
        source = fh.read()
    defines = (f"-DNI={n_dims}", f"-DNC={n_components}", f"-DSECOND_ORDER={int(second_order)}")
    key = hashlib.sha256(source + " ".join((cc, *defines, *_CFLAGS)).encode()).hexdigest()[:16]
    lib = os.path.join(_cache_folder(), f"duration_rk4_{key}.so")
    if not os.path.exists(lib):
        _compile_into_place(cc, _KERNEL_SOURCE, lib, defines)
    return lib


def _compiled_kernel(model: DSModel):
    """``seds_opt/_kernels/duration_rk4.c`` compiled for the model's shape (cached), bound to its constants."""
    cc = _compiler()
    if cc is None:
        raise UnavailableError("no C compiler found (set CC or install cc/gcc)")
    K, d = model.terms.mean_in.shape
    # loaded at the first lookup, so a cache folder cleared later does not matter to this process
    return _DurationKernel(_kernel_library(cc, d, K, model.structure == "second_order"), model)


class _DurationKernel:
    """The compiled kernel called through ``ctypes``: ``(x, lam, h, horizon, p, v) -> model time``.

    The model's GMR constants (:func:`~seds_opt.gmm.single_state_arrays`) are held as contiguous
    arrays for the life of the object and passed by pointer; the state is copied into a buffer of
    its own, so one call allocates nothing.
    """

    def __init__(self, path: str, model: DSModel):
        import ctypes

        self._lib = ctypes.CDLL(path)
        self._arrays = [np.ascontiguousarray(a, dtype=float) for a in single_state_arrays(model.terms)]
        self._x = np.zeros(model.n_dims)
        fn = self._lib.duration_rk4
        fn.restype = ctypes.c_double
        fn.argtypes = [ctypes.c_void_p] * 6 + [ctypes.c_double] * 2 + [ctypes.c_long] + [ctypes.c_double] * 3
        self._fn = fn
        self._pointers = (*(a.ctypes.data for a in self._arrays), self._x.ctypes.data)

    def __call__(self, x, lam: float, h: float, horizon: float, p: float, v: float) -> float:
        self._x[:] = x
        # the numpy loop's step count: ceil(horizon / h) steps after the start
        return self._fn(*self._pointers, lam, h, int(np.ceil(horizon / h)), horizon, p, v)


def _below_interval(y0: np.ndarray, y1: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray]:
    """Where ``y0 + theta (y1 - y0) < c`` on ``theta in [0, 1]``: interval ``[lo, hi]`` (empty: lo > hi)."""
    dy = y1 - y0
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = np.where(dy != 0, (c - y0) / dy, np.inf)
    lo = np.where(y0 < c, 0.0, np.where(dy < 0, cross, 2.0))
    hi = np.where(y0 < c, np.where(dy > 0, np.minimum(cross, 1.0), 1.0), np.where(dy < 0, 1.0, -1.0))
    return lo, hi


def rk4_model_time(f, x, *, lam: float, step: float, horizon: float, p: float, v: float) -> float:
    """Model time until ``|x| < p`` and ``lam |f_x| < v`` along RK4 steps of ``x' = f(x)``.

    The crossing is interpolated between samples (see :func:`first_crossing`); ``horizon`` if the
    thresholds are not met within it. ``f`` maps a state (2 d,) to its derivative (2 d,).
    """
    x, prev = np.asarray(x, dtype=float), None
    half = x.shape[0] // 2
    for i in range(int(np.ceil(horizon / step)) + 1):
        k1 = f(x)
        a, b = np.array([np.linalg.norm(x[:half])]), np.array([np.linalg.norm(k1[:half])])
        hit = first_crossing(a, b, lam, p, v, prev)
        if hit is not None:
            return 0.0 if prev is None else (i - 1 + hit[1]) * step
        prev = (a[0], b[0])
        x = rk4_step(f, x, step, k1=k1)
    return horizon


def first_crossing(a: np.ndarray, b: np.ndarray, lam: float, p: float, v: float, prev):
    """Index and fraction of the first threshold crossing in a block of samples, or None.

    The rendezvous test of every duration predictor (numpy, CasADi, C, and the CVODES peer of the
    benchmark): ``|x| < p`` and ``lam |f_x| < v``. Both signals are interpolated linearly between
    samples and the crossing is the first ``theta`` at which both tests hold, so a window shorter
    than a step in which both hold (the velocity of a learned approach can dip below the threshold
    briefly as the position crosses its own) is not missed.

    Parameters
    ----------
    a, b : ndarray of shape (n,)
        ``|x|`` and ``|f_x|`` (the unscaled model's position rate) at consecutive samples.
    lam : float
        Temporal scaling; the velocity test is on ``lam |f_x|``.
    p, v : float
        Position [m] and velocity [m/s] thresholds.
    prev : (float, float) or None
        ``(|x|, |f_x|)`` at the sample before the block, or None at the start of the prediction.

    Returns
    -------
    (j, theta) or None
        The crossing is at ``theta`` of the way from the sample before ``j`` to sample ``j``
        (``(0, 0.0)`` when the very first sample of the prediction already passes).
    """
    if min(float(a.min()), np.inf if prev is None else prev[0]) >= p:
        return None  # the position test fails all through the block (the common case, so checked first)
    if prev is None:
        if a[0] < p and lam * b[0] < v:
            return 0, 0.0
        a0, b0, a1, b1, offset = a[:-1], b[:-1], a[1:], b[1:], 1
    else:
        a0, b0 = np.r_[prev[0], a[:-1]], np.r_[prev[1], b[:-1]]
        a1, b1, offset = a, b, 0
    lo_a, hi_a = _below_interval(a0, a1, p)
    lo_b, hi_b = _below_interval(lam * b0, lam * b1, v)
    lo, hi = np.maximum(lo_a, lo_b), np.minimum(hi_a, hi_b)
    hit = np.flatnonzero(lo <= hi)
    if hit.size == 0:
        return None
    j = int(hit[0])
    return j + offset, float(lo[j])


def time_scaled_field(f, lam: float, *, second_order: bool):
    """The field of the learned system run ``lam`` times faster, ``x~(t) = x(lam t)``.

    First order (any model over ``xi``): ``xi~' = lam f(xi~)``. Second order (``xi = [x, v]`` with
    ``f = [v, f_v]``): ``x~' = lam x'`` and ``x~'' = lam^2 x''``, so the scaled state is
    ``[x~, v~] = [x(lam t), lam v(lam t)]`` and its field is ``[v~, lam^2 f_v(x~, v~ / lam)]``. That
    keeps ``d/dt x~ = v~``; ``lam f`` would not (it would scale the position rate but not the
    state's velocity).

    Parameters
    ----------
    f : callable
        ``(2 d,) -> (2 d,)``.
    lam : float
        ``> 0``.
    second_order : bool

    Returns
    -------
    callable
        ``(2 d,) -> (2 d,)``.
    """
    lam = check_positive(lam, "lam")
    if not second_order:
        return lambda xi: lam * f(xi)

    def scaled(xi):
        half = xi.shape[0] // 2
        return np.r_[xi[half:], lam * lam * f(np.r_[xi[:half], xi[half:] / lam])[half:]]

    return scaled


#: RK4 step [s] of the duration prediction per model structure (:func:`prediction_step`)
PREDICTION_STEPS = {"first_order": 0.02, "second_order": 0.01}


def prediction_step(model: DSModel) -> float:
    """The default RK4 step of the duration prediction for ``model`` [s]: 20 ms first order, 10 ms second.

    The predicted catch time from successive states of one path must agree, or the timing loop
    chases the prediction's own error. Measured along the unscaled path from Fig. 4's start, every
    10 ms (one timing period): the shipped first-order model's ``t + R`` varies by 0.007 ms
    peak to peak at a 20 ms step; the second-order K 12 model's by 0.41 ms, alternating from period
    to period (the RK4 grid shifts by half a step each period), which a loop at a 3 ms offset
    cannot resolve. At a 10 ms step that is 0.002 ms, for 1.4 times the cost of a prediction from
    that start (about twice on ``seds-opt bench timing``'s random states, whose paths are longer;
    both measured with CasADi's generated C, before the ``c`` kernel).
    """
    if not isinstance(model, DSModel):
        raise InvalidTypeError(f"model must be a DSModel, got {type(model).__name__}")
    return PREDICTION_STEPS[model.structure]


class DurationPredictor:
    """Remaining time of the (scaled) learned system to the rendezvous thresholds.

    Parameters
    ----------
    model : DSModel
        Relative-state model over ``xi = [x, x_dot]`` (even dimension ``2 d``).
    position_threshold, velocity_threshold : float
        The rendezvous test ``|x| < p`` and ``lambda |f_x(xi)| < v``.
    step : float, optional
        RK4 step in the model's own time [s]; ``None``: :func:`prediction_step` (0.02 s first
        order, 0.01 s second order). With linear interpolation of the crossing, 0.02 s
        predicts within a few ms of a 1 ms step (``seds-opt bench timing`` reports the error; the
        loop re-predicts every period, so the error shrinks with the remaining time).
    horizon : float
        Longest prediction (model time) [s].
    method : {"auto", "numpy", "casadi", "casadi_c", "c"}
        ``numpy``: the reference loop (:func:`rk4_model_time`); ``casadi``: chunks of RK4 steps in
        CasADi's virtual machine; ``casadi_c``: the same chunks as CasADi's generated C, compiled;
        ``c``: this package's C kernel, one call per prediction that stops at the crossing.
        ``auto``: ``c`` if a C compiler works, else ``casadi``. All agree to round-off (tested).
    chunk : int
        Steps per call of the ``casadi`` and ``casadi_c`` back-ends; the prediction stops after the
        first chunk that holds the crossing. 128 steps measured fastest for the generated C on the
        first-order model, both from catch starts and along a catch, against 16, 32, 48, 64, 96 and 192.

    Attributes
    ----------
    method : str
        The back-end in use.
    """

    def __init__(self, model: DSModel, *, position_threshold: float = 0.01, velocity_threshold: float = 0.02,
                 step: float | None = None, horizon: float = 30.0, method: str = "auto", chunk: int = 128):
        if not isinstance(model, DSModel):
            raise InvalidTypeError(f"model must be a DSModel, got {type(model).__name__}")
        if model.n_dims % 2:
            raise InvalidValueError(f"model must be over [x, x_dot] (even state dimension), got {model.n_dims}")
        self.model = model
        self.p = check_positive(position_threshold, "position_threshold")
        self.v = check_positive(velocity_threshold, "velocity_threshold")
        self.h = prediction_step(model) if step is None else check_positive(step, "step")
        self.horizon = check_positive(horizon, "horizon")
        self.chunk = check_int(chunk, "chunk", minimum=2)
        check_choice(method, "method", {"auto", *PREDICTION_METHODS})
        self._rhs = gmr_single_state(model.terms)
        self._fn = self._kernel = None
        if method == "auto":
            try:
                self._kernel = _compiled_kernel(model)
                method = "c"
            except (RuntimeError, OSError, subprocess.CalledProcessError):
                method = "casadi"
        if method == "casadi":
            self._fn = _casadi_chunk(model, self.h, self.chunk)
        elif method == "casadi_c":
            self._fn = _compiled_chunk(model, self.h, self.chunk)
        elif method == "c" and self._kernel is None:
            self._kernel = _compiled_kernel(model)
        self.method = method

    @property
    def rhs(self):
        """The model as a fast single-state callable ``(2 d,) -> (2 d,)`` (no input checks)."""
        return self._rhs

    def model_time(self, xi, lam: float = 1.0, state_scaling: float | None = None) -> float:
        """Model time ``s*`` to the thresholds at scaling ``lam`` (``horizon`` if not reached).

        A first-order model scaled by ``lam`` runs ``xi' = lam f(xi)``: the same path, ``lam`` times
        faster, so ``s*`` is the unscaled model's time from ``xi``. A second-order model scales
        consistently (:func:`time_scaled_field`): its scaled path from ``[x, v]`` is
        ``[x(lam t), lam x'(lam t)]`` for the unscaled path from the model's own state
        ``[x, v / state_scaling]``, so ``s*`` is measured from that state. Either way the velocity
        test is ``lam |f_x| < v``.

        Parameters
        ----------
        xi : array-like of shape (2 d,)
        lam : float
            The scaling from now on.
        state_scaling : float, optional
            Second order only: the scaling the physical state ``xi`` was reached at (its model
            state is ``[x, v / state_scaling]``). Default ``lam``: a catch that has run at ``lam``.
            A catcher that warps time exactly (:class:`~seds_opt.catching.control.ConsistentCatcher`)
            keeps its model state when ``lambda`` changes, so the effect of another ``lam`` on its
            duration is taken with the present one held here.

        Returns
        -------
        float
        """
        x = as_1d_float(xi, "xi", length=self.model.n_dims)
        lam = check_positive(lam, "lam")
        state_scaling = lam if state_scaling is None else check_positive(state_scaling, "state_scaling")
        if self.model.structure == "second_order" and state_scaling != 1.0:
            half = x.shape[0] // 2
            x = np.r_[x[:half], x[half:] / state_scaling]
        if self.method == "numpy":
            return self._model_time_numpy(x, lam)
        if self.method == "c":
            return self._kernel(x, lam, self.h, self.horizon, self.p, self.v)
        half = x.shape[0] // 2
        prev = None
        n_chunks = int(np.ceil(self.horizon / (self.h * self.chunk)))
        for c in range(n_chunks):
            states, norms = self._fn(x)
            norms = np.asarray(norms)
            hit = first_crossing(norms[0], norms[1], lam, self.p, self.v, prev)
            if hit is not None:
                j, theta = hit
                return ((c * self.chunk + j - 1) + theta) * self.h if (j or prev is not None) else 0.0
            prev = (norms[0, -1], norms[1, -1])
            x = np.asarray(states[:, -1]).reshape(-1)
            if not np.all(np.isfinite(x)) or np.linalg.norm(x[:half]) > 1e6:
                break
        return self.horizon

    def _model_time_numpy(self, x: np.ndarray, lam: float) -> float:
        return rk4_model_time(self._rhs, x, lam=lam, step=self.h, horizon=self.horizon, p=self.p, v=self.v)

    def remaining_time(self, xi, lam: float = 1.0, state_scaling: float | None = None) -> float:
        """Real time the system scaled by ``lam`` still needs to reach the thresholds: ``s*(lam) / lam``.

        ``state_scaling``: see :meth:`model_time`.
        """
        lam = check_positive(lam, "lam")
        return self.model_time(xi, lam, state_scaling) / lam

    def plant_gain(self, xi, lam: float = 1.0, rel_step: float = 0.02, state_scaling: float | None = None) -> float:
        """``g = -dR/dlambda`` at ``(xi, lam)`` by central differences: the gain of the lambda loop.

        For a fixed crossing point ``g = R / lambda``; the ``lambda``-dependent velocity test makes it
        a little smaller (and, once that test alone is left, negative: a faster catch is a faster
        relative velocity, which must fall further). ``rel_step`` is the relative step of the
        difference, in ``(0, 1)``. A second-order model's state is held at ``state_scaling``
        (default ``lam``, see :meth:`model_time`) for both sides of the difference.
        """
        lam = check_positive(lam, "lam")
        rel_step = check_positive(rel_step, "rel_step")
        if rel_step >= 1:
            raise InvalidValueError(f"rel_step must be < 1 (lam - rel_step lam must stay > 0), got {rel_step!r}")
        state_scaling = lam if state_scaling is None else check_positive(state_scaling, "state_scaling")
        dl = rel_step * lam
        return -(self.remaining_time(xi, lam + dl, state_scaling)
                 - self.remaining_time(xi, lam - dl, state_scaling)) / (2 * dl)


# ----------------------------------------------------------------------------------------------
# gains, controller, catch points
# ----------------------------------------------------------------------------------------------

#: normalised default gains ``(g kP, g kD)`` at the largest plant gain of the catch (chosen in
#: ``seds_opt.analysis.timing_loop``): ``g kP <= 1`` from ``lambda_0 = 1`` to the equilibrium
#: ``lambda*`` (no overshoot), and there a real pole ``1 - g* / g_max`` in ``[0, 1)`` (deadbeat when
#: ``g* = g_max``, i.e. for a target later than the unmodified catch), gain margin ``>= 2``
DEFAULT_NORMALISED_GAINS = (1.0, 0.0)
DEFAULT_GAIN_SAFETY = 1.0


def default_gains(g_max: float, normalised=DEFAULT_NORMALISED_GAINS, safety: float = DEFAULT_GAIN_SAFETY):
    """Gains ``(kP, kD) = normalised / (safety g_max)`` for a loop whose plant gain stays below ``g_max``.

    The closed-loop polynomial ``z^2 + (g (kP + kD) - 1) z - g kD`` depends on ``g kP`` and ``g kD``
    only, so gains are designed in normalised form and scaled by the largest expected plant gain.
    """
    g_max = check_positive(g_max, "g_max")
    return normalised[0] / (safety * g_max), normalised[1] / (safety * g_max)


def largest_plant_gain(predictor: DurationPredictor, xi, t: float, target: float,
                       lambda_bounds=DEFAULT_LAMBDA_BOUNDS) -> float:
    """The largest plant gain ``g = -dR/dlambda`` expected over a catch that starts at ``(t, xi)``.

    ``g`` is about ``R / lambda``: it shrinks as the remaining time ``R`` shrinks, so its maximum is
    at the start, either at ``lambda_0 = 1`` or at the scaling ``lambda*`` that meets the target
    (``lambda* = R(1) / (T - t)`` for a fixed crossing point, clipped to the bounds), whichever is
    larger (``g ~ s* / lambda^2``: slowing down raises it, speeding up lowers it). The loop's
    stability is decided at ``lambda*`` (``seds_opt.analysis.timing_loop.operating_point``); the
    maximum with ``lambda = 1`` keeps the first move from overshooting.
    """
    lo, hi = _check_lambda_bounds(lambda_bounds)
    t, target = check_finite(t, "t"), check_finite(target, "target")
    gains = []
    # the catch starts at lambda = 1: a second-order model's state is the one reached at 1
    held = {"state_scaling": 1.0} if isinstance(predictor, DurationPredictor) else {}
    r1 = predictor.remaining_time(xi, 1.0)
    lam_star = float(np.clip(r1 / max(target - t, 1e-3), lo, hi))
    for lam in (1.0, lam_star):
        # capped at 2 R / lambda: a short window in which both tests hold can appear or vanish between
        # lam +- 2 %, and that jump of the crossing is not the loop's slope
        gains.append(min(predictor.plant_gain(xi, lam, **held), 2.0 * predictor.remaining_time(xi, lam, **held) / lam))
    return max(*gains, 1e-3)


#: relative step of the one-sided test of the plant gain's sign in a second-order catch's end phase
END_PHASE_STEP = 0.02


class TimingController:
    """Eq. (11) as a stateful controller: call :meth:`update` once per controller period.

    Parameters
    ----------
    predictor : DurationPredictor
    config : TimingConfig

    Attributes
    ----------
    lam : float
        Current scaling.
    kp, kd : float
        Gains in use (chosen at the first update when the config leaves them ``None``).
    history : dict of lists
        ``t``, ``lambda``, ``t_hat``, ``target`` and ``plant_gain`` (first update only) per period.
    """

    def __init__(self, predictor: DurationPredictor, config: TimingConfig):
        if not isinstance(config, TimingConfig):
            raise InvalidTypeError(f"config must be a seds_opt.timing.TimingConfig, got {type(config).__name__}")
        # a DurationPredictor, or any object with its remaining_time (and plant_gain for automatic gains)
        needs = ("remaining_time",)
        if config.kp is None or config.kd is None:
            needs += ("plant_gain",)
        missing = [name for name in needs if not callable(getattr(predictor, name, None))]
        if missing:
            raise InvalidTypeError(f"predictor must be a seds_opt.timing.DurationPredictor (or provide "
                            f"{', '.join(needs)}), got {type(predictor).__name__} without {', '.join(missing)}")
        self.predictor = predictor
        self.config = config
        self.lam = 1.0
        self.kp, self.kd = config.kp, config.kd
        self._t_hat_prev = None
        self.frozen = False
        self.history = {"t": [], "lambda": [], "t_hat": [], "target": []}
        self.plant_gain0 = None
        self.last_prediction = None  # (t_hat, target) of the last update with time left (R > 0)

    def update(self, t: float, xi, target: float) -> float:
        """Predict ``T_hat`` at time ``t`` from the reference state ``xi``, update and return lambda.

        Parameters
        ----------
        t : float
            Elapsed time [s].
        xi : array-like of shape (2 d,)
            Current reference state.
        target : float
            Desired catch time [s] (may change from period to period).

        Raises
        ------
        ValueError, TypeError
            On a non-finite ``t`` or ``target``, or (for a :class:`DurationPredictor`) an ``xi`` that is
            not a finite vector of the model's state length; the controller's state is left unchanged.
        """
        cfg = self.config
        t = check_finite(t, "t")
        target = check_finite(target, "target")
        if isinstance(self.predictor, DurationPredictor):
            xi = as_1d_float(xi, "xi", length=self.predictor.model.n_dims)
        # everything that can fail runs before the state changes
        kp, kd, plant_gain0 = self.kp, self.kd, self.plant_gain0
        if kp is None or kd is None:
            plant_gain0 = largest_plant_gain(self.predictor, xi, t, target, cfg.lambda_bounds)
            kp_auto, kd_auto = default_gains(plant_gain0)
            kp = kp_auto if kp is None else kp
            kd = kd_auto if kd is None else kd
        remaining = float(self.predictor.remaining_time(xi, self.lam))
        if not np.isfinite(remaining):
            raise InvalidValueError(f"the predictor's remaining time is not finite ({remaining}) at t = {t}")
        self.kp, self.kd, self.plant_gain0 = kp, kd, plant_gain0
        t_hat = t + remaining
        self.history["t"].append(t)
        self.history["t_hat"].append(t_hat)
        self.history["target"].append(target)
        if remaining > 0.0:
            self.last_prediction = (t_hat, target)
        if remaining <= 0.0:
            self.frozen = True  # inside the thresholds: no authority left, keep lambda
        elif self._authority_reversed(xi, remaining):
            self.frozen = True  # the end phase: a faster lambda would now end later; keep lambda
        else:
            prev = t_hat if self._t_hat_prev is None else self._t_hat_prev
            self.lam = lambda_update(self.lam, t_hat, prev, target, self.kp, self.kd, cfg.lambda_min, cfg.lambda_max)
        self._t_hat_prev = t_hat
        self.history["lambda"].append(self.lam)
        return self.lam

    def _authority_reversed(self, xi, remaining: float) -> bool:
        """Whether a second-order catch is in its end phase, where the plant gain ``-dR/dlambda`` is <= 0.

        There the velocity test alone is left, and a larger ``lambda`` is at once a faster relative
        velocity (``x~' = lambda x'``) that has further to fall: the loop's sign reverses and eq. (11)
        would drive ``lambda`` the wrong way (measured on the damped oscillator of
        ``tests/test_second_order.py``: an early target missed by 22 ms). A first-order reference
        keeps its own state whatever lambda does, and its loop is left as analysed.
        """
        pred = self.predictor
        if not (isinstance(pred, DurationPredictor) and pred.model.structure == "second_order"):
            return False
        faster = (1.0 + END_PHASE_STEP) * self.lam
        return bool(pred.remaining_time(xi, faster, state_scaling=self.lam) >= remaining)

    def saturated(self) -> bool:
        """Whether lambda ended at one of its bounds."""
        return bool(np.isclose(self.lam, self.config.lambda_max) or np.isclose(self.lam, self.config.lambda_min))

    def reached_target(self, tolerance: float | None = None) -> bool:
        """Whether the last prediction met the last target within ``tolerance`` (default half a period).

        ``False`` means the target was infeasible within the lambda bounds (or the loop had no time
        left to get there): the catch then happens at the bound's time instead.
        """
        if self.last_prediction is None:
            return False
        tol = 0.5 * self.config.period if tolerance is None else tolerance
        return bool(abs(self.last_prediction[0] - self.last_prediction[1]) <= tol)


def object_arrival_time(position, velocity, target, acceleration=None, *, horizon: float = 20.0,
                        resolution: float = 0.01) -> tuple[float, float]:
    """When the object's predicted path passes closest to ``target``, and how close.

    The path is ``o + v tau + a tau^2 / 2`` for ``tau`` in ``[0, horizon]`` (a braking object is
    stopped where its velocity along the initial direction would reverse).

    Parameters
    ----------
    position, velocity : array-like of shape (d,)
        Measured object state.
    target : array-like of shape (d,)
        Desired catch position.
    acceleration : array-like of shape (d,), optional
        Estimated acceleration (default zero).
    horizon, resolution : float
        Search window and grid of ``tau`` [s]; the minimum is refined by Newton steps on
        ``(o(tau) - target) . o'(tau) = 0``.

    Returns
    -------
    tau : float
        Time from now [s].
    miss_distance : float
        ``|o(tau) - target|`` [m].
    """
    o = as_1d_float(position, "position")
    v = as_1d_float(velocity, "velocity", length=o.size)
    p = as_1d_float(target, "target", length=o.size)
    a = np.zeros_like(o) if acceleration is None else as_1d_float(acceleration, "acceleration", length=o.size)
    horizon = check_positive(horizon, "horizon")
    resolution = check_positive(resolution, "resolution")
    speed2 = float(v @ v)
    t_stop = horizon
    if speed2 > 0 and float(a @ v) < 0:
        t_stop = min(horizon, -speed2 / float(a @ v))
    taus = np.arange(0.0, t_stop + resolution, resolution)
    taus = np.minimum(taus, t_stop)
    path = o[None] + np.outer(taus, v) + 0.5 * np.outer(taus**2, a)
    dist = np.linalg.norm(path - p[None], axis=1)
    i = int(np.argmin(dist))
    tau = float(taus[i])
    for _ in range(3):  # Newton on the projection condition, kept inside [0, t_stop]
        r = o + v * tau + 0.5 * a * tau**2 - p
        dr = v + a * tau
        den = float(dr @ dr + r @ a)
        if den <= 1e-12:
            break
        tau = float(np.clip(tau - float(r @ dr) / den, 0.0, t_stop))
    miss = float(np.linalg.norm(o + v * tau + 0.5 * a * tau**2 - p))
    return tau, miss


@dataclass(frozen=True)
class CatchPointChoice:
    """:func:`choose_catch_point`: where and when to catch, and whether any point is reachable.

    Attributes
    ----------
    feasible_window : (float, float)
        ``[R(lambda_max), R(lambda_min)]``: the catch times (from now) the scaled approach can meet, s.
    feasible : bool
        Some point of the object's path inside the workspace falls in that window.
    catch_time : float or None
        From now, s.
    catch_position : tuple of float or None
        m.
    time_left : float
        Seconds the object stays in the workspace after the catch (0 if infeasible).
    """

    feasible_window: tuple
    feasible: bool
    catch_time: float | None
    catch_position: tuple | None
    time_left: float

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {"feasible_window": list(self.feasible_window), "feasible": self.feasible,
                "catch_time": self.catch_time,
                "catch_position": None if self.catch_position is None else list(self.catch_position),
                "time_left": self.time_left}


def choose_catch_point(predictor: DurationPredictor, xi, position, velocity, *, workspace_radius: float,
                       lambda_bounds=DEFAULT_LAMBDA_BOUNDS, acceleration=None, horizon: float = 20.0,
                       resolution: float = 0.01, center=None) -> CatchPointChoice:
    """The catch point on the object's predicted path that leaves the most time after the approach.

    The catch must happen inside the workspace (``|o(tau) - center| <= workspace_radius``) and in the
    feasible window ``[R(lambda_max), R(lambda_min)]`` of the scaled approach. Among those times,
    the earliest one leaves the longest time before the object leaves the workspace, which is what
    the catcher has left to decelerate with the object after the catch.

    Parameters
    ----------
    predictor : DurationPredictor
    xi : array-like of shape (2 d,)
        Current relative state (the reference).
    position, velocity : array-like of shape (d,)
        Measured object state.
    workspace_radius : float
    lambda_bounds : (float, float)
    acceleration : array-like of shape (d,), optional
    horizon, resolution : float
    center : array-like of shape (d,), optional
        Workspace center (default: origin).

    Returns
    -------
    CatchPointChoice
    """
    o = as_1d_float(position, "position")
    v = as_1d_float(velocity, "velocity", length=o.size)
    a = np.zeros_like(o) if acceleration is None else as_1d_float(acceleration, "acceleration", length=o.size)
    center = np.zeros_like(o) if center is None else as_1d_float(center, "center", length=o.size)
    radius = check_positive(workspace_radius, "workspace_radius")
    lambda_lo, lambda_hi = _check_lambda_bounds(lambda_bounds)
    horizon = check_positive(horizon, "horizon")
    resolution = check_positive(resolution, "resolution")
    lo, hi = predictor.remaining_time(xi, lambda_hi), predictor.remaining_time(xi, lambda_lo)
    taus = np.arange(0.0, horizon + resolution, resolution)
    path = o[None] + np.outer(taus, v) + 0.5 * np.outer(taus**2, a)
    inside = np.linalg.norm(path - center[None], axis=1) <= radius
    ok = inside & (taus >= lo) & (taus <= hi)
    if not ok.any():
        return CatchPointChoice((lo, hi), False, None, None, 0.0)
    i = int(np.flatnonzero(ok)[0])
    leave = np.flatnonzero(~inside[i:])
    time_left = float(taus[i + leave[0]] - taus[i]) if leave.size else float(horizon - taus[i])
    return CatchPointChoice((lo, hi), True, float(taus[i]), tuple(path[i].tolist()), time_left)


#: Largest speed-up ``lambda`` :func:`auto_catch_point` plans with: at the ``lambda_max = 3`` edge of
#: the feasible window the tracker's acceleration limit, not the timing loop, decides the catch time
#: (measured ~0.1 s late), so the chosen point leaves the loop room at 1.5x the learned speed.
AUTO_CATCH_POINT_MAX_LAMBDA = 1.5


def auto_catch_point(model: DSModel, object_start, object_velocity, *, catcher_start=None,
                     workspace_radius: float, position_threshold: float = 0.01, velocity_threshold: float = 0.02,
                     max_lambda: float = AUTO_CATCH_POINT_MAX_LAMBDA) -> CatchPointChoice:
    """The catch point for a catch starting now from rest at ``catcher_start`` (``--target-position auto``).

    :func:`choose_catch_point` from the start's relative state, with the window's fast edge at
    ``max_lambda`` (default :data:`AUTO_CATCH_POINT_MAX_LAMBDA`) and the workspace centred on the catcher.

    Raises
    ------
    ValueError
        When no point inside the workspace is reachable in the window.
    """
    o = as_1d_float(object_start, "object_start")
    v = as_1d_float(object_velocity, "object_velocity", length=o.size)
    catcher = np.zeros_like(o) if catcher_start is None else as_1d_float(catcher_start, "catcher_start",
                                                                           length=o.size)
    pred = DurationPredictor(model, position_threshold=position_threshold, velocity_threshold=velocity_threshold)
    choice = choose_catch_point(pred, np.r_[o - catcher, v], o, v, workspace_radius=workspace_radius,
                                center=catcher, lambda_bounds=(TimingConfig.lambda_min, max_lambda))
    if not choice.feasible:
        raise InvalidValueError(f"no catch point inside the workspace (radius {workspace_radius} m) is reachable "
                                f"in the feasible window {choice.feasible_window} s")
    return choice
