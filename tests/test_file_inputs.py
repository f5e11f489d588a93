"""Bad input files: demonstration CSV/.npz files, JSON models and toolbox .mat models.

Every malformed file raises a typed error whose message names the file, the column/array/variable
and what is wrong; valid files load as before.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from scipy.io import loadmat, savemat

from seds_opt.catching.demonstrations import load_demonstrations, save_demonstrations
from seds_opt.data.files import load_position_demonstrations
from seds_opt.exceptions import DemonstrationError, ModelFileError
from seds_opt.model import DSModel, load_model

T = np.linspace(0.0, 0.4, 5)
POS = np.column_stack([1.0 - T, 2.0 - 2.0 * T])


def _csv(path, header, ids, n_cols):
    lines = [header]
    for i in ids:
        for k, tk in enumerate(T):
            lines.append(",".join([str(i), repr(float(tk))] + [repr(float(k + j)) for j in range(n_cols)]))
    path.write_text("\n".join(lines) + "\n")
    return path


# (loader, header, number of value columns): the fit loader and the catching loader share read_demo_csv
CSV_LOADERS = {
    "fit": (load_position_demonstrations, "demo,t,x_0,x_1", 2),
    "catching": (load_demonstrations, "demo,t,c_0,o_0", 2),
}


def _where(path) -> str:
    return re.escape(str(path))


# ------------------------------------------------------------------------------ demonstration CSV
@pytest.mark.parametrize("loader", sorted(CSV_LOADERS))
def test_csv_fractional_demo_ids_are_rejected(tmp_path, loader):
    load, header, n = CSV_LOADERS[loader]
    path = _csv(tmp_path / "frac.csv", header, ["0", "0.3", "0.6"], n)  # int() would merge all three into demo 0
    with pytest.raises(DemonstrationError, match=_where(path) + r".*column 'demo' must hold integer demo ids, "
                                                               r"got 0\.3 in data row 6"):
        load(path)


@pytest.mark.parametrize("loader", sorted(CSV_LOADERS))
@pytest.mark.parametrize("bad", ["nan", "inf"])
def test_csv_non_finite_demo_id_is_rejected(tmp_path, loader, bad):
    load, header, n = CSV_LOADERS[loader]
    path = _csv(tmp_path / "nan.csv", header, ["0", bad], n)
    with pytest.raises(DemonstrationError, match=_where(path) + rf".*column 'demo' .*got {bad} in data row 6"):
        load(path)


@pytest.mark.parametrize("loader", sorted(CSV_LOADERS))
def test_csv_integer_ids_written_as_floats_still_load(tmp_path, loader):
    load, header, n = CSV_LOADERS[loader]
    path = _csv(tmp_path / "ok.csv", header, ["2.0", "0", "1e0"], n)
    out = load(path)
    assert len(out if loader == "catching" else out[0]) == 3


def test_csv_not_utf8_names_the_file(tmp_path):
    path = tmp_path / "latin1.csv"
    path.write_bytes("démo,t,x_0\n".encode("latin-1"))
    with pytest.raises(DemonstrationError, match=_where(path) + ": not a UTF-8 text file"):
        load_position_demonstrations(path)


# ------------------------------------------------------------------------------ position .npz
@pytest.mark.parametrize(("extra", "ignored"), [
    ({"pos_2": POS, "t_2": T}, "['pos_2', 't_2']"),  # a gap: no pos_1
    ({"t_1": T}, "['t_1']"),  # times without positions
    ({"pos_1": POS, "t_1": T, "pos_10": POS, "t_10": T, "pos_3": POS}, "['pos_3', 'pos_10', 't_10']"),
])
def test_npz_arrays_after_a_gap_are_not_silently_ignored(tmp_path, extra, ignored):
    path = tmp_path / "gap.npz"
    np.savez(path, pos_0=POS, t_0=T, **extra)
    with pytest.raises(DemonstrationError, match=_where(path) + ": arrays " + re.escape(ignored) + " would be ignored"):
        load_position_demonstrations(path)


def test_npz_contiguous_demos_and_unrelated_arrays_still_load(tmp_path):
    path = tmp_path / "ok.npz"
    np.savez(path, pos_0=POS, t_0=T, pos_1=2 * POS, t_1=T.astype(np.float32), notes=np.array("free text"))
    positions, times = load_position_demonstrations(path)
    assert len(positions) == len(times) == 2
    np.testing.assert_array_equal(positions[1], 2 * POS)
    assert times[1].dtype == float


@pytest.mark.parametrize(("key", "value", "message"), [
    ("pos_0", np.array([["a", "b"]] * 5), r"array 'pos_0' must hold real numbers, got dtype <U1"),
    ("t_0", np.array([True] * 5), r"array 't_0' must hold real numbers, got dtype bool"),
    ("pos_0", np.array([POS, POS[:2]], dtype=object), r"array 'pos_0' cannot be read without pickle"),
])
def test_npz_non_numeric_arrays_name_file_and_array(tmp_path, key, value, message):
    path = tmp_path / "dtype.npz"
    np.savez(path, allow_pickle=True, **{"pos_0": POS, "t_0": T, key: value})
    with pytest.raises(DemonstrationError, match=_where(path) + ": " + message):
        load_position_demonstrations(path)


# ------------------------------------------------------------------------------ catching .npz
def _catch_npz(path, meta=None, **arrays):
    meta = {"format": "seds_opt.catch_demos", "format_version": 1, "n_demos": 1, "n_dims": 2, **(meta or {})}
    base = {"t_0": T, "catcher_0": POS, "object_0": POS + 1.0}
    np.savez(path, allow_pickle=True, meta=np.array(json.dumps(meta)), **{**base, **arrays})
    return path


def test_catching_npz_object_array_names_file_and_array(tmp_path):
    path = _catch_npz(tmp_path / "obj.npz", catcher_0=np.array([POS, POS[:2]], dtype=object))
    with pytest.raises(DemonstrationError, match=_where(path) + ": array 'catcher_0' cannot be read without pickle"):
        load_demonstrations(path)


def test_catching_npz_demos_beyond_n_demos_are_not_silently_ignored(tmp_path):
    path = _catch_npz(tmp_path / "extra.npz", t_1=T, catcher_1=POS, object_1=POS)
    with pytest.raises(DemonstrationError, match=_where(path) + r": arrays \['catcher_1', 'object_1', 't_1'\] would "
                                                               r"be ignored: 'meta' says n_demos = 1"):
        load_demonstrations(path)


@pytest.mark.parametrize(("meta", "message"), [
    ({"format_version": True}, "expected format 'seds_opt.catch_demos' version 1, got .* version True"),
    ({"format_version": 1.0}, "expected format 'seds_opt.catch_demos' version 1, got .* version 1.0"),
    ({"n_demos": True}, "'n_demos' must be a positive integer, got True"),
])
def test_catching_npz_meta_numbers_must_be_integers(tmp_path, meta, message):
    path = _catch_npz(tmp_path / "meta.npz", meta)
    with pytest.raises(DemonstrationError, match=_where(path) + ": " + message):
        load_demonstrations(path)


def test_catching_npz_meta_must_be_a_json_object_string(tmp_path):
    path = tmp_path / "meta.npz"
    np.savez(path, meta=np.arange(3.0), t_0=T, catcher_0=POS, object_0=POS)
    with pytest.raises(DemonstrationError, match=_where(path) + ": 'meta' must be a JSON string"):
        load_demonstrations(path)
    np.savez(path, meta=np.array("[1, 2]"), t_0=T, catcher_0=POS, object_0=POS)
    with pytest.raises(DemonstrationError, match=_where(path) + ": 'meta' must be a JSON object, got list"):
        load_demonstrations(path)


def test_catching_npz_written_by_save_still_loads(tmp_path):
    from seds_opt.catching.demonstrations import CatchDemonstration

    demos = [CatchDemonstration(T, POS, POS + k) for k in range(12)]  # two-digit indices
    back = load_demonstrations(save_demonstrations(tmp_path / "d.npz", demos))
    assert len(back) == 12
    np.testing.assert_array_equal(back[11].object, POS + 11)


# ------------------------------------------------------------------------------ JSON models
@pytest.fixture
def model_dict(ds_model):
    return ds_model([[[-1.0, 0.5], [-0.5, -2.0]], [[-2.0, 0.0], [0.0, -1.0]]], [[1.0, 1.0], [-1.0, 0.0]],
                    [0.5, 0.5], priors=[0.4, 0.6]).to_dict()


def test_load_model_not_utf8_names_the_file(tmp_path):
    path = tmp_path / "latin1.json"
    path.write_bytes(b'{"format": "seds_opt.model", "note": "caf\xe9"}')
    with pytest.raises(ModelFileError, match=_where(path) + ": not a UTF-8 text file"):
        load_model(path)


@pytest.mark.parametrize(("version", "shown"), [(True, "true"), (1.0, "1.0"), ("1", '"1"')])
def test_load_model_format_version_must_be_an_int(tmp_path, model_dict, version, shown):
    path = tmp_path / "m.json"
    path.write_text(json.dumps({**model_dict, "format_version": version}))  # true == 1.0 == 1 in Python
    with pytest.raises(ModelFileError, match=_where(path) + r": unsupported format_version .*reads versions 1, 2, 3, "
                                             r"integers \(got JSON " + re.escape(shown) + r"\)"):
        load_model(path)


@pytest.mark.parametrize(("key", "edit", "found"), [
    ("priors", lambda v: [True, False], r"true at priors\[0\]"),
    ("attractor", lambda v: [v[0], False], r"false at attractor\[1\]"),
    ("means", lambda v: [v[0], [v[1][0], "0.5", *v[1][2:]]], r"\"0.5\" at means\[1\]\[1\]"),
    ("covariances", lambda v: [v[0], [v[1][0], [True, *v[1][1][1:]], *v[1][2:]]],
     r"true at covariances\[1\]\[1\]\[0\]"),
])
def test_load_model_rejects_booleans_and_strings_in_arrays(tmp_path, model_dict, key, edit, found):
    path = tmp_path / "m.json"
    path.write_text(json.dumps({**model_dict, key: edit(model_dict[key])}))
    with pytest.raises(ModelFileError, match=_where(path) + f": '{key}' must be a \\(nested\\) list of numbers, got "
                                             + found):
        load_model(path)


def test_load_model_valid_file_with_integer_entries_still_loads(tmp_path, model_dict):
    path = tmp_path / "m.json"
    path.write_text(json.dumps({**model_dict, "attractor": [0, 1]}))  # JSON ints are numbers
    np.testing.assert_array_equal(load_model(path).attractor, [0.0, 1.0])


# ------------------------------------------------------------------------------ toolbox .mat models
@pytest.fixture
def mat_vars(model_dict, tmp_path):
    path = DSModel.from_dict(model_dict).export_mat(tmp_path / "good.mat")
    return {k: v for k, v in loadmat(path).items() if not k.startswith("__")}


def _cell(*items):
    cell = np.empty((1, len(items)), dtype=object)
    for i, item in enumerate(items):
        cell[0, i] = item
    return cell


@pytest.mark.parametrize(("key", "value", "message"), [
    ("Priors", "abc", r"variable 'Priors' must be a numeric \(double\) array, got text \['abc'\]"),
    ("xT", "ab", r"variable 'xT' must be a numeric \(double\) array, got text \['ab'\]"),
    ("Mu", np.array([[1 + 2j, 0.0]] * 4), r"variable 'Mu' must be a numeric \(double\) array, got dtype complex128"),
    ("Sigma", _cell(np.eye(4), np.eye(4)), r"variable 'Sigma' must be a numeric \(double\) array, got a cell array"),
    ("Sigma", {"a": 1.0}, r"variable 'Sigma' must be a numeric \(double\) array, got a struct"),
    ("Mu", np.full((4, 2), np.nan), r"variable 'Mu' holds non-finite values"),
    ("xT", np.zeros((3, 1)),
     r"xT must hold the 2 coordinates of the target \(Mu has 2d = 4 rows\), got shape \(3, 1\)"),
])
def test_from_mat_bad_variables_name_file_and_variable(tmp_path, mat_vars, key, value, message):
    path = tmp_path / "bad.mat"
    savemat(path, {**mat_vars, key: value})
    with pytest.raises(ModelFileError, match=_where(path) + ": " + message):
        DSModel.from_mat(path)


def test_from_mat_attractor_argument_overrides_a_bad_xT(tmp_path, mat_vars):
    path = tmp_path / "m.mat"
    savemat(path, {**mat_vars, "xT": np.zeros((3, 1)), "Priors": np.array([[1, 0]], dtype=np.int64)})
    model = DSModel.from_mat(path, attractor=[1.0, 2.0])  # integer Priors are numbers too
    np.testing.assert_array_equal(model.attractor, [1.0, 2.0])
    np.testing.assert_allclose(model.gmm.priors, [1.0, 0.0])
