"""Simulated CamBoard nano, scene and ball detection: geometry, depth, noise, detector, tracker, errors."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

import pybullet as p  # noqa: E402

from seds_opt.exceptions import DimensionError  # noqa: E402
from seds_opt.sim.camera import (  # noqa: E402
    Camera,
    CameraConfig,
    CameraIntrinsics,
    depth_buffer_to_z,
    invert_transform,
    look_at,
    transform_points,
    z_to_radial,
)
from seds_opt.sim.detection import BallDetector, BallTracker, DetectorConfig, TrackerConfig  # noqa: E402
from seds_opt.sim.scene import Scene, SceneConfig, circle_path, direct_client, line_path  # noqa: E402

R_BALL = 0.02


@pytest.fixture(scope="module")
def client():
    with direct_client() as cid:
        yield cid


@pytest.fixture(scope="module")
def rig(client):
    """Default scene + camera + detector with a median background of the empty scene."""
    scene = Scene(client)
    camera = Camera(client, CameraConfig(seed=1))
    scene.place_ball((0.0, 0.0, -5.0))
    background = camera.capture_background(9)
    detector = BallDetector(camera.intrinsics, camera.T_robot_camera, background)
    return scene, camera, detector


@pytest.fixture()
def bare_client():
    """An empty world with a camera on the x axis looking along +x, z up."""
    with direct_client() as cid:
        cam = Camera(cid, CameraConfig(eye=(0.0, 0.0, 0.0), target=(1.0, 0.0, 0.0), dropout_prob=0.0,
                                       noise_std_at_1m=0.0, max_range=4.9))
        yield cid, cam


def _sphere(cid, radius, pos):
    vis = p.createVisualShape(p.GEOM_SPHERE, radius=radius, physicsClientId=cid)
    return p.createMultiBody(0, -1, vis, list(pos), physicsClientId=cid)


def _box(cid, half, pos, quat=(0, 0, 0, 1)):
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half), physicsClientId=cid)
    return p.createMultiBody(0, -1, vis, list(pos), list(quat), physicsClientId=cid)


# ---------------------------------------------------------------------------- geometry
def test_view_matrix_matches_pybullet_look_at(client):
    cfg = CameraConfig()
    cam = Camera(client, cfg)
    expected = p.computeViewMatrix(cfg.eye, cfg.target, cfg.up)
    np.testing.assert_allclose(cam.view_matrix, expected, atol=1e-6)
    T = look_at(cfg.eye, cfg.target, cfg.up)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    axis = np.subtract(cfg.target, cfg.eye)
    np.testing.assert_allclose(T[:3, 2], axis / np.linalg.norm(axis), atol=1e-12)
    assert T[2, 1] < 0  # image "down" points downwards in the world


def test_field_of_view_is_90_by_68_degrees():
    K = CameraIntrinsics.from_fov(160, 120, 90.0, 68.0)
    # The frustum spans u_edge in [0, W] = index coordinates [-cx, W - cx].
    assert np.degrees(np.arctan(K.cx / K.fx) + np.arctan((K.width - K.cx) / K.fx)) == pytest.approx(90.0)
    top, bottom = K.cy + 1.0, K.height - K.cy - 1.0
    assert np.degrees(np.arctan(top / K.fy) + np.arctan(bottom / K.fy)) == pytest.approx(68.0)
    assert K.fx == pytest.approx(80.0)
    assert K.fy == pytest.approx(88.95, abs=0.01)  # non-square pixels


def test_project_backproject_roundtrip():
    K = CameraIntrinsics.from_fov(160, 120, 90.0, 68.0)
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.5, 0.5, 50), rng.uniform(-0.4, 0.4, 50), rng.uniform(0.3, 2.0, 50)])
    uv = K.project(pts)
    np.testing.assert_allclose(K.backproject(uv[:, 0], uv[:, 1], pts[:, 2]), pts, atol=1e-12)
    T = look_at((0.3, -0.8, 0.6), (0.5, 0.0, 0.1))
    world = transform_points(T, pts)
    np.testing.assert_allclose(transform_points(invert_transform(T), world), pts, atol=1e-12)


@pytest.mark.parametrize("yz", [(0.0, 0.0), (-0.3, 0.2), (0.5, -0.3), (0.123, 0.0456), (-0.8, -0.55)])
def test_sphere_renders_at_projected_pixel(bare_client, yz):
    cid, cam = bare_client
    pos = np.array([1.0, *yz])
    body = _sphere(cid, 0.04, pos)
    _, seg = cam.render_buffer(segmentation=True)
    vv, uu = np.nonzero(seg == body)
    uv = cam.project_robot(pos[None])[0]
    assert abs(uu.mean() - uv[0]) < 0.35 and abs(vv.mean() - uv[1]) < 0.35, (uu.mean(), vv.mean(), uv)


@pytest.mark.parametrize(("h_deg", "v_deg", "inside"), [(44.0, 0.0, True), (-44.0, 0.0, True), (46.0, 0.0, False),
                                                        (-46.0, 0.0, False), (0.0, 33.0, True), (0.0, -33.0, True),
                                                        (0.0, 35.0, False), (0.0, -35.0, False)])
def test_frustum_edges(bare_client, h_deg, v_deg, inside):
    cid, cam = bare_client
    # Camera looks along +x, image right is -y, image up is +z.
    pos = np.array([1.0, -np.tan(np.radians(h_deg)), np.tan(np.radians(v_deg))])
    body = _sphere(cid, 0.01, pos)
    _, seg = cam.render_buffer(segmentation=True)
    assert bool((seg == body).any()) is inside


@pytest.mark.parametrize("distance", [0.5, 1.0, 2.0, 3.0])
def test_metric_depth_of_a_wall(bare_client, distance):
    cid, cam = bare_client
    _box(cid, [0.01, 5.0, 5.0], [distance + 0.01, 0.0, 0.0])
    z = cam.true_depth()
    assert np.all(np.abs(z - distance) < 2e-5), np.abs(z - distance).max()
    # The back-projected edge pixels reach the frustum edges tan(45°) and tan(34°).
    pts = cam.intrinsics.point_cloud(z)
    assert pts[0, 0, 0] == pytest.approx(-distance, rel=1e-5)
    assert pts[-1, 0, 1] == pytest.approx(distance * np.tan(np.radians(34.0)), rel=1e-5)
    rho = z_to_radial(z, cam.intrinsics)
    assert rho[0, 0] > distance and rho.min() == pytest.approx(distance, rel=1e-5)


def test_tilted_plane_backprojects_onto_the_plane(bare_client):
    cid, cam = bare_client
    normal = np.array([-np.cos(0.5), 0.3, np.sin(0.5)])
    normal /= np.linalg.norm(normal)
    center = np.array([1.2, 0.0, 0.0])
    from scipy.spatial.transform import Rotation

    quat = Rotation.align_vectors([normal], [[1.0, 0.0, 0.0]])[0].as_quat()
    _box(cid, [0.001, 3.0, 3.0], center - 0.001 * normal, quat)  # front face through centre
    z = cam.true_depth()
    hit = z < 4.0
    world = cam.points_robot(z)[hit]
    dist = (world - center) @ normal
    assert hit.sum() > 5000
    assert np.abs(dist).max() < 5e-4


def test_depth_buffer_conversion():
    near, far = 0.05, 5.0
    z = np.array([0.05, 0.5, 1.0, 4.0, 5.0])
    d = (far - far * near / z) / (far - near)  # the OpenGL buffer of those depths
    np.testing.assert_allclose(depth_buffer_to_z(d, near, far), z, rtol=1e-12)
    with pytest.raises(ValueError, match="far"):
        depth_buffer_to_z(d, 1.0, 0.5)


# ---------------------------------------------------------------------------- sensor model
def test_noise_and_dropout_statistics(client):
    cam = Camera(client, CameraConfig(noise_std_at_1m=0.003, dropout_prob=0.05, max_range=4.0, seed=3))
    for depth, std in ((1.0, 0.003), (2.0, 0.012)):
        z = np.full((120, 160), depth)
        frames = np.stack([cam.apply_sensor_model(z) for _ in range(10)])
        valid = frames > 0
        assert valid.mean() == pytest.approx(0.95, abs=0.005)
        assert np.std(frames[valid] - depth) == pytest.approx(std, rel=0.03)
        assert abs(np.mean(frames[valid] - depth)) < 0.1 * std
    # Out of range: invalid. NaN as the invalid value.
    cam_nan = Camera(client, CameraConfig(invalid_value=float("nan"), max_range=1.5, seed=3))
    out = cam_nan.apply_sensor_model(np.full((120, 160), 1.6))
    assert np.isnan(out).all()


def test_sensor_model_is_seeded(client):
    z = np.full((120, 160), 1.0)
    a = Camera(client, CameraConfig(seed=7)).apply_sensor_model(z)
    b = Camera(client, CameraConfig(seed=7)).apply_sensor_model(z)
    c = Camera(client, CameraConfig(seed=8)).apply_sensor_model(z)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_calibration_error_is_of_the_configured_size(client):
    cam = Camera(client, CameraConfig(calibration_error_deg=0.5, calibration_error_m=0.004, seed=2))
    delta = invert_transform(cam.T_robot_camera_true) @ cam.T_robot_camera
    angle = np.degrees(np.arccos(np.clip((np.trace(delta[:3, :3]) - 1) / 2, -1, 1)))
    assert angle == pytest.approx(0.5, abs=1e-6)
    assert np.linalg.norm(delta[:3, 3]) == pytest.approx(0.004)
    exact = Camera(client, CameraConfig())
    np.testing.assert_array_equal(exact.T_robot_camera, exact.T_robot_camera_true)


# ---------------------------------------------------------------------------- scene
def test_ball_rolls_like_a_thin_shell():
    with direct_client() as cid:
        scene = Scene(cid, SceneConfig(ball_rolling_friction=1e-6))
        start = scene.ramp_point(0.55)
        scene.place_ball(start)
        n = 360
        s = []
        for _ in range(n):
            scene.step()
            s.append(-(scene.ball_state().position - start) @ scene.ramp_up)
    t = np.arange(1, n + 1) * scene.config.dt
    accel = 2 * np.polyfit(t, s, 2)[0]
    assert accel == pytest.approx(0.6 * 9.81 * np.sin(np.radians(10.0)), rel=0.01)


@pytest.mark.parametrize("gravity", [9.81, 3.0, 0.0])
def test_the_scene_s_gravity_pulls_on_the_ball_alone(gravity):
    with direct_client() as cid:
        scene = Scene(cid, SceneConfig(gravity=gravity))
        # pybullet's own gravity is off (an arm in the scene needs no compensation); the ball gets its weight
        assert p.getPhysicsEngineParameters(physicsClientId=cid)["gravityAccelerationZ"] == 0.0
        start = np.array([0.3, 0.2, 1.0])
        scene.place_ball(start)
        n, dt = 90, scene.config.dt
        for _ in range(n):
            scene.step()
        # semi-implicit Euler, as Bullet integrates: v_n = -g n dt, z_n = z_0 - g dt^2 n (n + 1) / 2
        state = scene.ball_state()
        np.testing.assert_allclose(state.velocity, [0.0, 0.0, -gravity * n * dt], atol=1e-12)
        np.testing.assert_allclose(state.position, start - [0.0, 0.0, gravity * dt * dt * n * (n + 1) / 2],
                                   atol=1e-12)


def test_held_ball_follows_the_path(rig):
    scene, _, _ = rig
    path = circle_path((0.4, 0.0, 0.2), 0.1, 1.0)
    for k in range(90):
        pos, vel = path(k * scene.config.dt)
        scene.hold_ball(pos, vel)
        state = scene.ball_state()
        np.testing.assert_allclose(state.position, pos, atol=1e-9)
        np.testing.assert_allclose(state.top, pos + [0, 0, R_BALL], atol=1e-9)
        scene.step()
    scene.release_ball()
    assert not scene.is_held
    line = line_path((0, 0, 0), (1, 0, 0), 2.0)
    np.testing.assert_allclose(line(1.0)[0], [0.5, 0, 0])
    np.testing.assert_allclose(line(3.0)[1], [0, 0, 0])


# ---------------------------------------------------------------------------- detector
@pytest.mark.parametrize("held", [True, False])
@pytest.mark.parametrize("pos", [(0.4, 0.0, 0.2), (0.3, -0.3, 0.1), (0.6, 0.3, 0.35), (0.25, 0.35, 0.05),
                                 (0.5, 0.1, 0.02), "ramp"])
def test_detector_finds_ball_within_1cm(rig, pos, held):
    scene, camera, detector = rig
    pos = scene.ramp_point(0.5) if pos == "ramp" else np.asarray(pos)
    (scene.hold_ball if held else scene.place_ball)(pos)
    top = pos + [0, 0, R_BALL]
    for _ in range(3):  # three independent noise draws
        det = detector.detect(camera.capture())
        assert det is not None
        assert np.linalg.norm(det.position - top) < 0.01, det
        assert np.linalg.norm(det.center - pos) < 0.01
        assert np.linalg.norm(det.topmost - top) < 0.025  # the paper's estimate: coarser
    scene.place_ball((0.0, 0.0, -5.0))


def test_empty_scene_gives_none(rig):
    scene, camera, detector = rig
    scene.place_ball((0.0, 0.0, -5.0))
    for _ in range(10):
        assert detector.detect(camera.capture()) is None


def test_box_is_rejected_in_favour_of_the_ball(rig):
    scene, camera, detector = rig
    # An elongated box (12 x 4 x 4 cm) and a large one, both in the catching region.
    long_box = scene.add_box([0.06, 0.02, 0.02], [0.45, 0.15, 0.02])
    big_box = scene.add_box([0.05, 0.05, 0.05], [0.35, -0.15, 0.05])
    try:
        scene.place_ball((0.0, 0.0, -5.0))
        for _ in range(3):
            assert detector.detect(camera.capture()) is None
        ball = np.array([0.5, 0.0, 0.02])
        scene.place_ball(ball)
        det = detector.detect(camera.capture())
        assert det is not None and det.n_candidates >= 3
        assert np.linalg.norm(det.center - ball) < 0.01
    finally:
        scene.remove_body(long_box)
        scene.remove_body(big_box)
        scene.place_ball((0.0, 0.0, -5.0))


def test_region_growing_separates_ball_from_object_behind_it(rig):
    scene, camera, detector = rig
    ball = np.array([0.45, 0.0, 0.15])
    eye = np.asarray(camera.config.eye)
    ray = (ball - eye) / np.linalg.norm(ball - eye)
    box = scene.add_box([0.06, 0.06, 0.06], ball + 0.15 * ray)  # 12 cm cube 15 cm behind the ball
    try:
        scene.hold_ball(ball)
        depth = camera.capture()
        fg = detector.foreground(depth)
        labels, n_regions = detector.regions(depth, fg)
        uv = np.round(camera.project_robot(ball[None])[0]).astype(int)
        ball_label = labels[uv[1], uv[0]]
        assert ball_label >= 0 and n_regions >= 2
        # In the image the ball lies inside the box's silhouette, yet it is its own region.
        assert (labels == ball_label).sum() < 40
        det = detector.detect(depth)
        assert det is not None and np.linalg.norm(det.center - ball) < 0.01
    finally:
        scene.remove_body(box)
        scene.place_ball((0.0, 0.0, -5.0))


def test_detector_accepts_nan_as_invalid(client, rig):
    scene, _, _ = rig
    cam = Camera(client, CameraConfig(invalid_value=float("nan"), dropout_prob=0.05, seed=4))
    scene.place_ball((0.0, 0.0, -5.0))
    bg = cam.capture_background(9)
    assert np.isnan(cam.capture()).any()
    det = BallDetector(cam.intrinsics, cam.T_robot_camera, bg)
    pos = np.array([0.35, 0.1, 0.2])
    scene.hold_ball(pos)
    found = det.detect(cam.capture())
    assert found is not None and np.linalg.norm(found.center - pos) < 0.01
    scene.place_ball((0.0, 0.0, -5.0))


def test_detector_topmost_method(rig):
    scene, camera, _ = rig
    bg = camera.capture_background(5)
    det_top = BallDetector(camera.intrinsics, camera.T_robot_camera, bg, DetectorConfig(position_method="topmost"))
    pos = np.array([0.3, -0.3, 0.1])
    scene.hold_ball(pos)
    det = det_top.detect(camera.capture())
    np.testing.assert_array_equal(det.position, det.topmost)
    np.testing.assert_allclose(det.center, det.topmost - [0, 0, R_BALL])
    assert np.linalg.norm(det.position - pos - [0, 0, R_BALL]) < 0.02
    scene.place_ball((0.0, 0.0, -5.0))


# ---------------------------------------------------------------------------- tracker
@pytest.mark.parametrize(("model", "q", "tol"), [("ca", 30.0, 0.12), ("ca", 1.0, 0.05), ("cv", 0.01, 0.05)])
def test_tracker_converges_on_constant_velocity(model, q, tol):
    # tol: the steady-state velocity std of the filter at 3 mm noise grows with the process noise q.
    rng = np.random.default_rng(0)
    v_true = np.array([-0.8, 0.3, 0.1])
    tracker = BallTracker(TrackerConfig(model=model, process_noise=q, measurement_std=0.003))
    errors = []
    for k in range(90):
        t = k / 90
        z = np.array([0.6, -0.2, 0.1]) + v_true * t + rng.normal(0, 0.003, 3)
        if k % 7 == 3:
            z = None  # missed detections
        pos, vel = tracker.update(t, z)
        errors.append(np.linalg.norm(vel - v_true))
    assert np.mean(errors[-30:]) < tol
    assert np.mean(errors[:5]) > 2 * tol  # it did have to converge from the v = 0 prior
    assert np.linalg.norm(pos - (np.array([0.6, -0.2, 0.1]) + v_true * t)) < 0.005


def test_tracker_gates_outliers_and_drops_lost_tracks():
    tracker = BallTracker(TrackerConfig(max_missed=3, max_rejected=2))
    assert tracker.update(0.0, None) == (None, None)
    for k in range(20):
        tracker.update(k / 90, [0.5, 0.0, 0.1])
    pos, _ = tracker.update(20 / 90, [0.9, 0.0, 0.1])  # a false detection 40 cm away
    assert np.linalg.norm(pos - [0.5, 0.0, 0.1]) < 0.01
    pos, vel = tracker.update(21 / 90, [0.9, 0.0, 0.1])  # twice in a row: the ball was moved
    np.testing.assert_allclose(pos, [0.9, 0.0, 0.1])
    np.testing.assert_allclose(vel, 0.0)
    for k in range(22, 25):
        assert tracker.update(k / 90, None)[0] is not None
    assert tracker.update(25 / 90, None) == (None, None)
    assert not tracker.is_tracking


# ---------------------------------------------------------------------------- errors
def test_bad_arguments_raise_clear_errors(client, rig):
    _, camera, detector = rig
    with pytest.raises(ValueError, match="hfov_deg"):
        CameraConfig(hfov_deg=0.0)
    with pytest.raises(ValueError, match="dropout_prob"):
        CameraConfig(dropout_prob=1.5)
    with pytest.raises(ValueError, match="invalid_value"):
        CameraConfig(invalid_value=-1.0)
    with pytest.raises(ValueError, match="up="):
        CameraConfig(eye=(0, 0, 1), target=(0, 0, 0), up=(0, 0, 1))
    with pytest.raises(TypeError, match="config"):
        Camera(client, {"fps": 90})
    with pytest.raises(ValueError, match="ramp_angle_deg"):
        SceneConfig(ramp_angle_deg=70.0)
    with pytest.raises(ValueError, match="stall"):
        SceneConfig(ball_rolling_friction=0.01)
    with pytest.raises(TypeError, match="client"):
        Scene("client")
    with pytest.raises(ValueError, match="position_method"):
        DetectorConfig(position_method="centroid")
    with pytest.raises(DimensionError, match="depth"):
        detector.detect(np.zeros((60, 80)))
    with pytest.raises(DimensionError, match="T_robot_camera"):
        BallDetector(camera.intrinsics, np.eye(3), np.zeros((120, 160)))
    with pytest.raises(DimensionError, match="background"):
        BallDetector(camera.intrinsics, np.eye(4), np.zeros((120, 161)))
    with pytest.raises(ValueError, match="model"):
        TrackerConfig(model="kalman")
    tracker = BallTracker()
    tracker.update(1.0, [0, 0, 0])
    with pytest.raises(ValueError, match="increase"):
        tracker.update(1.0, [0, 0, 0])
    with pytest.raises(DimensionError, match="position"):
        tracker.update(2.0, [0, 0])
    with pytest.raises(ValueError, match="points"):
        camera.intrinsics.project([[0.0, 0.0, -1.0]])


def test_benchmark_smoke():
    from seds_opt.sim.benchmark import run_detection_benchmark

    report = run_detection_benchmark(["held_fast_line"])
    overall = report["overall"]
    assert overall["detection_rate"] > 0.9
    assert overall["false_detections"] == 0
    assert overall["position_error_m"]["p95"] < 0.01
    assert overall["velocity_error_m_s"]["ca"]["median"] < 0.2
    with pytest.raises(ValueError, match="unknown path"):
        run_detection_benchmark(["nowhere"])
