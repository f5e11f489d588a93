"""The compiled detection kernels (numba) against their numpy references."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("pybullet")
pytest.importorskip("numba")

from seds_opt.exceptions import InvalidValueError  # noqa: E402
from seds_opt.sim import _compiled  # noqa: E402
from seds_opt.sim.camera import Camera, CameraConfig  # noqa: E402
from seds_opt.sim.detection import BallDetector, DetectorConfig, fit_sphere_known_radius  # noqa: E402
from seds_opt.sim.scene import Scene, direct_client  # noqa: E402


@pytest.fixture(scope="module")
def rig():
    """A scene, a camera with noise and dropout, and detectors: numpy and compiled, windowed and full."""
    with direct_client() as cid:
        scene = Scene(cid)
        camera = Camera(cid, CameraConfig(seed=11))
        scene.place_ball((0.0, 0.0, -5.0))
        background = camera.capture_background(9)
        detectors = {(impl, search): BallDetector(camera.intrinsics, camera.T_robot_camera, background,
                                                  DetectorConfig(implementation=impl, search=search))
                     for impl in ("numpy", "compiled") for search in ("window", "full")}
        yield scene, camera, detectors


def _assert_same(a, b):
    assert (a is None) == (b is None)
    if a is None:
        return
    np.testing.assert_array_equal(a.pixels, b.pixels)
    assert (a.search, a.n_candidates, a.n_pixels) == (b.search, b.n_candidates, b.n_pixels)
    np.testing.assert_allclose(a.position, b.position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.pixel, b.pixel, rtol=0, atol=1e-9)
    np.testing.assert_allclose([a.score, a.iou, a.fit_rms], [b.score, b.iou, b.fit_rms], rtol=0, atol=1e-12)


def _same(a, b) -> bool:
    try:
        _assert_same(a, b)
    except AssertionError:
        return False
    return True


def test_compiled_detector_gives_the_numpy_detections(rig):
    """Random frames (held on the stick or free, near and far, with a box in view or not), each detector
    fed the same frames in order: the windowed ones also follow the ball along a moving stretch.

    Identical but for rounding where it decides: Gauss-Newton on a fragment of 4-5 pixels (a tiny,
    nearly flat cap) is so ill-conditioned that the summation order of its normal matrix (BLAS in
    numpy, a loop compiled) can steer it to another centre, and the fragment is then accepted by
    one and rejected by the other. Such frames are counted, and must be rare."""
    scene, camera, detectors = rig
    rng = np.random.default_rng(5)
    frames = []
    box = scene.add_box([0.05, 0.02, 0.03], [0.4, 0.2, 0.03])
    try:
        for k in range(80):
            if k % 20 < 10:  # a moving stretch: the window tracks it
                pos = np.array([0.35 + 0.01 * (k % 20), -0.1 + 0.006 * (k % 20), 0.12])
            else:
                pos = np.array([rng.uniform(0.25, 0.8), rng.uniform(-0.35, 0.35), rng.uniform(0.03, 0.35)])
            if k % 7 == 6:
                scene.place_ball((0.0, 0.0, -5.0))  # out of view: a miss, then a full-frame search
            elif k % 3:
                scene.hold_ball(pos)
            else:
                scene.place_ball(pos)
            frames.append(camera.capture())
    finally:
        scene.remove_body(box)
        scene.place_ball((0.0, 0.0, -5.0))
    for search in ("window", "full"):
        numpy_det, compiled_det = detectors["numpy", search], detectors["compiled", search]
        numpy_det.reset()
        compiled_det.reset()
        found = differ = 0
        for depth in frames:
            a, b = numpy_det.detect(depth), compiled_det.detect(depth)
            found += a is not None
            if not _same(a, b):
                differ += 1
                # the ball itself is found by both (a fragment's fate differs, not the ball's)
                assert a is not None and b is not None
                assert np.linalg.norm(a.position - b.position) < 0.005
        assert found >= 60  # the comparison is of detections, not of misses
        assert differ <= 2, f"{differ} of {len(frames)} frames differ ({search} search)"


def test_compiled_window_only_detection_matches(rig):
    scene, camera, detectors = rig
    a, b = detectors["numpy", "window"], detectors["compiled", "window"]
    for det in (a, b):
        det.reset()
    scene.hold_ball(np.array([0.5, 0.05, 0.1]))
    first = camera.capture()
    _assert_same(a.detect(first), b.detect(first))
    scene.hold_ball(np.array([0.62, 0.25, 0.1]))  # out of the window
    moved = camera.capture()
    assert a.detect(moved, window_only=True) is None and b.detect(moved, window_only=True) is None
    scene.place_ball((0.0, 0.0, -5.0))


@settings(max_examples=60, deadline=None)
@given(n=st.integers(3, 12), rank=st.integers(1, 3), seed=st.integers(0, 2**32 - 1),
       scale=st.floats(1e-6, 1e3))
def test_least_squares_step_equals_numpy_lstsq(n, rank, seed, scale):
    """Full-rank and rank-deficient (n, 3) systems: the minimum-norm solution numpy returns."""
    rng = np.random.default_rng(seed)
    M = scale * (rng.normal(size=(n, rank)) @ rng.normal(size=(rank, 3)))
    r = rng.normal(size=n)
    expected = np.linalg.lstsq(M, r, rcond=None)[0]
    np.testing.assert_allclose(_compiled._lstsq_n3(M, r), expected, rtol=1e-8,
                               atol=1e-10 * np.linalg.norm(expected))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(4, 40), noise=st.floats(0.0, 0.003))
def test_sphere_fit_equals_the_numpy_fit(seed, n, noise):
    rng = np.random.default_rng(seed)
    R = 0.02
    center = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0.4, 1.5)])
    # a visible cap: directions towards the camera (negative z), jittered
    d = rng.normal(size=(n, 3))
    d[:, 2] = -np.abs(d[:, 2]) - 1.0
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    points = center + R * d + rng.normal(0, noise, (n, 3))
    start = points.mean(axis=0) + np.array([0.0, 0.0, 0.013])
    c_ref, res_ref = fit_sphere_known_radius(points, R, start, max_shift=0.25)
    c, res = _compiled._fit_sphere(points, R, start, 0.25)
    np.testing.assert_allclose(c, c_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res, res_ref, rtol=0, atol=1e-9)


def test_implementation_is_checked():
    with pytest.raises(InvalidValueError, match="implementation"):
        DetectorConfig(implementation="fortran")


# ---------------------------------------------------------------------------- the arm's command
@pytest.fixture(scope="module")
def arms():
    """The numpy and the compiled arm in one world, at the scene's physics rate."""
    import pybullet as p

    from seds_opt.sim.robot import ArmConfig, KatanaArm

    with direct_client() as cid:
        p.setTimeStep(1.0 / 900.0, physicsClientId=cid)

        def make(implementation, **kwargs):
            return KatanaArm(cid, config=ArmConfig(implementation=implementation, **kwargs),
                             base_position=(0.1, -0.2, 0.05), base_orientation=(0.0, 0.0, 0.3826834, 0.9238795))

        yield make


@pytest.mark.parametrize("settings_", [{}, {"latency_steps": 2}, {"latency_steps": 2, "predict_latency": False},
                                       {"tool_offset": (-0.012, 0.0, 0.0), "max_tcp_speed": 0.2}])
def test_compiled_arm_command_equals_the_numpy_one(arms, settings_):
    """Random poses (near the limits and near the stretched, singular pose too), velocities, targets, a
    previous command and queued ones: the compiled period gives the numpy period's command."""
    import pybullet as p

    from seds_opt.sim.robot import READY_POSE

    numpy_arm, compiled_arm = arms("numpy", **settings_), arms("compiled", **settings_)
    rng = np.random.default_rng(2)
    limited = 0
    try:
        for trial in range(150):
            if trial % 10 == 0:
                q0 = np.array([0.0, 0.02, 0.0, 0.0, 0.0]) + rng.normal(0, 0.01, 5)  # near the stretched pose
            else:
                q0 = np.clip(READY_POSE + rng.normal(0, 0.8, 5), numpy_arm.soft_lower_limits + 1e-3,
                             numpy_arm.soft_upper_limits - 1e-3)
            v = rng.normal(0, 0.3, 3)
            target = None if trial % 3 == 0 else compiled_arm.tcp_position() + rng.normal(0, 0.05, 3)
            previous, queued = rng.normal(0, 0.3, 5), rng.normal(0, 0.1, 5)
            out = []
            for arm in (numpy_arm, compiled_arm):
                arm.reset(q0)
                arm._last_commanded = previous.copy()
                for i in range(len(arm._fifo)):
                    arm._fifo[i] = queued.copy()
                out.append(arm.command(v, target))
            a, b = out
            for name in ("v_cmd", "qd_desired", "qd_commanded", "qd_applied"):
                np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=1e-8, err_msg=name)
            assert abs(a.damping - b.damping) < 1e-8
            limited += bool(np.any(np.abs(a.qd_desired - a.qd_commanded) > 1e-9))
    finally:
        for arm in (numpy_arm, compiled_arm):
            p.removeBody(arm.body_id, physicsClientId=arm.client_id)
    assert limited > 10  # the limits acted in some trials: their code paths are compared too


def test_compiled_kinematics_equal_pybullet(arms):
    """The compiled chain's tool point and Jacobian against pybullet's link state and calculateJacobian."""
    import pybullet as p

    from seds_opt.sim.robot import _ORIGIN_MATRICES, READY_POSE, _tool_matrix

    arm = arms("numpy", tool_offset=(-0.012, 0.003, 0.0))
    rng = np.random.default_rng(4)
    try:
        for _ in range(20):
            q = np.clip(READY_POSE + rng.normal(0, 0.5, 5), arm.lower_limits, arm.upper_limits)
            arm.reset(q)
            point, J = _compiled.arm_kinematics(q, np.array(_ORIGIN_MATRICES), _tool_matrix(arm.config.tool_offset),
                                                arm.base_rotation, arm.base_position)
            np.testing.assert_allclose(point, arm.tcp_position(), rtol=0, atol=1e-6)  # pybullet's float32 frames
            np.testing.assert_allclose(J, arm.jacobian(q), rtol=0, atol=1e-9)
    finally:
        p.removeBody(arm.body_id, physicsClientId=arm.client_id)


def test_arm_implementation_is_checked():
    from seds_opt.sim.robot import ArmConfig

    with pytest.raises(InvalidValueError, match="implementation"):
        ArmConfig(implementation="cuda")


# ---------------------------------------------------------------------------- the learned field
@pytest.mark.parametrize("resource", ["katana_catching_3d.json", "catching_2d.json"])
def test_compiled_field_equals_the_numpy_gmr(resource):
    from importlib.resources import files

    from seds_opt import load_model
    from seds_opt.gmm import gmr_single_state

    model = load_model(files("seds_opt") / "resources" / resource)
    reference, compiled = gmr_single_state(model.terms), _compiled.gmr_field(model.terms)
    rng = np.random.default_rng(0)
    X = rng.normal(0, 0.3, (200, model.n_dims)) * np.r_[np.ones(model.n_dims // 2), 0.5 * np.ones(model.n_dims // 2)]
    X[:20] *= 30.0  # far out: the log-sum-exp's clipping
    for x in X:
        np.testing.assert_allclose(compiled(x), reference(x), rtol=1e-12, atol=1e-14)
    strided = np.asfortranarray(X)[3]  # a row of a column-major array: not contiguous
    np.testing.assert_allclose(compiled(strided), reference(X[3]), rtol=1e-12, atol=1e-14)


def test_learned_catcher_with_the_compiled_field_follows_the_same_reference():
    from importlib.resources import files

    from seds_opt import load_model
    from seds_opt.catching.control import LearnedCatcher, Observation

    model = load_model(files("seds_opt") / "resources" / "katana_catching_3d.json")
    plain = LearnedCatcher(model, 1 / 90)
    compiled = LearnedCatcher(model, 1 / 90, field=_compiled.gmr_field(model.terms))
    for k in range(60):
        obs = Observation(k / 90, np.array([0.5 - 0.001 * k, 0.1, 0.05]), np.array([-0.09, 0.0, 0.0]), np.zeros(3),
                          np.array([0.4, 0.0, 0.1]), np.zeros(3))
        a, b = plain.command(obs), compiled.command(obs)
        for name in ("position", "velocity", "acceleration", "reference"):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-10, atol=1e-12)


def test_compiled_field_steps_as_rk4_step_does():
    """The compiled field's whole RK4 step is rollout.rk4_step of the same field, to the last bit."""
    from importlib.resources import files

    from seds_opt import load_model
    from seds_opt.rollout import rk4_step

    model = load_model(files("seds_opt") / "resources" / "katana_catching_3d.json")
    field = _compiled.gmr_field(model.terms)
    rng = np.random.default_rng(5)
    for _ in range(50):
        x, h = rng.normal(0.0, 0.2, 6), rng.uniform(0.001, 0.05)
        step, f_next = field.rk4_step(x, h, field(x))
        np.testing.assert_array_equal(step, rk4_step(field, x, h, k1=field(x)))
        np.testing.assert_array_equal(f_next, field(step))


def test_field_is_checked():
    from importlib.resources import files

    from seds_opt import load_model
    from seds_opt.catching.control import LearnedCatcher
    from seds_opt.exceptions import InvalidTypeError
    from seds_opt.timing import TimingConfig

    model = load_model(files("seds_opt") / "resources" / "katana_catching_3d.json")
    with pytest.raises(InvalidTypeError, match="field"):
        LearnedCatcher(model, 0.01, field=3.0)
    with pytest.raises(InvalidValueError, match="field and timing"):
        LearnedCatcher(model, 0.01, field=_compiled.gmr_field(model.terms), timing=TimingConfig(target_time=3.0))


# ---------------------------------------------------------------------------- the camera's frame
def test_compiled_compositing_gives_the_numpy_frame():
    """A scene with the static layer frozen (table, ramp) and the ball and a box moving in front of it,
    in two worlds (freezing makes the static bodies invisible to every later render of a world)."""
    with direct_client() as cid_a, direct_client() as cid_b:
        worlds = {}
        for impl, cid in (("numpy", cid_a), ("compiled", cid_b)):
            scene = Scene(cid)
            cam = Camera(cid, CameraConfig(seed=1, implementation=impl))
            cam.freeze_static([scene.table_id, scene.ramp_id])
            scene.add_box([0.03, 0.03, 0.03], [0.5, -0.1, 0.03])
            worlds[impl] = (scene, cam)
        rng = np.random.default_rng(0)
        for _ in range(5):
            ball = np.array([rng.uniform(0.3, 0.7), rng.uniform(-0.3, 0.3), rng.uniform(0.02, 0.3)])
            frames = {}
            for impl, (scene, cam) in worlds.items():
                scene.hold_ball(ball)
                frames[impl] = cam.render_buffer(segmentation=True), cam.render_buffer()
            (a, a_seg), a_plain = frames["numpy"]
            (b, b_seg), b_plain = frames["compiled"]
            np.testing.assert_array_equal(b, a)
            np.testing.assert_array_equal(b_seg, a_seg)
            assert b.dtype == a.dtype and b_seg.dtype == a_seg.dtype
            np.testing.assert_array_equal(b_plain, a_plain)
            assert np.count_nonzero(a < 1.0) > 1000  # the static layer is in the frame
            for _, cam in worlds.values():  # composited later, and again: the same frame
                raw, raw_seg = cam.render_buffer(segmentation=True, composite=False)
                assert not np.array_equal(raw, a)  # the moving bodies alone
                for _ in range(2):
                    c, c_seg = cam.composite(raw, raw_seg)
                    np.testing.assert_array_equal(c, a)
                    np.testing.assert_array_equal(c_seg, a_seg)


def test_camera_implementation_is_checked():
    with pytest.raises(InvalidValueError, match="implementation"):
        CameraConfig(implementation="opengl")
    with direct_client() as cid:
        cam = Camera(cid, CameraConfig())
        with pytest.raises(TypeError, match="composite must be a bool"):
            cam.render_buffer(composite="no")
        buffer, seg = cam.render_buffer(segmentation=True, composite=False)
        from seds_opt.exceptions import DimensionError

        with pytest.raises(TypeError, match="buffer must be an array of dtype float32"):
            cam.composite(buffer.astype(float), seg)
        with pytest.raises(TypeError, match="seg must be an array of dtype int32"):
            cam.composite(buffer, seg.tolist())
        with pytest.raises(DimensionError, match=r"seg must have shape \(120, 160\)"):
            cam.composite(buffer, seg[:10])
        seg.setflags(write=False)
        with pytest.raises(ValueError, match="seg must be writable"):
            cam.composite(buffer, seg)


def test_compiled_self_filter_equals_numpy():
    from seds_opt.sim.experiments import _self_filter

    rng = np.random.default_rng(3)
    depth = rng.uniform(0.2, 2.0, (120, 160))
    depth[rng.random((120, 160)) < 0.05] = 0.0
    # segmentation ids with link bits above the object mask, as pybullet packs them
    seg = (rng.integers(-1, 4, (120, 160)) + (rng.integers(0, 5, (120, 160)) << 24)).astype(np.int32)
    for enabled in (True, False):
        a_mask, a = _self_filter(enabled, False)(depth, seg, 2)
        b_mask, b = _self_filter(enabled, True)(depth, seg, 2)
        np.testing.assert_array_equal(b_mask, a_mask)
        np.testing.assert_array_equal(b, a)
        assert a_mask.sum() > 1000 and (np.count_nonzero(a == 0.0) > np.count_nonzero(depth == 0.0)) == enabled


_SIGNATURE_CHECK = """
from seds_opt.sim import _compiled
from seds_opt.sim.experiments import ExperimentConfig, experiment_task
from seds_opt.sim.gripper import GripperConfig

_compiled.warm_up()
kernels = {n: getattr(_compiled, n) for n in dir(_compiled) if hasattr(getattr(_compiled, n), "signatures")}
before = {n: set(k.signatures) for n, k in kernels.items()}
for name, gripper in (("roll", None), ("1", GripperConfig())):
    experiment_task((name, ExperimentConfig(gripper=gripper, t_max=1.0, baseline=False), False))
print({n: sorted(map(str, set(k.signatures) - before[n])) for n, k in kernels.items() if set(k.signatures) - before[n]})
"""


def test_warm_up_compiles_every_signature_the_loop_calls():
    """No kernel meets a new argument type inside an episode (it would compile there, in a timed frame).

    In a fresh interpreter: in this one other tests may have compiled more signatures already."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _SIGNATURE_CHECK], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "{}", f"compiled inside the episode: {out.stdout[-2000:]}"


# ---------------------------------------------------------------------------- tracker and occlusion
@pytest.mark.parametrize("model", ["ca", "cv"])
def test_compiled_tracker_follows_the_numpy_one(model):
    """Noisy detections with misses, outliers (gated out) and a re-placed ball (the track restarts)."""
    from seds_opt.sim.detection import BallTracker, TrackerConfig

    trackers = [BallTracker(TrackerConfig(model=model, process_noise=30.0 if model == "ca" else 0.01,
                                          implementation=impl)) for impl in ("numpy", "compiled")]
    rng = np.random.default_rng(9)
    statuses = set()
    for k in range(400):
        t = k / 90.0
        truth = np.array([0.5 - 0.1 * t, 0.05 * np.sin(t), 0.1]) + (0.3 if k >= 250 else 0.0)  # re-placed at k=250
        z = truth + rng.normal(0, 0.004, 3)
        if k % 17 == 5:
            z = z + 0.25  # an outlier
        if k % 23 == 7 or 300 <= k < 312:
            z = None  # a miss; 12 in a row drop the track
        out = [tr.update(t, z) for tr in trackers]
        (pa, va), (pb, vb) = out
        assert (pa is None) == (pb is None)
        if pa is not None:
            np.testing.assert_allclose(pb, pa, rtol=0, atol=1e-12)
            np.testing.assert_allclose(vb, va, rtol=0, atol=1e-10)
            np.testing.assert_allclose(trackers[1].covariance, trackers[0].covariance, rtol=1e-12, atol=1e-18)
        a, b = trackers
        assert (a.n_missed, a.n_rejected, a.is_tracking) == (b.n_missed, b.n_rejected, b.is_tracking)
        statuses.add((a.n_rejected > 0, a.n_missed > 0, a.is_tracking))
    assert {(True, True, True), (False, True, True), (False, False, False)} <= statuses  # gated, missed, dropped


def test_compiled_occlusion_equals_numpy():
    from types import SimpleNamespace

    from seds_opt.sim.camera import CameraIntrinsics
    from seds_opt.sim.experiments import _compiled_occlusion, arm_occlusion

    K = CameraIntrinsics.from_fov(160, 120, 90.0, 68.0)
    rng = np.random.default_rng(1)
    mask = rng.random((120, 160)) < 0.3
    for _ in range(200):
        det = SimpleNamespace(pixel=np.array([rng.uniform(-10, 170), rng.uniform(-10, 130)]),
                              depth=rng.uniform(0.2, 2.0))
        assert _compiled_occlusion(det, mask, K, 0.02) == arm_occlusion(det, mask, K, 0.02)


@pytest.mark.parametrize("settings_", [{}, {"noise_floor": 0.001, "noise_exponent": 1.5}, {"dropout_prob": 0.0},
                                       {"invalid_value": float("nan"), "dropout_prob": 0.2}])
def test_compiled_sensor_model_reads_the_numpy_frame(settings_):
    """Same seed, same frames: the compiled depth conversion and reading give numpy's, bit for bit
    (the random draws are numpy's in both, in the same order), windowed, completed and whole."""
    with direct_client() as cid_a, direct_client() as cid_b:
        cams = {}
        for impl, cid in (("numpy", cid_a), ("compiled", cid_b)):
            scene = Scene(cid)
            scene.hold_ball(np.array([0.5, -0.1, 0.1]))
            cams[impl] = Camera(cid, CameraConfig(seed=4, implementation=impl, **settings_))
        buffers = {impl: cam.render_buffer() for impl, cam in cams.items()}
        np.testing.assert_array_equal(buffers["compiled"], buffers["numpy"])
        z = {impl: cams[impl].true_depth(buffers[impl]) for impl in cams}
        np.testing.assert_array_equal(z["compiled"], z["numpy"])
        window = (30, 71, 40, 90)
        for _ in range(3):
            reads = {impl: cams[impl].apply_sensor_model(z[impl], window=window) for impl in cams}
            np.testing.assert_array_equal(reads["compiled"], reads["numpy"])
            done = {impl: cams[impl].complete_sensor_model(z[impl], reads[impl], window) for impl in cams}
            np.testing.assert_array_equal(done["compiled"], done["numpy"])
            whole = {impl: cams[impl].apply_sensor_model(z[impl]) for impl in cams}
            np.testing.assert_array_equal(whole["compiled"], whole["numpy"])
        valid = whole["numpy"] > 0
        assert 0.3 < valid.mean() < 1.0  # a real reading: range limits and dropout acted, most pixels read


def test_kernel_benchmark_runs_and_writes_its_json(tmp_path, capsys):
    """scripts/bench_kernels.py end to end with one call per block (a smoke test: nothing is timed here)."""
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "bench_kernels.py"
    spec = importlib.util.spec_from_file_location("bench_kernels", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "bench.json"
    assert bench.main(["--repeats", "1", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == result
    steps = result["us_per_call"]
    assert {"detection, window search", "arm, one control period", "learned field, one state"} <= set(steps)
    assert all(v["numpy"] > 0 and v["compiled"] > 0 for v in steps.values())
    with pytest.raises(SystemExit):
        bench.main(["--repeats", "0"])


_WITHOUT_NUMBA = """
import sys
sys.modules["numba"] = None  # as if it were not installed
{body}
"""


def test_without_numba_the_error_says_what_to_install(tmp_path):
    import subprocess
    import sys

    library = _WITHOUT_NUMBA.format(body=(
        "from seds_opt.sim.detection import TrackerConfig, BallTracker\n"
        "BallTracker(TrackerConfig(implementation='numpy'))  # the numpy reference needs no numba\n"
        "try:\n"
        "    BallTracker()\n"
        "except ModuleNotFoundError as exc:\n"
        "    print(exc.name, '|', exc)\n"))
    out = subprocess.run([sys.executable, "-c", library], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("numba |") and "seds-opt[sim]" in out.stdout and "implementation='numpy'" in out.stdout
    cli = _WITHOUT_NUMBA.format(body=(
        "from seds_opt.cli import main\n"
        f"sys.exit(main(['katana', '--experiment', '1', '--out', {str(tmp_path)!r}, '--quiet']))\n"))
    out = subprocess.run([sys.executable, "-c", cli], capture_output=True, text=True, timeout=300)
    assert out.returncode == 1, out.stderr[-2000:]
    assert "katana needs numba" in out.stderr and "pip install 'seds-opt[sim]'" in out.stderr
    assert len(out.stderr.strip().splitlines()) <= 3, out.stderr  # a message, not a traceback


# ---------------------------------------------------------------------------- the loop's frame readout
@pytest.mark.parametrize("exclude", [True, False])
def test_frame_readout_reads_the_numpy_camera_s_pixels(exclude):
    """The loop's readout (compiled: two passes over the window into frames kept between calls) against
    the numpy camera's own steps, same seed, same frames: the same reading in every window, no pixel of
    an earlier window left behind, the same completed frames and occlusions."""
    from types import SimpleNamespace

    from seds_opt.sim.experiments import _FrameReadout

    with direct_client() as cid_a, direct_client() as cid_b:
        rigs = {}
        for impl, cid in (("numpy", cid_a), ("compiled", cid_b)):
            scene = Scene(cid)
            cam = Camera(cid, CameraConfig(seed=5, implementation=impl))
            cam.freeze_static([scene.table_id, scene.ramp_id])
            box = scene.add_box([0.04, 0.04, 0.04], [0.45, -0.05, 0.12])  # the "robot": its pixels are excluded
            rigs[impl] = scene, cam, _FrameReadout(cam, box, exclude=exclude)
        rng = np.random.default_rng(2)
        invalid = CameraConfig().invalid_value
        covered = 0
        for k in range(12):
            ball = np.array([rng.uniform(0.35, 0.6), rng.uniform(-0.15, 0.1), rng.uniform(0.05, 0.2)])
            v0, u0 = int(rng.integers(0, 90)), int(rng.integers(0, 120))
            window = None if k % 5 == 4 else (v0, v0 + int(rng.integers(5, 31)), u0, u0 + int(rng.integers(5, 41)))
            reads = {}
            for impl, (scene, cam, readout) in rigs.items():
                scene.hold_ball(ball)
                buffer, seg = cam.render_buffer(segmentation=True, composite=False)
                reads[impl] = readout.read(buffer, seg, window).copy()
            a, b = reads["numpy"], reads["compiled"]
            if window is None:
                np.testing.assert_array_equal(b, a)
            else:
                v0, v1, u0, u1 = window
                np.testing.assert_array_equal(b[v0:v1, u0:u1], a[v0:v1, u0:u1])
                outside = np.ones(a.shape, dtype=bool)
                outside[v0:v1, u0:u1] = False
                assert np.all(b[outside] == invalid)  # nothing of an earlier window remains
            for _ in range(10):  # silhouettes anywhere, partly off the window and the frame
                det = SimpleNamespace(pixel=np.array([rng.uniform(-5, 165), rng.uniform(-5, 125)]),
                                      depth=rng.uniform(0.3, 1.5))
                occ = {impl: rigs[impl][2].occlusion(det, 0.02) for impl in rigs}
                assert occ["compiled"] == pytest.approx(occ["numpy"], abs=1e-15)
                covered += occ["numpy"] > 0
            if window is not None and k % 2:
                rest = {impl: rigs[impl][2].read_rest(window) for impl in rigs}
                np.testing.assert_array_equal(rest["compiled"], rest["numpy"])
                mine = rigs["numpy"][2]._mask  # the box's pixels: invalid only if excluded
                assert mine.sum() > 50 and np.all(rest["numpy"][mine] == 0.0) == exclude
        assert covered > 0  # the box was under some silhouettes


def test_search_window_is_recomputed_whenever_its_inputs_change(rig):
    """The detector keeps the last search window (readout_window and detect ask for the same one each
    frame): another prediction, or another last detection without one, gives the window computed anew."""
    scene, camera, detectors = rig
    det = detectors[("compiled", "window")]
    det.reset()
    rng = np.random.default_rng(8)
    for k in range(40):
        ball = np.array([rng.uniform(0.35, 0.6), rng.uniform(-0.15, 0.1), rng.uniform(0.05, 0.2)])
        scene.hold_ball(ball)
        predicted = None if k % 3 == 0 else ball + rng.normal(0.0, 0.01, 3)
        expected = det._compute_window(None if predicted is None else predicted.copy())
        window = det.readout_window(predicted)
        assert window == (None if expected is None else det._widened(expected))
        det.detect(camera.capture(), predicted=predicted)
        if predicted is not None:
            assert det._window(predicted) == expected  # the same inputs: the window detect searched
        # without a prediction the window follows the last detection, which detect has just replaced
        assert det._window(None) == det._compute_window(None)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 400), st.floats(0.001, 0.9), st.integers(0, 2**31), st.integers(1, 40))
def test_dropout_gaps_walked_in_chunks_drop_the_bernoulli_indices(n, p, seed, chunk):
    """The compiled dropout walks the geometric gaps ``_bernoulli_indices`` draws (in chunks of any size,
    continued where the last ended) and drops exactly its indices, drawing the same numbers."""
    from seds_opt.sim.camera import _bernoulli_indices

    valid = np.random.default_rng(seed + 1).random(n) < 0.7
    expected = valid.copy()
    rng_a, rng_b = np.random.default_rng(seed), np.random.default_rng(seed)
    expected[_bernoulli_indices(rng_a, p, n)] = False
    m = int(n * p + 6.0 * np.sqrt(n * p * (1.0 - p)) + 16)
    gaps = np.concatenate([rng_b.geometric(p, size=m) for _ in range(3)])  # the same stream (more than used)
    got, dropped, position = valid.copy(), 0, 0
    for start in range(0, gaps.size, chunk):
        d, position = _compiled.drop_gaps(got, gaps[start:start + chunk], position)
        dropped += d
        if position > n:
            break
    assert position > n
    np.testing.assert_array_equal(got, expected)
    assert dropped == np.count_nonzero(valid & ~expected)
