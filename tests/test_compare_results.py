"""scripts/compare_results.py: the diff of two result folders that the reproduce checks rely on."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location("compare_results",
                                               Path(__file__).parents[1] / "scripts" / "compare_results.py")
compare_results = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(compare_results)


def _write(root: Path, name: str, data) -> None:
    (root / name).parent.mkdir(parents=True, exist_ok=True)
    (root / name).write_text(json.dumps(data))


def test_numbers_paths_and_timings_are_told_apart(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _write(a, "x/r.json", {"rmse": 1.0, "fit_time": 0.3, "rows": [{"ms_per_frame": 2.0, "n": 3}], "out": f"{a}/f.png",
                           "nan": float("nan")})
    _write(b, "x/r.json", {"rmse": 1.0 + 1e-9, "fit_time": 0.5, "rows": [{"ms_per_frame": 2.5, "n": 3}],
                           "out": f"{b}/f.png", "nan": float("nan")})
    _write(a, "only_a.json", {})
    out = compare_results.compare(a, b)
    assert [d["path"] for d in out["differences"]] == ["x/r.json.rmse"]
    assert out["differences"][0]["relative"] == pytest.approx(1e-9, rel=1e-3)
    assert {d["path"] for d in out["timing_differences"]} == {"x/r.json.fit_time", "x/r.json.rows[0].ms_per_frame"}
    assert out["only_before"] == ["only_a.json"] and out["only_after"] == []
    # within a tolerance the numbers agree
    assert compare_results.compare(a, b, rtol=1e-6)["n_differences"] == 0
    assert compare_results.main([str(a), str(b), "--rtol", "1e-6"]) == 1  # a file is only on one side
    assert compare_results.main([str(a), str(tmp_path / "missing")]) == 2
