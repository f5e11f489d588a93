"""Stability analysis: each of the five parts, the verdict, the report and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.io
import scipy.linalg

from seds_opt.analysis.stability import analyze_model, attractor_jacobian, write_report
from seds_opt.cli import main
from seds_opt.model import DSModel

STABLE_AS = [[[-1.0, -2.0], [2.0, -1.0]], [[-0.5, 0.3], [-0.3, -2.0]]]
MUS = [[2.0, 1.0], [-1.0, 3.0]]
XSTAR = [0.5, -0.5]


@pytest.fixture(scope="module")
def stable_model(ds_model):
    return ds_model(STABLE_AS, MUS, XSTAR)


@pytest.fixture(scope="module")
def unstable_model(ds_model):
    # component 1 has a positive symmetric-part eigenvalue (+0.5) and dominates around its mean
    As = [STABLE_AS[0], [[0.5, 0.0], [0.0, -1.0]]]
    return ds_model(As, MUS, XSTAR, Sxs=[np.eye(2), 0.5 * np.eye(2)])


def test_stable_model_passes_every_part(stable_model):
    r = analyze_model(stable_model, n_samples=4_000, n_rollouts=36)
    assert r.stable and not r.reasons
    # 1. condition: eigenvalues are those of the symmetric parts, all negative
    expected = np.linalg.eigvalsh(0.5 * (np.array(STABLE_AS) + np.swapaxes(np.array(STABLE_AS), 1, 2)))
    assert np.allclose(r.sym_eigenvalues, expected)
    assert r.failing_components == () and np.max(r.b_residuals) < 1e-10
    # 2. V_dot/V is bounded by twice the largest symmetric eigenvalue (the SEDS decay-rate bound)
    assert r.vdot_positive_samples == 0
    assert r.worst_vdot_ratio <= 2 * r.max_sym_eigenvalue + 1e-9
    # 3. Lyapunov equation solved to round-off, P positive definite
    assert r.lyap_residual < 1e-9
    assert np.all(np.linalg.eigvalsh(r.lyap_P) > 0)
    assert r.quadratic_region_level > 0 and r.quadratic_region_radius > 0
    # 4. every rollout converges
    assert np.all(r.rollouts_converged) and r.rollouts_converged.size >= 36
    json.dumps(r.to_dict())


def test_unstable_component_is_flagged_and_vdot_finds_the_positive_region(unstable_model):
    r = analyze_model(unstable_model, n_samples=10_000, n_rollouts=25)
    assert not r.stable
    assert r.failing_components == (1,)
    assert r.sym_eigenvalues[1, -1] == pytest.approx(0.5)
    assert r.vdot_positive_samples > 0
    # the reported points really have V_dot >= 0
    P = r.vdot_positive_points
    e = P - unstable_model.attractor
    assert np.all(2 * np.sum(e * unstable_model.predict(P), axis=1) >= 0)
    assert any("component 1" in reason for reason in r.reasons)


def test_attractor_jacobian_matches_finite_differences(stable_model):
    J = attractor_jacobian(stable_model)
    h = 1e-6
    xs = stable_model.attractor
    fd = np.column_stack([(stable_model.predict((xs + h * e)[None]) - stable_model.predict((xs - h * e)[None]))[0]
                          / (2 * h) for e in np.eye(2)])
    assert np.allclose(J, fd, atol=1e-6)


def test_lyapunov_matrix_matches_scipy(stable_model):
    r = analyze_model(stable_model, n_samples=1_000, n_rollouts=9)
    P = scipy.linalg.solve_continuous_lyapunov(r.jacobian.T, -np.eye(2))
    assert np.allclose(r.lyap_P, P, rtol=1e-10, atol=1e-12)


def test_margin_turns_a_slow_model_into_a_failure(ds_model):
    slow = ds_model([[[-0.01, 1.0], [-1.0, -0.01]]], [[1.0, 1.0]], [0.0, 0.0])
    assert analyze_model(slow, n_samples=1_000, n_rollouts=4).failing_components == ()
    r = analyze_model(slow, margin=0.1, n_samples=1_000, n_rollouts=4)
    assert r.failing_components == (0,) and not r.stable


def test_higher_dimensional_model_and_report(tmp_path, ds_model):
    A = -np.eye(4) + np.array([[0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 0.5], [0, 0, -0.5, 0]])
    model = ds_model([A, 2 * A], [[1, 0, 0, 0], [0, 1, 1, 0]], np.zeros(4), Sxs=[np.eye(4)] * 2,
                     Cs=[0.1 * np.eye(4)] * 2)
    r = analyze_model(model, n_samples=2_000, n_rollouts=20)
    assert r.stable
    path = write_report(r, model, tmp_path / "rep", title="four-d")
    text = path.read_text()
    assert "Verdict: stable" in text and "control.lyap" in text
    assert len(list((tmp_path / "rep").glob("phase_*.png"))) == 3


def test_report_of_a_2d_model_renders(tmp_path, unstable_model):
    r = analyze_model(unstable_model, n_samples=2_000, n_rollouts=9)
    path = write_report(r, unstable_model, tmp_path, title="bad")
    assert "NOT certified stable" in path.read_text()
    assert (tmp_path / "phase_01.png").stat().st_size > 10_000


def test_mat_import_is_analysed_like_the_original(tmp_path, stable_model):
    mat = stable_model.export_mat(tmp_path / "m.mat")
    again = DSModel.from_mat(mat)
    a = analyze_model(stable_model, n_samples=1_000, n_rollouts=9)
    b = analyze_model(again, n_samples=1_000, n_rollouts=9)
    assert a.stable == b.stable
    assert np.allclose(a.sym_eigenvalues, b.sym_eigenvalues)


def test_cli_analyze_json_and_exit_codes(tmp_path, stable_model, unstable_model, capsys):
    good, bad = tmp_path / "good.json", tmp_path / "bad.json"
    stable_model.save(good)
    unstable_model.save(bad)
    assert main(["analyze", str(good), "--json", "-", "--samples", "1000", "--rollouts", "9"]) == 0
    summary = json.loads(capsys.readouterr().out)
    for key in ("stable", "max_sym_eigenvalue", "failing_components", "vdot_positive_samples", "lyap_residual",
                "rollouts_converged"):
        assert key in summary
    assert summary["stable"] is True
    assert main(["analyze", str(bad), "--samples", "1000", "--rollouts", "9"]) == 3
    assert "NOT certified stable" in capsys.readouterr().out


def test_cli_analyze_rejects_malformed_files(tmp_path, capsys):
    broken = tmp_path / "broken.json"
    broken.write_text('{"format": "seds_opt.model", "format_version": 1, "n_dims": 2}')
    assert main(["analyze", str(broken)]) == 1
    assert "missing field" in capsys.readouterr().err
    notjson = tmp_path / "x.json"
    notjson.write_text("not json")
    assert main(["analyze", str(notjson)]) == 1
    assert "not valid JSON" in capsys.readouterr().err
    assert main(["analyze", str(tmp_path / "missing.json")]) == 1
    assert "does not exist" in capsys.readouterr().err
    badmat = tmp_path / "bad.mat"
    scipy.io.savemat(badmat, {"Priors": np.ones((1, 2))})
    assert main(["analyze", str(badmat)]) == 1
    assert "missing variable" in capsys.readouterr().err


def test_bad_arguments():
    with pytest.raises(TypeError, match="DSModel"):
        analyze_model("not a model")
    with pytest.raises(ValueError, match="region must have shape"):
        analyze_model(_tiny_model(), region=[[0, 1], [0, 1]])


def _tiny_model():
    from seds_opt.gmm import GMM

    cov = np.array([[1.0, -1.0], [-1.0, 1.1]])
    return DSModel(GMM([1.0], [[1.0, -1.0]], cov[None]), [0.0])


def test_a_component_with_a_negligible_prior_does_not_widen_the_region(ds_model):
    from seds_opt.analysis.stability import analysis_region

    # a component left at the prior's lower bound with an unconstrained covariance (as in GShape's fit)
    As = [STABLE_AS[0], STABLE_AS[1], [[-1.0, 0.0], [0.0, -1.0]]]
    mus = [*MUS, XSTAR]
    Sxs = [np.eye(2), np.eye(2), np.diag([1.0, 1e10])]
    model = ds_model(As, mus, XSTAR, Sxs=Sxs, priors=[0.5, 0.499, 0.001])
    without = ds_model(As[:2], MUS, XSTAR, priors=[0.5, 0.5])
    assert np.allclose(analysis_region(model), analysis_region(without))
    assert np.ptp(analysis_region(model)[1]) < 30
    assert np.ptp(analysis_region(model, min_prior=0.0)[1]) > 1e5  # counted, it spans +-300 000


@pytest.mark.parametrize("metadata, labels", [
    ({}, ["x0", "x1"]),
    ({"units": "mm, mm/s"}, ["x0 [mm]", "x1 [mm]"]),
    ({"units": "m, m/s", "state": "[x, x_dot], x = object - catcher"}, ["x0 [m]", "x_dot0 [m/s]"]),
    ({"units": 3}, ["x0", "x1"]),  # not a unit string: no unit rather than a wrong one
])
def test_the_phase_plots_name_each_axis_with_its_unit(stable_model, metadata, labels):
    from seds_opt.analysis.stability import state_axis_label

    model = DSModel(stable_model.gmm, stable_model.attractor, metadata=metadata)
    assert [state_axis_label(model, i) for i in range(2)] == labels
