"""The LASA benchmark end to end on one shape, with the gmr peer."""

from __future__ import annotations

import json

import numpy as np
import pytest

from seds_opt.analysis.lasa_bench import LasaBenchConfig, run_lasa_benchmark
from seds_opt.model import load_model


@pytest.fixture(scope="module")
def line_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("lasa")
    return run_lasa_benchmark(LasaBenchConfig(shapes=("Line",), figures=False), out_dir=out, progress=False), out


def test_one_shape_report_is_complete_and_certified(line_report):
    report, out = line_report
    (row,) = report["shapes"]
    seds, gmr = row["seds"], row["gmr"]
    assert seds["ok"] and seds["certificate"]["passed"] and seds["certificate"]["max_sym_eigenvalue"] < 0
    assert seds["train"]["n_starts"] == 4 and seds["test"]["n_starts"] == 3
    # every SEDS reproduction ends within 1 mm
    assert seds["train"]["converged"] + seds["test"]["converged"] == 7
    tol = LasaBenchConfig().converge_tol
    for method in (seds, gmr):
        for split in ("train", "test"):
            r = method[split]
            # the count agrees with the final distances (taken where the event solver met tol, up to round-off)
            assert (r["converged"] == r["n_starts"]) == (r["final_distance_max"] <= tol * (1 + 1e-9)), (split, r)
    S, G = report["summary"]["seds"], report["summary"]["gmr"]
    assert S["certificates_passed"] == S["runs"] == 1 and S["converged_within_1mm"] == 7
    assert G["converged_within_1mm"] == gmr["train"]["converged"] + gmr["test"]["converged"]
    written = json.loads((out / "lasa_benchmark.json").read_text())
    assert written["summary"]["seds"]["test_edot_mean"] == pytest.approx(S["test_edot_mean"])
    assert "| Line | 6 |" in (out / "lasa_benchmark.md").read_text()
    model = load_model(out / "models" / "Line.json")
    assert model.metadata["lasa_shape"] == "Line" and model.n_components == 6


def test_seds_direction_error_never_beats_its_floor(line_report):
    report, _ = line_report
    (row,) = report["shapes"]
    for split in ("train", "test"):
        floor = row["edot_floor"][split]
        assert 0 <= floor <= row["seds"][split]["edot"]
    F = report["summary"]["edot_floor"]
    assert F["test_mean"] == pytest.approx(row["edot_floor"]["test"])
    assert np.isfinite(F["train_mean"])


def test_a_finished_shape_commits_its_own_files_only(tmp_path):
    # Inside `reproduce` the other parts' staged files are theirs to commit (their pruning lists them).
    from seds_opt._io import staged_outputs, write_text

    other = tmp_path / "catching" / "catching.json"
    with staged_outputs() as stage:
        write_text(other, "{}\n")
        run_lasa_benchmark(LasaBenchConfig(shapes=("Line",), figures=False), out_dir=tmp_path / "lasa", progress=False)
        assert (tmp_path / "lasa" / "models" / "Line.json").exists()  # committed as soon as the shape finished
        assert not other.exists()
        stage.commit()
    assert other.exists()
