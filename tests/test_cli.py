"""End-to-end tests of the ``seds-opt`` command line on real LASA data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from seds_opt import load_model
from seds_opt.cli import main
from seds_opt.data.lasa import lasa_demonstrations


def test_fit_writes_a_certified_model_and_mat(tmp_path, capsys):
    out = tmp_path / "line.json"
    mat = tmp_path / "line.mat"
    assert main(["fit", "--lasa", "Line", "--K", "2", "--out", str(out), "--mat", str(mat)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["result"]["success"]
    assert report["certificate"]["passed"]
    assert report["certificate"]["max_sym_eigenvalue"] < 0
    model = load_model(out)
    demos = lasa_demonstrations("Line", [0, 1, 2, 3])
    # the saved model reproduces the attractor and moves the demo starts towards it
    assert np.allclose(model.predict(np.zeros((1, 2))), 0.0, atol=1e-9)
    v = model.predict(demos.starts)
    assert np.all(np.sum(v * demos.starts, axis=1) < 0)
    # the .mat file is the same model in the toolbox's layout: read back, it predicts the same field
    from seds_opt.model import DSModel

    back = DSModel.from_mat(mat)
    assert back.n_components == model.n_components == 2
    np.testing.assert_allclose(back.attractor, model.attractor, atol=1e-12)
    np.testing.assert_allclose(back.predict(demos.X), model.predict(demos.X), rtol=1e-10, atol=1e-10)


def test_bench_lasa_reports_both_methods(tmp_path):
    js = tmp_path / "r.json"
    code = main(["bench", "lasa", "--shapes", "Line", "--K", "2", "--no-figures", "--quiet",
                 "--out", str(tmp_path / "lasa"), "--json", str(js)])
    assert code == 0
    report = json.loads(js.read_text())
    row = report["shapes"][0]
    assert row["seds"]["ok"] and row["seds"]["certificate"]["passed"]
    assert row["seds"]["train"]["converged"] + row["seds"]["test"]["converged"] == 7
    # the reported test errors are those of the library's models on the held-out demonstrations:
    # the saved SEDS model, and the gmr peer refitted with the benchmark's seed
    from seds_opt.analysis.lasa_bench import TEST_DEMOS, TRAIN_DEMOS, fit_gmr_peer
    from seds_opt.analysis.metrics import direction_error, velocity_rmse

    test = lasa_demonstrations("Line", list(TEST_DEMOS), subsample=2)
    train = lasa_demonstrations("Line", list(TRAIN_DEMOS), subsample=2)
    seds = load_model(tmp_path / "lasa" / "models" / "Line.json")
    peer = fit_gmr_peer(train.X, train.X_dot, 2, random_state=0)
    for name, model in (("seds", seds), ("gmr", peer)):
        P = model.predict(test.X)
        assert row[name]["test"]["rmse"] == pytest.approx(velocity_rmse(P, test.X_dot), rel=1e-9), name
        assert row[name]["test"]["edot"] == pytest.approx(direction_error(P, test.X_dot), rel=1e-9), name
    assert row["gmr"]["K"] == seds.n_components == 2
    table = (tmp_path / "lasa" / "lasa_benchmark.md").read_text()
    assert table.startswith("# LASA benchmark") and "| Line | 2 |" in table


def test_unknown_shape_is_rejected_with_the_valid_names(capsys):
    assert main(["bench", "lasa", "--shapes", "NoSuchShape", "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert "unknown LASA shape" in err and "Angle" in err and len(err.strip().splitlines()) == 1


def test_bad_components_argument_exits_with_usage_error(capsys):
    assert main(["fit", "--lasa", "Line", "--K", "zero", "--out", "x.json"]) == 2
    err = capsys.readouterr().err
    assert "--K must be a positive integer or 'auto'" in err and len(err.strip().splitlines()) == 1


def test_bad_input_gives_one_line_error_and_exit_code_1(tmp_path, capsys):
    assert main(["fit", "--lasa", "Angel", "--out", str(tmp_path / "m.json")]) == 1
    err = capsys.readouterr().err
    assert "did you mean 'Angle'" in err and "Traceback" not in err
    assert main(["analyze", str(tmp_path)]) == 1
    assert "is a folder, not a regular file" in capsys.readouterr().err


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_fit_recorded_demonstrations_in_their_own_frame(tmp_path, capsys, suffix):
    from scipy.linalg import expm

    A = np.array([[-1.0, -2.0], [2.0, -1.0]])
    goal = np.array([1.0, 2.0])
    t = np.linspace(0, 12, 300)
    demos = [goal + np.array([expm(A * ti) @ np.array(s) for ti in t]) for s in ([3.0, 0.0], [0.0, 3.0], [-2, 2])]
    path = tmp_path / f"demos{suffix}"
    if suffix == ".npz":
        np.savez(path, **{f"pos_{i}": p for i, p in enumerate(demos)}, **{f"t_{i}": t for i in range(3)})
    else:
        rows = np.vstack([np.column_stack([np.full(t.size, i), t, p]) for i, p in enumerate(demos)])
        np.savetxt(path, rows, delimiter=",", header="demo,t,x_0,x_1", comments="")
    out = tmp_path / "m.json"
    assert main(["fit", "--demos", str(path), "--K", "1", "--out", str(out)]) == 0
    assert json.loads(capsys.readouterr().out)["certificate"]["passed"]
    model = load_model(out)
    # the attractor is the mean end point of the demos (within 1e-4 of the goal after 12 s)
    assert np.allclose(model.attractor, goal, atol=1e-3)
    assert np.allclose(model.predict(model.attractor[None]), 0.0, atol=1e-8)
    # the learned field matches the demonstrated system near the data
    x = goal + np.array([[1.0, 0.5]])
    assert np.allclose(model.predict(x), (A @ (x - goal).T).T, rtol=0.05, atol=0.05)


def test_fit_needs_exactly_one_source(tmp_path, capsys):
    assert main(["fit", "--out", str(tmp_path / "m.json")]) == 2
    assert "exactly one of --lasa NAME and --demos FILE" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(3))
    assert main(["fit", "--demos", str(bad), "--out", str(tmp_path / "m.json")]) == 1


def test_reproduce_parts_are_validated(capsys):
    from seds_opt.cli import REPRODUCE_PARTS, build_parser

    args = build_parser().parse_args(["reproduce", "--parts", "catching", "katana"])
    assert args.parts == ["catching", "katana"]
    assert build_parser().parse_args(["reproduce"]).parts == list(REPRODUCE_PARTS)
    with pytest.raises(SystemExit):
        build_parser().parse_args(["reproduce", "--parts", "everything"])
    assert "invalid choice" in capsys.readouterr().err


def test_json_default_handles_numpy_complex_and_paths():
    from pathlib import Path

    from seds_opt._json import json_default

    text = json.dumps({"poles": np.array([-1 + 2j, -3.0 + 0j]), "k": np.float64(2.5), "z": np.complex128(1j),
                       "p": Path("a/b"), "n": np.arange(3)}, default=json_default)
    assert json.loads(text) == {"poles": [[-1.0, 2.0], [-3.0, 0.0]], "k": 2.5, "z": [0.0, 1.0], "p": "a/b",
                                "n": [0, 1, 2]}
    with pytest.raises(TypeError, match="not JSON serialisable: object"):
        json.dumps(object(), default=json_default)


def test_a_missing_optional_dependency_names_its_extra(monkeypatch, capsys):
    from seds_opt import cli

    def needs_gmr(args):
        raise ModuleNotFoundError("No module named 'gmr'", name="gmr")

    monkeypatch.setattr(cli, "cmd_bench_gmr", needs_gmr)
    assert cli.main(["bench", "gmr"]) == 1
    err = capsys.readouterr().err.strip()
    assert err == ("seds-opt: error: bench gmr needs gmr, which is not installed: pip install 'seds-opt[bench]' "
                   "(or 'seds-opt[all]')")

    def broken(args):
        raise ModuleNotFoundError("No module named 'numpy.core.fake'", name="numpy.core.fake")

    monkeypatch.setattr(cli, "cmd_bench_gmr", broken)
    with pytest.raises(ModuleNotFoundError):  # a core module missing is a broken install: its traceback
        cli.main(["bench", "gmr"])


def test_every_optional_import_has_an_extra():
    import tomllib
    from pathlib import Path

    from seds_opt.cli import OPTIONAL_EXTRAS

    extras = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    for module, extra in OPTIONAL_EXTRAS.items():
        assert extra in extras, (module, extra)
    assert {"plot", "sim", "lasa", "bench", "all", "test"} <= set(extras)


def test_reproduce_is_a_library_function_that_checks_its_parts(tmp_path):
    from seds_opt.exceptions import InvalidValueError
    from seds_opt.reproduce import PARTS, run

    assert PARTS == ("lasa", "catching", "timing", "katana")
    with pytest.raises(InvalidValueError, match="parts must be one of"):
        run(["lasa", "everything"], tmp_path)
    assert not any(tmp_path.iterdir())  # refused before any work
