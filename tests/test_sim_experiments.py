"""Tests of the Katana catching experiments (closed loop: camera, detection, tracker, model, arm)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from seds_opt.cli import main  # noqa: E402
from seds_opt.model import load_model  # noqa: E402
from seds_opt.sim.camera import CameraConfig  # noqa: E402
from seds_opt.sim.experiments import (  # noqa: E402
    EXPERIMENTS,
    ExperimentConfig,
    default_model_path,
    run_episode,
    run_experiment,
)
from seds_opt.sim.robot import forward_kinematics  # noqa: E402
from seds_opt.sim.teacher import demo_arm_config  # noqa: E402
from seds_opt.sim.world import CatchWorld, solve_ik  # noqa: E402


@pytest.fixture(scope="module")
def roll_episodes():
    """The rolling-ball scenario with the learned catcher and the baseline (latency 20 ms, noise on)."""
    from dataclasses import replace

    cfg = ExperimentConfig()
    arm_cfg = replace(demo_arm_config(), latency_steps=2)
    model = load_model(default_model_path())
    with CatchWorld(arm_config=arm_cfg, camera_config=CameraConfig(seed=0)) as world:
        learned = run_episode(world, "roll", "learned", cfg, model)
        baseline = run_episode(world, "roll", "baseline", cfg)
    return cfg, learned, baseline


def test_packaged_model_is_6d_and_certified():
    model = load_model(default_model_path())
    assert model.n_dims == 6
    # every component's symmetric gain part is negative definite (the SEDS stability condition)
    for A in model.A:
        assert np.linalg.eigvalsh(0.5 * (A + A.T)).max() < 0


def test_solve_ik_reaches_target_and_rejects_unreachable():
    q = solve_ik((0.4, 0.1, 0.1))
    assert np.linalg.norm(forward_kinematics(q) - [0.4, 0.1, 0.1]) < 1e-4
    with pytest.raises(ValueError, match="out of the arm's reach"):
        solve_ik((1.5, 0.0, 0.2))


@pytest.mark.slow
def test_rolling_ball_reaches_rendezvous(roll_episodes):
    cfg, learned, _ = roll_episodes
    catch = learned.first_rendezvous(cfg)
    assert np.isfinite(catch)
    k = int(np.flatnonzero(learned.t >= catch)[0])
    assert learned.position_error[k] < cfg.position_threshold
    assert learned.velocity_error[k] < cfg.velocity_threshold


@pytest.mark.slow
def test_joint_limits_never_exceeded(roll_episodes):
    _, learned, baseline = roll_episodes
    for ep in (learned, baseline):
        assert ep.joint_limit_violation() == 0.0
        assert ep.speed_ratio() <= 1.0 + 1e-9
        assert ep.accel_ratio() <= 1.0 + 1e-9


@pytest.mark.slow
def test_detection_within_tolerance_during_episode(roll_episodes):
    _, learned, _ = roll_episodes
    found = np.isfinite(learned.detection[:, 0])
    assert found.mean() > 0.6  # the gripper hides the ball for a while near contact
    err = np.linalg.norm(learned.detection[found] - learned.ball[found], axis=1)
    assert np.median(err) < 0.005
    assert np.percentile(err, 90) < 0.01


@pytest.mark.slow
def test_baseline_contact_speed_larger_than_learned(roll_episodes):
    cfg, learned, baseline = roll_episodes
    learned_speed, baseline_speed = learned.contact_speed(cfg), baseline.contact_speed(cfg)
    assert np.isfinite(learned_speed) and np.isfinite(baseline_speed)
    assert learned_speed < baseline_speed


def test_static_layer_render_equals_full_render():
    import pybullet as p

    with CatchWorld(camera_config=CameraConfig(seed=0)) as world:
        cam = world.camera
        assert set(cam.static_body_ids) == {world.scene.table_id, world.scene.ramp_id}
        world.scene.place_ball((0.5, 0.05, 0.02))
        layered, layered_seg = cam.render_buffer(segmentation=True)
        static = cam._static
        cam._static = None  # the full scene in one render: static bodies visible again
        for body in cam.static_body_ids:
            for shape in p.getVisualShapeData(body, physicsClientId=world.client):
                p.changeVisualShape(body, shape[1], rgbaColor=list(shape[7][:3]) + [1.0],
                                    physicsClientId=world.client)
        full, full_seg = cam.render_buffer(segmentation=True)
        cam._static = static
    np.testing.assert_array_equal(layered, full)
    np.testing.assert_array_equal(layered_seg, full_seg)


def test_bad_arguments_give_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="name"):
        run_experiment("3")
    with pytest.raises(ValueError, match="latency"):
        ExperimentConfig(latency=-0.01)
    with pytest.raises(TypeError, match="noise"):
        ExperimentConfig(noise="yes")
    with pytest.raises(TypeError, match="config"):
        run_experiment("1", config={"latency": 0.02})
    with pytest.raises(ValueError, match="velocity_threshold"):
        ExperimentConfig(velocity_threshold=0.0)
    assert main(["katana", "--experiment", "1", "--model", str(tmp_path / "missing.json")]) == 1
    assert main(["katana", "--experiment", "9"]) == 2
    assert main(["katana", "--experiment", "1", "--latency", "-1"]) == 2
    assert main(["katana", "--experiment", "1", "--seeds", "0", "-1"]) == 2
    assert main(["katana", "--experiment", "1", "--seed", "1", "--seeds", "2"]) == 2
    assert main(["katana", "--experiment", "1", "--gui", "--seeds", "0", "1"]) == 2
    assert main(["katana", "--experiment", "1", "--baseline-after-intercept", "sit"]) == 2
    assert main(["katana", "--experiment", "1", "--structure", "second_order", "--model", "m.json"]) == 2
    assert main(["katana", "--experiment", "1", "--structure", "third_order"]) == 2
    with pytest.raises(ValueError, match="structure"):
        default_model_path("third_order")
    with pytest.raises(ValueError, match="baseline_after_intercept"):
        ExperimentConfig(baseline_after_intercept="sit")
    from seds_opt.sim.experiments import run_experiments

    with pytest.raises(ValueError, match="same length"):
        run_experiments(["1", "2"], [ExperimentConfig()])


@pytest.mark.slow
def test_a_controller_instance_runs_in_the_arm_world_as_the_named_one():
    """One catching law serves both worlds: the point world's LearnedCatcher, given to the arm, is the "learned" run."""
    from dataclasses import replace

    from seds_opt.catching.control import LearnedCatcher
    from seds_opt.sim._compiled import gmr_field

    cfg = ExperimentConfig(noise=False, t_max=1.5)
    arm_cfg = replace(demo_arm_config(), latency_steps=2)
    model = load_model(default_model_path())
    episodes = []
    # (the compiled arm's "learned" catcher evaluates the model by its compiled field)
    for controller in ("learned", LearnedCatcher(model, arm_cfg.control_period, field=gmr_field(model.terms))):
        with CatchWorld(arm_config=arm_cfg, camera_config=CameraConfig(seed=0)) as world:
            episodes.append(run_episode(world, "roll", controller, cfg, model))
    named, given = episodes
    assert given.controller == "LearnedCatcher" and named.controller == "learned"
    np.testing.assert_array_equal(named.qd_command, given.qd_command)
    np.testing.assert_array_equal(named.reference, given.reference)
    # the reference started, and the arm moved towards the ball
    assert np.isfinite(named.reference[:, 0]).sum() > 50
    assert named.position_error[-1] < named.position_error[0]
    with pytest.raises(ValueError, match="stop_on"):
        with CatchWorld(arm_config=arm_cfg, camera_config=CameraConfig(seed=0)) as world:
            run_episode(world, "roll", "learned", cfg, model, stop_on="never")


def test_the_arm_world_s_baseline_follows_the_rolling_ball_after_its_intercept_or_stands():
    from dataclasses import replace

    arm_cfg = replace(demo_arm_config(), latency_steps=2)
    end = {}
    for mode in ("follow", "stand"):
        cfg = ExperimentConfig(noise=False, baseline_after_intercept=mode)
        with CatchWorld(arm_config=arm_cfg, camera_config=CameraConfig(seed=0)) as world:
            ep = run_episode(world, "roll", "baseline", cfg)
        end[mode] = (np.linalg.norm(ep.tcp_velocity[-5:], axis=1).mean(), np.linalg.norm(ep.ball_velocity[-1]))
    (follow, ball), (stand, _) = end["follow"], end["stand"]
    assert ball > 0.05  # the ball still rolls when the episode ends (after the contact)
    assert follow > 0.4 * ball and stand < 0.2 * ball


def test_the_experiments_go_to_the_workers_longest_simulated_first():
    from seds_opt.sim.experiments import _simulated_time
    from seds_opt.sim.gripper import GripperConfig

    plain, physical = ExperimentConfig(), ExperimentConfig(gripper=GripperConfig())
    times = {(name, cfg.gripper is not None): _simulated_time((name, cfg, False))
             for name in EXPERIMENTS for cfg in (plain, physical)}
    assert times["2", False] == 2 * 9.0  # the learned and the baseline episode, 9 s each at most
    assert all(times[name, True] > times[name, False] for name in EXPERIMENTS)
    assert max(times, key=times.get) == ("2", True)
    assert _simulated_time(("2", ExperimentConfig(baseline=False), False)) == 9.0
    # a malformed task costs nothing here: the task itself then says what is wrong
    assert _simulated_time(("3", plain, False)) == 0.0 == _simulated_time(("1", "fast", False))


def test_summaries_are_grouped_by_experiment_in_seed_order():
    from seds_opt.sim.experiments import by_experiment

    names = ["1", "1", "2", "roll", "2"]
    summaries = [{"s": i} for i in range(5)]
    assert by_experiment(names, summaries) == {"1": [{"s": 0}, {"s": 1}], "2": [{"s": 2}, {"s": 4}],
                                               "roll": [{"s": 3}]}
    assert list(by_experiment(names, summaries)) == ["1", "2", "roll"]
    with pytest.raises(ValueError):
        by_experiment(names, summaries[:4])


def test_time_breakdown_adds_up(roll_episodes):
    """The timed stages fit inside the frame (none counted twice: what is left, the logging, is not
    negative); ours and the pipeline's ratios are what their sums give."""
    from seds_opt.sim.experiments import _breakdown

    _, learned, _ = roll_episodes
    b = _breakdown(learned)
    stages = ("render", "sensor", "detect", "control", "physics", "world")
    assert all(b[k] > 0 for k in stages)
    assert b["other"] >= 0.0 and sum(b[k] for k in stages) <= b["frame"]
    assert b["pybullet"] == pytest.approx(b["render"] + b["physics"])
    assert b["pipeline"] == pytest.approx(b["sensor"] + b["detect"] + b["control"])
    assert b["ours"] == pytest.approx(b["pipeline"] + b["world"])
    assert b["pipeline_over_pybullet"] == pytest.approx(b["pipeline"] / b["pybullet"])
    assert b["ours_over_pybullet"] == pytest.approx(b["ours"] / b["pybullet"])


def test_every_episode_of_a_world_meets_the_same_camera_noise():
    """Common random numbers: an episode's camera noise starts where the world's did, so a run does not
    depend on the episodes before it, and a second run of the same catcher repeats the first exactly."""
    from dataclasses import replace

    cfg = ExperimentConfig(t_max=1.0)
    arm_cfg = replace(demo_arm_config(), latency_steps=2)
    model = load_model(default_model_path())
    with CatchWorld(arm_config=arm_cfg, camera_config=CameraConfig(seed=3)) as world:
        first = run_episode(world, "1", "learned", cfg, model)
        run_episode(world, "1", "baseline", cfg)  # draws its own noise in between
        again = run_episode(world, "1", "learned", cfg, model)
    with CatchWorld(arm_config=arm_cfg, camera_config=CameraConfig(seed=3)) as world:
        run_episode(world, "roll", "baseline", cfg)
        alone = run_episode(world, "1", "learned", cfg, model)
    for ep in (again, alone):
        np.testing.assert_array_equal(ep.detection, first.detection)
        np.testing.assert_array_equal(ep.qd_command, first.qd_command)
    assert np.isfinite(first.detection[:, 0]).sum() > 50  # detections were compared, not NaNs


def test_a_second_order_model_drives_the_arm_through_its_own_acceleration():
    from seds_opt.catching.control import ConsistentCatcher, LearnedCatcher
    from seds_opt.sim.experiments import _catch_controller

    first = load_model(default_model_path())
    from pathlib import Path

    second = load_model(Path(__file__).parents[1] / "analysis/closing/3d/models/c08_K12_d3_tw60_u2_s8_oop.json")
    assert second.structure == "second_order" and second.n_dims == 6
    T = 1.0 / 90.0
    for compiled in (False, True):
        assert type(_catch_controller("learned", first, T, compiled=compiled)) is LearnedCatcher
        catcher = _catch_controller("learned", second, T, compiled=compiled)
        assert type(catcher) is ConsistentCatcher
        # the compiled field is the model's own (the catcher's acceleration from it, as from numpy)
        xi = np.array([0.1, -0.05, 0.02, 0.05, 0.0, -0.02])
        np.testing.assert_allclose(catcher._rhs(xi), second.predict(xi[None])[0], rtol=1e-9, atol=1e-12)


def test_the_packaged_second_order_katana_model_is_certified_with_its_p():
    from seds_opt.certify import certify

    model = load_model(default_model_path("second_order"))
    assert model.structure == "second_order" and model.n_dims == 6 and not model.lyapunov_is_identity
    report = certify(model)
    assert report.passed and report.worst_eigenvalue < 0  # P A_k + A_k^T P negative definite, every k
    assert report.consistency_residual < 1e-12  # its position half is x_dot
    assert default_model_path() == default_model_path("first_order") != default_model_path("second_order")
