"""Closed-loop catching simulation: the cascade (certified reference + tracker) reaches rendezvous."""

from __future__ import annotations

from importlib.resources import files

import numpy as np
import pytest

from seds_opt import load_model
from seds_opt.catching.simulation import LAWS, CatcherConfig, ObjectLaw, simulate_catch
from seds_opt.certify import certify


@pytest.fixture(scope="module")
def model():
    return load_model(files("seds_opt") / "resources" / "catching_2d.json")


def test_shipped_model_is_a_certified_relative_state_model(model):
    from seds_opt.catching.grid import SHIPPED_STRUCTURES, default_catching_model

    # the 2-D default is the kinematically consistent K 12 closing design, certified with its learned P
    assert model.n_dims == 4 and model.n_components == 12 and model.structure == SHIPPED_STRUCTURES[2]
    cert = certify(model)
    assert cert.passed and cert.structure == "second_order" and cert.consistency_residual <= 1e-12
    # the earlier first-order default stays shipped and certified
    first = default_catching_model(2, "first_order")
    assert first.structure == "first_order" and first.n_components == 4 and certify(first).passed
    assert default_catching_model(3).structure == SHIPPED_STRUCTURES[3] == "first_order"
    assert default_catching_model(3, "first_order").n_components == default_catching_model(3).n_components
    with pytest.raises(ValueError, match="no second-order catching model is shipped for 3-D"):
        default_catching_model(3, "second_order")
    with pytest.raises(ValueError, match="structure"):
        default_catching_model(2, "third_order")
    with pytest.raises(ValueError, match="2-D and 3-D"):
        default_catching_model(4)


@pytest.mark.parametrize("law", LAWS)
def test_every_object_law_ends_in_rendezvous_without_noise(model, law):
    r = simulate_catch(model, [0.0, 0.4], [0.2, 0.0], law=ObjectLaw(law, turn_time=1.0, turn_velocity=(0.0, -0.2)))
    assert r.rendezvous, law
    assert r.final_position_error < 1e-3 and r.final_velocity_error < 1e-3
    # the object really followed its law
    if law == "rest":
        assert np.allclose(r.object[-1], r.object[1])
    if law in ("brake", "uphill"):
        assert r.object_speed < 0.2


def test_tracker_follows_the_reference(model):
    r = simulate_catch(model, [0.1, 0.5], [0.15, 0.05])
    # desired catcher = object - reference position; the tracking error decays
    err = np.linalg.norm(r.object - r.reference[:, :2] - r.catcher, axis=1)
    assert err[-1] < 1e-6 and err.max() < 0.05


def test_noise_and_latency_still_converge_close(model):
    cfg = CatcherConfig(noise_position=0.001, noise_velocity=0.005, latency=0.02, seed=3)
    r = simulate_catch(model, [0.0, 0.4], [0.2, 0.0], config=cfg)
    assert r.final_position_error < 0.01


def test_bad_arguments(model):
    with pytest.raises(ValueError, match="law must be one of"):
        ObjectLaw("fly")
    with pytest.raises(ValueError, match="state dimension 4 is not 2 x the space dimension 3"):
        simulate_catch(model, [0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match="dt must be"):
        CatcherConfig(dt=0)
    with pytest.raises(TypeError, match="DSModel, a seds_opt.catching.Controller or None"):
        simulate_catch("model", [0, 0], [0, 0])


def test_scenario_grid_reports_both_catchers(model):
    from seds_opt.catching.grid import run_scenario_grid

    out = run_scenario_grid(model, speeds=(0.2,), n_directions=2, laws=("constant", "accelerate"))
    assert out.n_scenarios == 4
    assert out.seds.rendezvous == 4
    # the position-only baseline lags a moving object (v / gain = 6.7 cm): no rendezvous, no contact
    assert out.baseline.rendezvous < out.seds.rendezvous
    base = out.baseline.median_contact_speed_ratio
    assert base is None or out.seds.median_contact_speed_ratio < base


def test_check_catching_model_refuses_other_states_and_warns_for_uncertified(model):
    import warnings

    from seds_opt.catching.grid import check_catching_model
    from seds_opt.exceptions import UncertifiedModelWarning
    from seds_opt.gmm import GMM
    from seds_opt.model import DSModel

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_catching_model(model) is model  # certified: no warning
    lasa = DSModel(GMM([1.0], np.zeros((1, 4)), np.eye(4)[None]), np.zeros(2))
    with pytest.raises(ValueError, match="4 \\(2-D\\) or 6 \\(3-D\\) dimensions, this model has 2"):
        check_catching_model(lasa, "m.json")
    with pytest.raises(TypeError, match="must be a DSModel"):
        check_catching_model("m.json")
    # an unstable gain A = I (cov [[S, S A^T], [A S, A S A^T + I]])
    S = np.eye(4)
    unstable = DSModel(GMM([1.0], np.zeros((1, 8)), np.block([[S, S], [S, 2 * S]])[None]), np.zeros(4))
    with pytest.warns(UncertifiedModelWarning, match="m.json is not certified stable"):
        assert check_catching_model(unstable, "m.json") is unstable
