"""Bad or unusual input through the public API and the CLI: typed errors that name the argument.

Each case was found by a probe that fed the package odd input; the test pins the clear behaviour.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from seds_opt import SEDS, load_model
from seds_opt._json import dumps, strict_json
from seds_opt.certify import certify
from seds_opt.cli import main
from seds_opt.data.lasa import lasa_demonstrations
from seds_opt.rollout import converge_adaptive, escape_radius, rollout


def exponential_demos(n_demos=5, T=120, scale=1.0, seed=0):
    rng = np.random.default_rng(seed)
    Xs, Vs = [], []
    for _ in range(n_demos):
        x0 = (rng.normal(size=2) * 5 + 5) * scale
        X = x0[None] * np.exp(-np.linspace(0, 5, T))[:, None]
        X[-1] = 0
        Xs.append(X)
        Vs.append(-X)
    return np.vstack(Xs), np.vstack(Vs), np.repeat(np.arange(n_demos), T)


# ---------------------------------------------------------------------------- estimator
def test_zero_weights_on_the_coarse_subset_do_not_break_the_fit(assert_certified):
    X, V, g = exponential_demos()  # 600 samples: the coarse level thins them
    w = np.ones(len(X))
    w[::3] = 0.0  # exactly the samples a plain stride-3 thinning would pick
    est = SEDS(3).fit(X, V, sample_weight=w, groups=g)
    assert_certified(est)


@pytest.mark.parametrize(("params", "exc", "match"), [
    ({"verbose": "loud"}, TypeError, "verbose must be an integer >= 0, got 'loud'"),
    ({"random_state": -1}, ValueError, r"random_state must be None, a numpy RandomState or an integer in \[0, 2"),
    ({"random_state": "x"}, ValueError, "random_state must be None"),
    ({"ipopt_options": {"no_such_option": 3}}, ValueError, "ipopt_options .* were refused by IPOPT: .*no_such_option"),
])
def test_bad_parameters_are_named(params, exc, match):
    X, V, g = exponential_demos(n_demos=3, T=60)
    with pytest.raises(exc, match=match):
        SEDS(2, **params).fit(X, V, groups=g)


def test_bad_starts_are_refused_before_the_solve():
    X, V, _ = exponential_demos(n_demos=3, T=60)
    est = SEDS(2)
    with pytest.raises(ValueError, match="starts must have 2 columns"):
        est.fit(X, V, starts=np.ones((2, 3)))
    assert not hasattr(est, "result_")  # no IPOPT run happened


@pytest.mark.parametrize("scale", [1e-6, 1e8])
def test_certificate_does_not_depend_on_the_unit(scale, assert_certified):
    X, V, g = exponential_demos(n_demos=3, T=60, scale=scale)
    assert_certified(SEDS(2).fit(X, V, groups=g))


def test_escape_radius_is_relative_to_the_starts():
    assert escape_radius(np.array([[3.0, 4.0]]), np.zeros(2)) == 1e8
    assert escape_radius(np.array([[3e9, 4e9]]), np.zeros(2)) == pytest.approx(5e15)
    # a stable linear system from 1e9 away converges; an unstable one is still caught
    starts = np.array([[1e9, -1e9]])
    ok, _, _ = converge_adaptive(lambda x: -x, starts, tol=1.0, t_max=100.0)
    assert ok.all()
    r = rollout(lambda x: x, starts, dt=0.1, max_steps=2000)
    assert not r.converged.any() and np.all(np.isfinite(r.final_distance))


def test_certify_refuses_a_non_finite_b_tolerance(ds_model):
    model = ds_model([-np.eye(2)], [np.array([1.0, 0.0])], np.zeros(2))
    assert certify(model).passed
    for bad in (np.nan, np.inf, -1.0):
        with pytest.raises(ValueError, match="b_tol must be finite and >= 0"):
            certify(model, b_tol=bad)


def test_lasa_subsample_that_leaves_single_points_is_refused():
    with pytest.raises(ValueError, match="subsample=1000 leaves fewer than 2 samples of a 1000-sample demo"):
        lasa_demonstrations("Line", [0], subsample=1000)
    assert lasa_demonstrations("Line", [0], subsample=999).lengths == (2,)


# ---------------------------------------------------------------------------- JSON
def test_json_output_is_strict():
    data = {"a": float("nan"), "b": [np.inf, 1.0, np.float64(-np.inf)], "c": np.array([1.0, np.nan]), "d": 1 + 2j}
    assert strict_json(data) == {"a": None, "b": [None, 1.0, None], "c": [1.0, None], "d": [1.0, 2.0]}
    text = dumps(data)
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))


def test_cli_catch_without_rendezvous_prints_strict_json(capsys):
    assert main(["catch", "--object-velocity", "100,0", "--t-max", "1", "--json", "-"]) == 0
    data = json.loads(capsys.readouterr().out, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert data["rendezvous"] is False and data["catch_time"] is None


# ---------------------------------------------------------------------------- CLI
def test_fit_checks_its_outputs_before_fitting(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["fit", "--lasa", "Line", "--out", str(blocker / "m.json")]) == 1
    err = capsys.readouterr().err
    assert "--out" in err and "is a file, not a folder" in err and "[seds]" not in err  # refused before any fit
    assert main(["fit", "--lasa", "Line", "--out", str(tmp_path / "m.json"), "--mat", str(blocker / "m.mat")]) == 1
    err = capsys.readouterr().err
    assert "--mat" in err and "is a file, not a folder" in err
    assert not (tmp_path / "m.json").exists()  # nothing half-written
    assert main(["fit", "--lasa", "Line", "--out", str(tmp_path)]) == 1
    assert "is a folder" in capsys.readouterr().err


def test_flags_that_would_be_ignored_are_refused(tmp_path, capsys):
    assert main(["fit", "--lasa", "Line", "--smooth", "5", "--out", str(tmp_path / "m.json")]) == 2
    assert "--smooth: only for --demos" in capsys.readouterr().err
    model = tmp_path / "m.json"
    assert main(["fit", "--lasa", "Line", "--K", "1", "--out", str(model)]) == 0
    capsys.readouterr()
    assert load_model(model).n_components == 1
    assert main(["analyze", str(model), "--attractor", "0,0,0"]) == 2
    assert "--attractor applies to .mat models only" in capsys.readouterr().err
    assert main(["bench", "lasa", "--shapes", "Line", "Line"]) == 2
    assert "--shapes names ['Line'] more than once" in capsys.readouterr().err
    assert main(["catch", "--target-position", "a,b"]) == 2
    assert "--target-position: expected comma-separated numbers" in capsys.readouterr().err


def test_bench_lasa_exits_3_and_counts_failed_fits(tmp_path):
    js = tmp_path / "r.json"
    code = main(["bench", "lasa", "--shapes", "Line", "--K", "500", "--no-figures", "--no-peer", "--quiet",
                 "--out", str(tmp_path / "lasa"), "--json", str(js)])
    assert code == 3
    summary = json.loads(js.read_text())["summary"]
    assert summary["seds"] == {"n_shapes": 0, "n_failed_fits": 1}
    assert "| failed fits | 1 |" in (tmp_path / "lasa" / "lasa_benchmark.md").read_text()
    assert math.isfinite(summary["edot_floor"]["test_mean"])


def test_catching_commands_check_the_model(tmp_path, capsys, ds_model):
    lasa = tmp_path / "line.json"
    assert main(["fit", "--lasa", "Line", "--K", "1", "--out", str(lasa)]) == 0
    capsys.readouterr()
    assert main(["figure", "2", "--model", str(lasa), "--out", str(tmp_path / "fig")]) == 1
    assert "a catching model's state is [x, x_dot] with 4 (2-D) or 6 (3-D)" in capsys.readouterr().err
    A = np.array([[0.5, 0, 1, 0], [0, 0.5, 0, 1], [0, 0, -1, 0], [0, 0, 0, -1.0]])  # sym part has eig > 0
    unstable = tmp_path / "unstable.json"
    ds_model([A], [np.ones(4)], np.zeros(4)).save(unstable)
    assert main(["catch", str(unstable), "--t-max", "0.5", "--json", str(tmp_path / "c.json")]) == 0
    assert "is not certified stable" in capsys.readouterr().err
