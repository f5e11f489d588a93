"""Demonstrations: validation, smoothing, differentiation, trimming, subsampling, shift to the target.

The pipeline follows the preprocessing of the original SEDS toolbox (velocity by forward
difference with the last velocity set to zero, trimming of quiet starts and ends, shift so that
the target is the origin) and adds optional Savitzky–Golay smoothing, central or Savitzky–Golay
derivatives, non-uniform sampling times and subsampling.

All demonstration arrays have one row per sample: ``positions[i]`` has shape (T_i, d).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .._validation import as_1d_float, as_2d_float, check_int, check_positive, readonly_float_copy
from ..exceptions import DemonstrationError, DimensionError, InvalidIndexError, InvalidTypeError, InvalidValueError

__all__ = [
    "Demonstrations",
    "SavitzkyGolay",
    "preprocess_demonstrations",
    "check_components_supported",
    "VELOCITY_METHODS",
]

VELOCITY_METHODS = ("forward", "central", "savgol")
"""Accepted values of ``velocity_method`` in :func:`preprocess_demonstrations`."""


@dataclass(frozen=True, eq=False)
class Demonstrations:
    """Preprocessed demonstrations, concatenated, in the frame where the attractor is the origin.

    Parameters
    ----------
    X : array-like of shape (N, d)
        Positions, shifted so that the attractor is the origin; demo after demo.
    X_dot : array-like of shape (N, d)
        Velocities paired with the rows of ``X``.
    lengths : sequence of int
        Samples per demonstration, in order; they sum to N.
    attractor : array-like of shape (d,)
        The attractor in the original frame, i.e. the shift that was subtracted from the positions.

    Notes
    -----
    The arrays are stored as read-only float64 copies. Instances compare by identity.
    """

    X: np.ndarray
    X_dot: np.ndarray
    lengths: tuple[int, ...]
    attractor: np.ndarray

    def __post_init__(self):
        X = as_2d_float(self.X, "X")
        X_dot = as_2d_float(self.X_dot, "X_dot")
        if X_dot.shape != X.shape:
            raise DimensionError(f"X_dot must have the shape of X {X.shape}, got {X_dot.shape}")
        if isinstance(self.lengths, str | bytes) or not isinstance(self.lengths, Sequence | np.ndarray):
            raise InvalidTypeError(f"lengths must be a sequence of int, got {type(self.lengths).__name__}")
        lengths = tuple(check_int(n, f"lengths[{i}]", minimum=1) for i, n in enumerate(self.lengths))
        if not lengths:
            raise DemonstrationError("lengths must name at least one demonstration, got an empty sequence")
        if sum(lengths) != X.shape[0]:
            raise DimensionError(
                f"lengths must sum to the number of rows of X ({X.shape[0]}), got sum {sum(lengths)}"
            )
        attractor = as_1d_float(self.attractor, "attractor", length=X.shape[1])
        object.__setattr__(self, "X", readonly_float_copy(X))
        object.__setattr__(self, "X_dot", readonly_float_copy(X_dot))
        object.__setattr__(self, "lengths", lengths)
        object.__setattr__(self, "attractor", readonly_float_copy(attractor))

    @property
    def n_demos(self) -> int:
        """Number of demonstrations."""
        return len(self.lengths)

    @property
    def n_dims(self) -> int:
        """State dimension d."""
        return self.X.shape[1]

    @property
    def n_samples(self) -> int:
        """Total number of samples N (all demos)."""
        return self.X.shape[0]

    @property
    def offsets(self) -> np.ndarray:
        """Row index in ``X`` where each demo starts, int array of shape (n_demos,)."""
        off = np.concatenate([[0], np.cumsum(self.lengths[:-1], dtype=np.int64)]).astype(np.int64)
        off.setflags(write=False)
        return off

    @property
    def groups(self) -> np.ndarray:
        """Demonstration index of every sample, int array of shape (N,): ``SEDS.fit(..., groups=)``."""
        out = np.repeat(np.arange(self.n_demos), self.lengths)
        out.setflags(write=False)
        return out

    @property
    def starts(self) -> np.ndarray:
        """First position of each demo (shifted frame), shape (n_demos, d)."""
        out = self.X[self.offsets]
        out.setflags(write=False)
        return out

    @property
    def ends(self) -> np.ndarray:
        """Last position of each demo (shifted frame), shape (n_demos, d)."""
        out = self.X[self.offsets + np.asarray(self.lengths) - 1]
        out.setflags(write=False)
        return out

    def demo(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities of demo ``i`` (negative indices count from the end).

        Returns
        -------
        X_i : ndarray of shape (T_i, d)
            Read-only view of the positions (shifted frame).
        X_dot_i : ndarray of shape (T_i, d)
            Read-only view of the velocities.
        """
        if isinstance(i, bool) or not isinstance(i, int | np.integer):
            raise InvalidTypeError(f"demo index must be an integer, got {i!r}")
        i = int(i)
        if not -self.n_demos <= i < self.n_demos:
            raise InvalidIndexError(f"demo index must be in [-{self.n_demos}, {self.n_demos}), got {i}")
        if i < 0:
            i += self.n_demos
        a = int(self.offsets[i])
        b = a + self.lengths[i]
        return self.X[a:b], self.X_dot[a:b]

    def __repr__(self) -> str:
        return (
            f"Demonstrations(n_demos={self.n_demos}, n_dims={self.n_dims}, n_samples={self.n_samples}, "
            f"attractor={self.attractor})"
        )


@dataclass(frozen=True)
class SavitzkyGolay:
    """Savitzky–Golay smoothing of the positions (``scipy.signal.savgol_filter`` per dimension).

    Parameters
    ----------
    window_length : int
        Odd number of samples in the fitting window, larger than ``polyorder``; it may not exceed
        the length of any demo.
    polyorder : int
        Degree of the local polynomial (>= 0; >= 1 for ``velocity_method="savgol"``).
    """

    window_length: int
    polyorder: int

    def __post_init__(self):
        for name in ("window_length", "polyorder"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise InvalidTypeError(f"SavitzkyGolay.{name} must be an integer, got {value!r}")
        if self.polyorder < 0:
            raise DemonstrationError(f"SavitzkyGolay.polyorder must be >= 0, got {self.polyorder}")
        if self.window_length < 1 or self.window_length % 2 == 0:
            raise DemonstrationError(
                f"SavitzkyGolay.window_length must be a positive odd integer, got {self.window_length}"
            )
        if self.window_length <= self.polyorder:
            raise DemonstrationError(
                f"SavitzkyGolay.window_length must be > polyorder, got window_length={self.window_length} "
                f"and polyorder={self.polyorder}"
            )


# ---------------------------------------------------------------------- validation helpers
def _as_demo_list(value, name: str) -> list:
    if isinstance(value, np.ndarray):
        raise DemonstrationError(
            f"{name} must be a list of (T_i, d) arrays, one per demo, got a single ndarray of shape "
            f"{value.shape}; wrap it as [{name}] or use list({name}) for a stack of demos"
        )
    if not isinstance(value, list | tuple):
        raise DemonstrationError(f"{name} must be a list of (T_i, d) arrays, got {type(value).__name__}")
    return list(value)


def _demo_array(value, name: str, i: int) -> np.ndarray:
    """Return ``value`` (the ``i``-th entry of ``name``) as a finite 2-D float array."""
    label = f"{name}[{i}] (demo {i})"
    if value is None or isinstance(value, str | bytes | dict):
        raise DemonstrationError(
            f"{label} must be a numeric array of shape (T, d), got {type(value).__name__}"
        )
    try:
        arr = np.asarray(value)
    except ValueError as exc:  # ragged nested lists
        raise DemonstrationError(f"{label} must be a numeric array of shape (T, d): {exc}") from None
    if arr.dtype.kind not in "iuf":
        raise DemonstrationError(
            f"{label} must be a numeric array of shape (T, d), got an array of dtype {arr.dtype}"
        )
    arr = np.array(arr, dtype=float)
    if arr.ndim == 1:
        raise DimensionError(
            f"{label} must be 2-D of shape (T, d) with one row per sample, got a 1-D array of shape "
            f"{arr.shape}; use reshape(-1, 1) for a 1-D state"
        )
    if arr.ndim != 2:
        raise DimensionError(f"{label} must be 2-D of shape (T, d), got {arr.ndim}-D shape {arr.shape}")
    if arr.shape[1] == 0:
        raise DimensionError(
            f"{label} must have at least one column (state dimension), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        row, col = np.argwhere(~np.isfinite(arr))[0]
        raise DemonstrationError(
            f"{label} holds a non-finite value ({arr[row, col]}) at sample {row}, dimension {col}"
        )
    return arr


def _check_length(n: int, min_samples: int, i: int, stage: str) -> None:
    if n < min_samples:
        raise DemonstrationError(f"demo {i} has {n} samples {stage}, fewer than min_samples={min_samples}")


def _time_steps(dt, times, n_demos: int, lengths: list[int]) -> list[np.ndarray] | None:
    """Per-demo sample times (list of (T_i,) arrays) from ``dt`` or ``times``; None if neither."""
    if dt is not None and times is not None:
        raise DemonstrationError("give either dt or times, not both")
    if dt is not None:
        if isinstance(dt, list | tuple | np.ndarray) and np.ndim(dt) > 0:
            dts = list(np.asarray(dt).reshape(-1)) if isinstance(dt, np.ndarray) else list(dt)
            if len(dts) != n_demos:
                raise DimensionError(f"dt must be a number or a list of {n_demos} numbers (one per demo), "
                                     f"got {len(dts)} values")
        else:
            dts = [dt] * n_demos
        out = []
        for i, (step, n) in enumerate(zip(dts, lengths, strict=True)):
            try:
                step = float(step)
            except (TypeError, ValueError):
                raise InvalidTypeError(f"dt for demo {i} must be a number, got {step!r}") from None
            if not math.isfinite(step) or step <= 0:
                raise DemonstrationError(f"dt for demo {i} must be finite and > 0, got {step!r}")
            out.append(step * np.arange(n, dtype=float))
        return out
    if times is not None:
        times = _as_demo_list(times, "times")
        if len(times) != n_demos:
            raise DimensionError(f"times must hold one array per demo ({n_demos}), got {len(times)}")
        out = []
        for i, (t, n) in enumerate(zip(times, lengths, strict=True)):
            try:
                t = np.asarray(t, dtype=float)
            except (TypeError, ValueError):
                raise DemonstrationError(f"times[{i}] (demo {i}) must be a numeric vector") from None
            if t.ndim == 2 and 1 in t.shape:
                t = t.reshape(-1)
            if t.ndim != 1 or t.shape[0] != n:
                raise DimensionError(
                    f"times[{i}] (demo {i}) must be a vector of length {n} (the demo's samples), "
                    f"got shape {t.shape}"
                )
            if not np.all(np.isfinite(t)):
                raise DemonstrationError(f"times[{i}] (demo {i}) holds non-finite values")
            steps = np.diff(t)
            if np.any(steps <= 0):
                k = int(np.argmax(steps <= 0))
                raise DemonstrationError(
                    f"times[{i}] (demo {i}) must be strictly increasing; t[{k}]={t[k]!r} and "
                    f"t[{k + 1}]={t[k + 1]!r}"
                )
            out.append(t)
        return out
    return None


def _uniform_step(t: np.ndarray, i: int) -> float:
    steps = np.diff(t)
    h = float(steps.mean())
    if np.max(np.abs(steps - h)) > 1e-6 * h:
        raise DemonstrationError(
            f"velocity_method='savgol' needs uniformly sampled demos; demo {i} has time steps from "
            f"{steps.min()!r} to {steps.max()!r}"
        )
    return h


def _velocities(x: np.ndarray, t: np.ndarray, method: str, smoothing, raw: np.ndarray, i: int) -> np.ndarray:
    """Velocity of one demo of positions ``x`` (T, d) sampled at times ``t`` (T,); last row is 0."""
    v = np.zeros_like(x)
    if method == "forward":
        v[:-1] = np.diff(x, axis=0) / np.diff(t)[:, None]
    elif method == "central":
        v[:-1] = np.gradient(x, t, axis=0)[:-1]
    else:  # savgol: derivative of the same local polynomial fit used for smoothing
        from scipy.signal import savgol_filter

        h = _uniform_step(t, i)
        fit = savgol_filter(raw, smoothing.window_length, smoothing.polyorder, deriv=1, delta=h, axis=0)
        v[:-1] = fit[:-1]
    return v


# ---------------------------------------------------------------------- main entry point
def preprocess_demonstrations(
    positions,
    *,
    dt=None,
    times=None,
    velocities=None,
    attractor=None,
    shift_each: bool = False,
    end_tolerance: float | None = None,
    smoothing: SavitzkyGolay | None = None,
    velocity_method: str = "forward",
    trim_speed: float | None = None,
    subsample: int = 1,
    min_samples: int = 3,
) -> Demonstrations:
    """Turn raw demonstrations into :class:`Demonstrations` for SEDS.

    Steps, in this order: validate; smooth the positions (optional); compute velocities (unless
    given); trim the quiet start and end (optional); subsample; shift to the attractor and check
    that every demo ends there.

    Parameters
    ----------
    positions : list of array-like, each of shape (T_i, d)
        One array per demo, one row per sample; lengths may differ, d may not.
    dt : float or list of float, optional
        Sampling step, for all demos or one per demo. Needed (or ``times``) when velocities are
        computed.
    times : list of array-like, each of shape (T_i,), optional
        Strictly increasing sample times per demo (non-uniform sampling allowed except for
        ``velocity_method="savgol"``). Give ``dt`` or ``times``, not both.
    velocities : list of array-like, each of shape (T_i, d), optional
        Velocities paired with the positions; then nothing is differentiated.
    attractor : array-like of shape (d,), optional
        The target in the original frame. Default: the mean of the demos' final positions.
    shift_each : bool, default False
        Shift each demo by its own final position (as the original SEDS toolbox does), so that every
        demo ends exactly at the origin; the reported ``attractor`` is then the mean final position.
        Cannot be combined with ``attractor``.
    end_tolerance : float, optional
        Largest allowed distance between a demo's final position and the attractor. Default:
        ``1e-3`` times the largest extent (max - min over any dimension) of all positions, plus
        ``1e-9``. Not checked when ``shift_each`` is True.
    smoothing : SavitzkyGolay, optional
        Savitzky–Golay filter applied to the positions of each demo, per dimension.
    velocity_method : {"forward", "central", "savgol"}, default "forward"
        ``"forward"``: ``(x_{t+1} - x_t) / (t_{t+1} - t_t)``, SEDS's pairing of x_t with the next
        step. ``"central"``: ``numpy.gradient`` over the sample times. ``"savgol"``: the derivative
        of the Savitzky–Golay fit given by ``smoothing`` (required). In every case the last
        velocity of each demo is set to 0.
    trim_speed : float, optional
        If given, each demo keeps the samples from the first one whose speed exceeds ``trim_speed``
        up to one past the last such sample (as SEDS's ``tol_cutting``). With computed velocities
        the last kept sample gets velocity 0, as in SEDS; given velocities are kept as they are.
    subsample : int, default 1
        Keep every ``subsample``-th sample of each demo, always keeping its final sample.
    min_samples : int, default 3
        Fewest samples a demo may have, checked on the input and after trimming and subsampling.

    Returns
    -------
    Demonstrations
        Positions shifted so that the attractor is the origin, with their velocities.

    Raises
    ------
    DemonstrationError
        Empty or non-list input, non-finite values, too-short demos, missing or invalid ``dt`` /
        ``times``, invalid smoothing or velocity method, a demo not ending at the attractor.
    DimensionError
        Arrays that are not 2-D, demos of different dimensions, velocities or times whose shape does
        not match the positions.

    Notes
    -----
    The original toolbox subtracts each demo's *untrimmed* last sample; here the shift uses the
    final sample after trimming, so that with ``shift_each=True`` every demo ends exactly at the
    origin.
    """
    # ---------------------------------------------------------------- validate
    pos_list = _as_demo_list(positions, "positions")
    if not pos_list:
        raise DemonstrationError("positions is empty: give at least one demonstration")
    min_samples = check_int(min_samples, "min_samples", minimum=1)
    subsample = check_int(subsample, "subsample", minimum=1)
    if velocity_method not in VELOCITY_METHODS:
        raise DemonstrationError(
            f"velocity_method must be one of {list(VELOCITY_METHODS)}, got {velocity_method!r}"
        )
    if smoothing is not None and not isinstance(smoothing, SavitzkyGolay):
        raise InvalidTypeError(f"smoothing must be None or a SavitzkyGolay, got {type(smoothing).__name__}")
    if trim_speed is not None:
        trim_speed = check_positive(trim_speed, "trim_speed", allow_zero=True)
    if end_tolerance is not None:
        end_tolerance = check_positive(end_tolerance, "end_tolerance", allow_zero=True)
    if attractor is not None and shift_each:
        raise InvalidValueError("give an attractor or shift_each=True, not both")

    pos = [_demo_array(p, "positions", i) for i, p in enumerate(pos_list)]
    d = pos[0].shape[1]
    for i, p in enumerate(pos):
        if p.shape[1] != d:
            raise DimensionError(
                f"all demos must have the same dimension; demo 0 has d={d}, demo {i} has d={p.shape[1]}"
            )
    n_demos = len(pos)
    lengths = [p.shape[0] for p in pos]

    compute_vel = velocities is None
    first_min = max(min_samples, 2) if compute_vel else min_samples
    for i, n in enumerate(lengths):
        _check_length(n, first_min, i, "in the input")

    if attractor is not None:
        attractor = as_1d_float(attractor, "attractor", length=d)

    vel = None
    if not compute_vel:
        vel_list = _as_demo_list(velocities, "velocities")
        if len(vel_list) != n_demos:
            raise DimensionError(f"velocities must hold one array per demo ({n_demos}), got {len(vel_list)}")
        vel = [_demo_array(v, "velocities", i) for i, v in enumerate(vel_list)]
        for i, (v, p) in enumerate(zip(vel, pos, strict=True)):
            if v.shape != p.shape:
                raise DimensionError(
                    f"velocities[{i}] (demo {i}) must have the shape of positions[{i}] {p.shape}, "
                    f"got {v.shape}"
                )

    t_list = _time_steps(dt, times, n_demos, lengths)
    if compute_vel and t_list is None:
        raise DemonstrationError("dt or times is needed to compute velocities (or pass velocities)")

    if smoothing is not None:
        for i, n in enumerate(lengths):
            if smoothing.window_length > n:
                raise DemonstrationError(
                    f"SavitzkyGolay.window_length={smoothing.window_length} exceeds the length of "
                    f"demo {i} ({n} samples)"
                )
    if compute_vel and velocity_method == "savgol":
        if smoothing is None:
            raise DemonstrationError("velocity_method='savgol' needs smoothing=SavitzkyGolay(...)")
        if smoothing.polyorder < 1:
            raise DemonstrationError(
                f"velocity_method='savgol' needs SavitzkyGolay.polyorder >= 1, got {smoothing.polyorder}"
            )

    # ---------------------------------------------------------------- smooth
    raw = pos
    if smoothing is not None:
        from scipy.signal import savgol_filter

        pos = [savgol_filter(p, smoothing.window_length, smoothing.polyorder, axis=0) for p in pos]

    # ---------------------------------------------------------------- differentiate
    if compute_vel:
        vel = [_velocities(p, t, velocity_method, smoothing, r, i)
               for i, (p, t, r) in enumerate(zip(pos, t_list, raw, strict=True))]

    # ---------------------------------------------------------------- trim, subsample
    out_pos, out_vel = [], []
    for i, (p, v) in enumerate(zip(pos, vel, strict=True)):
        if trim_speed is not None:
            fast = np.flatnonzero(np.linalg.norm(v, axis=1) > trim_speed)
            if fast.size == 0:
                raise DemonstrationError(
                    f"demo {i} has no sample faster than trim_speed={trim_speed!r} "
                    f"(its largest speed is {np.linalg.norm(v, axis=1).max()!r})"
                )
            stop = min(int(fast[-1]) + 2, p.shape[0])
            p, v = p[fast[0]:stop], v[fast[0]:stop].copy()
            if compute_vel:
                v[-1] = 0.0
            _check_length(p.shape[0], min_samples, i, f"after trimming with trim_speed={trim_speed!r}")
        if subsample > 1:
            keep = np.arange(0, p.shape[0], subsample)
            if keep[-1] != p.shape[0] - 1:
                keep = np.append(keep, p.shape[0] - 1)
            p, v = p[keep], v[keep]
            _check_length(p.shape[0], min_samples, i, f"after subsampling by {subsample}")
        out_pos.append(p)
        out_vel.append(v)

    # ---------------------------------------------------------------- shift
    ends = np.array([p[-1] for p in out_pos])
    if shift_each:
        attractor = ends.mean(axis=0)
        shifted = [p - p[-1] for p in out_pos]
    else:
        if attractor is None:
            attractor = ends.mean(axis=0)
        if end_tolerance is None:
            all_pos = np.vstack(out_pos)
            extent = float(np.max(all_pos.max(axis=0) - all_pos.min(axis=0)))
            end_tolerance = 1e-3 * extent + 1e-9
        dist = np.linalg.norm(ends - attractor, axis=1)
        for i, dist_i in enumerate(dist):
            if dist_i > end_tolerance:
                raise DemonstrationError(
                    f"demo {i} ends at {ends[i]}, {dist_i:.6g} from the attractor {attractor}, more than "
                    f"end_tolerance={end_tolerance:.6g}; pass shift_each=True to shift each demo by its "
                    f"own end point, or a larger end_tolerance"
                )
        shifted = [p - attractor for p in out_pos]

    return Demonstrations(
        X=np.vstack(shifted),
        X_dot=np.vstack(out_vel),
        lengths=tuple(p.shape[0] for p in shifted),
        attractor=attractor,
    )


def check_components_supported(n_samples: int, n_components: int, n_dims: int) -> None:
    """Check that ``n_samples`` points can support a GMM of ``n_components`` components.

    The rule is ``n_samples >= n_components * (2 * n_dims + 2)``: each component of the joint
    model over ``[xi, xi_dot]`` (dimension 2 d) needs more points than its mean has entries.

    Raises
    ------
    DemonstrationError
        If the rule fails.
    ValueError
        If ``n_components < 1``, ``n_dims < 1`` or ``n_samples < 0``.
    TypeError
        If an argument is not an integer.
    """
    n_samples = check_int(n_samples, "n_samples", minimum=0)
    n_components = check_int(n_components, "n_components", minimum=1)
    n_dims = check_int(n_dims, "n_dims", minimum=1)
    needed = n_components * (2 * n_dims + 2)
    if n_samples < needed:
        raise DemonstrationError(
            f"{n_samples} samples cannot support n_components={n_components} in d={n_dims}: the rule is "
            f"n_samples >= n_components * (2 * n_dims + 2) = {needed}"
        )
