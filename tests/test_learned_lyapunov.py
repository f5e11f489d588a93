"""SEDS with a learned Lyapunov function V = (xi - xi*)^T P (xi - xi*): NLP, certificate, files, analysis."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import make_ds_model, make_linear_demos
from scipy.io import loadmat, savemat
from scipy.linalg import sqrtm

from seds_opt import SEDS, DSModel, certify, load_model
from seds_opt.analysis.stability import analyze_model
from seds_opt.catching.grid import default_catching_model
from seds_opt.certify import lyapunov_rate_eigenvalues, symmetric_part_eigenvalues
from seds_opt.exceptions import DimensionError, InvalidValueError, ModelFileError

# Hurwitz (eigenvalues -1, -1) but (A + A^T)/2 is indefinite (eigenvalues 3, -5): trajectories first move
# away from the target, so no model along which ||x||^2 decreases can follow them. V = x^T diag(1, p) x
# works for p > 16.
SPIRAL_A = np.array([[-1.0, 8.0], [0.0, -1.0]])


@pytest.fixture(scope="module")
def spiral_demos():
    starts = np.array([[0.0, 1.0], [0.0, -1.0], [1.0, 0.5], [-1.0, -0.5]])
    X, V, starts = make_linear_demos(SPIRAL_A, starts, dt=0.05, T=200)
    groups = np.repeat(np.arange(len(starts)), 200)
    return X, V, starts, groups


@pytest.fixture(scope="module")
def spiral_fits(spiral_demos):
    X, V, starts, groups = spiral_demos
    fits = {}
    for lyapunov in ("identity", "learned"):
        fits[lyapunov] = SEDS(1, lyapunov=lyapunov).fit(X, V, starts=starts, groups=groups)
    return fits


def velocity_rmse(est, X, V):
    return float(np.sqrt(np.mean(np.sum((est.predict(X) - V) ** 2, axis=1))))


def test_the_spiral_needs_a_learned_p(spiral_demos, spiral_fits):
    X, V, *_ = spiral_demos
    assert symmetric_part_eigenvalues(SPIRAL_A[None])[0, -1] > 0  # the identity learner cannot represent A
    identity, learned = spiral_fits["identity"], spiral_fits["learned"]
    rmse_identity, rmse_learned = velocity_rmse(identity, X, V), velocity_rmse(learned, X, V)
    speed = float(np.sqrt(np.mean(np.sum(V**2, axis=1))))
    assert rmse_learned < 1e-3 * speed  # recovers the exact linear system
    assert rmse_identity > 0.1 * speed  # measurably worse: 100x the learned error and more
    np.testing.assert_allclose(learned.model_.A[0], SPIRAL_A, atol=1e-3 * np.abs(SPIRAL_A).max())
    P = learned.model_.lyapunov
    M = SPIRAL_A.T @ P + P @ SPIRAL_A
    assert np.linalg.eigvalsh(M).max() < 0  # A^T P + P A < 0 for the true A too
    assert learned.certificate_.passed and learned.certificate_.worst_eigenvalue < 0
    assert identity.certificate_.passed  # the identity fit is stable, only wrong


def test_gauge_and_condition_bound_hold(spiral_fits, spiral_demos):
    X, V, starts, groups = spiral_demos
    P = spiral_fits["learned"].model_.lyapunov
    assert abs(np.linalg.det(P) - 1.0) < 1e-6
    eig = np.linalg.eigvalsh(P)
    assert eig[-1] / eig[0] <= 100.0 * (1 + 1e-6)
    # an active bound: the spiral needs cond(P) > 16, allow 8 and the bound must hold while the fit gets worse
    tight = SEDS(1, lyapunov="learned", max_condition=8.0).fit(X, V, starts=starts, groups=groups)
    eig = np.linalg.eigvalsh(tight.model_.lyapunov)
    assert eig[-1] / eig[0] <= 8.0 * (1 + 1e-6)
    assert abs(np.prod(eig) - 1.0) < 1e-6
    assert velocity_rmse(tight, X, V) > 10 * velocity_rmse(spiral_fits["learned"], X, V)
    assert tight.certificate_.passed


def test_learned_on_lasa_is_certified_and_not_worse(assert_certified):
    from seds_opt.data.lasa import lasa_demonstrations

    d = lasa_demonstrations("BendedLine", [0, 1, 2, 3], subsample=2)
    groups = d.groups
    fits = {ly: SEDS(6, lyapunov=ly).fit(d.X, d.X_dot, starts=d.starts, groups=groups)
            for ly in ("identity", "learned")}
    for est in fits.values():
        assert_certified(est)
    rmse = {ly: velocity_rmse(est, d.X, d.X_dot) for ly, est in fits.items()}
    assert rmse["learned"] < rmse["identity"]  # BendedLine moves away from its target for long stretches
    assert fits["learned"].model_.metadata["lyapunov"] == "learned"


# ------------------------------------------------------------------ certificate and analysis with a hand-made P
def test_certificate_and_analysis_use_the_models_p():
    P = np.diag([1.0, 20.0])
    P = P / np.sqrt(np.linalg.det(P))
    model = make_ds_model(SPIRAL_A[None], [[0.5, 0.5]], [0.0, 0.0])
    with_p = DSModel(model.gmm, model.attractor, lyapunov=P)
    # by hand: P^-1/2 (A^T P + P A)/2 P^-1/2
    root = np.real(sqrtm(P))
    inv = np.linalg.inv(root)
    by_hand = np.linalg.eigvalsh(inv @ (0.5 * (SPIRAL_A.T @ P + P @ SPIRAL_A)) @ inv)
    np.testing.assert_allclose(lyapunov_rate_eigenvalues(SPIRAL_A[None], P)[0], by_hand, rtol=1e-12, atol=1e-12)
    assert by_hand[-1] < 0
    cert = certify(with_p, [[0.0, 1.0], [1.0, 0.0]])
    assert cert.passed and cert.worst_eigenvalue == pytest.approx(by_hand[-1], rel=1e-12)
    assert cert.lyapunov_condition == pytest.approx(20.0)
    assert not certify(model).passed  # the same field with V = ||x||^2 fails
    report = analyze_model(with_p, n_samples=2500, n_rollouts=16)
    assert report.stable, report.reasons
    assert report.vdot_positive_samples == 0 and report.worst_vdot_ratio < 0
    assert report.to_dict()["lyapunov"] == P.tolist()
    assert not analyze_model(model, n_samples=2500, n_rollouts=16).stable


# ------------------------------------------------------------------ files
def test_version_1_files_load_as_identity(tmp_path):
    model = default_catching_model(2, "first_order")
    data = model.to_dict()
    data["format_version"] = 1
    del data["lyapunov"]
    path = tmp_path / "v1.json"
    path.write_text(json.dumps(data))
    np.testing.assert_array_equal(load_model(path).lyapunov, np.eye(4))
    # the shipped first-order models are version-1 files, and load as before
    from importlib.resources import files

    for name in ("catching_2d_first_order.json", "catching_3d.json"):
        shipped = files("seds_opt") / "resources" / name
        assert json.loads(shipped.read_text())["format_version"] == 1
        n = json.loads(shipped.read_text())["n_dims"]
        np.testing.assert_array_equal(load_model(shipped).lyapunov, np.eye(n))


def test_learned_p_round_trips_through_json_and_mat(spiral_fits, tmp_path):
    model = spiral_fits["learned"].model_
    back = load_model(model.save(tmp_path / "m.json"))
    np.testing.assert_array_equal(back.lyapunov, model.lyapunov)
    assert json.loads((tmp_path / "m.json").read_text())["format_version"] == 2
    mat = model.export_mat(tmp_path / "m.mat")
    np.testing.assert_allclose(DSModel.from_mat(mat).lyapunov, model.lyapunov, rtol=1e-15)
    raw = loadmat(mat)
    savemat(tmp_path / "toolbox.mat", {k: raw[k] for k in ("Priors", "Mu", "Sigma", "xT")})  # no P: the toolbox
    np.testing.assert_array_equal(DSModel.from_mat(tmp_path / "toolbox.mat").lyapunov, np.eye(2))
    assert certify(back, [[0.0, 1.0]]).passed


@pytest.mark.parametrize(("lyapunov", "message"), [
    ([[1.0, 0.5], [0.4, 1.0]], "'lyapunov' must be symmetric"),
    ([[1.0, 2.0], [2.0, 1.0]], "'lyapunov' must be positive definite"),
    ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], r"'lyapunov' must have shape \(2, 2\)"),
    ([[1.0, 0.0], [0.0, True]], "'lyapunov' must be a \\(nested\\) list of numbers, got true"),
])
def test_bad_p_in_a_file_is_refused_naming_the_field(spiral_fits, tmp_path, lyapunov, message):
    data = spiral_fits["learned"].model_.to_dict()
    data["lyapunov"] = lyapunov
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ModelFileError, match=message):
        load_model(path)


def test_bad_p_in_a_mat_file_and_a_v1_file_with_p(spiral_fits, tmp_path):
    model = spiral_fits["learned"].model_
    raw = loadmat(model.export_mat(tmp_path / "m.mat"))
    savemat(tmp_path / "bad.mat", {**{k: raw[k] for k in ("Priors", "Mu", "Sigma", "xT")}, "P": -np.eye(2)})
    with pytest.raises(ModelFileError, match="variable 'P' must be positive definite"):
        DSModel.from_mat(tmp_path / "bad.mat")
    data = model.to_dict()
    data["format_version"] = 1
    (tmp_path / "v1p.json").write_text(json.dumps(data))
    with pytest.raises(ModelFileError, match="'lyapunov' needs format_version 2"):
        load_model(tmp_path / "v1p.json")


def test_bad_arguments():
    X = np.random.default_rng(0).normal(size=(50, 2))
    with pytest.raises(InvalidValueError, match="lyapunov must be one of"):
        SEDS(1, lyapunov="quadratic").fit(X, -X)
    for bound in (0.5, 1.0):
        with pytest.raises(InvalidValueError, match="max_condition must be > 1"):
            SEDS(1, lyapunov="learned", max_condition=bound).fit(X, -X)
    model = default_catching_model(2)
    with pytest.raises(DimensionError, match=r"lyapunov must have shape \(4, 4\)"):
        DSModel(model.gmm, model.attractor, lyapunov=np.eye(3))


def test_cli_fit_with_a_learned_p(tmp_path, capsys):
    from seds_opt.cli import main

    out = tmp_path / "m.json"
    assert main(["fit", "--lasa", "BendedLine", "--lyapunov", "learned", "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["certificate"]["passed"] and summary["certificate"]["lyapunov"] != "identity"
    model = load_model(out)
    assert not np.allclose(model.lyapunov, np.eye(2))
    assert main(["analyze", str(out), "--samples", "2500", "--rollouts", "16"]) == 0
    capsys.readouterr()
    for bad in ("1", "0.5", "nan", "x"):
        assert main(["fit", "--lasa", "Line", "--lyapunov", "learned", "--max-condition", bad, "--out",
                     str(tmp_path / "y.json")]) == 2
        assert "argument --max-condition" in capsys.readouterr().err
    assert main(["fit", "--lasa", "Line", "--lyapunov", "quadratic", "--out", str(tmp_path / "y.json")]) == 2


def test_bench_lasa_runs_both_learners_in_one_run(tmp_path, capsys):
    from seds_opt.cli import main

    out = tmp_path / "bl"
    js = tmp_path / "r.json"
    assert main(["bench", "lasa", "--shapes", "BendedLine", "--K", "3", "--lyapunov", "identity", "learned",
                 "--no-figures", "--quiet", "--out", str(out), "--json", str(js)]) == 0
    reports = json.loads(js.read_text())
    assert sorted(reports) == ["identity", "learned"]
    assert "gmr" in reports["identity"]["shapes"][0] and "gmr" not in reports["learned"]["shapes"][0]  # peer once
    for ly in ("identity", "learned"):
        assert reports[ly]["config"]["lyapunov"] == ly
        assert (out / ly / "lasa_benchmark.md").is_file() and (out / ly / "models" / "BendedLine.json").is_file()
    table = (out / "comparison.md").read_text()
    assert "SEDS, identity | SEDS, learned | gmr (peer)" in table and "5.19" in table
    capsys.readouterr()
    # the --json file may not be one of the run's own files
    assert main(["bench", "lasa", "--shapes", "Line", "--lyapunov", "identity", "learned", "--no-figures", "--quiet",
                 "--out", str(out), "--json", str(out / "learned" / "lasa_benchmark.json")]) == 2
    assert "--json" in capsys.readouterr().err


def test_get_params_has_the_new_parameters_and_clone_keeps_them():
    from sklearn.base import clone

    est = SEDS(3, lyapunov="learned", max_condition=7.0)
    params = est.get_params()
    assert params["lyapunov"] == "learned" and params["max_condition"] == 7.0
    copy = clone(est)
    assert copy.lyapunov == "learned" and copy.max_condition == 7.0


# ------------------------------------------------------------------ gating="em": the EM mixture held fixed
def test_em_gating_keeps_the_em_mixture_and_fits_the_gains(assert_certified):
    from seds_opt.data.lasa import lasa_demonstrations
    from seds_opt.seds.start import _fit_em, demonstration_phase

    d = lasa_demonstrations("JShape", [0, 1, 2, 3], subsample=2)
    groups = d.groups
    fits = {g: SEDS(4, lyapunov="learned", gating=g).fit(d.X, d.X_dot, starts=d.starts, groups=groups)
            for g in ("joint", "em")}
    default = SEDS(4, lyapunov="learned").fit(d.X, d.X_dot, starts=d.starts, groups=groups)
    em, joint = fits["em"], fits["joint"]
    for est in (em, joint, default):
        assert_certified(est)
    assert em.model_.metadata["gating"] == "em" and joint.model_.metadata["gating"] == "joint"
    assert default.model_.metadata["gating"] == "em"  # the learned P's default
    np.testing.assert_allclose(default.model_.A, em.model_.A)
    # the position part of the mixture is EM's on the scaled data, mapped back to physical units
    s_x, s_v = em.scaling_
    Z = np.hstack([(d.X - em.attractor_) / s_x, d.X_dot / s_v])
    gm = _fit_em(Z, 4, 0, demonstration_phase(d.groups), reg_covar=em._reg_covar())  # its own regularisation
    order = np.argsort(gm.means_[:, 0])
    got = np.argsort(em.means_[:, 0])
    np.testing.assert_allclose(em.means_[got, :2], gm.means_[order, :2] * s_x + em.attractor_, rtol=1e-6,
                               atol=1e-6 * s_x)
    np.testing.assert_allclose(em.covariances_[got, :2, :2], gm.covariances_[order, :2, :2] * s_x**2,
                               rtol=1e-5, atol=1e-8 * s_x**2)
    # the joint fit moves the gating and fits the training velocities at least as well
    assert not np.allclose(joint.means_[:, :2], em.means_[:, :2], atol=1e-3 * s_x)
    assert velocity_rmse(joint, d.X, d.X_dot) <= velocity_rmse(em, d.X, d.X_dot) * (1 + 1e-6)


def test_gating_is_validated_and_identity_keeps_the_joint_fit(spiral_demos):
    X, V, starts, groups = spiral_demos
    with pytest.raises(InvalidValueError, match="gating must be one of"):
        SEDS(1, gating="fixed").fit(X, V)
    est = SEDS(1).fit(X, V, starts=starts, groups=groups)
    assert est.model_.metadata["gating"] == "joint"
    assert SEDS(1).get_params()["gating"] is None


def test_bench_fit_times_both_learners_in_one_run_with_a_cold_start(tmp_path, capsys):
    from seds_opt.cli import main

    js = tmp_path / "fit.json"
    assert main(["bench", "fit", "--shapes", "Line", "--K", "2", "--lyapunov", "identity", "learned",
                 "--cold-processes", "2", "--json", str(js)]) == 0
    report = json.loads(js.read_text())
    assert sorted(report["learners"]) == ["identity", "learned"]
    assert [r["lyapunov"] for r in report["rows"]] == ["identity", "learned"]
    assert all(r["ok"] and r["seds_fit_s"] > 0 and r["gmr_em_s"] > 0 for r in report["rows"])
    ident, learned = (r["seds_fit_s"] for r in report["rows"])
    assert report["median_ratio_learned_over_identity"] == pytest.approx(learned / ident)
    for ly in ("identity", "learned"):
        cold = report["cold_start"][ly]
        assert cold["shape"] == "Line" and cold["cold_fit_s"] > 0 and cold["warm_fit_s"] > 0
        assert cold["cold_over_warm"] == pytest.approx(cold["cold_fit_s"] / cold["warm_fit_s"])
        assert cold["processes"] == 2 and len(cold["cold_over_warm_per_process"]) == 2
    assert report["blas_threads"] and report["failed_fits"] == []
    capsys.readouterr()
