"""The per-frame fast paths: windowed detection, the sensor model's dropout and noise, the 3x3 DLS solve."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from seds_opt.exceptions import DimensionError, InvalidTypeError, InvalidValueError  # noqa: E402
from seds_opt.sim.camera import Camera, CameraConfig, _bernoulli_indices  # noqa: E402
from seds_opt.sim.detection import BallDetector, BallTracker, DetectorConfig  # noqa: E402
from seds_opt.sim.robot import dls_joint_velocity  # noqa: E402
from seds_opt.sim.scene import Scene, direct_client  # noqa: E402


@pytest.fixture(scope="module")
def rig():
    """Default scene + camera + a windowed and a full-frame detector on one median background."""
    with direct_client() as cid:
        scene = Scene(cid)
        camera = Camera(cid, CameraConfig(seed=3))
        scene.place_ball((0.0, 0.0, -5.0))
        background = camera.capture_background(9)
        windowed = BallDetector(camera.intrinsics, camera.T_robot_camera, background)
        full = BallDetector(camera.intrinsics, camera.T_robot_camera, background, DetectorConfig(search="full"))
        yield scene, camera, windowed, full


def _frame(scene, camera, ball):
    scene.hold_ball(np.asarray(ball, dtype=float))
    return camera.capture()


def test_windowed_and_full_frame_detection_agree(rig):
    scene, camera, windowed, full = rig
    windowed.reset()
    first = windowed.detect(_frame(scene, camera, (0.45, 0.0, 0.12)))
    assert first is not None and first.search == "full"  # nothing to centre a window on yet
    for k in range(1, 6):
        depth = _frame(scene, camera, (0.45 + 0.008 * k, 0.004 * k, 0.12))
        a, b = windowed.detect(depth), full.detect(depth)
        assert a is not None and b is not None
        assert a.search == "window" and b.search == "full"
        np.testing.assert_array_equal(a.position, b.position)
        np.testing.assert_array_equal(a.pixels, b.pixels)
        assert (a.score, a.iou, a.fit_rms, a.n_pixels) == (b.score, b.iou, b.fit_rms, b.n_pixels)


def test_windowed_detector_falls_back_to_full_frame_after_a_loss(rig):
    scene, camera, windowed, full = rig
    windowed.reset()
    assert windowed.detect(_frame(scene, camera, (0.40, -0.10, 0.12))).search == "full"
    assert windowed.detect(_frame(scene, camera, (0.405, -0.10, 0.12))).search == "window"
    # The ball jumps out of the window (re-placed 40 cm away): the window is empty, the full frame is not.
    far = np.array([0.60, 0.25, 0.15])
    det = windowed.detect(_frame(scene, camera, far))
    assert det is not None and det.search == "full"
    assert np.linalg.norm(det.center - far) < 0.01
    # A frame without the ball (hidden), then it is back elsewhere: found by the full-frame search.
    scene.place_ball((0.0, 0.0, -5.0))
    assert windowed.detect(camera.capture()) is None
    back = np.array([0.35, 0.15, 0.10])
    det = windowed.detect(_frame(scene, camera, back))
    assert det is not None and det.search == "full" and np.linalg.norm(det.center - back) < 0.01
    # A wrong prediction (the tracker's, 30 cm off) does not lose a ball that is in view.
    det = windowed.detect(_frame(scene, camera, back), predicted=back + [0.3, 0.0, 0.0])
    assert det is not None and det.search == "full" and np.linalg.norm(det.center - back) < 0.01
    # A good one centres the window.
    det = windowed.detect(_frame(scene, camera, back), predicted=back + [0.0, 0.0, 0.02])
    assert det is not None and det.search == "window"
    scene.place_ball((0.0, 0.0, -5.0))


def test_tracker_prediction_centers_the_window(rig):
    scene, camera, windowed, _ = rig
    windowed.reset()
    tracker = BallTracker()
    ball = np.array([0.42, -0.05, 0.12])
    velocity = np.array([0.3, 0.2, 0.0])
    for k in range(12):
        t = k / 90
        det = windowed.detect(_frame(scene, camera, ball + velocity * t), predicted=tracker.predict(t))
        assert det is not None and det.search == ("full" if k == 0 else "window")
        tracker.update(t, det.position)
    assert np.linalg.norm(tracker.velocity - velocity) < 0.15
    scene.place_ball((0.0, 0.0, -5.0))


def test_bad_inputs_name_the_argument(rig):
    _, _, windowed, _ = rig
    depth = np.zeros((120, 160))
    with pytest.raises(DimensionError, match="predicted"):
        windowed.detect(depth, predicted=[0.4, 0.0])
    with pytest.raises(InvalidValueError, match="predicted"):
        windowed.detect(depth, predicted=[0.4, np.nan, 0.1])
    with pytest.raises(InvalidTypeError, match="predicted"):
        windowed.detect(depth, predicted="here")
    with pytest.raises(InvalidTypeError, match="depth"):
        windowed.detect("frame")
    with pytest.raises(InvalidTypeError, match="depth"):
        windowed.detect(np.zeros((120, 160), dtype=bool))
    with pytest.raises(DimensionError, match="mask"):
        windowed.regions(depth, np.zeros((10, 10), dtype=bool))
    with pytest.raises(InvalidValueError, match="search"):
        DetectorConfig(search="everywhere")
    with pytest.raises(InvalidValueError, match="window_radii"):
        DetectorConfig(window_radii=0.0)
    with pytest.raises(InvalidValueError, match="window_margin"):
        DetectorConfig(window_margin=-1)
    with pytest.raises(InvalidTypeError, match="window_margin"):
        DetectorConfig(window_margin=1.5)
    tracker = BallTracker()
    assert tracker.predict(0.0) is None
    tracker.update(1.0, [0.0, 0.0, 0.0])
    with pytest.raises(InvalidValueError, match="t"):
        tracker.predict(0.5)
    with pytest.raises(InvalidValueError, match="t"):
        tracker.predict(float("nan"))


def test_sensor_model_bad_inputs(rig):
    _, camera, _, _ = rig
    with pytest.raises(DimensionError, match="z"):
        camera.apply_sensor_model(np.ones((10, 10)))
    with pytest.raises(InvalidTypeError, match="z"):
        camera.apply_sensor_model("depth")


def test_bernoulli_indices_are_bernoulli():
    rng = np.random.default_rng(0)
    n, p, reps = 2000, 0.01, 3000
    hits = np.zeros(n)
    counts = []
    for _ in range(reps):
        idx = _bernoulli_indices(rng, p, n)
        assert idx.size == 0 or (idx.min() >= 0 and idx.max() < n and np.all(np.diff(idx) > 0))
        hits[idx] += 1
        counts.append(idx.size)
    counts = np.asarray(counts)
    # Count ~ Binomial(n, p): mean 20, variance 19.8; every pixel equally likely.
    assert abs(counts.mean() - n * p) < 4 * np.sqrt(n * p * (1 - p) / reps)
    assert abs(counts.var() / (n * p * (1 - p)) - 1) < 0.1
    assert abs(hits.mean() / reps - p) < 1e-3
    assert hits[: n // 2].sum() == pytest.approx(hits[n // 2:].sum(), rel=0.05)
    # A large p (more gaps than the first draw): still n p on average.
    big = np.mean([_bernoulli_indices(rng, 0.6, 500).size for _ in range(200)])
    assert big == pytest.approx(300, rel=0.02)


def test_sensor_noise_and_dropout_statistics_on_a_flat_frame(rig):
    _, camera, _, _ = rig
    cfg = camera.config
    z = np.full((cfg.height, cfg.width), 1.2)
    inside = (z * camera._radial_factor >= cfg.min_range) & (z * camera._radial_factor <= cfg.max_range)
    frames = np.stack([camera.apply_sensor_model(z) for _ in range(200)])
    assert np.all(frames[:, ~inside] == cfg.invalid_value)
    read = frames[:, inside]
    valid = read != cfg.invalid_value
    assert valid.mean() == pytest.approx(1 - cfg.dropout_prob, abs=1e-3)
    err = (read[valid] - 1.2) / cfg.noise_std(1.2)
    assert abs(err.mean()) < 0.01 and err.std() == pytest.approx(1.0, abs=0.01)


def _dls_svd(J, v, damping, threshold, qd0):
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    lam2 = 0.0 if s[-1] >= threshold else damping**2 * (1.0 - (s[-1] / threshold) ** 2)
    gain = s / (s**2 + lam2) if lam2 > 0 else np.divide(1.0, s, out=np.zeros_like(s), where=s > 1e-12)
    qd = Vt.T @ (gain * (U.T @ v))
    if qd0 is not None:
        qd = qd + qd0 - Vt.T @ ((s * gain) * (Vt @ qd0))
    return qd, np.sqrt(lam2)


@pytest.mark.parametrize("damping", [0.04, 0.0])
def test_dls_fast_path_equals_the_svd_form(damping):
    rng = np.random.default_rng(5)
    for k in range(300):
        J = 0.3 * rng.normal(size=(3, 5))
        if k % 3 == 0:  # near a singularity: two almost parallel rows
            J[2] = J[1] * (1 + 1e-3 * rng.normal()) + 1e-3 * rng.normal(size=5)
        if k % 10 == 0:  # exactly singular
            J[2] = J[1]
        v, qd0 = 0.2 * rng.normal(size=3), (0.1 * rng.normal(size=5) if k % 2 else None)
        qd, lam = dls_joint_velocity(J, v, damping=damping, threshold=0.04, nullspace_velocity=qd0)
        ref, lam_ref = _dls_svd(J, v, damping, 0.04, qd0)
        np.testing.assert_allclose(qd, ref, rtol=1e-6, atol=1e-9 * max(1.0, np.abs(ref).max()))
        assert lam == pytest.approx(lam_ref, abs=1e-9)


def test_window_readout_and_completion(rig):
    _, camera, _, _ = rig
    cfg = camera.config
    z = np.full((cfg.height, cfg.width), 1.2)
    window = (40, 70, 60, 100)
    inside = np.zeros(z.shape, dtype=bool)
    inside[40:70, 60:100] = True
    parts = [camera.apply_sensor_model(z, window=window) for _ in range(300)]
    reads = np.stack(parts)
    assert np.all(reads[:, ~inside] == cfg.invalid_value)  # not read out
    win = reads[:, inside]
    assert (win != cfg.invalid_value).mean() == pytest.approx(1 - cfg.dropout_prob, abs=2e-3)
    err = (win[win != cfg.invalid_value] - 1.2) / cfg.noise_std(1.2)
    assert abs(err.mean()) < 0.02 and err.std() == pytest.approx(1.0, abs=0.02)
    full = np.stack([camera.complete_sensor_model(z, part, window) for part in parts[:100]])
    np.testing.assert_array_equal(full[:, inside], reads[:100, inside])  # the window's reading is kept
    rest = full[:, ~inside]
    assert (rest != cfg.invalid_value).mean() == pytest.approx(1 - cfg.dropout_prob, abs=2e-3)
    err = (rest[rest != cfg.invalid_value] - 1.2) / cfg.noise_std(1.2)
    assert abs(err.mean()) < 0.01 and err.std() == pytest.approx(1.0, abs=0.01)
    with pytest.raises(InvalidValueError, match="window"):
        camera.apply_sensor_model(z, window=(70, 40, 60, 100))
    with pytest.raises(InvalidValueError, match="window"):
        camera.apply_sensor_model(z, window=(0, 10, 0, 500))
    with pytest.raises(InvalidTypeError, match="window"):
        camera.apply_sensor_model(z, window=(0, 10))
    with pytest.raises(DimensionError, match="partial"):
        camera.complete_sensor_model(z, np.zeros((5, 5)), window)


def test_window_only_detection_on_a_window_readout(rig):
    scene, camera, windowed, full = rig
    windowed.reset()
    assert windowed.readout_window() is None  # nothing to centre a window on: the whole frame is read
    ball = np.array([0.45, 0.05, 0.12])
    scene.hold_ball(ball)
    z = camera.true_depth()
    assert windowed.detect(camera.apply_sensor_model(z)).search == "full"
    roi = windowed.readout_window()
    v0, v1, u0, u1 = roi
    assert 0 <= v0 < v1 <= 120 and 0 <= u0 < u1 <= 160 and (v1 - v0) * (u1 - u0) < 0.2 * 120 * 160
    det = windowed.detect(camera.apply_sensor_model(z, window=roi), window_only=True)
    assert det is not None and det.search == "window" and np.linalg.norm(det.center - ball) < 0.01
    # The ball moved out of the window: a window-only search misses, keeps its state, and the
    # completed frame's full search finds it.
    moved = np.array([0.62, 0.25, 0.15])
    scene.hold_ball(moved)
    z = camera.true_depth()
    roi = windowed.readout_window()
    part = camera.apply_sensor_model(z, window=roi)
    assert windowed.detect(part, window_only=True) is None
    assert windowed.readout_window() == roi
    windowed.reset()
    det = windowed.detect(camera.complete_sensor_model(z, part, roi))
    assert det is not None and det.search == "full" and np.linalg.norm(det.center - moved) < 0.01
    assert full.detect(camera.apply_sensor_model(z)) is not None
    with pytest.raises(DimensionError, match="predicted"):
        windowed.readout_window([1.0, 2.0])
    assert BallDetector(camera.intrinsics, camera.T_robot_camera, np.zeros((120, 160)),
                        DetectorConfig(search="full")).readout_window([0.4, 0.0, 0.1]) is None
    scene.place_ball((0.0, 0.0, -5.0))
