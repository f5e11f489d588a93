"""Detection and tracking accuracy and cost on simulated paths (held on the stick, and rolling).

:func:`run_detection_benchmark` moves the ball along several paths in the default scene, renders
each 90 fps frame with the simulated CamBoard nano, detects the ball and tracks it, and compares
with pybullet's ground truth: the 3-D error of the reported position against the true topmost
point (centre + r e_z), the tracker's velocity error, and the time per frame of each stage, measured
separately in the same run: pybullet's own work (rendering, physics steps) and ours (the sensor
model, detection, tracking), with the ratio of the two (``overall.ratio_ours_to_pybullet``).

With ``use_prediction`` (default) the detector's search window is centred on the first tracker's
prediction for the frame (:meth:`BallTracker.predict`), as a real-time loop would do; the detector
falls back to the whole frame when the ball is not in the window.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from .._validation import check_int
from ..exceptions import InvalidTypeError, InvalidValueError
from .camera import Camera, CameraConfig, invert_transform, transform_points
from .detection import BallDetector, BallTracker, DetectorConfig, TrackerConfig
from .scene import Scene, SceneConfig, circle_path, direct_client, line_path

__all__ = ["PATHS", "run_detection_benchmark"]

PATHS = ("held_line", "held_fast_line", "held_circle", "roll_ramp", "roll_ramp_offset", "roll_table")
"""Names of the benchmark paths."""


def _stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"n": 0, "median": None, "p95": None, "max": None, "mean": None}
    return {"n": int(v.size), "median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
            "max": float(v.max()), "mean": float(v.mean())}


def _path_setup(name: str, scene: Scene):
    """Return (duration, held path or None) and place the ball for a rolling path."""
    r = scene.config.ball_radius
    if name == "held_line":  # 0.6 m/s diagonally up through the catching region
        return 1.4, line_path((0.35, -0.35, 0.12), (0.55, 0.35, 0.32), 1.4)
    if name == "held_fast_line":  # 1.5 m/s across, slightly descending
        return 0.55, line_path((0.45, 0.40, 0.25), (0.45, -0.40, 0.15), 0.55)
    if name == "held_circle":  # vertical circle, 0.5 m/s, 2.1 m/s^2 centripetal
        return 2.0, circle_path((0.40, 0.0, 0.20), 0.12, 1.5, normal=(0.0, 1.0, 0.0))
    if name == "roll_ramp":  # released at rest at the top of the ramp
        scene.place_ball(scene.ramp_point(scene.config.ramp_length - 0.02))
        return 2.0, None
    if name == "roll_ramp_offset":  # off-centre, with a sideways push
        start = scene.ramp_point(scene.config.ramp_length - 0.05, 0.08)
        scene.place_ball(start, (0.0, -0.12, 0.0), rolling_normal=scene.ramp_normal)
        return 2.0, None
    if name == "roll_table":  # rolling across the table towards the robot
        vel = np.array([-0.7, -0.45, 0.0])
        scene.place_ball((1.0, 0.35, r), vel, rolling_normal=(0.0, 0.0, 1.0))
        return 1.5, None
    raise InvalidValueError(f"unknown path {name!r}; choose from {PATHS}")


def run_detection_benchmark(paths: Sequence[str] = PATHS, *, scene_config: SceneConfig | None = None,
                            camera_config: CameraConfig | None = None,
                            detector_config: DetectorConfig | None = None,
                            tracker_configs: dict[str, TrackerConfig] | None = None, n_background: int = 9,
                            warmup_frames: int = 15, seed: int = 0, use_prediction: bool = True) -> dict:
    """Run the detection benchmark.

    Parameters
    ----------
    paths : sequence of str, optional
        Names from :data:`PATHS`.
    scene_config, camera_config, detector_config : optional
        Defaults if omitted; the camera's seed is replaced by ``seed``.
    tracker_configs : dict of str to TrackerConfig, optional
        Trackers to run side by side on the same detections (default: the CA and CV models).
    n_background : int, optional
        Frames in the median background.
    warmup_frames : int, optional
        Frames after a track starts that are left out of the velocity errors (filter convergence).
    seed : int, optional
    use_prediction : bool, optional
        Centre the detector's search window on the first tracker's prediction.

    Returns
    -------
    report : dict
        JSON-serialisable: per path and overall, detection rate, position errors (m) of the reported
        position, of the paper's topmost point and of the sphere top, tracker velocity errors (m/s)
        per tracker, and timings (ms per frame): ``render_ms_per_frame``, ``physics_ms_per_frame``
        (pybullet), ``sensor_ms_per_frame``, ``detect_ms_per_frame``, ``track_us_per_frame`` (ours), the
        means ``pybullet_ms_per_frame`` and ``ours_ms_per_frame``, and ``ratio_ours_to_pybullet`` (ratio of
        the means; ``ratio_ours_to_pybullet_median``: median of the per-frame ratios).
    """
    for name in paths:
        if name not in PATHS:
            raise InvalidValueError(f"unknown path {name!r}; choose from {PATHS}")
    check_int(warmup_frames, "warmup_frames", minimum=0)
    if not isinstance(use_prediction, bool):
        raise InvalidTypeError(f"use_prediction must be a bool, got {use_prediction!r}")
    scene_config = scene_config or SceneConfig()
    camera_config = replace(camera_config or CameraConfig(), seed=seed)
    detector_config = detector_config or DetectorConfig(noise_std_at_1m=camera_config.noise_std_at_1m,
                                                        noise_exponent=camera_config.noise_exponent,
                                                        noise_floor=camera_config.noise_floor)
    if tracker_configs is None:
        tracker_configs = {"ca": TrackerConfig(model="ca"), "cv": TrackerConfig(model="cv", process_noise=0.5)}
    steps_per_frame = scene_config.physics_hz / camera_config.fps
    if abs(steps_per_frame - round(steps_per_frame)) > 1e-9:
        raise InvalidValueError(f"physics_hz={scene_config.physics_hz} must be a multiple of fps={camera_config.fps}")
    steps_per_frame = int(round(steps_per_frame))
    dt = scene_config.dt

    all_rows: dict[str, list] = {k: [] for k in ("err", "err_topmost", "err_sphere", "render_ms", "detect_ms",
                                                 "track_us", "sensor_ms", "physics_ms")}
    all_vel: dict[str, list] = {k: [] for k in tracker_configs}
    report: dict = {"paths": {}}
    n_visible_total = n_detected_total = n_false_total = 0
    with direct_client() as client:
        scene = Scene(client, scene_config)
        camera = Camera(client, camera_config)
        scene.place_ball((0.0, 0.0, -5.0))  # out of view: the empty scene
        background = camera.capture_background(n_background)
        detector = BallDetector(camera.intrinsics, camera.T_robot_camera, background, detector_config)
        T_camera_robot = invert_transform(camera.T_robot_camera_true)
        for name in paths:
            duration, held = _path_setup(name, scene)
            trackers = {k: BallTracker(cfg) for k, cfg in tracker_configs.items()}
            lead = next(iter(trackers.values()))
            detector.reset()
            since_start = dict.fromkeys(trackers, 0)
            rows = {k: [] for k in all_rows}
            vel_err = {k: [] for k in trackers}
            n_visible = n_detected = n_false = 0
            n_frames = int(round(duration * camera_config.fps))
            for k in range(n_frames):
                t = k / camera_config.fps
                if held is not None:
                    scene.hold_ball(*held(t))
                truth = scene.ball_state()
                t0 = time.perf_counter()
                buffer = camera.render_buffer()
                t1 = time.perf_counter()
                depth = camera.apply_sensor_model(camera.true_depth(buffer))
                t2 = time.perf_counter()
                det = detector.detect(depth, predicted=lead.predict(t) if use_prediction else None)
                t3 = time.perf_counter()
                rows["render_ms"].append(1e3 * (t1 - t0))
                rows["sensor_ms"].append(1e3 * (t2 - t1))
                rows["detect_ms"].append(1e3 * (t3 - t2))
                p_cam = transform_points(T_camera_robot, truth.position)
                visible = bool(p_cam[2] > 0 and np.linalg.norm(p_cam) < camera_config.max_range)
                if visible:
                    u, v = camera.intrinsics.project(p_cam[None])[0]
                    visible = 0 <= u <= camera_config.width - 1 and 0 <= v <= camera_config.height - 1
                n_visible += visible
                if det is not None:
                    err = float(np.linalg.norm(det.position - truth.top))
                    if err > 0.03:
                        n_false += 1
                    elif visible:
                        n_detected += 1
                        rows["err"].append(err)
                        rows["err_topmost"].append(float(np.linalg.norm(det.topmost - truth.top)))
                        rows["err_sphere"].append(float(np.linalg.norm(det.sphere_top - truth.top)))
                for key, tracker in trackers.items():
                    t4 = time.perf_counter()
                    _, vel = tracker.update(t, None if det is None else det.position)
                    if key == next(iter(trackers)):
                        rows["track_us"].append(1e6 * (time.perf_counter() - t4))
                    if vel is None:
                        since_start[key] = 0
                        continue
                    since_start[key] += 1
                    if since_start[key] > warmup_frames:
                        vel_err[key].append(float(np.linalg.norm(vel - truth.velocity)))
                t5 = time.perf_counter()
                for i in range(steps_per_frame):
                    if held is not None:
                        scene.hold_ball(*held(t + i * dt))
                    scene.step()
                rows["physics_ms"].append(1e3 * (time.perf_counter() - t5))
            if held is not None:
                scene.release_ball()
            report["paths"][name] = {
                "frames": n_frames,
                "visible_frames": int(n_visible),
                "detection_rate": float(n_detected / max(n_visible, 1)),
                "false_detections": int(n_false),
                "position_error_m": _stats(rows["err"]),
                "topmost_point_error_m": _stats(rows["err_topmost"]),
                "sphere_top_error_m": _stats(rows["err_sphere"]),
                "velocity_error_m_s": {key: _stats(v) for key, v in vel_err.items()},
            }
            n_visible_total += n_visible
            n_detected_total += n_detected
            n_false_total += n_false
            for key in all_rows:
                all_rows[key].extend(rows[key])
            for key in all_vel:
                all_vel[key].extend(vel_err[key])
    report["overall"] = {
        "position_method": detector_config.position_method,
        "detection_rate": float(n_detected_total / max(n_visible_total, 1)),
        "false_detections": int(n_false_total),
        "position_error_m": _stats(all_rows["err"]),
        "topmost_point_error_m": _stats(all_rows["err_topmost"]),
        "sphere_top_error_m": _stats(all_rows["err_sphere"]),
        "velocity_error_m_s": {key: _stats(v) for key, v in all_vel.items()},
        "render_ms_per_frame": _stats(all_rows["render_ms"]),
        "detect_ms_per_frame": _stats(all_rows["detect_ms"]),
        "track_us_per_frame": _stats(all_rows["track_us"]),
        "sensor_ms_per_frame": _stats(all_rows["sensor_ms"]),
        "physics_ms_per_frame": _stats(all_rows["physics_ms"]),
    }
    ours = (np.asarray(all_rows["sensor_ms"]) + np.asarray(all_rows["detect_ms"])
            + 1e-3 * np.asarray(all_rows["track_us"]))
    theirs = np.asarray(all_rows["render_ms"]) + np.asarray(all_rows["physics_ms"])
    report["overall"]["ours_ms_per_frame"] = float(ours.mean()) if ours.size else None
    report["overall"]["pybullet_ms_per_frame"] = float(theirs.mean()) if theirs.size else None
    report["overall"]["ratio_ours_to_pybullet"] = float(ours.mean() / theirs.mean()) if ours.size else None
    report["overall"]["ratio_ours_to_pybullet_median"] = float(np.median(ours / theirs)) if ours.size else None
    report["settings"] = {
        "physics_hz": scene_config.physics_hz, "fps": camera_config.fps,
        "noise_std_at_1m": camera_config.noise_std_at_1m, "dropout_prob": camera_config.dropout_prob,
        "calibration_error_deg": camera_config.calibration_error_deg,
        "calibration_error_m": camera_config.calibration_error_m, "warmup_frames": warmup_frames, "seed": seed,
        "search": detector_config.search, "use_prediction": use_prediction,
        "trackers": {k: {"model": c.model, "process_noise": c.process_noise, "measurement_std": c.measurement_std}
                     for k, c in tracker_configs.items()},
    }
    return report
