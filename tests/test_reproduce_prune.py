"""A re-run of a ``reproduce`` part into the same folder removes the files its previous run wrote and it did not."""

from __future__ import annotations

import json

from seds_opt._io import staged_outputs, write_text
from seds_opt.reproduce import WRITTEN_LIST, _commit


def _run_part(folder, names):
    with staged_outputs():
        for name in names:
            write_text(folder / name, f"{name}\n")
        _commit(folder)


def test_a_rerun_deletes_only_the_files_its_previous_run_wrote_and_it_did_not(tmp_path):
    part = tmp_path / "katana"
    _run_part(part, ["katana.json", "katana_1.png", "figs/old.png"])
    assert json.loads((part / WRITTEN_LIST).read_text())["files"] == ["figs/old.png", "katana.json", "katana_1.png"]
    (part / "mine.txt").write_text("the user's own file\n")
    _run_part(part, ["katana.json", "katana_1_seed0.png"])
    assert sorted(p.relative_to(part).as_posix() for p in part.rglob("*")) == [
        WRITTEN_LIST, "katana.json", "katana_1_seed0.png", "mine.txt"]  # figs/ emptied and removed
    assert json.loads((part / WRITTEN_LIST).read_text())["files"] == ["katana.json", "katana_1_seed0.png"]


def test_a_broken_or_hostile_list_deletes_nothing_outside_the_folder(tmp_path):
    part, outside = tmp_path / "timing", tmp_path / "keep.txt"
    outside.write_text("x\n")
    part.mkdir()
    (part / WRITTEN_LIST).write_text(json.dumps({"files": ["../keep.txt", str(outside), 3, "gone.png"]}))
    _run_part(part, ["timing.json"])
    assert outside.read_text() == "x\n"
    (part / WRITTEN_LIST).write_text("not json")
    _run_part(part, ["timing.json"])
    assert (part / "timing.json").exists()


def test_files_written_outside_a_stage_are_never_pruned(tmp_path):
    part = tmp_path / "lasa"
    _run_part(part, ["a.png", "b.png"])
    write_text(part / "a.png", "direct\n")  # no stage: the run's own files are not known
    _commit(part)
    assert (part / "b.png").exists()


def test_files_another_part_committed_first_are_still_this_run_s_and_stay(tmp_path):
    # Parts run at the same time; a commit of another part's (or a commit of everything) may rename a
    # folder's files into place before the folder's own _commit: they are still this run's, listed, kept.
    part = tmp_path / "stability" / "catching_2d"
    _run_part(part, ["report.md", "phase_01.png"])
    with staged_outputs() as stage:
        write_text(part / "report.md", "again\n")
        write_text(part / "phase_01.png", "again\n")
        stage.commit()  # everything staged so far, as a part that commits all would
        _commit(part)
    assert (part / "report.md").read_text() == "again\n" and (part / "phase_01.png").exists()
    assert json.loads((part / WRITTEN_LIST).read_text())["files"] == ["phase_01.png", "report.md"]
