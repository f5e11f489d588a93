"""Ping-pong-ball detection in depth images, and a Kalman tracker for its position and velocity.

Detection (:class:`BallDetector`), following the paper's pipeline
-----------------------------------------------------------------
1. **Background removal**: a pixel is foreground if it is valid and closer than the empty-scene
   background by more than ``max(foreground_min_diff, foreground_sigmas * std(z_bg))``. Pixels
   invalid in the frame are never foreground; pixels invalid in the background count as infinitely
   far (nothing in range there), so the background should be a median of several frames.
2. **Region growing**: foreground pixels are joined to their 4- or 8-neighbours when the depth
   difference is below ``depth_jump + jump_sigmas * sqrt(2) std(z)`` (connected components of that
   graph, ``scipy.sparse.csgraph``), so a ball in front of another foreground object is its own region.
3. **Most circle-like region**: at 160x120 a 40 mm ball covers only 5-25 pixels, so moment-based
   circularity is meaningless. Instead, each region is tested against the silhouette a 40 mm ball
   *would* have at that depth (an ellipse, since pixels are not square):

   * the expected ellipse is slid over the region (``scipy.ndimage.correlate``) and placed where it
     covers most region pixels; those pixels are the *core* (this cuts off a holding stick);
   * a sphere of the known radius is fitted to the core's 3-D points (Gauss-Newton, one pass of
     outlier removal), and its exact silhouette (pixels whose rays hit it) is predicted;
   * the **score** is the intersection-over-union of that silhouette with the region's pixels in a
     window of twice the ball's size (pixels invalid in this frame ignored), times a penalty for the
     fit's RMS residual. Regions too small (fewer than ``min_pixels`` or ``min_fill`` of the
     silhouette) or too large / not round (IoU below ``min_iou``) or not spherical (RMS residual
     above ``fit_rms_sigmas std(z) + fit_rms_floor``) are rejected. The best-scoring survivor wins.
4. **Position**: the ball's topmost point in the robot frame, as in the paper. Two estimates:

   * ``"topmost"`` (the paper's): the highest (robot z) back-projected 3-D point among the core's
     inliers. Simple, but the pixel grid samples the ball only every 5-12 mm, so the sampled
     highest point lies off the true top, and the maximum of noisy points is biased upwards;
   * ``"sphere"`` (default): the top of the fitted sphere, ``centre + r e_z``. It uses every
     ball pixel; in ``scripts/bench_detection.py`` (3 mm noise at 1 m, 1 % dropout, ball at
     0.5-1.5 m) its error was 2.0 mm median / 4.7 mm 95th percentile against 7.1 / 14.5 mm for
     ``"topmost"``.

   :attr:`Detection.center` is ``position - r e_z`` for both (the fitted centre for ``"sphere"``).

Search window (``DetectorConfig.search="window"``, the default): once the ball is found, steps 1-3
run only in a window around where it is expected (the tracker's prediction passed as
``predicted``, else the last detection moved by its last pixel motion), a few dozen pixels instead
of 19 200; the whole frame is searched only when the ball is not in the window (a loss, or the
first frame). On the recorded frames of the three Katana experiments the full-frame search gives
the detections of the previous, unwindowed detector exactly, and the windowed one the same except
for 2 of 810 frames of experiment 2 (< 0.9 mm, the holding stick cut at the window's edge moves the
region's median depth).

Velocity (:class:`BallTracker`)
-------------------------------
A Kalman filter per axis with a **constant-acceleration** model (the acceleration a random walk
driven by white jerk). Why: (i) it handles missed detections and irregular time stamps exactly by
predicting without an update, which a fixed-lag polynomial fit cannot without re-indexing its
window; (ii) the ball's accelerations are piecewise constant (gravity along the ramp, zero on the
table, ``g`` when falling), which the CA model follows *without lag*, whereas a constant-velocity
model or a low-order fit lags by ``a * delay``; (iii) its innovation covariance gives a chi-square
gate that rejects false detections. ``model="cv"`` is available (smoother at constant velocity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .._validation import as_1d_float, check_choice, check_finite, check_int, check_positive
from ..exceptions import DimensionError, InvalidTypeError, InvalidValueError
from .camera import CameraIntrinsics, _check_transform

__all__ = ["BallDetector", "BallTracker", "Detection", "DetectorConfig", "TrackerConfig"]


# ---------------------------------------------------------------------------- detection
@dataclass(frozen=True)
class DetectorConfig:
    """Parameters of :class:`BallDetector`.

    Parameters
    ----------
    ball_radius : float
        m (20 mm).
    noise_std_at_1m, noise_exponent, noise_floor : float
        Expected depth noise ``noise_floor + noise_std_at_1m * z**noise_exponent`` (match the camera).
    foreground_min_diff : float
        Minimum depth gap to the background for a foreground pixel, m.
    foreground_sigmas : float
        Foreground gap in units of the background's noise std.
    depth_jump, jump_sigmas : float
        Region growing joins neighbours closer in depth than ``depth_jump + jump_sigmas sqrt(2) std``.
        A 40 mm ball's neighbouring pixels differ by at most about 2 cm.
    connectivity : {4, 8}
        Pixel neighbourhood of region growing.
    min_pixels : int
        Smallest accepted core, pixels.
    min_fill : float
        Smallest accepted core as a fraction of the predicted silhouette (dropout, a partly hidden ball).
    min_iou : float
        Smallest accepted intersection-over-union with the predicted silhouette.
    fit_rms_sigmas, fit_rms_floor : float
        Largest accepted RMS residual of the sphere fit: ``fit_rms_sigmas std(z) + fit_rms_floor``.
    position_method : {"sphere", "topmost"}
        How the topmost point is estimated (see the module docstring).
    search : {"window", "full"}
        Search a window around the expected ball once it has been found, the whole frame only
        when it is lost (see :class:`BallDetector`), or the whole frame every time.
    window_radii : float
        Half-size of the search window in ball radii (pixels at the expected depth); the region of
        the ball plus a holding stick reaches 2-8 radii from its centre in the experiments.
    window_margin : int
        Pixels added to the window's half-size (prediction error).
    implementation : {"compiled", "numpy"}
        Steps 1-3 as one compiled call per search (:mod:`seds_opt.sim._compiled`, numba), or as
        the numpy reference it is tested against. The same detections either way but where rounding
        decides: a sphere fit to a fragment of 4-5 pixels is so ill-conditioned that the order of
        its sums can steer Gauss-Newton elsewhere (1 frame in 80 in the tests, the ball itself
        found by both). The compiled search is 12-42x faster (``scripts/bench_kernels.py``).
    """

    ball_radius: float = 0.020
    noise_std_at_1m: float = 0.003
    noise_exponent: float = 2.0
    noise_floor: float = 0.0
    foreground_min_diff: float = 0.015
    foreground_sigmas: float = 4.0
    depth_jump: float = 0.03
    jump_sigmas: float = 3.0
    connectivity: int = 8
    min_pixels: int = 3
    min_fill: float = 0.3
    min_iou: float = 0.45
    fit_rms_sigmas: float = 3.0
    fit_rms_floor: float = 0.004
    position_method: str = "sphere"
    search: str = "window"
    window_radii: float = 3.0
    window_margin: int = 3
    implementation: str = "compiled"

    def __post_init__(self):
        for name in ("ball_radius", "foreground_min_diff", "depth_jump", "fit_rms_floor"):
            check_positive(getattr(self, name), name)
        for name in ("noise_std_at_1m", "noise_exponent", "noise_floor", "foreground_sigmas", "jump_sigmas",
                     "fit_rms_sigmas"):
            check_positive(getattr(self, name), name, allow_zero=True)
        if self.connectivity not in (4, 8):
            raise InvalidValueError(f"connectivity must be 4 or 8, got {self.connectivity!r}")
        check_int(self.min_pixels, "min_pixels", minimum=1)
        for name in ("min_fill", "min_iou"):
            v = getattr(self, name)
            if not 0.0 <= float(v) <= 1.0:
                raise InvalidValueError(f"{name} must be in [0, 1], got {v!r}")
        check_choice(self.position_method, "position_method", {"sphere", "topmost"})
        check_choice(self.search, "search", {"window", "full"})
        check_positive(self.window_radii, "window_radii")
        check_int(self.window_margin, "window_margin", minimum=0)
        check_choice(self.implementation, "implementation", {"compiled", "numpy"})

    def noise_std(self, z) -> np.ndarray:
        """Expected depth-noise std at z-depth ``z``, m."""
        return self.noise_floor + self.noise_std_at_1m * np.abs(np.asarray(z, dtype=float)) ** self.noise_exponent


@dataclass(frozen=True)
class Detection:
    """One detected ball.

    Attributes
    ----------
    position : ndarray of shape (3,)
        Topmost point of the ball in the robot frame, m (by ``position_method``).
    centre : ndarray of shape (3,)
        Estimated centre in the robot frame, ``position - r e_z``, m.
    topmost : ndarray of shape (3,)
        The paper's estimate: the highest back-projected 3-D point of the region, robot frame, m.
    sphere_top : ndarray of shape (3,)
        Top of the fitted sphere, robot frame, m.
    pixel : ndarray of shape (2,)
        Projected centre ``(u, v)`` of the fitted sphere.
    depth : float
        z-depth of the fitted centre in the camera frame, m.
    n_pixels : int
        Pixels in the ball's core.
    score : float
        Circle similarity in [0, 1] (IoU with the predicted silhouette, penalised by the fit residual).
    iou : float
    fit_rms : float
        RMS residual of the sphere fit, m.
    n_candidates : int
        Regions considered in this frame.
    pixels : ndarray of shape (n_pixels, 2)
        ``(v, u)`` of the core pixels.
    search : {"window", "full"}
        Where it was found: in the window around the expected ball, or by a full-frame search.
    """

    position: np.ndarray
    center: np.ndarray
    topmost: np.ndarray
    sphere_top: np.ndarray
    pixel: np.ndarray
    depth: float
    n_pixels: int
    score: float
    iou: float
    fit_rms: float
    n_candidates: int
    pixels: np.ndarray = field(repr=False)
    search: str = "full"


def _solve_sym3(a: np.ndarray, b: np.ndarray):
    """Solve the symmetric 3x3 system ``a x = b`` by cofactors in Python floats (``None`` if singular).

    ``np.linalg.solve`` spends most of its ~10 µs on dispatch for a 3x3 system; this is the
    per-iteration solve of the sphere fit.
    """
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = a.tolist()
    c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0 or not math.isfinite(det):
        return None
    c11, c12, c22 = a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01
    b0, b1, b2 = b.tolist()
    return ((c00 * b0 + c01 * b1 + c02 * b2) / det, (c01 * b0 + c11 * b1 + c12 * b2) / det,
            (c02 * b0 + c12 * b1 + c22 * b2) / det)


def fit_sphere_known_radius(points, radius: float, initial, *, n_iter: int = 15,
                            max_shift: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares centre of a sphere of known radius through points (Gauss-Newton).

    Parameters
    ----------
    points : ndarray of shape (n, 3)
    radius : float
    initial : ndarray of shape (3,)
        Starting centre; for a visible cap, start behind the surface or the fit can converge to the
        mirrored (concave) solution.
    n_iter : int, optional
    max_shift : float, optional
        Stop as soon as the centre has moved farther than this from ``initial`` (the points are not
        a sphere's cap: on a stick's pixels Gauss-Newton wanders off and would run all ``n_iter``
        iterations). The caller tells by ``|centre - initial| > max_shift``.

    Returns
    -------
    centre : ndarray of shape (3,)
    residuals : ndarray of shape (n,)
        ``|p_i - c| - r``.
    """
    points = np.asarray(points, dtype=float)
    c0 = np.asarray(initial, dtype=float)
    c = c0.copy()
    # [unit | res] per point in one buffer, so one product gives both J^T J and J^T res.
    buf = np.empty((points.shape[0], 4))
    unit, res = buf[:, :3], buf[:, 3]
    for _ in range(n_iter):
        diff = points - c
        dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        np.maximum(dist, 1e-12, out=dist)
        np.subtract(dist, radius, out=res)
        np.divide(diff, dist[:, None], out=unit)  # the Jacobian of the residuals is -unit
        # Normal equations (J^T J) step = -J^T res, 3x3: solved by cofactors, much cheaper than lstsq.
        normal = unit.T @ buf
        step = _solve_sym3(normal[:, :3], normal[:, 3])
        if step is None:
            step, *_ = np.linalg.lstsq(-unit, -res, rcond=None)
            step = tuple(step.tolist())
        c += step
        if math.sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2]) < 1e-6:  # 1 µm, far below the noise
            break
        if max_shift is not None:
            s0, s1, s2 = (c - c0).tolist()
            if s0 * s0 + s1 * s1 + s2 * s2 > max_shift * max_shift:
                break
    diff = points - c
    return c, np.sqrt(np.einsum("ij,ij->i", diff, diff)) - radius


_SMALL_GRAPH = 400
"""Up to this many pixels, regions are joined by a union-find in Python (a search window's few
dozen pixels: scipy's sparse graph costs more to build than to solve)."""


def _components_small(n: int, rows: list, cols: list) -> tuple[int, list]:
    """Connected components of an undirected graph on ``n`` nodes, numbered as
    ``scipy.sparse.csgraph.connected_components`` numbers them (by their smallest node)."""
    parent = list(range(n))
    for a, b in zip(rows, cols, strict=True):
        while parent[a] != a:
            parent[a] = a = parent[parent[a]]
        while parent[b] != b:
            parent[b] = b = parent[parent[b]]
        if a < b:
            parent[b] = a
        elif b < a:
            parent[a] = b
    label_of_root: dict[int, int] = {}
    comp = []
    for i in range(n):
        root = i
        while parent[root] != root:
            root = parent[root]
        comp.append(label_of_root.setdefault(root, len(label_of_root)))
    return len(label_of_root), comp


_SEARCH_WINDOW = "window"
_SEARCH_FULL = "full"


class BallDetector:
    """Find a 40 mm ball in depth images of a known background.

    Search (``config.search``)
    --------------------------
    ``"window"`` (default): once the ball has been found, the next frame is searched only in a
    window around where it is expected: the ``predicted`` robot-frame point passed to
    :meth:`detect` (e.g. the tracker's prediction, :meth:`BallTracker.predict`), otherwise the
    last detection moved by its last pixel motion. The window's half-size is
    ``window_radii`` ball radii (in pixels at the expected depth) plus ``window_margin`` pixels and
    the expected motion. If the winning region reaches the window's edge (a stick below the ball),
    the window is doubled once; if nothing is found in the window the whole frame is searched in
    the same call (after a loss, or at the first frame). Every step is the same as in the
    full-frame search, on the window's pixels, so a ball whose region lies inside the window gives
    the same detection either way (tested). ``"full"`` searches every frame in full.
    :meth:`reset` forgets the last detection (a new episode).

    Parameters
    ----------
    intrinsics : CameraIntrinsics
    T_robot_camera : array-like of shape (4, 4)
        Camera-to-robot transform (the calibration).
    background : array-like of shape (H, W)
        z-depth of the empty scene, m (invalid pixels 0 or NaN), e.g. :meth:`Camera.capture_background`.
    config : DetectorConfig, optional
    """

    def __init__(self, intrinsics: CameraIntrinsics, T_robot_camera, background, config: DetectorConfig | None = None):
        if not isinstance(intrinsics, CameraIntrinsics):
            raise InvalidTypeError(f"intrinsics must be a CameraIntrinsics, got {type(intrinsics).__name__}")
        if config is None:
            config = DetectorConfig()
        if not isinstance(config, DetectorConfig):
            raise InvalidTypeError(f"config must be a DetectorConfig, got {type(config).__name__}")
        self.intrinsics = intrinsics
        self.config = config
        self.T_robot_camera = _check_transform(T_robot_camera, "T_robot_camera")
        self._R_cam_robot = self.T_robot_camera[:3, :3].T.copy()
        self._t_robot_cam = self.T_robot_camera[:3, 3].copy()
        self._R_robot_cam, self._R_robot_cam_T = self.T_robot_camera[:3, :3].copy(), self._R_cam_robot
        self._ball_top = np.array([0.0, 0.0, config.ball_radius])  # centre to top, robot frame
        # (prediction, last detection) -> search window of the last _window call: readout_window and
        # detect ask for the same one every frame
        self._window_memo = None
        self._shape = (intrinsics.height, intrinsics.width)
        self._rays = intrinsics.rays()
        self._unit_rays = self._rays / np.linalg.norm(self._rays, axis=-1, keepdims=True)
        self._kernel_grids: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._structure = np.ones((3, 3), dtype=bool) if config.connectivity == 8 else None
        self._offsets = [(0, 1), (1, 0)] + ([(1, 1), (1, -1)] if config.connectivity == 8 else [])
        self._compiled_search = None
        if config.implementation == "compiled":
            from . import _compiled  # numba: loaded (and compiled on first use) only by a compiled detector

            _compiled.warm_up()
            self._compiled_search = _compiled.search_window
            self._search_parameters = np.array([float(getattr(config, n)) for n in _compiled.SEARCH_PARAMETERS])
        self.set_background(background)
        self.reset()

    def reset(self) -> None:
        """Forget the last detection: the next :meth:`detect` without ``predicted`` searches the whole frame."""
        self._last: tuple[float, float, float, float, float] | None = None  # u, v, du, dv, depth

    def set_background(self, background) -> None:
        """Replace the empty-scene depth image.

        Parameters
        ----------
        background : array-like of shape (H, W)
        """
        bg = self._as_depth(background, "background")
        cfg = self.config
        known = np.isfinite(bg) & (bg > 0)
        # An invalid background pixel saw nothing in range (sky beyond the table, out of range), so
        # anything valid there now is in front of it. This needs a background free of dropout holes:
        # take the median of several frames (Camera.capture_background).
        bg = np.where(known, bg, np.inf)
        thr = np.maximum(cfg.foreground_min_diff, cfg.foreground_sigmas * cfg.noise_std(np.where(known, bg, 0.0)))
        self._fg_limit = bg - thr

    def _as_depth(self, depth, name: str) -> np.ndarray:
        if isinstance(depth, np.ndarray) and depth.dtype == np.float64:
            z = depth
        else:
            if isinstance(depth, str | bytes) or (isinstance(depth, np.ndarray) and depth.dtype.kind not in "fiu"):
                raise InvalidTypeError(f"{name} must be a numeric array, got {type(depth).__name__}"
                                       + (f" of dtype {depth.dtype}" if isinstance(depth, np.ndarray) else ""))
            try:
                z = np.asarray(depth, dtype=float)
            except (TypeError, ValueError) as exc:
                raise InvalidTypeError(f"{name} must be a numeric array, got {type(depth).__name__}") from exc
        if z.shape != self._shape:
            raise DimensionError(f"{name} must have shape {self._shape} (H, W), got {z.shape}")
        return z

    # ------------------------------------------------------------------ pipeline steps
    def _foreground(self, z: np.ndarray, v0: int, v1: int, u0: int, u1: int) -> tuple[np.ndarray, np.ndarray]:
        """Valid and foreground masks of the window ``z`` (already cut out) at rows v0:v1, columns u0:u1."""
        with np.errstate(invalid="ignore"):
            valid = (z > 0) & np.isfinite(z)
            return valid, valid & (z < self._fg_limit[v0:v1, u0:u1])

    def foreground(self, depth) -> np.ndarray:
        """Foreground mask of a depth image (step 1).

        Parameters
        ----------
        depth : array-like of shape (H, W)

        Returns
        -------
        mask : ndarray of shape (H, W), bool
        """
        z = self._as_depth(depth, "depth")
        return self._foreground(z, 0, self._shape[0], 0, self._shape[1])[1]

    def _label(self, z: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, int]:
        """Depth-continuous regions of ``mask`` over the array ``z`` (any shape): labels (-1 outside), count."""
        lab, n_regions = ndimage.label(mask, structure=self._structure)
        if n_regions == 0:
            return lab.astype(np.int64) - 1, 0
        cfg = self.config
        zf = z[mask]
        lo, hi = float(zf.min()), float(zf.max())
        if hi - lo < cfg.depth_jump:
            # No two foreground pixels differ by a jump (>= depth_jump): the plain components are the regions.
            return lab.astype(np.int64) - 1, int(n_regions)
        labels = np.full(mask.shape, -1, dtype=np.int64)
        jump = cfg.depth_jump + cfg.jump_sigmas * np.sqrt(2.0) * cfg.noise_std(np.where(mask, z, 0.0))
        H, W = mask.shape
        pairs = []
        any_break = False
        for dv, du in self._offsets:
            # Pair every pixel (v, u) with (v + dv, u + du) where both exist.
            a = (slice(0, H - dv), slice(max(0, -du), W - max(0, du)))
            b = (slice(dv, H), slice(max(0, du), W - max(0, -du)))
            both = mask[a] & mask[b]
            ok = both & (np.abs(z[a] - z[b]) < np.minimum(jump[a], jump[b]))
            any_break = any_break or bool((both & ~ok).any())
            pairs.append((a, b, ok))
        if not any_break:
            # No depth discontinuity inside the foreground: the plain connected components are the regions.
            labels[mask] = lab[mask] - 1
            return labels, int(n_regions)
        n = int(mask.sum())
        index = np.full(mask.shape, -1, dtype=np.int64)
        index[mask] = np.arange(n)
        r = np.concatenate([index[a][ok] for a, _, ok in pairs])
        c = np.concatenate([index[b][ok] for _, b, ok in pairs])
        if n <= _SMALL_GRAPH:
            n_regions, comp = _components_small(n, r.tolist(), c.tolist())
        else:
            graph = coo_matrix((np.ones(r.size, dtype=np.int8), (r, c)), shape=(n, n))
            n_regions, comp = connected_components(graph, directed=False)
        labels[mask] = comp
        return labels, int(n_regions)

    def regions(self, depth, mask=None) -> tuple[np.ndarray, int]:
        """Depth-continuous regions of the foreground (step 2).

        Parameters
        ----------
        depth : array-like of shape (H, W)
        mask : ndarray of shape (H, W), bool, optional
            Foreground mask; computed if omitted.

        Returns
        -------
        labels : ndarray of shape (H, W), int
            Region index per pixel, -1 for background.
        n_regions : int
        """
        z = self._as_depth(depth, "depth")
        if mask is None:
            mask = self.foreground(z)
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != self._shape:
            raise DimensionError(f"mask must have shape {self._shape} (H, W), got {mask.shape}")
        return self._label(z, mask)

    def _expected_kernel(self, z_center: float) -> tuple[np.ndarray, float, float]:
        rx = self.intrinsics.fx * self.config.ball_radius / z_center
        ry = self.intrinsics.fy * self.config.ball_radius / z_center
        # Half a pixel of slack: the silhouette's rasterisation depends on the sub-pixel position.
        ax, ay = rx + 0.5, ry + 0.5
        hu, hv = int(np.ceil(ax)), int(np.ceil(ay))
        grids = self._kernel_grids.get((hv, hu))
        if grids is None:
            dv, du = np.mgrid[-hv:hv + 1, -hu:hu + 1]
            grids = self._kernel_grids[(hv, hu)] = (du.astype(float) ** 2, dv.astype(float) ** 2)
        du2, dv2 = grids
        kernel = (du2 / (ax * ax) + dv2 / (ay * ay) <= 1.0).astype(float)
        return kernel, rx, ry

    def _evaluate(self, z, valid, region_mask, vs, us, v0: int, u0: int, bounds):
        """Score one region of the window at rows ``v0 + ...``, columns ``u0 + ...``.

        ``z``, ``valid`` and ``region_mask`` are the window's arrays, ``vs``/``us`` the region's
        pixels in window coordinates, ``bounds = (h, w)`` the window's size. Returns a candidate
        dict (image coordinates) or None if rejected.
        """
        cfg, K = self.config, self.intrinsics
        R = cfg.ball_radius
        H, W = self._shape
        h, w = bounds
        zs = np.sort(z[vs, us])
        z_ref = 0.5 * (float(zs[(zs.size - 1) // 2]) + float(zs[zs.size // 2])) + 2.0 / 3.0 * R  # the median
        rx0, ry0 = K.fx * R / z_ref, K.fy * R / z_ref
        if vs.size < cfg.min_fill * math.pi * rx0 * ry0:
            return None  # too small for a ball at this depth (cheap test before any fitting)
        kernel, rx, ry = self._expected_kernel(z_ref)
        kv, ku = kernel.shape[0] // 2, kernel.shape[1] // 2
        # Crop with margin so the kernel can sit on the region's border.
        vmin, vmax, umin, umax = int(vs.min()), int(vs.max()), int(us.min()), int(us.max())
        c_v0, c_v1 = max(vmin - kv, 0), min(vmax + kv + 1, h)
        c_u0, c_u1 = max(umin - ku, 0), min(umax + ku + 1, w)
        crop = region_mask[c_v0:c_v1, c_u0:c_u1].astype(float)
        cover = ndimage.correlate(crop, kernel, mode="constant", cval=0.0)
        best = np.argwhere(cover >= cover.max() - 1e-9)
        cv, cu = np.round(best.mean(axis=0)).astype(int).tolist()
        cv, cu = cv + c_v0, cu + c_u0
        core = ((us - cu) / (rx + 1.0)) ** 2 + ((vs - cv) / (ry + 1.0)) ** 2 <= 1.0
        cvs, cus = vs[core], us[core]
        if cvs.size < cfg.min_pixels:
            return None
        # The ball's core at the search window's edge (not the image's): it may go on outside.
        clipped = ((v0 > 0 and int(cvs.min()) == 0) or (v0 + h < H and int(cvs.max()) == h - 1)
                   or (u0 > 0 and int(cus.min()) == 0) or (u0 + w < W and int(cus.max()) == w - 1))
        pts = self._rays[cvs + v0, cus + u0] * z[cvs, cus][:, None]
        mean = pts.mean(axis=0)
        # Pixels sample the visible cap evenly in the image, so their mean lies about 2/3 r in front
        # of the centre; starting there (behind the cap) keeps Gauss-Newton on the convex solution.
        center0 = mean + 2.0 / 3.0 * R * mean / math.sqrt(float(mean @ mean))
        # A fitted centre more than 3 r from that start does not belong to these points (not a ball's
        # cap, e.g. a stick's pixels). Gauss-Newton may stray on the way, on a ball's cap by up to
        # 0.13 m (6.6 r) in the three experiments, so it is stopped only beyond 12.5 r: on a stick it
        # would otherwise wander for all its iterations (experiment 2, the 15 ms detections).
        max_shift, abort = 3.0 * R, 12.5 * R
        center, res = fit_sphere_known_radius(pts, R, center0, max_shift=abort)
        if float(np.linalg.norm(center - center0)) > max_shift:
            return None
        sigma = cfg.noise_floor + cfg.noise_std_at_1m * abs(float(center[2])) ** cfg.noise_exponent
        inlier = np.abs(res) <= max(3.0 * math.sqrt(float(res @ res) / res.size), 3.0 * sigma + 1e-3)
        n_in = int(inlier.sum())
        if n_in >= cfg.min_pixels and n_in < inlier.size:
            start = center
            center, res_in = fit_sphere_known_radius(pts[inlier], R, start, max_shift=abort)
            if float(np.linalg.norm(center - center0)) > max_shift:
                return None
        else:
            inlier = np.ones(res.size, dtype=bool)
            n_in = res.size
            res_in = res
        if center[2] <= R:
            return None
        rms = math.sqrt(float(res_in @ res_in) / res_in.size)
        rms_limit = cfg.fit_rms_sigmas * sigma + cfg.fit_rms_floor
        if rms > rms_limit:
            return None
        # Predicted silhouette of the fitted sphere in a window of twice its size.
        cx, cy, cz = center.tolist()
        uc = K.fx * cx / cz + K.cx
        vc = K.fy * cy / cz + K.cy
        rxf, ryf = K.fx * R / cz, K.fy * R / cz
        wv0, wv1 = max(int(math.floor(vc - 2 * ryf - 1)), 0), min(int(math.ceil(vc + 2 * ryf + 1)) + 1, H)
        wu0, wu1 = max(int(math.floor(uc - 2 * rxf - 1)), 0), min(int(math.ceil(uc + 2 * rxf + 1)) + 1, W)
        # ... in window coordinates; the part outside the search window is unknown here (a region
        # reaching beyond the window, a stick, is cut at its edge: it moves the median depth of the
        # region a little, nothing else)
        lv0, lv1 = max(wv0 - v0, 0), min(wv1 - v0, h)
        lu0, lu1 = max(wu0 - u0, 0), min(wu1 - u0, w)
        clipped = clipped or (lv0, lv1, lu0, lu1) != (wv0 - v0, wv1 - v0, wu0 - u0, wu1 - u0)
        if lv0 >= lv1 or lu0 >= lu1:
            return None
        d = self._unit_rays[lv0 + v0:lv1 + v0, lu0 + u0:lu1 + u0]
        along = d @ center
        miss2 = (cx * cx + cy * cy + cz * cz) - along * along
        predicted = (miss2 < R * R) & (along > 0)
        n_pred = int(np.count_nonzero(predicted))
        if n_pred == 0:
            return None
        region_w = region_mask[lv0:lv1, lu0:lu1]
        known = valid[lv0:lv1, lu0:lu1]  # pixels invalid in this frame tell nothing
        inter = int(np.count_nonzero(predicted & region_w))
        union = int(np.count_nonzero((predicted | region_w) & (known | region_w)))
        iou = inter / max(union, 1)
        if n_in < cfg.min_fill * n_pred or iou < cfg.min_iou:
            return None
        score = iou * (1.0 - 0.5 * rms / rms_limit)
        return dict(center_cam=center, pts=pts[inlier],
                    pixels=np.column_stack([cvs[inlier] + v0, cus[inlier] + u0]),
                    pixel=np.array([uc, vc]), iou=iou, rms=rms, score=score, clipped=clipped)

    def _search(self, z: np.ndarray, v0: int, v1: int, u0: int, u1: int):
        """The best candidate in rows v0:v1, columns u0:u1 (or None), and the number of candidates."""
        if self._compiled_search is not None:
            return self._search_compiled(z, v0, v1, u0, u1)
        return self._search_numpy(z, v0, v1, u0, u1)

    def _search_numpy(self, z: np.ndarray, v0: int, v1: int, u0: int, u1: int):
        """:meth:`_search` in numpy (the reference of the compiled search)."""
        zw = z[v0:v1, u0:u1]
        valid, mask = self._foreground(zw, v0, v1, u0, u1)
        min_pixels = self.config.min_pixels
        if np.count_nonzero(mask) < min_pixels:
            return None, 0
        labels, n_regions = self._label(zw, mask)
        vs_all, us_all = np.nonzero(mask)
        if n_regions == 1:  # the common case: skip the grouping
            order, bounds = None, [0, vs_all.size]
        else:
            lab = labels[vs_all, us_all]
            order = np.argsort(lab, kind="stable")
            bounds = np.searchsorted(lab[order], np.arange(n_regions + 1)).tolist()
        best = None
        n_candidates = 0
        for k in range(n_regions):
            if bounds[k + 1] - bounds[k] < min_pixels:
                continue
            n_candidates += 1
            if order is None:
                cand = self._evaluate(zw, valid, mask, vs_all, us_all, v0, u0, zw.shape)
            else:
                idx = order[bounds[k]:bounds[k + 1]]
                cand = self._evaluate(zw, valid, labels == k, vs_all[idx], us_all[idx], v0, u0, zw.shape)
            if cand is not None and (best is None or cand["score"] > best["score"]):
                best = cand
        return best, n_candidates

    def _search_compiled(self, z: np.ndarray, v0: int, v1: int, u0: int, u1: int):
        """:meth:`_search` as one compiled call (:func:`seds_opt.sim._compiled.search_window`)."""
        K = self.intrinsics
        # one memory layout, one compiled specialisation (another would compile for seconds mid-loop)
        z = np.ascontiguousarray(z)
        found, n_candidates, center, pts, pixels, uc, vc, iou, rms, score, clipped = self._compiled_search(
            z, self._fg_limit, v0, v1, u0, u1, self._rays, self._unit_rays, K.fx, K.fy, K.cx, K.cy,
            self._search_parameters, self.config.min_pixels, self.config.connectivity == 8)
        if not found:
            return None, n_candidates
        return dict(center_cam=center, pts=pts, pixels=pixels, pixel=np.array([uc, vc]), iou=iou, rms=rms,
                    score=score, clipped=clipped), n_candidates

    def _window(self, predicted) -> tuple[int, int, int, int, float, float] | None:
        """Search window ``(v0, v1, u0, u1)`` around the expected ball, or None (search the whole frame)."""
        key = (None if predicted is None else predicted.tolist(), self._last)
        memo = self._window_memo
        if memo is not None and memo[0] == key:
            return memo[1]
        window = self._compute_window(predicted)
        self._window_memo = (key, window)
        return window

    def _compute_window(self, predicted) -> tuple[int, int, int, int, float, float] | None:
        cfg, K = self.config, self.intrinsics
        if predicted is not None:
            p = self._R_cam_robot @ (predicted - self._t_robot_cam)
            px, py, pz = p.tolist()
            pz_c = pz  # the prediction is of the ball's top; its projection is close enough for a window
            if pz_c <= cfg.ball_radius:
                return None
            u, v, depth = K.fx * px / pz_c + K.cx, K.fy * py / pz_c + K.cy, pz_c
            du = dv = 0.0
        elif self._last is not None:
            u, v, du, dv, depth = self._last
            u, v = u + du, v + dv
        else:
            return None
        H, W = self._shape
        rx, ry = K.fx * cfg.ball_radius / depth, K.fy * cfg.ball_radius / depth
        hu = int(math.ceil(cfg.window_radii * rx + cfg.window_margin + abs(du)))
        hv = int(math.ceil(cfg.window_radii * ry + cfg.window_margin + abs(dv)))
        if not (math.isfinite(u) and math.isfinite(v)):
            return None
        ui, vi = int(round(u)), int(round(v))
        v0, v1, u0, u1 = max(vi - hv, 0), min(vi + hv + 1, H), max(ui - hu, 0), min(ui + hu + 1, W)
        if v0 >= v1 or u0 >= u1:
            return None
        return v0, v1, u0, u1, float(hv), float(hu)

    def _widened(self, window) -> tuple[int, int, int, int]:
        """The search window doubled about its centre, clipped to the image."""
        H, W = self._shape
        v0, v1, u0, u1, hv, hu = window
        vc, uc = 0.5 * (v0 + v1 - 1), 0.5 * (u0 + u1 - 1)
        return (max(int(round(vc - 2 * hv)), 0), min(int(round(vc + 2 * hv)) + 1, H),
                max(int(round(uc - 2 * hu)), 0), min(int(round(uc + 2 * hu)) + 1, W))

    def readout_window(self, predicted=None) -> tuple[int, int, int, int] | None:
        """The pixels the next :meth:`detect` reads if the ball is in its window: ``(v0, v1, u0, u1)``.

        Rows ``v0:v1`` and columns ``u0:u1`` of the doubled search window, or None when the next
        detection searches the whole frame (no last detection and no prediction, or
        ``config.search="full"``). A loop can read out (simulate the noise of) only these pixels
        (:meth:`Camera.apply_sensor_model` ``window=``), call :meth:`detect` with
        ``window_only=True``, and on a miss complete the frame and search it all.

        Parameters
        ----------
        predicted : array-like of shape (3,), optional
            As for :meth:`detect`.
        """
        if predicted is not None:
            predicted = as_1d_float(predicted, "predicted", length=3)
        window = self._window(predicted) if self.config.search == _SEARCH_WINDOW else None
        return None if window is None else self._widened(window)

    def detect(self, depth, *, predicted=None, window_only: bool = False) -> Detection | None:
        """Detect the ball in one depth image.

        Parameters
        ----------
        depth : array-like of shape (H, W)
            z-depth, m; invalid pixels 0 or NaN.
        predicted : array-like of shape (3,), optional
            Where the ball is expected in this frame (robot frame, m), e.g. the tracker's
            :meth:`BallTracker.predict`; centres the search window (``config.search="window"``).
            Default: the last detection, moved by its last pixel motion.
        window_only : bool, optional
            On a miss in the window return None at once, without the full-frame search (and keep the
            last detection): for a frame read out only in :meth:`readout_window`. Without a window
            the whole frame is searched anyway.

        Returns
        -------
        Detection or None
            None when no region passes the size, roundness and sphericity tests.
        """
        z = self._as_depth(depth, "depth")
        if predicted is not None:
            predicted = as_1d_float(predicted, "predicted", length=3)
        H, W = self._shape
        best = None
        search = _SEARCH_FULL
        window = self._window(predicted) if self.config.search == _SEARCH_WINDOW else None
        if window is not None:
            v0, v1, u0, u1, hv, hu = window
            best, n_candidates = self._search(z, v0, v1, u0, u1)
            if best is not None and best["clipped"]:
                # The winner's region (or its silhouette window) reaches the window's edge: look wider once.
                best, n_candidates = self._search(z, *self._widened(window))
            search = _SEARCH_WINDOW
        if best is None and window is not None and window_only:
            return None  # the caller reads out the rest of the frame and searches it (after reset())
        if best is None:  # no window yet, or the ball was lost in it: search the whole frame
            best, n_candidates = self._search(z, 0, H, 0, W)
            search = _SEARCH_FULL
        if best is None:
            self._last = None
            return None
        uc, vc = best["pixel"].tolist()
        depth_c = float(best["center_cam"][2])
        if self._last is not None and search == _SEARCH_WINDOW:
            du, dv = uc - self._last[0], vc - self._last[1]
        else:
            du = dv = 0.0  # a new track: no motion to carry over
        self._last = (uc, vc, du, dv, depth_c)
        ez, R, t = self._ball_top, self._R_robot_cam, self._t_robot_cam
        center_robot = R @ best["center_cam"] + t
        pts_robot = best["pts"] @ self._R_robot_cam_T + t
        topmost = pts_robot[pts_robot[:, 2].argmax()]
        sphere_top = center_robot + ez
        position = sphere_top if self.config.position_method == "sphere" else topmost
        return Detection(position=position, center=position - ez, topmost=topmost, sphere_top=sphere_top,
                         pixel=best["pixel"], depth=depth_c, n_pixels=int(best["pts"].shape[0]),
                         score=float(best["score"]), iou=float(best["iou"]), fit_rms=float(best["rms"]),
                         n_candidates=n_candidates, pixels=best["pixels"], search=search)


# ---------------------------------------------------------------------------- tracking
@dataclass(frozen=True)
class TrackerConfig:
    """Parameters of :class:`BallTracker`.

    Parameters
    ----------
    model : {"ca", "cv"}
        Constant-acceleration (white jerk) or constant-velocity (white acceleration) model.
    process_noise : float
        Spectral density of the white jerk (``"ca"``, m^2/s^5) or acceleration (``"cv"``, m^2/s^3).
    measurement_std : float
        Std of a detected position per axis, m.
    initial_velocity_std, initial_acceleration_std : float
        Prior std of the velocity (m/s) and acceleration (m/s^2) when a track starts.
    gate_chi2 : float
        Innovations with squared Mahalanobis distance above this (3 dof) are rejected as false
        detections (16.3 is the 99.9 % point).
    max_missed : int
        Consecutive frames without an accepted detection after which the track is dropped.
    max_rejected : int
        Consecutive gated-out detections after which the track restarts at the new detection (the
        ball was moved, e.g. re-placed).
    implementation : {"compiled", "numpy"}
        The filter's step (predict, gate, fuse) as one compiled call
        (:func:`seds_opt.sim._compiled.kalman_step`, numba) or in numpy, its tested reference.
    """

    model: str = "ca"
    process_noise: float = 30.0
    measurement_std: float = 0.004
    initial_velocity_std: float = 2.0
    initial_acceleration_std: float = 10.0
    gate_chi2: float = 16.3
    max_missed: int = 9
    max_rejected: int = 3
    implementation: str = "compiled"

    def __post_init__(self):
        check_choice(self.model, "model", {"ca", "cv"})
        for name in ("process_noise", "measurement_std", "initial_velocity_std", "initial_acceleration_std",
                     "gate_chi2"):
            check_positive(getattr(self, name), name)
        check_int(self.max_missed, "max_missed", minimum=0)
        check_int(self.max_rejected, "max_rejected", minimum=1)
        check_choice(self.implementation, "implementation", {"compiled", "numpy"})


class BallTracker:
    """Kalman filter of the ball's position and velocity from noisy, sometimes missing detections.

    The three axes are independent and share one model (see the module docstring for why a
    constant-acceleration Kalman filter).

    Parameters
    ----------
    config : TrackerConfig, optional

    Examples
    --------
    >>> tr = BallTracker()
    >>> for k in range(30):
    ...     pos, vel = tr.update(k / 90, [0.5 - 0.01 * k, 0.0, 0.02])
    >>> bool(abs(vel[0] + 0.9) < 0.05)
    True
    """

    def __init__(self, config: TrackerConfig | None = None):
        if config is None:
            config = TrackerConfig()
        if not isinstance(config, TrackerConfig):
            raise InvalidTypeError(f"config must be a TrackerConfig, got {type(config).__name__}")
        self.config = config
        self._order = 3 if config.model == "ca" else 2
        self._cache = None
        self._kalman = None
        if config.implementation == "compiled":
            from . import _compiled  # numba: loaded only by a tracker that uses it

            _compiled.warm_up()
            self._kalman = _compiled.kalman_step
            self._no_detection = np.zeros(3)
        self.reset()

    def reset(self) -> None:
        """Forget the track."""
        self._x = None  # (order, 3): rows position, velocity[, acceleration]
        self._P = None  # (order, order): the same for every axis
        self._t = None
        self.n_missed = 0
        self.n_rejected = 0

    @property
    def is_tracking(self) -> bool:
        """Whether a track exists."""
        return self._x is not None

    @property
    def position(self) -> np.ndarray | None:
        """Current position estimate, shape (3,), or None."""
        return None if self._x is None else self._x[0].copy()

    @property
    def velocity(self) -> np.ndarray | None:
        """Current velocity estimate, shape (3,), or None."""
        return None if self._x is None else self._x[1].copy()

    @property
    def acceleration(self) -> np.ndarray | None:
        """Current acceleration estimate, shape (3,) (zeros for ``"cv"``), or None."""
        if self._x is None:
            return None
        return self._x[2].copy() if self._order == 3 else np.zeros(3)

    @property
    def covariance(self) -> np.ndarray | None:
        """Per-axis state covariance, shape (order, order), order 3 for ``"ca"``, 2 for ``"cv"``."""
        return None if self._P is None else self._P.copy()

    def _start(self, t: float, z: np.ndarray) -> None:
        cfg = self.config
        self._x = np.zeros((self._order, 3))
        self._x[0] = z
        diag = [cfg.measurement_std**2, cfg.initial_velocity_std**2, cfg.initial_acceleration_std**2]
        self._P = np.diag(diag[: self._order])
        self._t = t
        self.n_missed = 0
        self.n_rejected = 0

    def _transition(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``F``, ``F^T`` and ``Q`` of a step ``dt`` (the frames come at one rate: cached for the last dt)."""
        cached = self._cache
        if cached is not None and cached[0] == dt:
            return cached[1]
        q = self.config.process_noise
        if self._order == 3:
            F = np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
            Q = q * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                              [dt**3 / 6, dt**2 / 2, dt]])
        else:
            F = np.array([[1.0, dt], [0.0, 1.0]])
            Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        self._cache = (dt, (F, F.T.copy(), Q))
        return self._cache[1]

    def _predict(self, dt: float) -> None:
        F, Ft, Q = self._transition(dt)
        self._x = F @ self._x
        self._P = F @ self._P @ Ft + Q

    def predict(self, t: float) -> np.ndarray | None:
        """Predicted position at time ``t`` (robot frame, shape (3,)), without changing the track.

        For the detector's search window (:meth:`BallDetector.detect` ``predicted=``); None while
        there is no track.

        Parameters
        ----------
        t : float
            s; not before the last update.
        """
        t = check_finite(t, "t")
        if self._x is None:
            return None
        if t < self._t:
            raise InvalidValueError(f"t must not be before the last update: got t={t} after t={self._t}")
        dt = t - self._t
        x = self._x
        out = x[0] + dt * x[1]
        if self._order == 3:
            out = out + (0.5 * dt * dt) * x[2]
        return out

    def update(self, t: float, position) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
        """Advance the filter to time ``t`` and fuse a detection.

        Parameters
        ----------
        t : float
            Frame time, s; strictly increasing between calls.
        position : array-like of shape (3,) or None
            Detected position (robot frame), or None for a missed detection.

        Returns
        -------
        position, velocity : ndarray of shape (3,) each, or (None, None)
            Filtered estimates at ``t``; ``(None, None)`` while there is no track (before the first
            detection, or after ``max_missed`` consecutive misses).
        """
        t = check_finite(t, "t")
        z = None
        if position is not None:
            z = position if type(position) is np.ndarray and position.dtype == np.float64 \
                else np.asarray(position, dtype=float)
            if z.shape != (3,):
                raise DimensionError(f"position must have shape (3,), got {z.shape}")
            if not all(map(math.isfinite, z.tolist())):
                raise InvalidValueError(f"position must be finite, got {z}")
        if self._t is not None and t <= self._t:
            raise InvalidValueError(f"t must increase between updates: got t={t} after t={self._t}")
        cfg = self.config
        if self._x is None:
            if z is None:
                return None, None
            self._start(t, z)
            return self.position, self.velocity
        if self._kalman is not None:
            return self._update_compiled(t, z)
        self._predict(t - self._t)
        self._t = t
        if z is not None:
            S = self._P[0, 0] + cfg.measurement_std**2  # innovation variance, identical on each axis
            innov = z - self._x[0]
            if float(innov @ innov) / S > cfg.gate_chi2:
                self.n_rejected += 1
                if self.n_rejected >= cfg.max_rejected:
                    self._start(t, z)
                    return self.position, self.velocity
                z = None
            else:
                gain = self._P[:, 0] / S  # (order,)
                self._x = self._x + np.outer(gain, innov)
                self._P = self._P - np.outer(gain, self._P[0])
                self._P = 0.5 * (self._P + self._P.T)
                self.n_missed = 0
                self.n_rejected = 0
        if z is None:
            self.n_missed += 1
            if self.n_missed > cfg.max_missed:
                self.reset()
                return None, None
        return self.position, self.velocity

    def _update_compiled(self, t: float, z) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
        """The rest of :meth:`update` (a track exists, ``z`` checked) with the filter's step compiled."""
        cfg = self.config
        F, Ft, Q = self._transition(t - self._t)
        has_z = z is not None
        self._x, self._P, status = self._kalman(self._x, self._P, F, Ft, Q, z if has_z else self._no_detection,
                                                has_z, cfg.measurement_std**2, cfg.gate_chi2)
        self._t = t
        if status == 1:  # gated out
            self.n_rejected += 1
            if self.n_rejected >= cfg.max_rejected:
                self._start(t, z)
                return self.position, self.velocity
        elif status == 0:
            self.n_missed = 0
            self.n_rejected = 0
            return self.position, self.velocity
        self.n_missed += 1
        if self.n_missed > cfg.max_missed:
            self.reset()
            return None, None
        return self.position, self.velocity
