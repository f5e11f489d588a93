"""Bad-input handling of the timing loop: typed errors that name the argument, state left unchanged."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from seds_opt.analysis.timing_bench import bench_duration_prediction
from seds_opt.catching.grid import default_catching_model
from seds_opt.exceptions import DimensionError
from seds_opt.timing import (
    DurationPredictor,
    TimingConfig,
    TimingController,
    choose_catch_point,
    object_arrival_time,
)

XI = np.array([0.0, 0.4, 0.2, 0.0])


@pytest.fixture(scope="module")
def model():
    return default_catching_model(2)


@pytest.fixture(scope="module")
def predictor(model):
    return DurationPredictor(model, method="numpy")


def _state(ctrl: TimingController) -> dict:
    keys = ("lam", "kp", "kd", "_t_hat_prev", "frozen", "history", "plant_gain0", "last_prediction")
    return copy.deepcopy({k: getattr(ctrl, k) for k in keys})


# ------------------------------------------------------------------------------- controller


@pytest.mark.parametrize("gains", [{}, {"kp": 0.3, "kd": 0.0}], ids=["auto_gains", "given_gains"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_update_rejects_non_finite_target_and_keeps_state(predictor, gains, bad):
    ctrl = TimingController(predictor, TimingConfig(target_time=3.0, **gains))
    before = _state(ctrl)
    with pytest.raises(ValueError, match="target must be finite"):
        ctrl.update(0.0, XI, bad)
    assert _state(ctrl) == before
    # still usable, and exactly as a fresh controller
    fresh = TimingController(predictor, TimingConfig(target_time=3.0, **gains))
    assert ctrl.update(0.0, XI, 3.0) == fresh.update(0.0, XI, 3.0)
    assert np.isfinite(ctrl.lam)


@pytest.mark.parametrize("gains", [{}, {"kp": 0.3, "kd": 0.0}], ids=["auto_gains", "given_gains"])
@pytest.mark.parametrize(("xi", "error", "message"), [
    ([np.nan, 0.4, 0.2, 0.0], ValueError, "xi holds non-finite values"),
    ([0.0, 0.4, np.inf, 0.0], ValueError, "xi holds non-finite values"),
    ([0.0, 0.4, 0.2], DimensionError, "xi must have length 4"),
    (XI.reshape(2, 2), DimensionError, "xi must be a vector"),
], ids=["nan", "inf", "short", "2d"])
def test_update_rejects_bad_state_and_keeps_state(predictor, gains, xi, error, message):
    ctrl = TimingController(predictor, TimingConfig(target_time=3.0, **gains))
    ctrl.update(0.0, XI, 3.0)
    before = _state(ctrl)
    with pytest.raises(error, match=message):
        ctrl.update(0.01, xi, 3.0)
    assert _state(ctrl) == before


def test_update_rejects_non_finite_time(predictor):
    ctrl = TimingController(predictor, TimingConfig(target_time=3.0, kp=0.3, kd=0.0))
    before = _state(ctrl)
    with pytest.raises(ValueError, match="t must be finite"):
        ctrl.update(float("nan"), XI, 3.0)
    assert _state(ctrl) == before


def test_controller_checks_argument_types(predictor):
    with pytest.raises(TypeError, match="config must be a seds_opt.timing.TimingConfig, got str"):
        TimingController(predictor, "cfg")
    with pytest.raises(TypeError, match="predictor must be a seds_opt.timing.DurationPredictor.*got str"):
        TimingController("predictor", TimingConfig(target_time=3.0))

    class RemainingOnly:  # enough for fixed gains, not for automatic ones (they need plant_gain)
        def remaining_time(self, xi, lam):
            return 1.0

    TimingController(RemainingOnly(), TimingConfig(target_time=3.0, kp=0.3, kd=0.0))
    with pytest.raises(TypeError, match="predictor must be .* without plant_gain"):
        TimingController(RemainingOnly(), TimingConfig(target_time=3.0))


# ------------------------------------------------------------------------------- prediction


@pytest.mark.parametrize("method", ["model_time", "remaining_time"])
@pytest.mark.parametrize(("xi", "error", "message"), [
    ([np.nan, 0.4, 0.2, 0.0], ValueError, "xi holds non-finite values"),
    (XI.reshape(2, 2), DimensionError, "xi must be a vector, got shape \\(2, 2\\)"),
    (XI.reshape(1, 4), DimensionError, "xi must be a vector, got shape \\(1, 4\\)"),
    (np.zeros(6), DimensionError, "xi must have length 4, got 6"),
    ("abc", TypeError, "xi must be a numeric vector"),
], ids=["nan", "2x2", "1x4", "long", "str"])
def test_prediction_rejects_bad_state(predictor, method, xi, error, message):
    with pytest.raises(error, match=message):
        getattr(predictor, method)(xi, 1.0)


@pytest.mark.parametrize("method", ["model_time", "remaining_time"])
@pytest.mark.parametrize("lam", [0.0, -1.0, float("nan"), float("inf")])
def test_prediction_rejects_bad_scaling(predictor, method, lam):
    with pytest.raises(ValueError, match="lam must be finite and > 0"):
        getattr(predictor, method)(XI, lam)


def test_prediction_valid_inputs_unchanged(predictor):
    s = predictor.model_time(XI, 1.0)
    assert 0.0 < s < predictor.horizon
    assert predictor.model_time(list(XI)) == s  # any 1-D sequence
    assert predictor.remaining_time(XI, 2.0) == pytest.approx(predictor.model_time(XI, 2.0) / 2.0)


@pytest.mark.parametrize(("rel_step", "message"), [
    (0.0, "rel_step must be finite and > 0"),
    (-0.02, "rel_step must be finite and > 0"),
    (float("nan"), "rel_step must be finite and > 0"),
    (1.0, "rel_step must be < 1"),
])
def test_plant_gain_rejects_bad_rel_step(predictor, rel_step, message):
    with pytest.raises(ValueError, match=message):
        predictor.plant_gain(XI, 1.0, rel_step=rel_step)


def test_plant_gain_rejects_bad_scaling(predictor):
    with pytest.raises(ValueError, match="lam must be finite and > 0"):
        predictor.plant_gain(XI, 0.0)


# ------------------------------------------------------------------------------- configuration


@pytest.mark.parametrize(("value", "error", "message"), [
    ("3", TypeError, "target_time must be a real number, got '3'"),
    (True, TypeError, "target_time must be a real number, got True"),
    (np.bool_(True), TypeError, "target_time must be a real number"),
    ([3.0], TypeError, "target_time must be a real number"),
    (float("nan"), ValueError, "target_time must be finite and > 0, got nan"),
    (float("inf"), ValueError, "target_time must be finite and > 0, got inf"),
    (0.0, ValueError, "target_time must be finite and > 0, got 0.0"),
    (-1.0, ValueError, "target_time must be finite and > 0, got -1.0"),
], ids=["str", "bool", "np_bool", "list", "nan", "inf", "zero", "negative"])
def test_config_rejects_bad_target_time(value, error, message):
    with pytest.raises(error, match=message):
        TimingConfig(target_time=value)


@pytest.mark.parametrize(("value", "error", "message"), [
    ((), DimensionError, "target_position must have at least one coordinate"),
    ([], DimensionError, "target_position must have at least one coordinate"),
    (0.5, DimensionError, "target_position must be a sequence of coordinates, got the scalar 0.5"),
    (np.float64(0.5), DimensionError, "target_position must be a sequence of coordinates"),
    ([[0.6, 0.4]], DimensionError, "target_position must be a vector"),
    ((0.6, np.nan), ValueError, "target_position holds non-finite values"),
    (("a", "b"), TypeError, "target_position must be a numeric vector"),
], ids=["empty_tuple", "empty_list", "scalar", "np_scalar", "2d", "nan", "str"])
def test_config_rejects_bad_target_position(value, error, message):
    with pytest.raises(error, match=message):
        TimingConfig(target_position=value)


@pytest.mark.parametrize(("kwargs", "error", "message"), [
    ({"kp": -0.1}, ValueError, "kp must be > 0 \\(the loop is unstable for kp <= 0"),
    ({"kp": 0.0}, ValueError, "kp must be > 0"),
    ({"kp": float("nan")}, ValueError, "kp must be finite"),
    ({"kp": True}, TypeError, "kp must be a real number"),
    ({"kp": "0.3"}, TypeError, "kp must be a real number"),
    ({"kd": float("nan")}, ValueError, "kd must be finite"),
    ({"kd": float("-inf")}, ValueError, "kd must be finite"),
    ({"kd": "0"}, TypeError, "kd must be a real number"),
    ({"step": 100.0, "horizon": 1.0}, ValueError, "step \\(100.0\\) must not exceed horizon \\(1.0\\)"),
], ids=["kp_negative", "kp_zero", "kp_nan", "kp_bool", "kp_str", "kd_nan", "kd_inf", "kd_str", "step_gt_horizon"])
def test_config_rejects_bad_gains_and_steps(kwargs, error, message):
    with pytest.raises(error, match=message):
        TimingConfig(target_time=3.0, **kwargs)


def test_config_valid_inputs_unchanged():
    cfg = TimingConfig(target_time=3, kp=np.float32(0.5), kd=-0.2)  # negative kd is stable for g kd > -1
    assert cfg.target_time == 3.0 and isinstance(cfg.target_time, float)
    assert cfg.kp == 0.5 and cfg.kd == -0.2
    assert TimingConfig(target_time=3.0) == TimingConfig(target_time=3)
    assert TimingConfig(target_position=[0.6, 0.4]).target_position == (0.6, 0.4)
    assert TimingConfig(target_position=np.array([0.6])).target_position == (0.6,)
    assert TimingConfig(target_time=1.0, step=1.0, horizon=1.0).step == 1.0  # step == horizon is allowed
    assert TimingConfig(target_time=1.0, kp=None, kd=None).kp is None


# ------------------------------------------------------------------------------- catch points


@pytest.mark.parametrize(("bounds", "error", "message"), [
    ((3.0, 0.25), ValueError, "lambda_bounds must satisfy lambda_min <= lambda_max, got \\(3.0, 0.25\\)"),
    ((0.0, 3.0), ValueError, "lambda_bounds\\[0\\] \\(lambda_min\\) must be finite and > 0"),
    ((0.25, float("nan")), ValueError, "lambda_bounds\\[1\\] \\(lambda_max\\) must be finite and > 0"),
    (3.0, TypeError, "lambda_bounds must be a pair"),
    ((0.25, 1.0, 3.0), TypeError, "lambda_bounds must be a pair"),
], ids=["reversed", "zero", "nan", "scalar", "triple"])
def test_choose_catch_point_rejects_bad_lambda_bounds(predictor, bounds, error, message):
    with pytest.raises(error, match=message):
        choose_catch_point(predictor, XI, [0.0, 0.4], [0.2, 0.0], workspace_radius=1.0, lambda_bounds=bounds)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"horizon": -1.0}, "horizon must be finite and > 0"),
    ({"horizon": 0.0}, "horizon must be finite and > 0"),
    ({"resolution": 0.0}, "resolution must be finite and > 0"),
])
def test_choose_catch_point_rejects_bad_search_window(predictor, kwargs, message):
    with pytest.raises(ValueError, match=message):
        choose_catch_point(predictor, XI, [0.0, 0.4], [0.2, 0.0], workspace_radius=1.0, **kwargs)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"horizon": -1.0}, "horizon must be finite and > 0, got -1.0"),
    ({"horizon": float("nan")}, "horizon must be finite and > 0"),
    ({"resolution": 0.0}, "resolution must be finite and > 0"),
    ({"resolution": -0.01}, "resolution must be finite and > 0"),
])
def test_object_arrival_time_rejects_bad_search_window(kwargs, message):
    with pytest.raises(ValueError, match=message):
        object_arrival_time([0.0, 0.4], [0.2, 0.0], [0.6, 0.4], **kwargs)


def test_catch_point_valid_inputs_unchanged(predictor):
    tau, miss = object_arrival_time([0.0, 0.4], [0.2, 0.0], [0.6, 0.4])
    assert tau == pytest.approx(3.0, abs=1e-9) and miss == pytest.approx(0.0, abs=1e-9)
    out = choose_catch_point(predictor, XI, [0.0, 0.4], [0.2, 0.0], workspace_radius=1.0, lambda_bounds=[0.25, 3])
    lo, hi = out.feasible_window
    assert 0.0 < lo < hi


# ------------------------------------------------------------------------------- benchmark (CLI bench timing)


@pytest.mark.parametrize(("kwargs", "error", "message"), [
    ({"n_states": 0}, ValueError, "n_states must be >= 1, got 0"),
    ({"n_states": 2.5}, TypeError, "n_states must be an integer"),
    ({"repeats": 0}, ValueError, "repeats must be >= 1, got 0"),
    ({"repeats": True}, TypeError, "repeats must be an integer"),
    ({"step": -1.0}, ValueError, "step must be finite and > 0, got -1.0"),
    ({"step": 0.0}, ValueError, "step must be finite and > 0"),
    ({"step": float("nan")}, ValueError, "step must be finite and > 0"),
    ({"reference": [1.0, 2.0]}, ValueError, "reference must have length 20, got 2"),
    ({"reference": [float("nan")] * 20}, ValueError, "reference holds non-finite values"),
    ({"reference": [-1.0] * 20}, ValueError, "reference must hold durations >= 0"),
], ids=["n_zero", "n_float", "repeats_zero", "repeats_bool", "step_negative", "step_zero", "step_nan",
        "reference_length", "reference_nan", "reference_negative"])
def test_bench_duration_prediction_rejects_bad_arguments(model, kwargs, error, message):
    with pytest.raises(error, match=message):
        bench_duration_prediction(model, **kwargs)


def test_the_reference_durations_in_pieces_are_the_whole_reference(model):
    from seds_opt.analysis.timing_bench import benchmark_states, prediction_reference
    from seds_opt.analysis.timing_report import REFERENCE_PIECES, TimingStudyConfig, timing_study_task

    states = benchmark_states(model, n_states=6, seed=3)
    whole = prediction_reference(model, states)
    assert whole.shape == (6,) and np.all(whole > 0)
    pieces = [prediction_reference(model, piece) for piece in np.array_split(states, 3)]
    np.testing.assert_array_equal(np.concatenate(pieces), whole)
    # the study's tasks split the benchmark's own states the same way
    cfg = TimingStudyConfig()
    first = timing_study_task(("prediction_reference", model, cfg, 0))
    own = np.array_split(benchmark_states(model), REFERENCE_PIECES)[0]
    np.testing.assert_array_equal(first, prediction_reference(model, own))


def test_the_numpy_back_end_is_timed_on_few_states_but_its_error_is_over_all(model):
    from seds_opt.analysis.timing_bench import benchmark_states, prediction_reference

    reference = prediction_reference(model, benchmark_states(model, n_states=8))
    bench = bench_duration_prediction(model, n_states=8, repeats=1, reference=reference)
    numpy_row, casadi_row = bench.methods["numpy"], bench.methods["casadi"]
    assert numpy_row.n_states == 3 and casadi_row.n_states == 8
    # the same RK4 on the same grid: over the same (all) states the two back-ends err alike
    assert numpy_row.max_abs_error_ms == pytest.approx(casadi_row.max_abs_error_ms, abs=1e-6)
    assert numpy_row.median_abs_error_ms == pytest.approx(casadi_row.median_abs_error_ms, abs=1e-6)


def test_the_prediction_benchmark_runs_on_a_3d_model():
    # it built 2-D starts whatever the model, and a 3-D model's benchmark broke on the broadcast
    from seds_opt.analysis.timing_bench import benchmark_states

    model = default_catching_model(3)
    states = benchmark_states(model, n_states=50)
    assert states.shape == (50, 6)
    np.testing.assert_allclose(np.median(states[:, :3], axis=0), [0.0, 0.4, 0.0], atol=0.1)
    assert np.all(np.abs(states[:, :3] - [0.0, 0.4, 0.0]) <= 0.3)
    bench = bench_duration_prediction(model, n_states=2, repeats=1)
    assert all(np.isfinite(m.ms_per_prediction) for m in bench.methods.values())
