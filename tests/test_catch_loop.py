"""The catching loop, analysed and simulated: cascade vs the naive loop, the intercept baseline,
the scenario grid, the figures and the `seds-opt catch` command."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import make_ds_model

from seds_opt.catching.grid import default_catching_model, run_scenario_grid, scenario_grid
from seds_opt.catching.loop_analysis import closed_loop_analysis, naive_loop_poles
from seds_opt.catching.simulation import CatcherConfig, ObjectLaw, simulate_catch
from seds_opt.cli import main


def _per_axis(block):
    """The 4-D relative-state gain with the 2x2 ``block`` acting on (x_i, x_dot_i) of each axis."""
    block = np.asarray(block, dtype=float)
    A = np.zeros((4, 4))
    for i in range(2):
        idx = [i, 2 + i]
        A[np.ix_(idx, idx)] = block
    return A


@pytest.fixture(scope="module")
def counterexample():
    # the issue's example: (A + A^T)/2 < 0, yet x'' = A21 x + A22 x' has the eigenvalue +0.95
    A = _per_axis([[-3.0, -1.0], [1.0, -0.1]])
    assert np.max(np.linalg.eigvalsh(0.5 * (A + A.T))) < 0
    return make_ds_model([A], [np.zeros(4)], np.zeros(4))


def test_naive_loop_is_unstable_for_a_certified_model(counterexample):
    poles = naive_loop_poles(counterexample)
    assert np.isclose(np.max(poles.real), (-0.1 + np.sqrt(0.01 + 4)) / 2, atol=1e-6)


def test_cascade_loop_is_stable_for_the_same_model(counterexample):
    out = closed_loop_analysis(counterexample, kp=25.0, kv=10.0, t_max=5.0)
    assert out.closed_loop_stable and out.fv_feedforward_stable and not out.naive_loop_stable
    # block-triangular: the closed-loop poles are the reference's and the tracker's
    expected = np.sort_complex(np.r_[np.linalg.eigvals(_per_axis([[-3.0, -1.0], [1.0, -0.1]])), [-5.0] * 4])
    assert np.allclose(np.sort_complex(out.closed_loop_poles), expected, atol=1e-5)
    # tracker 1 / (s^2 + 10 s + 25): DC gain 1/25 = its H-infinity norm (critically damped)
    assert np.isclose(out.tracker_dc_gain, 0.04) and np.isclose(out.tracker_hinf_gain, 0.04, rtol=1e-4)
    assert out.max_tracking_error <= out.tracking_error_bound + 1e-12
    # ... and simulation agrees: the loop built on this model converges
    r = simulate_catch(counterexample, [0.0, 0.4], [0.1, 0.0], config=CatcherConfig(t_max=15.0))
    assert r.rendezvous


def test_intercept_baseline_meets_the_object_standing():
    r = simulate_catch(None, [0.0, 0.4], [0.2, 0.0], config=CatcherConfig(t_max=4.0))
    k = int(np.flatnonzero(np.linalg.norm(r.object - r.catcher, axis=1) < 0.005)[0])
    v_c = np.gradient(r.catcher, r.t, axis=0)
    assert np.linalg.norm(v_c[k]) < 0.05  # it has arrived (nearly) at rest at the intercept point
    assert not r.rendezvous and r.contact_relative_speed > 0.15  # the object hits it at its own speed


def test_intercept_baseline_catches_a_resting_object():
    r = simulate_catch(None, [0.3, 0.2], [0.0, 0.0], law=ObjectLaw("rest"))
    assert r.rendezvous and r.final_position_error < 1e-3


def test_scenario_grid_arguments():
    s = scenario_grid(speeds=(0.0, 0.3), n_directions=4, laws=("constant",), distance_range=(0.5, 0.5))
    assert len(s) == 8
    assert np.allclose([np.linalg.norm(x["object_start"]) for x in s], 0.5)
    assert np.allclose(np.linalg.norm(s[-1]["object_velocity"]), 0.3)
    with pytest.raises(ValueError, match="laws must be among"):
        scenario_grid(laws=("fly",))
    with pytest.raises(ValueError, match="distance_range"):
        scenario_grid(distance_range=(0.5, 0.1))


@pytest.mark.slow
def test_grid_learned_catcher_beats_the_baseline():
    model = default_catching_model(2)
    cfg = CatcherConfig(noise_position=0.002, noise_velocity=0.01, latency=0.02)
    out = run_scenario_grid(model, cfg, speeds=(0.3, 0.6), n_directions=3, laws=("constant", "turn"))
    assert out.seds.rendezvous == out.n_scenarios == 12
    assert out.seds.median_contact_speed_ratio < 0.05 < 0.5 < out.baseline.median_contact_speed_ratio


def test_catch_command_json(tmp_path, capsys):
    assert main(["catch", "--object-velocity", "0.25,0.05", "--noise-position", "0.001", "--latency", "0.02",
                 "--json", "-", "--figure", str(tmp_path / "c.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    # the command is the library call with the parser's defaults for everything not given
    from seds_opt._json import dumps
    from seds_opt.cli import build_parser

    d = build_parser().parse_args(["catch"])
    cfg = CatcherConfig(noise_position=0.001, noise_velocity=d.noise_velocity, latency=0.02, t_max=d.t_max,
                        seed=d.seed)
    law = ObjectLaw(d.law, turn_time=d.turn_time, turn_velocity=(-0.05, 0.25), accel=d.accel, friction=d.friction,
                    slope_deg=d.slope)
    result = simulate_catch(default_catching_model(2), d.object_start, [0.25, 0.05], catcher_start=d.catcher_start,
                            law=law, config=cfg)
    expected = json.loads(dumps({"catcher": "seds", **result.to_dict()}))
    assert {k: v for k, v in out.items() if k != "figure"} == expected
    assert out["rendezvous"] is True and out["object_speed"] == pytest.approx(np.hypot(0.25, 0.05))
    assert out["figure"] == str(tmp_path / "c.png")
    import matplotlib.image

    assert matplotlib.image.imread(out["figure"]).ndim == 3  # a readable image


def test_catch_command_baseline_and_bad_input(capsys):
    assert main(["catch", "--baseline", "--json", "-"]) == 0
    assert json.loads(capsys.readouterr().out)["catcher"] == "baseline"
    assert main(["catch", "--object-start", "0,0.4", "--object-velocity", "1,2,3"]) == 2
    assert "--object-velocity has 3 components" in capsys.readouterr().err
    assert main(["catch", "--latency", "-1"]) == 1
    assert "latency" in capsys.readouterr().err


def test_figures_draw_the_computed_data(tmp_path):
    import matplotlib.pyplot as plt

    from seds_opt.catching import figures
    from seds_opt.catching.report import GENERALISATION_CASES, compute_streamlines, generalisation_catches, make_figure

    model = default_catching_model(2)
    streamlines = compute_streamlines(model)
    assert streamlines.convergence["converged"] == streamlines.convergence["n_starts"] == 81
    # Fig. 2(b): one line per start, carrying that rollout's (dx, dx_dot), then the starts and the attractor
    artists = figures.plot_streamline_rollouts(streamlines)
    ax = artists[0].axes
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("Δx [m]", "Δẋ [m/s]")
    assert len(artists) == 81 + 2
    np.testing.assert_array_equal(artists[7].get_xdata(), streamlines.trajectories[7][:, 0])
    np.testing.assert_array_equal(artists[7].get_ydata(), streamlines.trajectories[7][:, 2])
    np.testing.assert_array_equal(artists[81].get_xdata(), streamlines.starts[:, 0])
    assert "81/81 converge" in ax.get_title()
    # Fig. 3: a panel per case, titled from the laws' parameters, every catch drawn and ended in rendezvous
    catches = generalisation_catches(model)
    assert all(c.result.rendezvous for c in catches)
    _, axes = plt.subplots(2, 3)
    figures.plot_generalisation(catches, axes=axes)
    assert [a.get_title() for a in axes.ravel()] == list(GENERALISATION_CASES.values())
    assert "sudden turn at t = 1 s" in GENERALISATION_CASES.values()
    for a, case in zip(axes.ravel(), GENERALISATION_CASES, strict=True):
        labels = [t.get_text() for t in a.get_legend().get_texts()]
        assert labels == [c.label for c in catches if c.case == case]
        assert (a.get_xlabel(), a.get_ylabel()) == ("x [m]", "y [m]")
    plt.close("all")
    assert figures.figure_3(catches, tmp_path / "f3.png").is_file()
    # the command's path (Fig. 1 needs no simulation): make_figure writes the PNG where it says
    out1 = make_figure("1", tmp_path, model)
    assert out1["figure"] == tmp_path / "fig1_demonstrations.png" and out1["figure"].is_file()
    with pytest.raises(ValueError, match="figure must be one of"):
        make_figure("4", tmp_path, model)


def test_three_dimensional_model_catches_in_space():
    model = default_catching_model(3)
    assert model.n_dims == 6 and model.n_components == 4
    from seds_opt.certify import certify

    assert certify(model).passed
    cfg = CatcherConfig(noise_position=0.002, noise_velocity=0.01, latency=0.02)
    for s in scenario_grid(speeds=(0.4,), n_directions=4, laws=("constant", "accelerate"), n_space_dims=3):
        r = simulate_catch(model, s["object_start"], s["object_velocity"], law=s["law"], config=cfg)
        assert r.rendezvous and r.final_position_error < 0.005
        assert r.contact_relative_speed < 0.25 * r.object_speed  # matched velocity at contact


def test_catch_command_in_3d(capsys):
    assert main(["catch", "--object-start", "0,0.4,0.1", "--object-velocity", "0.2,0,0.05", "--json", "-"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rendezvous"] is True and len(out["catch_position"]) == 3
