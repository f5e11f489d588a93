"""Files and interrupts a user can trust: no command destroys data, no read hangs, Ctrl-C means stop.

Every case checks the exit code, the message, and that no existing file changed (byte-compared) or
was left half-written.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seds_opt import SEDS, DSModel, load_model
from seds_opt._io import atomic_write, check_distinct_paths, staged_outputs, write_text
from seds_opt.catching.grid import default_catching_model
from seds_opt.cli import main
from seds_opt.exceptions import (
    DemonstrationError,
    FileConflictError,
    FileTooLargeError,
    InputFileError,
    InputFileNotFoundError,
    InvalidTypeError,
    InvalidValueError,
    ModelFileError,
    OutputFileError,
    SEDSError,
)

SEDS_OPT = [sys.executable, "-m", "seds_opt.cli"]


@pytest.fixture(scope="module")
def model() -> DSModel:
    return default_catching_model(2)


@pytest.fixture
def model_file(tmp_path, model) -> Path:
    return model.save(tmp_path / "m.json")


@pytest.fixture
def demo_files(tmp_path):
    """The same three exponential demonstrations as .csv and .npz."""
    t = np.linspace(0, 6, 120)
    demos = [np.column_stack([s, 0.5 * s]) * (np.exp(-t) - np.exp(-t[-1]))[:, None] for s in (1.0, -2.0, 3.0)]
    rows = np.vstack([np.column_stack([np.full(t.size, i), t, p]) for i, p in enumerate(demos)])
    csv = tmp_path / "d.csv"
    np.savetxt(csv, rows, delimiter=",", header="demo,t,x_0,x_1", comments="")
    npz = tmp_path / "d.npz"
    np.savez(npz, **{f"pos_{i}": p for i, p in enumerate(demos)}, **{f"t_{i}": t for i in range(3)})
    return csv, npz


def snapshot(*paths) -> dict:
    return {Path(p): Path(p).read_bytes() for p in paths}


def assert_unchanged(before: dict) -> None:
    for path, data in before.items():
        assert path.read_bytes() == data, f"{path} changed"


def no_temp_files(folder) -> bool:
    return not [p for p in Path(folder).rglob(".*.tmp")]


def one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


# ------------------------------------------------------------------ 1. outputs that are inputs
def test_fit_refuses_to_overwrite_its_demonstrations(demo_files, capsys):
    csv, npz = demo_files
    before = snapshot(csv, npz)
    assert main(["fit", "--demos", str(csv), "--out", str(csv)]) == 2
    line = one_line(capsys.readouterr().err)
    assert "--out" in line and "is the input --demos" in line and "[seds]" not in line
    assert main(["fit", "--demos", str(npz), "--out", str(csv.parent / "x.json"), "--mat", str(npz)]) == 2
    assert "--mat" in one_line(capsys.readouterr().err)
    assert_unchanged(before)
    assert not (csv.parent / "x.json").exists()


@pytest.mark.parametrize("second", ["--json", "--mat"])
def test_fit_refuses_two_outputs_in_one_file(tmp_path, capsys, second):
    target = tmp_path / "m.json"
    target.write_text("precious\n")
    before = snapshot(target)
    t0 = time.perf_counter()
    assert main(["fit", "--lasa", "Angle", "--out", str(target), second, str(target)]) == 2
    assert time.perf_counter() - t0 < 2.0  # refused before any work (a fit takes seconds)
    line = one_line(capsys.readouterr().err)
    assert f"{second} '{target}' is also --out" in line
    assert_unchanged(before)


def test_analyze_refuses_to_write_its_summary_over_the_model(model_file, capsys):
    before = snapshot(model_file)
    assert main(["analyze", str(model_file), "--json", str(model_file)]) == 2
    assert "is the input MODEL" in one_line(capsys.readouterr().err)
    assert_unchanged(before)
    # the same file through a symbolic link and a hard link
    link = model_file.parent / "link.json"
    link.symlink_to(model_file)
    hard = model_file.parent / "hard.json"
    os.link(model_file, hard)
    for alias in (link, hard):
        assert main(["analyze", str(model_file), "--json", str(alias)]) == 2
        assert "is the input MODEL" in capsys.readouterr().err
    assert_unchanged(before)


def test_an_output_inside_a_report_folder_under_a_report_name_is_refused(model_file, tmp_path, capsys):
    report_dir = tmp_path / "rep"
    assert main(["analyze", str(model_file), "--report", str(report_dir), "--json", str(report_dir / "report.md")]) == 2
    assert "--json" in one_line(capsys.readouterr().err)
    # a model stored in the report folder under the report's name is an input, not an output
    inside = tmp_path / "cat" / "catching.json"
    inside.parent.mkdir()
    inside.write_bytes(model_file.read_bytes())
    before = snapshot(inside)
    assert main(["catching-report", "--model", str(inside), "--out", str(inside.parent)]) == 2
    assert "is the input --model" in one_line(capsys.readouterr().err)
    assert_unchanged(before)


def test_distinct_paths_api():
    check_distinct_paths({"--in": "a.json"}, {"--out": "b.json", "--json": "-", "--mat": None})
    with pytest.raises(FileConflictError, match="--out './a.json' is the input --in 'a.json'"):
        check_distinct_paths({"--in": "a.json"}, {"--out": "./a.json"})
    with pytest.raises(FileConflictError, match="--b 'x' is also --a"):
        check_distinct_paths({}, {"--a": "x", "--b": "x"})


def test_a_write_over_a_protected_input_is_refused_even_deep_in_the_library(model_file, model):
    from seds_opt._io import protect_inputs

    before = snapshot(model_file)
    with protect_inputs([model_file]), pytest.raises(FileConflictError, match="it is an input"):
        model.save(model_file)
    assert_unchanged(before)


def test_two_writes_of_one_file_in_one_command_are_a_conflict(tmp_path):
    target = tmp_path / "x.txt"
    target.write_text("old")
    with pytest.raises(FileConflictError, match="same file"), staged_outputs():
        write_text(target, "one")
        write_text(target, "two")
    assert target.read_text() == "old" and no_temp_files(tmp_path)


# ------------------------------------------------------------------ 2. atomic saves
def test_a_failed_save_leaves_the_old_file(tmp_path, model, monkeypatch):
    path = model.save(tmp_path / "m.json")
    before = snapshot(path)

    def fail(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="No space left"):
        model.save(path)
    with pytest.raises(OSError, match="No space left"):
        model.export_mat(tmp_path / "m.mat")
    assert_unchanged(before)
    assert not (tmp_path / "m.mat").exists() and no_temp_files(tmp_path)


def test_an_exception_while_writing_leaves_the_old_file(tmp_path):
    target = tmp_path / "r.md"
    target.write_text("old report\n")
    with pytest.raises(RuntimeError, match="boom"), atomic_write(target) as fh:
        fh.write(b"half of a new rep")
        raise RuntimeError("boom")
    assert target.read_text() == "old report\n" and no_temp_files(tmp_path)


def test_a_save_keeps_the_permissions_and_follows_a_link(tmp_path, model):
    real = model.save(tmp_path / "real.json")
    os.chmod(real, 0o640)
    link = tmp_path / "link.json"
    link.symlink_to(real)
    model.save(link)
    assert link.is_symlink() and load_model(link).n_components == model.n_components
    assert (real.stat().st_mode & 0o777) == 0o640


def test_an_output_that_is_a_device_or_fifo_is_refused(tmp_path, model):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(OutputFileError, match="FIFO"):
        model.save(fifo)
    with pytest.raises(OutputFileError, match="character device"):
        write_text("/dev/null", "x")
    assert Path("/dev/null").is_char_device()


_SAVER = """
import sys
from seds_opt.catching.grid import default_catching_model
m = default_catching_model(int(sys.argv[2]))
for _ in range(int(sys.argv[3])):
    m.save(sys.argv[1])
"""


def test_concurrent_saves_to_one_path_leave_whole_models(tmp_path):
    """Two processes save different models (2-D and 3-D) to one path; every read in between is whole."""
    path = tmp_path / "shared.json"
    default_catching_model(2).save(path)
    n_saves = 150
    procs = [subprocess.Popen([sys.executable, "-c", _SAVER, str(path), str(d), str(n_saves)]) for d in (2, 3)]
    reads, dims = 0, set()
    while any(p.poll() is None for p in procs) or reads < 50:
        m = load_model(path)  # raises ModelFileError on an empty or partial file
        dims.add(m.n_dims)
        reads += 1
    assert all(p.wait() == 0 for p in procs)
    assert dims <= {4, 6} and reads >= 50
    assert load_model(path).n_dims in (4, 6) and no_temp_files(tmp_path)


# ------------------------------------------------------------------ 3. interrupts
def _fit_command(tmp_path):
    return SEDS_OPT + ["fit", "--lasa", "GShape", "--out", str(tmp_path / "m.json"), "--mat",
                       str(tmp_path / "m.mat"), "--json", str(tmp_path / "s.json")]


def _interrupt_after(tmp_path, marker: str | None, sig=signal.SIGINT, delay: float = 0.0):
    """Run a real fit, send ``sig`` when its output shows ``marker`` (+ ``delay``); return (code, seconds, output)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # a shell starts background jobs with SIGINT ignored, and Python keeps an inherited SIG_IGN:
    # give the child the default disposition a command typed at a terminal has
    proc = subprocess.Popen(_fit_command(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    seen = []
    try:
        for line in proc.stdout:
            seen.append(line)
            if marker is None or marker in line:
                break
        time.sleep(delay)
        t0 = time.perf_counter()
        proc.send_signal(sig)
        rest = proc.stdout.read()
        code = proc.wait(timeout=30)
        elapsed = time.perf_counter() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    return code, elapsed, "".join(seen) + rest


@pytest.mark.parametrize(("marker", "delay"), [
    ("EM start", 0.0),            # building the NLP / gains-only stage
    ("gains-only stage", 0.1),    # inside IPOPT's coarse stage (0.4 s long here)
    ("coarse stage", 0.0),        # building the full-data NLP
    ("initialisation", 0.3),      # inside the final IPOPT solve
])
def test_sigint_stops_a_real_fit_within_2_s_and_writes_nothing(tmp_path, marker, delay):
    code, elapsed, err = _interrupt_after(tmp_path, marker, delay=delay)
    assert code == 130, err
    assert elapsed < 2.0
    assert err.strip().splitlines()[-1] == "seds-opt: interrupted (SIGINT); nothing was written"
    assert "Traceback" not in err and "SolverError" not in err
    assert not any(tmp_path.iterdir()), list(tmp_path.iterdir())
    if marker == "gains-only stage":  # the 0.1 s after the log line puts it well inside the solve
        # the signal arrived inside IPOPT (CasADi reports it there) and still stopped the program
        assert "KeyboardInterruptException" in err and "coarse stage" not in err


def test_sigterm_stops_a_real_fit_with_143(tmp_path):
    code, elapsed, err = _interrupt_after(tmp_path, "gains-only stage", sig=signal.SIGTERM)
    assert code == 143 and elapsed < 2.0, err
    assert err.strip().splitlines()[-1] == "seds-opt: interrupted (SIGTERM); nothing was written"
    assert not any(tmp_path.iterdir())


def test_keyboard_interrupt_propagates_out_of_fit_from_inside_ipopt(monkeypatch):
    """API: Ctrl-C during a solve is a KeyboardInterrupt, not a SolverError, and the fit goes no further."""
    import threading

    import seds_opt.seds.problem as problem

    calls = []
    original = problem.SEDSProblem.solve

    def solve(self, *args, **kwargs):
        calls.append(kwargs.get("fix_gating", False))
        if len(calls) == 2:  # the coarse stage: interrupt it while IPOPT iterates
            threading.Timer(0.02, os.kill, (os.getpid(), signal.SIGINT)).start()
        return original(self, *args, **kwargs)

    monkeypatch.setattr(problem.SEDSProblem, "solve", solve)
    from seds_opt.data.lasa import lasa_demonstrations

    d = lasa_demonstrations("GShape", [0, 1, 2, 3], subsample=1)
    est = SEDS(6, attractor=d.attractor)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # also where SIGINT was inherited ignored
    try:
        with pytest.raises(KeyboardInterrupt):
            est.fit(d.X + d.attractor, d.X_dot)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert len(calls) == 2  # the final solve never started
    assert not hasattr(est, "model_")


def test_an_interrupted_bench_lasa_keeps_and_names_the_finished_shapes(tmp_path, monkeypatch, capsys):
    import seds_opt.analysis.lasa_bench as bench

    original = bench.evaluate_model
    fits = []

    def evaluate(est, *args, **kwargs):
        fits.append(1)
        if len(fits) == 2:  # the second shape
            raise KeyboardInterrupt
        return original(est, *args, **kwargs)

    monkeypatch.setattr(bench, "evaluate_model", evaluate)
    out = tmp_path / "lasa"
    # serial (--workers 1): the patched evaluate_model lives in this process only
    code = main(["bench", "lasa", "--shapes", "Line", "Angle", "--K", "2", "--no-peer", "--no-figures", "--quiet",
                 "--workers", "1", "--out", str(out), "--json", str(tmp_path / "r.json")])
    assert code == 130
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "interrupted (SIGINT); kept the 1 file(s) finished before it" in line and "Line.json" in line
    assert sorted(p.name for p in out.rglob("*") if p.is_file()) == ["Line.json"]
    assert not (tmp_path / "r.json").exists() and no_temp_files(tmp_path)


def test_an_interrupted_command_keeps_the_old_outputs(tmp_path, monkeypatch, capsys, model_file):
    import seds_opt.analysis.stability as stability

    summary = tmp_path / "s.json"
    summary.write_text("old summary\n")
    report = tmp_path / "rep"
    before = snapshot(summary)
    original = stability.write_report

    def write_then_interrupt(*args, **kwargs):
        original(*args, **kwargs)  # the report is written (staged) ...
        raise KeyboardInterrupt   # ... and Ctrl-C comes before the summary

    monkeypatch.setattr(stability, "write_report", write_then_interrupt)
    assert main(["analyze", str(model_file), "--samples", "200", "--rollouts", "4", "--report", str(report),
                 "--json", str(summary)]) == 130
    assert "nothing was written" in capsys.readouterr().err
    assert_unchanged(before)
    assert not report.exists() or not any(p.is_file() for p in report.rglob("*"))


# ------------------------------------------------------------------ 4. reads that never end
def test_a_model_path_linking_to_dev_zero_is_refused_at_once(tmp_path, capsys):
    link = tmp_path / "zero.json"
    link.symlink_to("/dev/zero")
    with pytest.raises(InputFileError, match="character device, not a regular file"):
        load_model(link)
    t0 = time.perf_counter()
    assert main(["analyze", str(link)]) == 1
    assert time.perf_counter() - t0 < 1.0
    assert "InputFileError" in one_line(capsys.readouterr().err)


def test_a_fifo_without_writer_does_not_block(tmp_path, capsys):
    fifo = tmp_path / "m.json"
    os.mkfifo(fifo)
    cmd = SEDS_OPT + ["analyze", str(fifo)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and "FIFO (named pipe), not a regular file" in done.stderr
    from seds_opt.catching.demonstrations import load_demonstrations
    from seds_opt.data.files import load_position_demonstrations

    npz = tmp_path / "d.npz"
    os.mkfifo(npz)
    for reader in (load_demonstrations, load_position_demonstrations):
        with pytest.raises(InputFileError, match="FIFO"):
            reader(npz)


def test_large_files_are_refused_before_they_are_read(tmp_path, capsys):
    big = tmp_path / "big.json"
    with open(big, "wb") as fh:  # 50 MB, sparse: nothing is read if the size is checked first
        fh.truncate(50 * 2**20)
    t0 = time.perf_counter()
    with pytest.raises(FileTooLargeError, match="50.0 MiB, above the limit of 16.0 MiB"):
        load_model(big)
    assert main(["analyze", str(big)]) == 1
    assert time.perf_counter() - t0 < 1.0
    assert "FileTooLargeError" in one_line(capsys.readouterr().err)
    # the limit is an option: above it the file is read (and here refused for what it holds)
    assert main(["analyze", str(big), "--max-file-mb", "64"]) == 1
    assert "ModelFileError" in one_line(capsys.readouterr().err)  # read, then refused as not valid JSON
    with pytest.raises(ModelFileError):
        load_model(big, max_bytes=None)


def test_an_npz_that_unpacks_beyond_the_limit_is_refused(tmp_path):
    from seds_opt.data.files import load_position_demonstrations

    bomb = tmp_path / "d.npz"
    np.savez_compressed(bomb, pos_0=np.zeros((3_000_000, 2)), t_0=np.zeros(3_000_000))  # 72 MB of zeros
    assert bomb.stat().st_size < 2**20
    with pytest.raises(FileTooLargeError, match="unpack to"):
        load_position_demonstrations(bomb, max_bytes=16 * 2**20)


@pytest.mark.parametrize(("field", "value", "message"), [
    ("n_components", 10**6, "n_components = 1000000 is above the limit of 256 components"),
    ("n_dims", 10**5, "n_dims = 100000 is above the limit of 64 state dimensions"),
])
def test_absurd_sizes_are_refused_with_the_field_named(tmp_path, field, value, message):
    data = default_catching_model(2).to_dict()
    data[field] = value
    path = tmp_path / "m.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ModelFileError, match=message):
        load_model(path)


# ------------------------------------------------------------------ 5. the library's own error types
def test_deeply_nested_json_is_a_model_file_error_naming_the_file(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ModelFileError, match="deep.json: JSON nested too deeply"):
        load_model(path)
    data = default_catching_model(2).to_dict()
    data["priors"] = [[[[[[0.5]]]]]]
    path.write_text(json.dumps(data))
    with pytest.raises(ModelFileError, match="deep.json: 'priors'"):
        load_model(path)


def test_bad_paths_give_the_library_errors(tmp_path):
    with pytest.raises(InputFileNotFoundError, match="does not exist") as info:
        load_model(tmp_path / "missing.json")
    assert isinstance(info.value, FileNotFoundError) and isinstance(info.value, SEDSError)
    with pytest.raises(InputFileError, match="is a folder") as info:
        load_model(tmp_path)
    assert isinstance(info.value, OSError)
    with pytest.raises(InputFileError, match="is a folder"):
        DSModel.from_mat(tmp_path)


@settings(max_examples=25, deadline=None)
@given(row=st.integers(0, 59), col=st.integers(0, 1), bad=st.sampled_from([np.nan, np.inf, -np.inf]),
       which=st.sampled_from(["X", "X_dot"]))
def test_non_finite_inputs_are_seds_errors(row, col, bad, which):
    t = np.linspace(0, 4, 60)
    X = np.column_stack([np.exp(-t), 2 * np.exp(-t)])
    arrays = {"X": X.copy(), "X_dot": -X}
    arrays[which][row, col] = bad
    with pytest.raises(SEDSError, match=f"{which} holds a non-finite value at row {row}, column {col}") as info:
        SEDS(1).fit(arrays["X"], arrays["X_dot"])
    assert isinstance(info.value, ValueError)


def test_library_errors_are_seds_errors_and_builtins():
    from seds_opt._validation import check_finite, check_positive

    for call, builtin in ((lambda: check_finite(float("nan"), "x"), ValueError),
                          (lambda: check_positive(-1, "x"), ValueError),
                          (lambda: check_finite("3", "x"), TypeError),
                          (lambda: default_catching_model(2).predict([[np.nan] * 4]), ValueError)):
        with pytest.raises(SEDSError) as info:
            call()
        assert isinstance(info.value, builtin)


# ------------------------------------------------------------------ 6. nothing accepted silently
def test_complex_and_boolean_arrays_are_refused_by_fit():
    X = np.ones((10, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning on the way
        with pytest.raises(InvalidTypeError, match="X must hold real numbers, got complex values"):
            SEDS(1).fit(X.astype(complex), X)
        with pytest.raises(InvalidTypeError, match="X_dot must hold real numbers, got booleans"):
            SEDS(1).fit(X, X.astype(bool))


@settings(max_examples=40, deadline=None)
@given(exponent=st.floats(0, 308), signs=st.tuples(*[st.sampled_from([-1.0, 1.0])] * 4))
def test_predict_far_away_is_exact_or_a_typed_error_never_nan(exponent, signs):
    model = default_catching_model(2)
    x = np.asarray(signs) * 10.0**exponent * np.array([1.0, 0.5, 0.3, 0.2])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning
        try:
            v = model.predict(x[None])
        except InvalidValueError as exc:
            assert "beyond the float64 range" in str(exc) and exponent > 300
            return
    assert np.all(np.isfinite(v))
    # far away the gates are fixed: the velocity is linear in the state, so halving x halves v
    if exponent > 20:
        np.testing.assert_allclose(model.predict(0.5 * x[None]), 0.5 * v, rtol=1e-9)


def test_smooth_zero_is_refused_like_an_even_window(demo_files, capsys, tmp_path):
    csv, _ = demo_files
    for window in ("0", "4", "3"):
        assert main(["fit", "--demos", str(csv), "--smooth", window, "--out", str(tmp_path / "m.json")]) == 2
        line = one_line(capsys.readouterr().err)
        assert f"--smooth must be an odd window of at least 5 samples (cubic Savitzky-Golay), got {window}" in line
    assert not (tmp_path / "m.json").exists()


def test_a_huge_object_start_names_the_flag(capsys):
    assert main(["catch", "--object-start", "1e308,1e308"]) == 2
    assert "--object-start 1e+308,1e+308: components must be within +-1e+06" in one_line(capsys.readouterr().err)
    assert main(["catch", "--object-velocity", "inf,0"]) == 2
    assert "argument --object-velocity: expected finite numbers" in one_line(capsys.readouterr().err)


# ------------------------------------------------------------------ 7. defaults outside the committed reports
def test_report_commands_default_to_results():
    from seds_opt.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["bench", "lasa"]).out == "results/lasa"
    assert parser.parse_args(["timing-report"]).out == "results/timing"
    assert parser.parse_args(["catching-report"]).out == "results/catching"
    assert parser.parse_args(["figure", "1"]).out == "results/catching"


def test_bench_lasa_in_a_clone_leaves_the_committed_report_alone(tmp_path, monkeypatch, capsys):
    committed = tmp_path / "analysis" / "lasa" / "lasa_benchmark.md"
    committed.parent.mkdir(parents=True)
    committed.write_text("# the committed 26-shape table\n")
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "lasa", "--shapes", "Line", "--K", "2", "--no-peer", "--no-figures", "--quiet"]) == 0
    assert committed.read_text() == "# the committed 26-shape table\n"
    written = (tmp_path / "results" / "lasa" / "lasa_benchmark.md").read_text()
    assert "Generated by `seds-opt bench lasa --shapes Line --K 2 --no-peer --no-figures --quiet`" in written


def test_reports_name_the_folder_actually_used(tmp_path):
    from seds_opt.sim.experiments import write_report

    result = json.loads((Path(__file__).parent.parent / "analysis" / "katana" / "katana.json").read_text())
    path = write_report(result, tmp_path / "elsewhere" / "katana.md")
    text = path.read_text()
    assert f"--out {tmp_path / 'elsewhere'}" in text and "--out analysis/katana" not in text


# ------------------------------------------------------------------ 8. negative numbers as users type them
def test_vector_options_accept_a_leading_minus(capsys):
    assert main(["catch", "--object-velocity", "-0.2,0.1", "--object-start", "-0.1,0.4", "--t-max", "2",
                 "--json", "-"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["catcher"] == "seds"
    assert main(["catch", "--object-velocity", "-0.2,0.1", "--accel", "-1e-3", "--law", "accelerate",
                 "--t-max", "1", "--json", "-"]) == 0
    capsys.readouterr()
    # the equals form keeps working, and a real option after a vector flag is still an option
    assert main(["catch", "--object-velocity=-0.2,0.1", "--t-max", "1", "--json", "-"]) == 0
    capsys.readouterr()
    assert main(["catch", "--object-velocity", "--baseline"]) == 2
    assert "expected one argument" in capsys.readouterr().err


# ------------------------------------------------------------------ 9. exit codes
def test_usage_errors_are_one_line_and_exit_2():
    done = subprocess.run(SEDS_OPT + ["fit", "--no-such-flag"], capture_output=True, text=True)
    assert done.returncode == 2
    assert one_line(done.stderr).startswith("seds-opt fit: error: ")
    done = subprocess.run(SEDS_OPT + ["fit", "--lasa", "Line", "--K", "0", "--out", "x.json"], capture_output=True,
                          text=True)
    assert done.returncode == 2 and "usage:" not in done.stderr
    assert one_line(done.stderr).startswith("seds-opt fit: error: argument --K: --K must be >= 1")


def test_version(capsys):
    from seds_opt import __version__

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"seds-opt {__version__}"


def test_bugs_show_their_traceback_and_library_errors_do_not(monkeypatch, capsys, tmp_path):
    import seds_opt.cli as cli

    def bug(args):
        raise TypeError("a bug in seds_opt")

    monkeypatch.setattr(cli, "cmd_bench_gmr", bug)  # the parser binds the command when main builds it
    with pytest.raises(TypeError, match="a bug in seds_opt"):
        main(["bench", "gmr", "--n", "10"])
    assert main(["analyze", str(tmp_path / "missing.json")]) == 1
    assert one_line(capsys.readouterr().err).startswith("seds-opt: error: InputFileNotFoundError: model file")


def test_demonstration_file_errors_are_demonstration_or_file_errors(tmp_path):
    from seds_opt.data.files import load_position_demonstrations

    bad = tmp_path / "d.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(DemonstrationError, match="not a readable .npz file"):
        load_position_demonstrations(bad)
    with pytest.raises(InputFileNotFoundError):
        load_position_demonstrations(tmp_path / "none.csv")
