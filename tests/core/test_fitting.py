"""The shared fitter: shared parameters, per-experiment data, weights, intervals, stats."""

import json
import math
import types
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from granlab.core.engine.registry import Registry, make_plugin_manager
from granlab.core.errors import ConfigError
from granlab.core.hookspecs import hookimpl
from granlab.core.rheology.fit_problem import aligned_prediction
from granlab.core.rheology.fitting import FitOptions, fit_model, fit_models, predict_with
from granlab.core.stages import ExperimentProfiles, Parameter, RheologyModel, StageOptions

RI, RO, D = 0.15, 0.28, 0.01


class ExpDecay(RheologyModel):
    """v = v_slip + amp exp(-dr / (lam d)): cheap, shared lam, amp; slip per experiment."""

    name = "exp-decay"
    parameters = (Parameter("amp", 0.01, 1e-5, 1.0, "m/s", log_scale=True),
                  Parameter("lam", 2.0, 0.1, 20.0, "d"))

    def predict(self, params, data):
        dr = data.measured["dr"].to_numpy()
        v = data.v_slip_m_s + params["amp"] * np.exp(-dr / (params["lam"] * data.diameter_m))
        return pd.DataFrame({"dr": dr, "r": data.measured["r"], "v_theta": v})


class HerschelBulkley(RheologyModel):
    """A third-party-like law: I = ((mu - mu_s)/K)^(1/n) above mu_s; also a mu(I) target."""

    name = "hb-test"
    parameters = (Parameter("mu_s", 0.3, 0.05, 1.0), Parameter("K", 1.0, 0.01, 10.0,
                                                                log_scale=True),
                  Parameter("n", 0.5, 0.1, 2.0))
    targets = ("mu",)

    class Options(StageOptions):
        pass

    def predict(self, params, data):
        m = data.measured
        mu = params["mu_s"] + params["K"] * m["I"].to_numpy() ** params["n"]
        return pd.DataFrame({"dr": m["dr"], "r": m["r"], "mu": mu, "I": m["I"]})


def _profiles(name, v, v_sem, mu=None, i_num=None, slip=1e-4):
    n = len(v)
    r = RI + 0.65 * D * (np.arange(n) + 0.5)
    mu = np.full(n, 0.4) if mu is None else mu
    i_num = np.full(n, 1e-3) if i_num is None else i_num
    vel = pd.DataFrame({"dr": r - RI, "r": r, "v_theta": v, "v_sem": v_sem, "dv2": v * 0,
                        "gamma_dot": v * 0, "gamma_dot_sem": v * 0, "n": np.full(n, 10)})
    meas = pd.DataFrame({"dr": r - RI, "r": r, "mu": mu, "mu_sem": np.full(n, 0.005),
                         "I": i_num, "I_sem": 0.1 * i_num, "theta_T": np.full(n, 1e-3),
                         "theta_T_sem": np.full(n, 1e-4)})
    return ExperimentProfiles(name, vel, meas, None, RI, RO, D, 6.7, slip, 0.01)


def _decay_data(seed=0, amp=0.02, lam=3.0, noise=0.03, n_exp=3):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_exp):
        slip = 1e-5 * 10**k
        dr = 0.65 * D * (np.arange(18) + 0.5)
        v = (slip + amp * np.exp(-dr / (lam * D))) * np.exp(noise * rng.standard_normal(18))
        out.append(_profiles(f"e{k}", v, noise * v, slip=slip))
    return out


def test_shared_parameters_recovered_with_profile_intervals():
    data = _decay_data()
    res = fit_model(ExpDecay(), data, FitOptions(log_v_floor=0.0, ci_method="profile"))
    assert res.success and res.k == 2 and res.N == 54
    assert abs(res.params["amp"] / 0.02 - 1) < 0.05 and abs(res.params["lam"] / 3 - 1) < 0.05
    for name, truth in (("amp", 0.02), ("lam", 3.0)):
        lo, hi = res.ci[name]
        assert lo < res.params[name] < hi and lo < truth < hi
    assert 0.4 < res.chi2_red < 2.0  # the errors were the true ones
    assert math.isclose(res.aic, res.chi2 + 4) and math.isclose(res.bic, res.chi2 + 2 * np.log(54))
    assert set(res.per_experiment) == {"e0", "e1", "e2"}
    assert sum(p["N"] for p in res.per_experiment.values()) == 54


def test_profile_interval_matches_wald_for_a_nearly_linear_problem():
    data = _decay_data(seed=4, noise=0.01)
    prof = fit_model(ExpDecay(), data, FitOptions(log_v_floor=0.0, ci_method="profile"))
    wald = fit_model(ExpDecay(), data, FitOptions(log_v_floor=0.0, ci_method="wald"))
    for name in ("lam",):
        w = wald.ci[name][1] - wald.ci[name][0]
        p = prof.ci[name][1] - prof.ci[name][0]
        assert abs(p / w - 1) < 0.15


def test_bootstrap_interval_covers_the_truth():
    data = _decay_data(seed=2)
    res = fit_model(ExpDecay(), data, FitOptions(ci_method="bootstrap", n_bootstrap=40,
                                                 log_v_floor=0.0))
    lo, hi = res.ci["lam"]
    assert lo < 3.0 < hi and hi - lo < 1.0


def test_fixed_parameters_and_to_json():
    data = _decay_data()
    res = fit_models([ExpDecay()], data, FitOptions(fixed={"exp-decay.lam": 3.0}))["exp-decay"]
    assert res.k == 1 and res.params["lam"] == 3.0 and "lam" not in res.ci
    doc = json.loads(json.dumps(res.to_json()))
    assert doc["params"]["lam"]["fixed"] is True and doc["params"]["amp"]["fixed"] is False
    assert doc["N"] == res.N and doc["per_experiment"]["e1"]["N"] == 18
    with pytest.raises(ConfigError):
        fit_models([ExpDecay()], data, FitOptions(fixed={"exp-decay.nope": 1.0}))


def test_predictions_and_predict_with():
    data = _decay_data()
    res = fit_model(ExpDecay(), data, FitOptions(ci_method="none"))
    pred = res.predictions
    assert list(pred.columns[:3]) == ["experiment", "dr", "r"]
    assert pred.groupby("experiment").size().to_dict() == {"e0": 18, "e1": 18, "e2": 18}
    again = predict_with(ExpDecay(), res.params, data)
    assert np.allclose(again["v_theta"], pred["v_theta"])
    one = predict_with(ExpDecay(), {"lam": 1.0}, data[0])  # amp from the default
    assert np.isclose(one["v_theta"].iloc[0], 1e-5 + 0.01 * np.exp(-0.325 / 1.0))


def test_aligned_prediction_keeps_the_rows_and_resets_a_shifted_index():
    data = _decay_data()[0]
    pred = ExpDecay().predict({"amp": 0.02, "lam": 3.0}, data)
    same = aligned_prediction(pred, data)
    pd.testing.assert_frame_equal(same, pred)
    shifted = aligned_prediction(pred.set_axis(np.arange(5, 5 + len(pred))), data)
    assert list(shifted.index) == list(range(len(pred)))
    np.testing.assert_array_equal(shifted["v_theta"], pred["v_theta"])
    # a model on other radii is interpolated onto the measured bins
    coarse = pred.iloc[::2].reset_index(drop=True)
    on_bins = aligned_prediction(coarse, data)
    np.testing.assert_array_equal(on_bins["r"], data.measured["r"])
    assert np.allclose(on_bins["v_theta"].iloc[1], pred["v_theta"].iloc[1], rtol=0.05)


def test_predict_with_leaves_a_models_own_table_alone():
    data = _decay_data()[0]
    kept = ExpDecay().predict({"amp": 0.02, "lam": 3.0}, data)

    class Keeping(ExpDecay):
        def predict(self, params, data):
            return kept  # a model that keeps (and returns) its last table

    first = predict_with(Keeping(), {}, data)
    again = predict_with(Keeping(), {}, data)
    assert "experiment" not in kept.columns
    pd.testing.assert_frame_equal(first, again)


def test_derived_values_are_kept_per_object_and_not_copied_by_replace():
    data = _decay_data()[0]
    calls = []

    def compute():
        calls.append(1)
        return len(calls)

    assert data.derived("k", compute) == 1 and data.derived("k", compute) == 1
    assert data.derived(("k", 2), compute) == 2
    changed = replace(data, measured=data.measured.copy())
    assert changed.derived("k", compute) == 3  # a changed copy starts with no cache
    assert "_derived" not in repr(data)
    assert data.derived(("k", [1]), compute) == 4 and data.derived(("k", [1]), compute) == 5


def test_weights_follow_standard_errors():
    # one experiment with huge errors must not pull the shared parameter
    good = _decay_data(n_exp=2, noise=0.01)
    dr = 0.65 * D * (np.arange(18) + 0.5)
    v_bad = 1e-4 + 0.02 * np.exp(-dr / (9.0 * D))
    bad = _profiles("bad", v_bad, 100 * v_bad, slip=1e-4)
    res = fit_model(ExpDecay(), good + [bad], FitOptions(log_v_floor=0.0))
    assert abs(res.params["lam"] / 3.0 - 1) < 0.05


def test_rows_with_non_positive_speed_are_left_out():
    data = _decay_data()
    data[0].velocity.loc[3, "v_theta"] = -1e-6
    res = fit_model(ExpDecay(), data, FitOptions(ci_method="none"))
    assert res.N == 53


def test_third_party_model_registered_through_a_plugin_is_fittable():
    plugin = types.SimpleNamespace(__name__="third_party_hb")
    plugin.register_rheology_models = hookimpl(lambda register: register(HerschelBulkley))
    pm = make_plugin_manager(load_entry_points=False, default_plugins=(),
                             extra_plugins=[plugin])
    model = Registry(pm).create("rheology_model", "hb-test", {})
    rng = np.random.default_rng(1)
    data = []
    for k in range(3):
        i_num = np.geomspace(1e-4, 1e-1, 15) * (k + 1)
        mu = (0.35 + 0.8 * i_num**0.6) + 0.005 * rng.standard_normal(15)
        data.append(_profiles(f"w{k}", np.full(15, 1e-3), np.full(15, 1e-4), mu, i_num))
    res = fit_models([model], data, FitOptions())["hb-test"]
    assert res.success and res.targets == ("mu",)
    assert abs(res.params["mu_s"] - 0.35) < 0.01 and abs(res.params["n"] - 0.6) < 0.06
    assert math.isnan(res.rmse_log_v) and res.rmse_mu < 0.01


class Broken(ExpDecay):
    name = "broken"

    def predict(self, params, data):
        raise RuntimeError("solver blew up")


def test_a_failing_model_is_reported_not_raised():
    data = _decay_data()
    res = fit_models([Broken(), ExpDecay()], data, FitOptions(ci_method="none"))
    assert res["broken"].success is False and "solver blew up" in res["broken"].message
    assert res["exp-decay"].success
    json.dumps(res["broken"].to_json())


def test_unidentified_parameter_gets_an_open_interval():
    class Flat(ExpDecay):
        name = "flat"
        parameters = ExpDecay.parameters + (Parameter("unused", 1.0, 0.0, 2.0),)

    res = fit_model(Flat(), _decay_data(), FitOptions(log_v_floor=0.0))
    assert res.ci["unused"] == (0.0, 2.0) and res.ci_at_bound["unused"] == (True, True)
    assert res.ci_at_bound["lam"] == (False, False)


def test_models_fitted_side_by_side_give_the_same_results():
    from granlab.core.engine.executors import ProcessExecutor

    data = _decay_data()
    models = [Broken(), ExpDecay()]
    one = fit_models(models, data, FitOptions(ci_method="none"))
    with ProcessExecutor(2) as ex:
        both = fit_models(models, data, FitOptions(ci_method="none"), ex.map)
    assert list(both) == ["broken", "exp-decay"]
    assert both["broken"].success is False and "solver blew up" in both["broken"].message
    a, b = one["exp-decay"].to_json(), both["exp-decay"].to_json()
    a.pop("elapsed_s", None), b.pop("elapsed_s", None)
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
