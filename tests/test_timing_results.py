"""Result types of the timing analysis: ``to_dict`` round trips, and a report whose prose follows its config."""

from __future__ import annotations

import json
import math
from dataclasses import fields, replace

import numpy as np
import pytest

from seds_opt.analysis.timing_bench import MethodTiming, PredictionBenchmark
from seds_opt.analysis.timing_experiments import (
    FIG4_CATCHER,
    FIG4_NOISY,
    FIG4_START,
    FIG4_VELOCITY,
    GainPairResult,
    SmallSignalResult,
    small_signal_gain_pair,
)
from seds_opt.analysis.timing_loop import (
    CriticalGain,
    LoopMargins,
    OperatingPoint,
    critical_gain,
    loop_margins,
    operating_point,
)
from seds_opt.analysis.timing_report import (
    TimingStudy,
    TimingStudyConfig,
    run_timing_study,
    timing_report_markdown,
)
from seds_opt.catching.grid import default_catching_model
from seds_opt.exceptions import InvalidValueError
from seds_opt.timing import DurationPredictor


@pytest.fixture(scope="module")
def model():
    return default_catching_model(2)


def _strict_round_trip(d: dict) -> dict:
    """``d`` through strict JSON (raises on NaN/inf or a non-JSON value) and back."""
    return json.loads(json.dumps(d, allow_nan=False))


def _keys(obj, rename=None) -> list[str]:
    rename = rename or {}
    return [rename.get(f.name, f.name) for f in fields(obj)]


def test_loop_results_round_trip_through_strict_json(model):
    g = 2.7
    m = loop_margins(g, 1.0 / g, 0.0)
    assert isinstance(m, LoopMargins)
    back = _strict_round_trip(m.to_dict())
    assert list(back) == _keys(m) and back["gain_margin"] == pytest.approx(m.gain_margin)
    c = critical_gain(g, 0.3)
    assert isinstance(c, CriticalGain) and _strict_round_trip(c.to_dict()) == pytest.approx(c.to_dict())
    # for a negative ray there is no analytic bound: NaN becomes null, it is never written as NaN
    negative = critical_gain(g, -0.5)
    assert math.isnan(negative.analytic) and negative.to_dict()["analytic"] is None
    pred, xi0 = DurationPredictor(model), np.r_[FIG4_START, FIG4_VELOCITY]
    op = operating_point(pred, xi0, 0.0, 0.8 * pred.remaining_time(xi0))  # earlier than unmodified
    assert isinstance(op, OperatingPoint) and not op.saturated and op.lambda_star > 1.0
    assert _strict_round_trip(op.to_dict()) == op.to_dict()
    with pytest.raises(AttributeError):  # frozen
        op.g_star = 0.0


def test_gain_pair_result_round_trips_and_drops_traces(model):
    out = small_signal_gain_pair(model, 0.6, 0.3, n_periods=12)
    assert isinstance(out, SmallSignalResult) and isinstance(out, GainPairResult)
    d = _strict_round_trip(out.to_dict())
    assert list(d) == _keys(out, {"lam": "lambda"})  # declaration order, lam under "lambda"
    assert list(d)[-2:] == ["target_time", "offset"]
    assert d["lambda"] == pytest.approx(out.lam.tolist()) and len(d["t"]) == out.t.size
    # finite where a value is always defined; rho_sim may be NaN, and is then null
    for key in ("kp", "kd", "g_star", "lambda_star", "rho_linear", "rho_linear_start", "window", "target_time"):
        assert d[key] is not None and math.isfinite(d[key]), key
    assert d["rho_sim"] is None or math.isfinite(d["rho_sim"])
    assert d["catch_time"] is None and math.isnan(out.catch_time)  # the run stops before the catch
    short = out.to_dict(traces=False)
    assert not {"error", "lambda", "t"} & set(short) and set(short) < set(d)


def test_prediction_benchmark_round_trips():
    row = MethodTiming(ms_per_prediction=0.2, n_states=3, max_abs_error_ms=0.5, median_abs_error_ms=0.1,
                       ratio_to_fastest=1.0)
    b = PredictionBenchmark(model_dims=4, n_components=4, step=0.02, mean_predicted_time_s=3.0,
                            max_predicted_time_s=4.0, methods={"numpy": row}, build_s={"c": "unavailable: no cc"},
                            fastest="numpy", auto_method="numpy", auto_ms_per_prediction=0.2, requirement_ms=1.0,
                            meets_requirement=True, speedup_auto_vs_generic=float("inf"), timing="best of 1")
    d = _strict_round_trip(b.to_dict())
    assert d["methods"]["numpy"] == row.to_dict() and d["speedup_auto_vs_generic"] is None


def test_study_config_is_validated():
    with pytest.raises(InvalidValueError, match="loop_target must be one of targets"):
        TimingStudyConfig(targets=(2.5,), loop_target=3.0)
    with pytest.raises(InvalidValueError, match="noisy.accel_window"):
        TimingStudyConfig(noisy=replace(FIG4_NOISY, accel_window=None))


@pytest.fixture(scope="module")
def tiny_study(model):
    # a 10 ms step and one run per table keep this to seconds; the noise differs from the default
    catcher = replace(FIG4_CATCHER, dt=0.01)
    noisy = replace(FIG4_NOISY, dt=0.01, noise_position=0.003, noise_velocity=0.015, latency=0.03)
    config = TimingStudyConfig(catcher=catcher, noisy=noisy, targets=(3.0,), seeds=(1,), speeds=(0.2,),
                               braking_seeds=(0,), gain_pairs=(("deadbeat at g*", 1.0, 0.0),
                                                               ("outside: kP too large", 3.2, 0.0)),
                               critical_ratios=(0.0,), hard_targets=False)
    return run_timing_study(model, config, bench=False)


def test_study_to_dict_is_strict_json(tiny_study):
    assert isinstance(tiny_study, TimingStudy)
    d = _strict_round_trip(tiny_study.to_dict())
    assert [r["case"] for r in d["fig4_catch_time"]] == ["unmodified", "T = 3 s"]
    assert [p["name"] for p in d["gain_pairs"]] == ["deadbeat at g*", "outside: kP too large"]
    assert [p["name"] for p in d["small_signal"]] == ["outside: kP too large"]  # deadbeat has no rate
    assert d["g_star"] == pytest.approx(tiny_study.g_star) and "prediction_benchmark" not in d
    assert not any("lambda" in p for p in d["gain_pairs"])  # no per-period traces in the report's JSON


def test_report_prose_takes_its_numbers_from_the_config(tiny_study):
    text = timing_report_markdown(tiny_study)
    # the tiny config's step, noise, latency and seed, not the default 1 ms, 2 mm, 1 cm/s, 20 ms, seeds 0-4
    assert "first sample of the 10 ms simulation" in text and "quantised to 10 ms" in text
    assert "With measurement noise (3 mm, 1.5 cm/s per 10 ms sample) and 30 ms latency, seed 1" in text
    assert "2 mm" not in text and "20 ms latency" not in text and "seeds 0-4" not in text
    # thresholds and tracker limit from the CatcherConfig, the λ bound from DEFAULT_LAMBDA_BOUNDS
    assert "|Δx| < 1 cm and |Δẋ| < 2 cm/s" in text and "3 from far away: 20 m/s² limit" in text
    # the computed numbers appear as the study holds them
    assert f"g* = {tiny_study.g_star:.3f} s" in text
    assert "Targets near and beyond the λ bounds" not in text  # hard targets were not run


def test_a_timing_figure_task_refuses_an_unknown_figure():
    from seds_opt.analysis.timing_report import timing_figure_task

    with pytest.raises(InvalidValueError, match="figure must be one of"):
        timing_figure_task(("fig9.png", None))


def test_every_timing_figure_has_a_drawing_cost_for_the_order_of_its_tasks():
    from seds_opt.analysis.timing_report import _FIGURE_SECONDS, TIMING_FIGURES

    assert set(_FIGURE_SECONDS) == set(TIMING_FIGURES)


def test_the_noisy_runs_take_the_kalman_estimator(model, tiny_study):
    config = TimingStudyConfig.with_estimator("kalman", 3e-3)
    assert config.noisy.estimator == "kalman" and config.noisy.process_noise == 3e-3
    assert config.catcher == TimingStudyConfig().catcher  # the noise-free runs have no estimate to choose
    noisy = replace(tiny_study.config.noisy, estimator="kalman", process_noise=3e-3)
    study = run_timing_study(model, replace(tiny_study.config, noisy=noisy), bench=False)
    d = _strict_round_trip(study.to_dict())
    assert d["noisy_estimator"] == {"estimator": "kalman", "process_noise": 3e-3, "accel_window": 0.2}
    assert "Object estimate: Kalman filter (constant acceleration, white-jerk density 0.003 m²/s⁵)" in \
        timing_report_markdown(study)
    # the default "auto" is stated as what it resolved to for the model
    auto = "Kalman filter (constant acceleration, white-jerk density 0.001 m²/s⁵)" \
        if model.structure == "second_order" else "sliding window (acceleration over 0.2 s)"
    assert f"Object estimate: {auto}" in timing_report_markdown(tiny_study)
    # the estimate changes the noisy catches, and only them
    assert d["fig4_catch_time"] == _strict_round_trip(tiny_study.to_dict())["fig4_catch_time"]
    assert [r.catch_time for r in study.noisy] != [r.catch_time for r in tiny_study.noisy]


def test_timing_report_cli_refuses_a_density_without_the_kalman_filter(tmp_path, capsys):
    from seds_opt.cli import main

    assert main(["timing-report", "--estimator", "window", "--process-noise", "0.001", "--out", str(tmp_path)]) == 2
    assert "--process-noise" in capsys.readouterr().err
    assert main(["timing-report", "--estimator", "kalman", "--process-noise", "0", "--out", str(tmp_path)]) == 2
    assert "--process-noise: must be a finite density > 0" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing written
