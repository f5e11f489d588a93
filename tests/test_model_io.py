"""DSModel files: JSON round trip and validation, SEDS-toolbox .mat export/import."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from scipy.io import loadmat, savemat

from seds_opt.exceptions import DimensionError, ModelFileError
from seds_opt.gmm import GMM
from seds_opt.model import FORMAT_NAME, FORMAT_VERSION, DSModel, load_model

ATTRACTOR = np.array([0.7, -1.3])


@pytest.fixture
def model(ds_model):
    As = np.array([[[-1.0, -2.0], [2.0, -1.0]], [[-0.6, 0.3], [-0.1, -2.0]], [[-3.0, 0.0], [1.0, -0.5]]])
    mus = np.array([[1.0, 2.0], [-2.0, 0.5], [0.3, -1.7]])
    Sxs = np.stack([np.array([[1.0, 0.3], [0.3, 0.5]]), np.eye(2) * 0.7, np.array([[2.0, -0.4], [-0.4, 0.9]])])
    Cs = np.stack([np.eye(2) * 0.05, np.array([[0.2, 0.05], [0.05, 0.1]]), np.eye(2) * 0.01])
    m = ds_model(As, mus, ATTRACTOR, Sxs=Sxs, Cs=Cs, priors=[0.2, 0.5, 0.3])
    m.metadata.update({"units": "m", "note": "hand-built", "nested": {"a": [1, 2]}})
    return m


@pytest.fixture
def query():
    return np.random.default_rng(0).normal(size=(50, 2)) * 3 + ATTRACTOR


def write_json(path, data, **kw):
    path.write_text(json.dumps(data, **kw))
    return path


# ---------------------------------------------------------------------------- JSON
def test_json_round_trip_is_exact(model, query, tmp_path):
    path = model.save(tmp_path / "m.json")
    assert path == tmp_path / "m.json"
    data = json.loads(path.read_text())
    assert data["format"] == FORMAT_NAME and data["format_version"] == FORMAT_VERSION
    assert (data["n_dims"], data["n_components"]) == (2, 3)
    loaded = load_model(path)
    assert isinstance(loaded, DSModel)
    # JSON floats are written with repr, which round-trips float64 exactly.
    np.testing.assert_array_equal(loaded.gmm.priors, model.gmm.priors)
    np.testing.assert_array_equal(loaded.gmm.means, model.gmm.means)
    np.testing.assert_array_equal(loaded.gmm.covariances, model.gmm.covariances)
    np.testing.assert_array_equal(loaded.attractor, model.attractor)
    np.testing.assert_array_equal(loaded.predict(query), model.predict(query))
    assert loaded.metadata == model.metadata


def test_to_dict_from_dict_round_trip(model, query):
    again = DSModel.from_dict(json.loads(json.dumps(model.to_dict())))
    np.testing.assert_array_equal(again.predict(query), model.predict(query))


def test_metadata_is_optional(model, tmp_path):
    data = model.to_dict()
    del data["metadata"]
    loaded = load_model(write_json(tmp_path / "m.json", data))
    assert loaded.metadata == {}


def test_missing_file_raises_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "nope.json")


def test_not_json(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text("{this is not json")
    with pytest.raises(ModelFileError, match="not valid JSON"):
        load_model(path)


def test_top_level_must_be_an_object(tmp_path):
    with pytest.raises(ModelFileError, match="top level must be a JSON object, got list"):
        load_model(write_json(tmp_path / "m.json", [1, 2, 3]))


def _set(key, value):
    def edit(data):
        data[key] = value

    return edit


def _drop(key):
    def edit(data):
        del data[key]

    return edit


def _edit_cov(k, i, j, delta):
    def edit(data):
        data["covariances"][k][i][j] += delta

    return edit


def _make_non_pd(data):
    # Flip the sign of a whole covariance: symmetric, negative definite.
    data["covariances"][1] = (-np.array(data["covariances"][1])).tolist()


CASES = [
    (_set("format", "something.else"), r"'format' must be 'seds_opt.model', got 'something.else'"),
    (_drop("format"), r"'format' must be 'seds_opt.model', got None"),
    (_set("format_version", 4), r"unsupported format_version 4; this seds_opt reads versions 1, 2, 3"),
    (_set("format_version", "1"), r"unsupported format_version '1'"),
    (_drop("format_version"), r"unsupported format_version None"),
    (_drop("priors"), r"missing field\(s\) \['priors'\]"),
    (_drop("covariances"), r"missing field\(s\) \['covariances'\]"),
    (_drop("attractor"), r"missing field\(s\) \['attractor'\]"),
    (_drop("n_dims"), r"missing field\(s\) \['n_dims'\]"),
    (_set("n_dims", "2"), r"n_dims and n_components must be positive integers"),
    (_set("n_components", 0), r"n_dims and n_components must be positive integers"),
    (_set("n_components", 2), r"'priors' must have shape \(2,\), got \(3,\)"),
    (_set("n_dims", 3), r"'attractor' must have shape \(3,\), got \(2,\)"),
    (_set("attractor", [0.0, 1.0, 2.0]), r"'attractor' must have shape \(2,\), got \(3,\)"),
    (_set("means", [[0.0] * 4] * 2), r"'means' must have shape \(3, 4\), got \(2, 4\)"),
    (_set("covariances", np.zeros((3, 4, 3)).tolist()), r"'covariances' must have shape \(3, 4, 4\), got \(3, 4, 3\)"),
    (_set("means", [[0.0] * 4, [0.0] * 3, [0.0] * 4]), r"'means' must be a \(nested\) list of numbers"),
    (_set("priors", ["a", "b", "c"]), r"'priors' must be a \(nested\) list of numbers"),
    (_set("priors", [0.2, float("nan"), 0.8]), r"'priors' holds non-finite values"),
    (_set("attractor", [float("inf"), 0.0]), r"'attractor' holds non-finite values"),
    (_edit_cov(2, 0, 1, 0.25), r"invalid GMM parameters: covariance of component 2 is not symmetric"),
    (_make_non_pd, r"invalid GMM parameters: covariance of component 1 is not positive definite"),
    (_set("priors", [0.2, 0.5, 0.4]), r"invalid GMM parameters: priors must be non-negative and sum to 1"),
    (_set("priors", [0.6, 0.5, -0.1]), r"invalid GMM parameters: priors must be non-negative and sum to 1"),
    (_set("metadata", [1, 2]), r"'metadata' must be an object, got list"),
    (_set("metadata", "text"), r"'metadata' must be an object, got str"),
]


@pytest.mark.parametrize(("edit", "match"), CASES)
def test_malformed_files_raise_model_file_error(model, tmp_path, edit, match):
    data = copy.deepcopy(model.to_dict())
    edit(data)
    path = tmp_path / "m.json"
    # allow_nan: the non-finite cases are written as JSON's NaN / Infinity extension tokens.
    write_json(path, data, allow_nan=True)
    with pytest.raises(ModelFileError, match=match) as info:
        load_model(path)
    # The message names the file it is about.
    assert str(path) in str(info.value)
    # ModelFileError is a ValueError, so generic callers can catch it.
    assert isinstance(info.value, ValueError)


def test_save_refuses_non_finite_metadata(model, tmp_path):
    model.metadata["bad"] = float("nan")
    with pytest.raises(ValueError):
        model.save(tmp_path / "m.json")


# ---------------------------------------------------------------------------- DSModel construction
def test_dsmodel_rejects_non_gmm_and_odd_dimension():
    with pytest.raises(TypeError, match="gmm must be a seds_opt.GMM"):
        DSModel("not a gmm", [0.0])
    odd = GMM([1.0], np.zeros((1, 3)), np.eye(3)[None])
    with pytest.raises(DimensionError, match="even dimension"):
        DSModel(odd, [0.0])
    even = GMM([1.0], np.zeros((1, 4)), np.eye(4)[None])
    with pytest.raises(DimensionError, match="attractor must have length 2"):
        DSModel(even, [0.0, 0.0, 0.0])


def test_dsmodel_local_models_match_construction(model, ds_model):
    # b_k = mu_xdot - A_k mu_x = -A_k x* for the hand-built model.
    np.testing.assert_allclose(model.b, -np.einsum("kij,j->ki", model.A, ATTRACTOR), atol=1e-12)
    np.testing.assert_allclose(model.predict(ATTRACTOR[None]), 0.0, atol=1e-12)
    assert model.responsibilities(np.zeros((4, 2))).sum(axis=1) == pytest.approx(np.ones(4))


# ---------------------------------------------------------------------------- .mat
def test_export_mat_layout_and_round_trip(model, query, tmp_path):
    path = model.export_mat(tmp_path / "m.mat")
    raw = loadmat(path)
    d, K = 2, 3
    assert raw["Priors"].shape == (1, K)
    assert raw["Mu"].shape == (2 * d, K)
    assert raw["Sigma"].shape == (2 * d, 2 * d, K)
    assert raw["xT"].shape == (d, 1)
    np.testing.assert_array_equal(raw["Priors"][0], model.gmm.priors)
    # The toolbox works in the frame where the target is the origin.
    np.testing.assert_allclose(raw["Mu"][:d].T, model.gmm.means[:, :d] - ATTRACTOR, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(raw["Mu"][d:].T, model.gmm.means[:, d:])
    for k in range(K):
        np.testing.assert_array_equal(raw["Sigma"][:, :, k], model.gmm.covariances[k])
    np.testing.assert_array_equal(raw["xT"].ravel(), ATTRACTOR)

    back = DSModel.from_mat(path)
    np.testing.assert_allclose(back.attractor, ATTRACTOR)
    np.testing.assert_allclose(back.gmm.priors, model.gmm.priors, rtol=1e-15)
    np.testing.assert_allclose(back.gmm.means, model.gmm.means, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(back.predict(query), model.predict(query), rtol=1e-12, atol=1e-12)
    assert back.metadata["source"] == str(path)


def test_mat_round_trip_single_component(ds_model, tmp_path):
    m = ds_model([[[-1.0, 0.5], [-0.5, -2.0]]], [[1.0, 1.0]], [0.5, 0.5])
    back = DSModel.from_mat(m.export_mat(tmp_path / "one.mat"))
    X = np.random.default_rng(1).normal(size=(20, 2))
    assert back.n_components == 1
    np.testing.assert_allclose(back.predict(X), m.predict(X), rtol=1e-12, atol=1e-12)


def test_from_mat_attractor_override_and_default(model, tmp_path):
    raw = loadmat(model.export_mat(tmp_path / "m.mat"))
    other = np.array([5.0, -5.0])
    moved = DSModel.from_mat(tmp_path / "m.mat", attractor=other)
    np.testing.assert_array_equal(moved.attractor, other)
    # The same shifted-frame model, translated: f_moved(x + other) = f(x + x*).
    X = np.random.default_rng(2).normal(size=(10, 2))
    np.testing.assert_allclose(moved.predict(X + other), model.predict(X + ATTRACTOR), rtol=1e-10, atol=1e-12)
    # Without xT the toolbox's target is the origin.
    savemat(tmp_path / "no_xt.mat", {"Priors": raw["Priors"], "Mu": raw["Mu"], "Sigma": raw["Sigma"]})
    origin = DSModel.from_mat(tmp_path / "no_xt.mat")
    np.testing.assert_array_equal(origin.attractor, np.zeros(2))
    np.testing.assert_allclose(origin.predict(X), model.predict(X + ATTRACTOR), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("factor", [4.0, 7.0, 2.0, 0.5])
def test_priors_not_summing_to_one_are_refused_in_mat_and_json_alike(model, tmp_path, factor):
    # one rule for both formats: no silent renormalisation of .mat priors
    raw = loadmat(model.export_mat(tmp_path / "m.mat"))
    savemat(tmp_path / "scaled.mat", {**{k: raw[k] for k in ("Mu", "Sigma", "xT")}, "Priors": factor * raw["Priors"]})
    with pytest.raises(ModelFileError, match="priors must be non-negative and sum to 1"):
        DSModel.from_mat(tmp_path / "scaled.mat")
    data = model.to_dict()
    data["priors"] = (factor * np.asarray(data["priors"])).tolist()
    (tmp_path / "scaled.json").write_text(json.dumps(data))
    with pytest.raises(ModelFileError, match="priors must be non-negative and sum to 1"):
        load_model(tmp_path / "scaled.json")


@pytest.mark.parametrize("missing", ["Priors", "Mu", "Sigma"])
def test_from_mat_missing_variable(model, tmp_path, missing):
    raw = loadmat(model.export_mat(tmp_path / "m.mat"))
    kept = {k: raw[k] for k in ("Priors", "Mu", "Sigma", "xT") if k != missing}
    savemat(tmp_path / "partial.mat", kept)
    with pytest.raises(ModelFileError, match=f"missing variable '{missing}'"):
        DSModel.from_mat(tmp_path / "partial.mat")


def test_from_mat_errors(model, tmp_path):
    raw = loadmat(model.export_mat(tmp_path / "m.mat"))
    bad = tmp_path / "garbage.mat"
    bad.write_bytes(b"definitely not a mat file" * 10)
    with pytest.raises(ModelFileError, match="not a readable .mat file"):
        DSModel.from_mat(bad)
    savemat(tmp_path / "shape.mat", {"Priors": raw["Priors"], "Mu": raw["Mu"][:3], "Sigma": raw["Sigma"]})
    with pytest.raises(ModelFileError, match=r"expected Mu of shape \(2d, K\)"):
        DSModel.from_mat(tmp_path / "shape.mat")
    savemat(tmp_path / "zero.mat", {"Priors": 0 * raw["Priors"], "Mu": raw["Mu"], "Sigma": raw["Sigma"]})
    with pytest.raises(ModelFileError, match="priors must be non-negative and sum to 1"):
        DSModel.from_mat(tmp_path / "zero.mat")
    sigma = raw["Sigma"].copy()
    sigma[:, :, 0] *= -1
    savemat(tmp_path / "npd.mat", {"Priors": raw["Priors"], "Mu": raw["Mu"], "Sigma": sigma})
    with pytest.raises(ModelFileError, match="component 0 is not positive definite"):
        DSModel.from_mat(tmp_path / "npd.mat")


def test_boolean_sizes_are_rejected(tmp_path):
    import json as _json

    from seds_opt import ModelFileError, load_model

    p = tmp_path / "bool.json"
    p.write_text(_json.dumps({"format": "seds_opt.model", "format_version": 1, "n_dims": True, "n_components": True,
                              "attractor": [0.0], "priors": [1.0], "means": [[0.0, 0.0]],
                              "covariances": [[[1.0, 0.0], [0.0, 1.0]]]}))
    with pytest.raises(ModelFileError, match="positive integers"):
        load_model(p)
