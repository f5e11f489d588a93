"""A simulated PMD CamBoard nano: 160x120 depth, 90°x68° field of view, 90 fps, eye-to-hand.

Frames and pixel conventions
----------------------------
* **Camera frame** (optical, as in OpenCV): x to the right of the image, y down, z forward along the
  optical axis. ``T_world_camera`` (4x4) maps camera-frame points to the world; the robot frame is
  the world frame unless ``robot_pose`` says otherwise.
* **Pixels**: ``depth[v, u]``, row ``v`` from the top, column ``u`` from the left. Continuous
  pixel coordinates are in index units, so ``(u, v) = (3, 7)`` is the sample of ``depth[7, 3]``.
* **Projection**: ``u = fx x / z + cx``, ``v = fy y / z + cy``. 90°x68° at 160x120 does *not* have
  square pixels (``fx = 80``, ``fy = 88.95``), so pybullet's ``computeProjectionMatrixFOV``
  (vertical FOV + aspect, square pixels) would give only 84° horizontally; the frustum is built
  with ``computeProjectionMatrix(-r, r, -t, t, n, f)``, ``r = n tan 45°``, ``t = n tan 34°``.
* **Principal point**: TinyRenderer samples pixel ``(v, u)`` at the frustum position of a pixel
  *corner*, not of its centre: measured by bisecting a box edge across single columns and rows,
  column ``u`` looks along ``u_edge = u`` and row ``v`` along ``v_edge = v + 1`` (edge coordinates
  running 0..W and 0..H over the frustum). Hence ``cx = W/2`` and ``cy = H/2 - 1`` in index
  coordinates, half a pixel off the geometric centre in each axis. A real camera takes its
  principal point from its calibration instead.

Depth
-----
The OpenGL depth buffer ``d`` in [0, 1] is non-linear; the z-depth along the optical axis is
``z = f n / (f - (f - n) d)`` (exact to about 10 µm at 3 m in float32). The camera reports that
z-depth; :func:`z_to_radial` gives the radial distance a time-of-flight sensor measures. The noise
model adds Gaussian noise of standard deviation ``noise_floor + noise_std_at_1m * z**noise_exponent``
(a few mm at 1 m, growing with z², as for ToF amplitude falling with distance²), drops random
pixels, optionally drops pixels on depth edges ("flying pixels"), and invalidates pixels outside
the working range or with nothing in view. Invalid pixels read ``invalid_value`` (0, as the PMD
driver reports, or NaN).

Rendering uses pybullet's TinyRenderer (CPU, no GUI/EGL): 0.5-5 ms per 160x120 frame depending on
the scene, below the 11.1 ms frame period.

Static layer
------------
TinyRenderer rasterises every triangle's screen bounding box, so the table that fills the view cost
2.3 of the 3.5 ms of a frame (measured: 3.5 ms with it, 1.2 ms without, 0.45 ms for an empty
scene). Bodies that never move are rendered **once** by :meth:`Camera.freeze_static` and then made
transparent to the renderer (alpha 0, which TinyRenderer skips); every later frame renders only the
moving bodies and composites the two layers with a per-pixel minimum of the depth buffers — the
z-buffer test the renderer itself would do, so the image is the same (a tie between a static and a
moving surface keeps the static one). It is bit-identical to the full render except at such ties.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .._validation import as_1d_float, as_2d_float, check_choice, check_finite, check_positive
from ..exceptions import DimensionError, InvalidTypeError, InvalidValueError

__all__ = [
    "Camera",
    "CameraConfig",
    "CameraIntrinsics",
    "depth_buffer_to_z",
    "invert_transform",
    "look_at",
    "transform_points",
    "z_to_radial",
]


# ---------------------------------------------------------------------------- pure geometry
def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Pose of an optical camera frame at ``eye`` looking at ``target``.

    Parameters
    ----------
    eye, target : array-like of shape (3,)
        Camera position and a point on its optical axis, in the world frame, m.
    up : array-like of shape (3,), optional
        World direction that appears upwards in the image (row 0 side).

    Returns
    -------
    T_world_camera : ndarray of shape (4, 4)
        Columns of the rotation: image right (x), image down (y), optical axis (z).
    """
    eye = as_1d_float(eye, "eye", length=3)
    target = as_1d_float(target, "target", length=3)
    up = as_1d_float(up, "up", length=3)
    forward = target - eye
    if np.linalg.norm(forward) < 1e-9:
        raise InvalidValueError(f"target must differ from eye, both are {eye}")
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:
        raise InvalidValueError(f"up={up} is parallel to the viewing direction {forward}")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([right, down, forward])
    T[:3, 3] = eye
    return T


def _check_transform(T, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise DimensionError(f"{name} must be a 4x4 homogeneous transform, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InvalidValueError(f"{name} holds non-finite values")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
        raise InvalidValueError(f"{name} must be a rigid transform (orthonormal rotation, last row [0, 0, 0, 1])")
    return T


def invert_transform(T) -> np.ndarray:
    """Inverse of a rigid 4x4 transform.

    Parameters
    ----------
    T : array-like of shape (4, 4)

    Returns
    -------
    T_inv : ndarray of shape (4, 4)
    """
    T = _check_transform(T, "T")
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def transform_points(T, points) -> np.ndarray:
    """Apply a rigid transform to points.

    Parameters
    ----------
    T : array-like of shape (4, 4)
    points : array-like of shape (..., 3)

    Returns
    -------
    ndarray of shape (..., 3)
    """
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise DimensionError(f"T must be a 4x4 homogeneous transform, got shape {T.shape}")
    pts = np.asarray(points, dtype=float)
    if pts.shape[-1:] != (3,):
        raise DimensionError(f"points must have shape (..., 3), got {pts.shape}")
    return pts @ T[:3, :3].T + T[:3, 3]


def depth_buffer_to_z(buffer, near: float, far: float) -> np.ndarray:
    """Convert an OpenGL depth buffer to metric z-depth along the optical axis.

    Parameters
    ----------
    buffer : array-like of shape (H, W)
        Depth-buffer values in [0, 1].
    near, far : float
        Clip planes of the projection, m, ``0 < near < far``.

    Returns
    -------
    z : ndarray of shape (H, W)
        ``z = far near / (far - (far - near) d)``, m (``far`` where nothing was hit).
    """
    near = check_positive(near, "near")
    far = check_positive(far, "far")
    if far <= near:
        raise InvalidValueError(f"far must be > near, got near={near}, far={far}")
    d = np.asarray(buffer, dtype=float)
    return far * near / (far - (far - near) * d)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in index pixel coordinates (see the module docstring).

    Parameters
    ----------
    width, height : int
        Image size, pixels.
    fx, fy : float
        Focal lengths, pixels.
    cx, cy : float
        Principal point, pixels (index coordinates: ``u = 0`` is the first column's sample).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self):
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise InvalidValueError(f"{name} must be a positive integer, got {v!r}")
        check_positive(self.fx, "fx")
        check_positive(self.fy, "fy")
        for name in ("cx", "cy"):
            check_finite(getattr(self, name), name)

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float, vfov_deg: float) -> CameraIntrinsics:
        """Intrinsics of a TinyRenderer frustum of the given full field of view.

        Parameters
        ----------
        width, height : int
        hfov_deg, vfov_deg : float
            Full horizontal and vertical field of view, degrees, in (0, 180).

        Returns
        -------
        CameraIntrinsics
            ``fx = (W/2) / tan(hfov/2)``, ``fy = (H/2) / tan(vfov/2)``, ``cx = W/2``, ``cy = H/2 - 1``.
        """
        for v, name in ((hfov_deg, "hfov_deg"), (vfov_deg, "vfov_deg")):
            if not 0.0 < float(v) < 180.0:
                raise InvalidValueError(f"{name} must be in (0, 180) degrees, got {v!r}")
        fx = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
        fy = (height / 2) / np.tan(np.radians(vfov_deg) / 2)
        return cls(width, height, float(fx), float(fy), width / 2, height / 2 - 1.0)

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix ``K``."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points) -> np.ndarray:
        """Pixel coordinates of camera-frame points.

        Parameters
        ----------
        points : array-like of shape (n, 3)
            Camera-frame points with ``z > 0``, m.

        Returns
        -------
        uv : ndarray of shape (n, 2)
            Column ``u`` and row ``v`` (continuous, index units).
        """
        pts = as_2d_float(points, "points", n_cols=3)
        if np.any(pts[:, 2] <= 0):
            raise InvalidValueError("points must lie in front of the camera (z > 0)")
        return np.column_stack([self.fx * pts[:, 0] / pts[:, 2] + self.cx, self.fy * pts[:, 1] / pts[:, 2] + self.cy])

    def backproject(self, u, v, z) -> np.ndarray:
        """Camera-frame points of pixels with z-depths.

        Parameters
        ----------
        u, v : array-like of shape (n,)
            Column and row (continuous, index units).
        z : array-like of shape (n,)
            z-depth along the optical axis, m.

        Returns
        -------
        points : ndarray of shape (n, 3)
        """
        u = np.atleast_1d(np.asarray(u, dtype=float))
        v = np.atleast_1d(np.asarray(v, dtype=float))
        z = np.atleast_1d(np.asarray(z, dtype=float))
        if not (u.shape == v.shape == z.shape) or u.ndim != 1:
            raise DimensionError(f"u, v and z must be vectors of one length, got {u.shape}, {v.shape}, {z.shape}")
        return np.column_stack([(u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z])

    def rays(self) -> np.ndarray:
        """Per-pixel ray directions scaled to unit z.

        Returns
        -------
        rays : ndarray of shape (H, W, 3)
            ``rays[v, u] * z`` is the camera-frame point of pixel ``(v, u)`` at z-depth ``z``.
        """
        u = (np.arange(self.width) - self.cx) / self.fx
        v = (np.arange(self.height) - self.cy) / self.fy
        uu, vv = np.meshgrid(u, v)
        return np.stack([uu, vv, np.ones_like(uu)], axis=-1)

    def point_cloud(self, depth) -> np.ndarray:
        """Camera-frame points of a whole depth image.

        Parameters
        ----------
        depth : array-like of shape (H, W)
            z-depth, m; invalid pixels (0 or NaN) give NaN points.

        Returns
        -------
        points : ndarray of shape (H, W, 3)
        """
        z = np.asarray(depth, dtype=float)
        if z.shape != (self.height, self.width):
            raise DimensionError(f"depth must have shape ({self.height}, {self.width}), got {z.shape}")
        z = np.where(z > 0, z, np.nan)
        return self.rays() * z[..., None]


def z_to_radial(z, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Radial distance (what a time-of-flight camera measures) from z-depth.

    Parameters
    ----------
    z : array-like of shape (H, W)
    intrinsics : CameraIntrinsics

    Returns
    -------
    rho : ndarray of shape (H, W)
        ``z * sqrt(1 + ((u - cx)/fx)^2 + ((v - cy)/fy)^2)``.
    """
    z = np.asarray(z, dtype=float)
    if z.shape != (intrinsics.height, intrinsics.width):
        raise DimensionError(f"z must have shape ({intrinsics.height}, {intrinsics.width}), got {z.shape}")
    return z * np.linalg.norm(intrinsics.rays(), axis=-1)


def _bernoulli_indices(rng: np.random.Generator, p: float, n: int) -> np.ndarray:
    """Indices of the successes of ``n`` independent Bernoulli(``p``) trials.

    The gaps between successes of a Bernoulli process are independent geometric variables, so
    drawing about ``n p`` of them gives exactly the distribution of ``rng.random(n) < p`` at a
    fraction of the cost (1 % dropout on 19 200 pixels: ~250 draws instead of 19 200).
    """
    m = int(n * p + 6.0 * math.sqrt(n * p * (1.0 - p)) + 16)
    pos = np.cumsum(rng.geometric(p, size=m)) - 1
    while pos[-1] < n:  # (rare) not enough gaps drawn: continue the process
        pos = np.concatenate([pos, pos[-1] + np.cumsum(rng.geometric(p, size=m))])
    return pos[: np.searchsorted(pos, n)]


def _writable(a: np.ndarray) -> np.ndarray:
    """``a``, or a copy of it if it is read-only."""
    return a if a.flags.writeable else a.copy()


# ---------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class CameraConfig:
    """The simulated CamBoard nano: optics, placement, noise and calibration.

    Parameters
    ----------
    width, height : int
        160 x 120.
    hfov_deg, vfov_deg : float
        Full field of view, 90° x 68°.
    fps : float
        Frame rate, 90.
    near, far : float
        Clip planes of the rendering frustum, m.
    eye, target, up : tuple of 3 floats
        Camera placement (eye-to-hand), world frame. The default sees the ramp and the catching region
        from the side at 0.5-1.5 m.
    min_range, max_range : float
        Working range (radial distance), m; pixels outside read invalid.
    noise_std_at_1m : float
        Depth-noise standard deviation at 1 m, m (a few mm for the nano).
    noise_exponent : float
        Growth of the noise with z: ``std = noise_floor + noise_std_at_1m * z**noise_exponent``.
    noise_floor : float
        Constant part of the noise, m.
    dropout_prob : float
        Probability that any valid pixel reads invalid.
    edge_dropout_prob : float
        Extra dropout probability of pixels on a depth edge (a jump above ``edge_jump`` to a
        4-neighbour), mimicking ToF "flying pixels" being filtered out.
    edge_jump : float
        m.
    invalid_value : float
        Value of invalid pixels: 0 (as the PMD driver) or NaN.
    calibration_error_deg, calibration_error_m : float
        Size of a fixed random error of the camera-to-robot calibration: rotation about a random axis
        and translation along a random direction. The image is rendered from the true pose while
        :attr:`Camera.T_robot_camera` is the erroneous "calibrated" one.
    seed : int or None
        Seed of the camera's noise generator (and of the calibration error).
    implementation : {"compiled", "numpy"}
        Composite a frame with the static layer (:meth:`Camera.freeze_static`) in one compiled pass
        (:func:`seds_opt.sim._compiled.composite`, numba) or by numpy's ``where``: the same frame.
    """

    width: int = 160
    height: int = 120
    hfov_deg: float = 90.0
    vfov_deg: float = 68.0
    fps: float = 90.0
    near: float = 0.05
    far: float = 5.0
    eye: tuple[float, float, float] = (0.45, -0.75, 0.60)
    target: tuple[float, float, float] = (0.60, 0.05, 0.05)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    min_range: float = 0.1
    max_range: float = 2.5
    noise_std_at_1m: float = 0.003
    noise_exponent: float = 2.0
    noise_floor: float = 0.0
    dropout_prob: float = 0.01
    edge_dropout_prob: float = 0.0
    edge_jump: float = 0.05
    invalid_value: float = 0.0
    calibration_error_deg: float = 0.0
    calibration_error_m: float = 0.0
    seed: int | None = 0
    implementation: str = "compiled"

    def __post_init__(self):
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise InvalidValueError(f"{name} must be a positive integer, got {v!r}")
        for name in ("hfov_deg", "vfov_deg"):
            if not 0.0 < float(getattr(self, name)) < 180.0:
                raise InvalidValueError(f"{name} must be in (0, 180) degrees, got {getattr(self, name)!r}")
        for name in ("fps", "near", "far", "max_range", "edge_jump"):
            check_positive(getattr(self, name), name)
        if self.far <= self.near:
            raise InvalidValueError(f"far must be > near, got near={self.near}, far={self.far}")
        check_positive(self.min_range, "min_range", allow_zero=True)
        if self.max_range <= self.min_range:
            raise InvalidValueError(f"max_range must be > min_range, got {self.min_range}, {self.max_range}")
        for name in ("eye", "target", "up"):
            object.__setattr__(self, name, tuple(as_1d_float(getattr(self, name), name, length=3).tolist()))
        look_at(self.eye, self.target, self.up)  # raises for a degenerate placement
        for name in ("noise_std_at_1m", "noise_exponent", "noise_floor", "calibration_error_deg",
                     "calibration_error_m"):
            check_positive(getattr(self, name), name, allow_zero=True)
        for name in ("dropout_prob", "edge_dropout_prob"):
            v = float(getattr(self, name))
            if not 0.0 <= v < 1.0:
                raise InvalidValueError(f"{name} must be a probability in [0, 1), got {getattr(self, name)!r}")
        if not (self.invalid_value == 0.0 or np.isnan(self.invalid_value)):
            raise InvalidValueError(f"invalid_value must be 0.0 or nan, got {self.invalid_value!r}")
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer)):
            raise InvalidTypeError(f"seed must be an int or None, got {self.seed!r}")
        check_choice(self.implementation, "implementation", {"compiled", "numpy"})

    @property
    def frame_period(self) -> float:
        """Time between frames, s (11.1 ms at 90 fps)."""
        return 1.0 / self.fps

    def noise_std(self, z) -> np.ndarray:
        """Depth-noise standard deviation at z-depth ``z``, m; same shape as ``z``."""
        return self.noise_floor + self.noise_std_at_1m * np.abs(np.asarray(z, dtype=float)) ** self.noise_exponent


# ---------------------------------------------------------------------------- the camera
class Camera:
    """The depth camera rendering a pybullet scene.

    Parameters
    ----------
    client : int
        pybullet ``physicsClientId``.
    config : CameraConfig, optional
    robot_pose : array-like of shape (4, 4), optional
        ``T_world_robot``; identity (robot frame = world frame) by default.

    Attributes
    ----------
    intrinsics : CameraIntrinsics
    T_world_camera : ndarray of shape (4, 4)
        True camera pose, used for rendering.
    T_robot_camera_true : ndarray of shape (4, 4)
        True camera-to-robot transform.
    T_robot_camera : ndarray of shape (4, 4)
        The "calibrated" camera-to-robot transform used for back-projection (equal to the true one
        unless the config sets a calibration error).
    projection_matrix, view_matrix : list of 16 floats
        pybullet's column-major matrices.
    """

    def __init__(self, client: int, config: CameraConfig | None = None, *, robot_pose=None):
        if isinstance(client, bool) or not isinstance(client, int | np.integer):
            raise InvalidTypeError(f"client must be a pybullet physicsClientId (int), got {client!r}")
        if config is None:
            config = CameraConfig()
        if not isinstance(config, CameraConfig):
            raise InvalidTypeError(f"config must be a CameraConfig, got {type(config).__name__}")
        import pybullet as p

        self._p = p
        self.client = int(client)
        self.config = config
        self.rng = np.random.default_rng(config.seed)
        self.intrinsics = CameraIntrinsics.from_fov(config.width, config.height, config.hfov_deg, config.vfov_deg)
        self.T_world_camera = look_at(config.eye, config.target, config.up)
        T_world_robot = np.eye(4) if robot_pose is None else _check_transform(robot_pose, "robot_pose")
        self.T_robot_camera_true = invert_transform(T_world_robot) @ self.T_world_camera
        self.T_robot_camera = self.T_robot_camera_true @ self._calibration_error()
        n = config.near
        r = n * np.tan(np.radians(config.hfov_deg) / 2)
        t = n * np.tan(np.radians(config.vfov_deg) / 2)
        self.projection_matrix = list(p.computeProjectionMatrix(-r, r, -t, t, n, config.far))
        # OpenGL's eye frame has y up and looks along -z: flip the optical frame's y and z axes.
        T_world_gl = self.T_world_camera @ np.diag([1.0, -1.0, -1.0, 1.0])
        self.view_matrix = invert_transform(T_world_gl).T.ravel().tolist()
        self._radial_factor = np.linalg.norm(self.intrinsics.rays(), axis=-1)
        # The working range as per-pixel z-limits (rho = z * radial factor), so a frame needs two
        # comparisons; "nothing in view" (z >= far (1 - 1e-6)) folded into the upper one.
        self._z_min = config.min_range / self._radial_factor
        self._z_max = np.minimum(config.max_range / self._radial_factor,
                                 np.nextafter(config.far * (1 - 1e-6), 0.0))
        self._static: tuple[np.ndarray, np.ndarray] | None = None
        self.static_body_ids: tuple[int, ...] = ()
        #: Seconds spent inside pybullet's getCameraImage so far (pybullet's share of a frame; the
        #: conversion and the static layer's compositing around it are ours)
        self.render_call_time = 0.0
        self._composite = self._kernels = None
        if config.implementation == "compiled":
            from . import _compiled  # numba: loaded only by a camera that uses it

            _compiled.warm_up()
            self._kernels = _compiled
            self._composite = _compiled.composite

    def _calibration_error(self) -> np.ndarray:
        cfg = self.config
        delta = np.eye(4)
        if cfg.calibration_error_deg == 0 and cfg.calibration_error_m == 0:
            return delta
        axis = self.rng.normal(size=3)
        direction = self.rng.normal(size=3)
        delta[:3, :3] = Rotation.from_rotvec(np.radians(cfg.calibration_error_deg) * axis
                                             / np.linalg.norm(axis)).as_matrix()
        delta[:3, 3] = cfg.calibration_error_m * direction / np.linalg.norm(direction)
        return delta

    @property
    def frame_period(self) -> float:
        """Time between frames, s."""
        return self.config.frame_period

    def freeze_static(self, body_ids) -> None:
        """Render ``body_ids`` once as a static layer and leave them out of later renders.

        Later frames render the other bodies only and take the per-pixel nearer of the two layers
        (see the module docstring). The bodies stay in the physics (collisions, rays); only their
        visual shapes become transparent, so do not use this with a GUI client that should show
        them, and do not move the bodies afterwards.

        Parameters
        ----------
        body_ids : sequence of int
            pybullet body unique ids that will not move.
        """
        p, cid = self._p, self.client
        try:
            static = sorted({int(b) for b in body_ids})
        except (TypeError, ValueError) as exc:
            raise InvalidTypeError(f"body_ids must be a sequence of int body ids, got {body_ids!r}") from exc
        bodies = [p.getBodyUniqueId(i, physicsClientId=cid) for i in range(p.getNumBodies(physicsClientId=cid))]
        missing = sorted(set(static) - set(bodies))
        if missing:
            raise InvalidValueError(f"body_ids {missing} are not bodies of client {cid}")
        shapes = {b: p.getVisualShapeData(b, physicsClientId=cid) for b in bodies}

        def show(body: int, visible: bool) -> None:
            for shape in shapes[body]:
                rgba = list(shape[7])
                if not visible:
                    rgba[3] = 0.0
                p.changeVisualShape(body, shape[1], rgbaColor=rgba, physicsClientId=cid)

        self._static = None
        for b in bodies:
            if b not in static:
                show(b, False)
        try:
            layer = self.render_buffer(segmentation=True)
        finally:
            for b in bodies:
                show(b, b not in static)
        self._static = layer
        self.static_body_ids = tuple(static)

    def render_buffer(self, *, segmentation: bool = False, composite: bool = True):
        """Render the raw OpenGL depth buffer with TinyRenderer.

        Parameters
        ----------
        segmentation : bool, optional
            Also return the segmentation mask (body unique id per pixel, -1 for none).
        composite : bool, optional
            Composite the frame with the static layer (after :meth:`freeze_static`). ``False``: the
            frame of the moving bodies as pybullet rendered it (writable), for a caller that
            composites only the pixels it reads (:meth:`composite`).

        Returns
        -------
        buffer : ndarray of shape (H, W), float32
            Depth buffer in [0, 1] (composited with the static layer after :meth:`freeze_static`).
        seg : ndarray of shape (H, W), int32
            Only if ``segmentation``.
        """
        if not isinstance(composite, bool):
            raise InvalidTypeError(f"composite must be a bool, got {composite!r}")
        p, cfg = self._p, self.config
        flags = 0 if segmentation else p.ER_NO_SEGMENTATION_MASK
        t0 = time.perf_counter()
        _, _, _, depth, seg = p.getCameraImage(cfg.width, cfg.height, self.view_matrix, self.projection_matrix,
                                               shadow=0, flags=flags, renderer=p.ER_TINY_RENDERER,
                                               physicsClientId=self.client)
        self.render_call_time += time.perf_counter() - t0
        # pybullet returns new arrays every call: writing into them overwrites nothing anyone holds
        buffer = _writable(np.asarray(depth, dtype=np.float32).reshape(cfg.height, cfg.width))
        if segmentation:
            seg = _writable(np.asarray(seg, dtype=np.int32).reshape(cfg.height, cfg.width))
        if self._static is not None and composite:
            if segmentation:
                return self.composite(buffer, seg)
            return np.where(buffer < self._static[0], buffer, self._static[0])
        return (buffer, seg) if segmentation else buffer

    def composite(self, buffer: np.ndarray, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Composite a frame of :meth:`render_buffer` (``composite=False``) with the static layer, in place.

        Per pixel the nearer of the two, with its segmentation id; a pixel composited already stays as
        it is, so compositing again is harmless. Without a static layer the frame is returned as it is.

        Parameters
        ----------
        buffer : ndarray of shape (H, W), float32
        seg : ndarray of shape (H, W), int32

        Returns
        -------
        buffer, seg : the same arrays

        Raises
        ------
        TypeError, DimensionError, ValueError
            Not such arrays (type and dtype; shape (H, W)), or read-only.
        """
        shape = (self.config.height, self.config.width)
        for name, frame, dtype in (("buffer", buffer, np.float32), ("seg", seg, np.int32)):
            if not isinstance(frame, np.ndarray) or frame.dtype != dtype:
                got = type(frame).__name__ + (f" of dtype {frame.dtype}" if isinstance(frame, np.ndarray) else "")
                raise InvalidTypeError(f"{name} must be an array of dtype {np.dtype(dtype).name} from "
                                       f"render_buffer, got {got}")
            if frame.shape != shape:
                raise DimensionError(f"{name} must have shape {shape} (H, W), got {frame.shape}")
            if not frame.flags.writeable:
                raise InvalidValueError(f"{name} must be writable (it is composited in place)")
        if self._static is None:
            return buffer, seg
        static_buffer, static_seg = self._static
        if self._composite is not None:
            return self._composite(buffer, seg, static_buffer, static_seg)
        farther = ~(buffer < static_buffer)
        buffer[farther] = static_buffer[farther]
        seg[farther] = static_seg[farther]
        return buffer, seg

    def true_depth(self, buffer=None) -> np.ndarray:
        """Noise-free metric z-depth; pixels with nothing in view read ``far``.

        Parameters
        ----------
        buffer : ndarray of shape (H, W), optional
            A buffer from :meth:`render_buffer`; rendered now if omitted.

        Returns
        -------
        z : ndarray of shape (H, W)
        """
        if buffer is None:
            buffer = self.render_buffer()
        if not (isinstance(buffer, np.ndarray) and buffer.shape == (self.config.height, self.config.width)):
            return depth_buffer_to_z(buffer, self.config.near, self.config.far)
        if self._kernels is not None and buffer.dtype == np.float32 and buffer.flags.c_contiguous:
            return self._kernels.true_depth(buffer, self.config.near, self.config.far)  # (render_buffer's own)
        # depth_buffer_to_z in place on one float64 copy: far near / (far - (far - near) d), the same values
        near, far = self.config.near, self.config.far
        z = buffer.astype(float)
        z *= -(far - near)
        z += far
        return np.divide(far * near, z, out=z)

    def apply_sensor_model(self, z, *, window=None) -> np.ndarray:
        """Turn noise-free z-depth into a sensor reading: noise, dropout, range limits.

        Parameters
        ----------
        z : array-like of shape (H, W)
            Noise-free z-depth, m.
        window : tuple of 4 int, optional
            ``(v0, v1, u0, u1)``: read out only rows ``v0:v1`` and columns ``u0:u1`` (the others read
            ``invalid_value``), e.g. :meth:`BallDetector.readout_window`. Every pixel's noise and
            dropout are independent of the others', so the pixels read have exactly the distribution
            of a full readout; :meth:`complete_sensor_model` reads the rest of the same frame later.

        Returns
        -------
        depth : ndarray of shape (H, W)
            Noisy z-depth, m; invalid pixels read ``invalid_value``.
        """
        cfg = self.config
        if window is not None:
            z = self._as_z(z)
            v0, v1, u0, u1 = self._check_window(window)
            out = np.full(z.shape, cfg.invalid_value)
            if self._reads_compiled(z):
                out[v0:v1, u0:u1] = self._read_compiled(z, v0, v1, u0, u1)
                return out
            # (edges against pixels outside the window count: the jump mask is the whole frame's)
            jump = self._edge_jumps(z)[v0:v1, u0:u1] if cfg.edge_dropout_prob > 0 else None
            out[v0:v1, u0:u1] = self._read(z[v0:v1, u0:u1], self._z_min[v0:v1, u0:u1],
                                           self._z_max[v0:v1, u0:u1], jump)
            return out
        z = self._as_z(z)
        if self._reads_compiled(z):
            return self._read_compiled(z, 0, cfg.height, 0, cfg.width)
        return self._read(z, self._z_min, self._z_max)

    def _reads_compiled(self, z: np.ndarray) -> bool:
        """Whether :meth:`_read_compiled` reads ``z`` (compiled, no edge dropout, one memory layout)."""
        return self._kernels is not None and self.config.edge_dropout_prob == 0 and z.flags.c_contiguous

    def _read_compiled(self, z: np.ndarray, v0: int, v1: int, u0: int, u1: int) -> np.ndarray:
        """:meth:`_read` of rows ``v0:v1``, columns ``u0:u1`` of a frame, compiled around the same draws.

        The random numbers are numpy's, drawn in :meth:`_read`'s order and sizes (the dropout's
        Bernoulli trials over the window, then one standard normal per valid pixel), so the reading
        is the same, only the arithmetic around the draws is compiled.
        """
        cfg, k = self.config, self._kernels
        valid, n_valid = k.in_range(z, self._z_min, self._z_max, v0, v1, u0, u1)
        noise = self._window_noise(valid, n_valid)
        return k.noisy_reading(z, valid, noise, v0, u0, cfg.noise_std_at_1m, cfg.noise_exponent, cfg.noise_floor,
                               cfg.invalid_value)

    def _window_noise(self, valid: np.ndarray, n_valid: int) -> np.ndarray:
        """The random numbers of one compiled read of the pixels ``valid`` (``n_valid`` of them in range):
        the dropout's trials (clearing ``valid`` in place), then a standard normal per pixel still valid,
        :meth:`_read`'s draws in its order and sizes."""
        cfg, rng = self.config, self.rng
        p = cfg.dropout_prob
        if p > 0:  # _bernoulli_indices's gaps, m at a time, walked by the kernel
            n = valid.size
            m = int(n * p + 6.0 * math.sqrt(n * p * (1.0 - p)) + 16)
            position = 0
            while position <= n:
                dropped, position = self._kernels.drop_gaps(valid, rng.geometric(p, size=m), position)
                n_valid -= dropped
        return rng.standard_normal(n_valid)

    def complete_sensor_model(self, z, partial, window) -> np.ndarray:
        """Read out the rest of a frame of which only ``window`` was read (:meth:`apply_sensor_model`).

        Parameters
        ----------
        z : array-like of shape (H, W)
            The same noise-free z-depth.
        partial : ndarray of shape (H, W)
            The window's reading; its pixels are kept.
        window : tuple of 4 int
            ``(v0, v1, u0, u1)`` it was read with.

        Returns
        -------
        depth : ndarray of shape (H, W)
            The whole frame, distributed as one full readout.
        """
        z = self._as_z(z)
        v0, v1, u0, u1 = self._check_window(window)
        partial = np.asarray(partial, dtype=float)
        if partial.shape != z.shape:
            raise DimensionError(f"partial must have shape {z.shape}, got {partial.shape}")
        if self._reads_compiled(z):
            out = self._read_compiled(z, 0, self.config.height, 0, self.config.width)
        else:
            out = self._read(z, self._z_min, self._z_max)  # (fresh draws in the window are overwritten)
        out[v0:v1, u0:u1] = partial[v0:v1, u0:u1]
        return out

    def _check_window(self, window) -> tuple[int, int, int, int]:
        cfg = self.config
        try:
            v0, v1, u0, u1 = (int(x) for x in window)
        except (TypeError, ValueError) as exc:
            raise InvalidTypeError(f"window must be four ints (v0, v1, u0, u1), got {window!r}") from exc
        if not (0 <= v0 < v1 <= cfg.height and 0 <= u0 < u1 <= cfg.width):
            raise InvalidValueError(f"window must satisfy 0 <= v0 < v1 <= {cfg.height} and 0 <= u0 < u1 <= "
                                    f"{cfg.width}, got {window!r}")
        return v0, v1, u0, u1

    def _as_z(self, z) -> np.ndarray:
        cfg = self.config
        if not (isinstance(z, np.ndarray) and z.dtype == np.float64):
            if isinstance(z, str | bytes) or (isinstance(z, np.ndarray) and z.dtype.kind not in "fiu"):
                raise InvalidTypeError(f"z must be a numeric array, got {type(z).__name__}")
            try:
                z = np.asarray(z, dtype=float)
            except (TypeError, ValueError) as exc:
                raise InvalidTypeError(f"z must be a numeric array, got {type(z).__name__}") from exc
        if z.shape != (cfg.height, cfg.width):
            raise DimensionError(f"z must have shape ({cfg.height}, {cfg.width}), got {z.shape}")
        return z

    def _edge_jumps(self, z: np.ndarray) -> np.ndarray:
        """Pixels of a frame with a depth jump above ``edge_jump`` to a 4-neighbour."""
        edge_jump = self.config.edge_jump
        jump = np.zeros(z.shape, dtype=bool)
        dv = np.abs(np.diff(z, axis=0)) > edge_jump
        du = np.abs(np.diff(z, axis=1)) > edge_jump
        jump[1:] |= dv
        jump[:-1] |= dv
        jump[:, 1:] |= du
        jump[:, :-1] |= du
        return jump

    def _read(self, z: np.ndarray, z_min: np.ndarray, z_max: np.ndarray, jump: np.ndarray | None = None) -> np.ndarray:
        """The sensor model on an array of pixels (a frame or a window of it) with their z-limits.

        ``jump``: the pixels' depth-edge mask (computed from ``z`` if omitted, i.e. for a whole frame).
        """
        cfg = self.config
        rng = self.rng
        # Working range (radial distance) and nothing in view (z = far), as per-pixel z-limits.
        valid = (z >= z_min) & (z <= z_max)
        if cfg.edge_dropout_prob > 0:
            if jump is None:
                jump = self._edge_jumps(z)
            valid &= ~(jump & (rng.random(z.shape) < cfg.edge_dropout_prob))
        if cfg.dropout_prob > 0:
            valid.ravel()[_bernoulli_indices(rng, cfg.dropout_prob, valid.size)] = False
        # Noise is drawn for the valid pixels only: the others read invalid_value whatever it is.
        out = np.full(z.shape, cfg.invalid_value)
        zv = z[valid]
        noise = rng.standard_normal(zv.size)
        std = zv * zv if cfg.noise_exponent == 2.0 else np.abs(zv) ** cfg.noise_exponent
        std *= cfg.noise_std_at_1m
        if cfg.noise_floor:
            std += cfg.noise_floor
        noise *= std
        noise += zv
        out[valid] = noise
        return out

    def capture(self, *, noise: bool = True) -> np.ndarray:
        """Render one depth frame.

        Parameters
        ----------
        noise : bool, optional
            Apply the sensor model (noise, dropout, range); otherwise the exact z-depth with only
            out-of-range pixels invalid.

        Returns
        -------
        depth : ndarray of shape (H, W)
            z-depth, m.
        """
        z = self.true_depth()
        if noise:
            return self.apply_sensor_model(z)
        rho = z * self._radial_factor
        invalid = (rho < self.config.min_range) | (rho > self.config.max_range)
        return np.where(invalid, self.config.invalid_value, z)

    def capture_background(self, n_frames: int = 9) -> np.ndarray:
        """Depth image of the empty scene: the per-pixel median of ``n_frames`` noisy frames.

        Parameters
        ----------
        n_frames : int, optional

        Returns
        -------
        background : ndarray of shape (H, W)
            Invalid where no frame was valid.
        """
        if isinstance(n_frames, bool) or not isinstance(n_frames, int | np.integer) or n_frames < 1:
            raise InvalidValueError(f"n_frames must be a positive integer, got {n_frames!r}")
        z = self.true_depth()
        frames = np.stack([self.apply_sensor_model(z) for _ in range(int(n_frames))])
        frames = np.where(frames > 0, frames, np.nan)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels are expected
            bg = np.nanmedian(frames, axis=0)
        return np.where(np.isfinite(bg), bg, self.config.invalid_value)

    def points_robot(self, depth, *, calibrated: bool = True) -> np.ndarray:
        """Point cloud of a depth image in the robot frame.

        Parameters
        ----------
        depth : array-like of shape (H, W)
            z-depth, m; invalid pixels give NaN points.
        calibrated : bool, optional
            Use the calibrated transform (what the robot knows) rather than the true one.

        Returns
        -------
        points : ndarray of shape (H, W, 3)
        """
        T = self.T_robot_camera if calibrated else self.T_robot_camera_true
        return transform_points(T, self.intrinsics.point_cloud(depth))

    def project_robot(self, points, *, calibrated: bool = False) -> np.ndarray:
        """Pixel coordinates of robot-frame points (true pose unless ``calibrated``).

        Parameters
        ----------
        points : array-like of shape (n, 3)

        Returns
        -------
        uv : ndarray of shape (n, 2)
        """
        T = self.T_robot_camera if calibrated else self.T_robot_camera_true
        pts = as_2d_float(points, "points", n_cols=3)
        return self.intrinsics.project(transform_points(invert_transform(T), pts))
