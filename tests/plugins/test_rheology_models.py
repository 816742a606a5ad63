"""Built-in rheology models and the six-wall parameter recovery of nonlocal-kk."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from granlab.core.engine.registry import Registry, make_plugin_manager
from granlab.core.rheology.fitting import FitOptions, fit_model, fit_models, predict_with
from granlab.core.stages import ExperimentProfiles
from granlab.plugins.rheology_model import BouzidGradient, KimKamrin, LocalRheology, NonlocalKK
from granlab.plugins.rheology_model.figures import (
    collapse_figure,
    mu_of_i_figure,
    speed_profiles_figure,
)
from granlab.plugins.rheology_model.inputs import profile_inputs
from granlab.plugins.rheology_model.synthetic import synthetic_walls

TRUTH = {"A": 0.5, "b": 1.9, "mu_s": 0.38}


@pytest.fixture(scope="module")
def walls():
    return synthetic_walls(TRUTH, seed=3)


@pytest.fixture(scope="module")
def kk_fit(walls):
    return fit_model(NonlocalKK(), walls[0], FitOptions())


def test_builtins_register():
    pm = make_plugin_manager(load_entry_points=False,
        default_plugins=(
            "granlab.plugins.rheology_model",
        ))
    names = Registry(pm).names("rheology_model")
    assert {"nonlocal-kk", "local", "kim-kamrin", "bouzid"} <= set(names)


def test_six_wall_recovery_within_5_percent_and_intervals_cover(kk_fit):
    assert kk_fit.success and kk_fit.N == 120 and kk_fit.k == 3
    for name, truth in TRUTH.items():
        value = kk_fit.params[name]
        lo, hi = kk_fit.ci[name]
        assert abs(value / truth - 1) < 0.05, (name, value)
        assert lo < truth < hi, (name, lo, hi)
        assert hi - lo < 0.2 * truth  # informative, not just wide
    assert kk_fit.ci_method == "sandwich"


def test_predictions_at_truth_reproduce_the_noise_free_profiles(walls):
    profiles, truths = walls
    pred = predict_with(NonlocalKK(), TRUTH, profiles)
    for data, truth in zip(profiles, truths):
        p = pred[pred["experiment"] == data.name]
        # differences come only from the noisy wall data (slip, wall g, mu)
        assert np.max(np.abs(np.log(p["v_theta"].to_numpy() / truth["v_theta"]))) < 0.15
        assert {"g", "gamma_dot", "mu", "I"} <= set(p.columns)


def test_local_model_fails_in_the_creeping_region(walls, kk_fit):
    loc = fit_model(LocalRheology(), walls[0], FitOptions(ci_method="none"))
    assert loc.N == kk_fit.N
    assert loc.aic > kk_fit.aic + 100
    assert loc.rmse_log_v > 3 * kk_fit.rmse_log_v
    # below mu_s the local model has no shear: the speed is a rigid rotation with the slip
    data = walls[0][0]
    p = LocalRheology().predict(loc.params, data)
    creeping = data.measured["mu"].to_numpy() < loc.params["mu_s"] - 0.02
    w = (p["v_theta"] / p["r"]).to_numpy()[creeping]
    assert creeping.sum() > 3 and np.allclose(w, w[-1], rtol=1e-6)


def test_zero_flux_and_smoothing_options_change_the_solve(walls):
    data = walls[0][3]
    base = NonlocalKK().predict(TRUTH, data)
    zf = NonlocalKK({"wall_bc": "zero_flux"}).predict(TRUTH, data)
    sm = NonlocalKK({"smooth_mu_d": 1.0}).predict(TRUTH, data)
    assert not np.allclose(base["g"], zf["g"], rtol=1e-3)
    assert not np.allclose(base["mu"], sm["mu"], rtol=1e-4)
    assert np.all(np.isfinite(sm["v_theta"])) and np.all(sm["v_theta"] > 0)


def test_profiles_are_prepared_once_and_a_changed_copy_is_solved_anew(walls):
    data = walls[0][3]
    model = NonlocalKK()
    base = model.predict(TRUTH, data)
    inputs = profile_inputs(data, model.options)
    assert profile_inputs(data, model.options) is inputs  # kept on the profiles
    assert not inputs.mu_bins.flags.writeable  # shared by every solve: read-only
    meas = data.measured.copy()
    meas["mu"] = meas["mu"] * 1.05
    changed = model.predict(TRUTH, replace(data, measured=meas))
    assert not np.allclose(changed["v_theta"], base["v_theta"], rtol=1e-4)
    np.testing.assert_array_equal(model.predict(TRUTH, data)["v_theta"], base["v_theta"])


def _bouzid_walls(seed=0):
    profiles, _ = synthetic_walls(TRUTH, seed=seed)
    truth = {"mu_s": 0.38, "b": 1.9, "nu": 0.5}
    rng = np.random.default_rng(seed)
    out = []
    model = BouzidGradient({"n_nodes": 401})
    for data in profiles[::2]:
        pred = model.predict(truth, data)
        v = pred["v_theta"].to_numpy() * np.exp(0.03 * rng.standard_normal(len(pred)))
        vel = data.velocity.assign(v_theta=v, v_sem=0.03 * v)
        out.append(ExperimentProfiles(data.name, vel, data.measured, None, data.inner_radius_m,
                                      data.outer_radius_m, data.diameter_m,
                                      data.areal_density_kg_m2, data.v_slip_m_s, 0.011))
    return out, truth


def test_bouzid_recovers_its_own_parameters():
    data, truth = _bouzid_walls()
    res = fit_model(BouzidGradient({"n_nodes": 401}), data,
                    FitOptions(ci_method="none", n_starts=1))
    assert res.success
    for name, value in truth.items():
        assert abs(res.params[name] / value - 1) < 0.1, (name, res.params[name])


def _theta_walls(p=0.125, a=0.9, n=0.12, seed=0):
    rng = np.random.default_rng(seed)
    profiles, _ = synthetic_walls(TRUTH, seed=seed)
    out = []
    for k, data in enumerate(profiles):
        m = data.measured.copy()
        i_num = np.geomspace(1e-5, 1e-2, len(m))
        theta = 1e-4 * (3.0**k) * np.geomspace(1, 30, len(m))  # walls differ in temperature
        m["I"], m["theta_T"] = i_num, theta
        m["mu"] = a * i_num**n / theta**p * (1 + 0.01 * rng.standard_normal(len(m)))
        m["mu_sem"] = 0.01 * m["mu"]
        out.append(ExperimentProfiles(data.name, data.velocity, m, None, data.inner_radius_m,
                                      data.outer_radius_m, data.diameter_m,
                                      data.areal_density_kg_m2, data.v_slip_m_s, 0.011))
    return out


def test_kim_kamrin_recovers_p_and_measures_the_collapse():
    data = _theta_walls()
    res = fit_model(KimKamrin(), data, FitOptions(mu_floor=0.0, n_starts=1))
    assert abs(res.params["p"] - 0.125) < 0.01
    lo, hi = res.ci["p"]
    assert lo < 0.125 < hi
    c = res.extra
    assert c["rms_after"] < 0.3 * c["rms_before"]
    assert c["between_walls_after"] < 0.2 * c["between_walls_before"]
    fixed = fit_models([KimKamrin({"p": 0.125})], data,
                       FitOptions(mu_floor=0.0, n_starts=1))["kim-kamrin"]
    assert fixed.k == 2 and fixed.params["p"] == 0.125


def test_figures_draw(walls, kk_fit):
    profiles, _ = walls
    vel = {d.name: d.velocity for d in profiles}
    meas = {d.name: d.measured for d in profiles}
    preds = {"nonlocal-kk": kk_fit.predictions}
    fig = speed_profiles_figure(vel, preds, 0.01)
    ax = fig.axes[0]
    assert ax.get_yscale() == "log" and len(ax.get_lines()) >= 1
    fig2 = mu_of_i_figure(meas, preds)
    assert fig2.axes[0].get_xscale() == "log"
    fig3 = collapse_figure(meas, 0.125, (0.5, 0.1))
    assert len(fig3.axes) == 2
    import matplotlib.pyplot as plt

    for f in (fig, fig2, fig3):
        plt.close(f)


def test_assumed_stress_end_to_end():
    from granlab.core.rheology.measure import RheologyOptions, experiment_profiles, measure_rheology
    from granlab.plugins.rheology_model.synthetic import _experiment

    exp = _experiment("trk", 0.15, 0.28, 0.01, 1060.0, 0.00635)
    r = 0.15 + 0.0065 * (np.arange(20) + 0.5)
    v = 0.01 * np.exp(-(r - 0.15) / 0.03) + 1e-5
    vel = pd.DataFrame({"dr": r - 0.15, "r": r, "v_theta": v, "v_sem": 0.05 * v,
                        "dv2": (0.3 * v) ** 2, "gamma_dot": -0.5 * v / 0.03,
                        "gamma_dot_sem": 0.05 * v / 0.03, "n": np.full(20, 100)})
    opts = RheologyOptions(assume_stress=True, assumed_pressure_n_per_m=30.0,
                           assumed_mu_inner=0.42)
    meas = measure_rheology(vel, None, exp, opts)
    data = experiment_profiles("trk", exp, vel, None, meas, float(v[-3:].mean()))
    res = fit_model(NonlocalKK(), [data], FitOptions(ci_method="none", n_starts=1))
    assert res.success and res.rmse_log_v < 0.2


def test_example_third_party_plugin_is_fitted_like_the_builtins(monkeypatch):
    import sys
    from pathlib import Path

    src = Path(__file__).resolve().parents[2] / "examples" / "granlab-example-plugin" / "src"
    monkeypatch.syspath_prepend(str(src))
    sys.modules.pop("granlab_herschel_bulkley.model", None)
    from granlab_herschel_bulkley.model import HerschelBulkley

    truth = {"mu_s": 0.38, "b": 1.5, "n": 1.5}
    profiles, _ = synthetic_walls(TRUTH, seed=5)
    rng = np.random.default_rng(5)
    data = []
    for d in profiles:
        v = HerschelBulkley().predict(truth, d)["v_theta"].to_numpy()
        v = v * np.exp(0.03 * rng.standard_normal(len(v)))
        vel = d.velocity.assign(v_theta=v, v_sem=0.03 * v)
        data.append(ExperimentProfiles(d.name, vel, d.measured, None, d.inner_radius_m,
                                       d.outer_radius_m, d.diameter_m, d.areal_density_kg_m2,
                                       d.v_slip_m_s, 0.011))
    res = fit_models([HerschelBulkley(), NonlocalKK()], data,
                     FitOptions(ci_method="wald", n_starts=2))
    hb = res["herschel-bulkley"]
    assert hb.success and hb.N == res["nonlocal-kk"].N
    for name, value in truth.items():
        assert abs(hb.params[name] / value - 1) < 0.05, (name, hb.params[name])
    assert hb.aic < res["nonlocal-kk"].aic  # the true law wins on its own data


def test_empty_rings_and_missing_wall_stress_are_handled(walls):
    data = walls[0][2]
    vel = data.velocity.copy()
    meas = data.measured.copy()
    vel.loc[vel.index[-2:], ["v_theta", "v_sem", "gamma_dot"]] = np.nan  # empty rings
    meas.loc[meas.index[:2], ["mu", "tau", "pressure"]] = np.nan  # unreliable near the wall
    holey = ExperimentProfiles(data.name, vel, meas, None, data.inner_radius_m,
                               data.outer_radius_m, data.diameter_m,
                               data.areal_density_kg_m2, float(vel["v_theta"].iloc[-5:-2].mean()),
                               0.011)
    for model in (NonlocalKK(), LocalRheology(), BouzidGradient({"n_nodes": 401})):
        p = model.predict(TRUTH if model.name != "bouzid" else {"mu_s": 0.38, "b": 1.9,
                                                                  "nu": 0.5}, holey)
        v = p["v_theta"].to_numpy()[:-2]
        assert np.all(np.isfinite(v)), model.name
        assert np.isclose(v[-3:].mean(), holey.v_slip_m_s, rtol=1e-6), model.name
