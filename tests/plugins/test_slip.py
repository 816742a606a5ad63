"""The fluctuation-log slip predictor: fits, model choice, intervals, errors."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from granlab.core.engine.registry import Registry, make_plugin_manager
from granlab.core.errors import ConfigError, DataError
from granlab.plugins.slip_predictor import FluctuationLogPredictor
from granlab.plugins.slip_predictor.relations import (
    akaike_weights,
    fit_line,
    predict_line,
    slope_identified,
)

MAE = np.array([0.09, 0.05, 0.03, 0.015, 0.008, 0.004])
NAMES = [f"w{i}" for i in range(MAE.size)]


def _truth(form, mae):
    if form == "semilog":
        return 3e-4 - 5e-4 * np.log(mae)
    if form == "exp":
        return np.exp(-5.5 - 30.0 * mae)
    return np.exp(-11.0 - 1.1 * np.log(mae))


def _table(v, mae=MAE):
    return pd.DataFrame({"experiment": NAMES[: len(mae)], "mae": mae, "v_slip": v})


def test_registered_by_name():
    reg = Registry(make_plugin_manager(load_entry_points=False,
                                       default_plugins=("granlab.plugins.slip_predictor",)))
    assert "fluctuation-log" in reg.names("slip_predictor")
    p = reg.create("slip_predictor", "fluctuation-log", {"form": "loglog"})
    assert p.options.form == "loglog"
    with pytest.raises(ConfigError, match="unknown option"):
        reg.create("slip_predictor", "fluctuation-log", {"bogus": 1})


@pytest.mark.parametrize("form", ["semilog", "exp", "loglog"])
def test_recovers_form_and_parameters(form):
    rng = np.random.default_rng(1)
    v = _truth(form, MAE) * (1 + rng.normal(0, 1e-4, MAE.size))
    fitted = FluctuationLogPredictor().fit(_table(v))
    assert fitted["form"] == form
    w = {f: d["weight"] for f, d in fitted["forms"].items()}
    assert w[form] > 0.99 and sum(w.values()) == pytest.approx(1.0)
    pred = FluctuationLogPredictor().predict(fitted, _table(v))
    np.testing.assert_allclose(pred["v_slip_pred"], _truth(form, MAE), rtol=2e-3)


def test_coefficients_and_likelihood_match_scipy():
    rng = np.random.default_rng(2)
    v = _truth("loglog", MAE) * np.exp(rng.normal(0, 0.1, MAE.size))
    fit = fit_line("loglog", MAE, v)
    lr = stats.linregress(np.log(MAE), np.log(v))
    assert fit.c == pytest.approx(lr.slope) and fit.a == pytest.approx(lr.intercept)
    assert fit.c_se == pytest.approx(lr.stderr) and fit.a_se == pytest.approx(lr.intercept_stderr)
    # likelihood of v itself: a lognormal with the ML scatter
    resid_sigma = np.sqrt(np.mean((np.log(v) - lr.intercept - lr.slope * np.log(MAE)) ** 2))
    ll = stats.lognorm.logpdf(v, s=resid_sigma,
                              scale=np.exp(lr.intercept + lr.slope * np.log(MAE))).sum()
    assert fit.loglik_v == pytest.approx(ll)
    assert fit.aic == pytest.approx(6 - 2 * ll)
    assert fit.aicc == pytest.approx(6 - 2 * ll + 24 / 2)
    semi = fit_line("semilog", MAE, v)
    ll_s = stats.norm.logpdf(v, loc=semi.a + semi.c * np.log(MAE), scale=semi.sigma).sum()
    assert semi.loglik_v == pytest.approx(ll_s)


def test_prediction_interval_coverage():
    rng = np.random.default_rng(4)
    x0, hits, trials = 0.02, 0, 600
    for _ in range(trials):
        v = _truth("loglog", MAE) * np.exp(rng.normal(0, 0.2, MAE.size))
        fit = fit_line("loglog", MAE, v)
        _, lo, hi = predict_line(fit, np.array([x0]), level=0.9)
        new = _truth("loglog", np.array([x0])) * np.exp(rng.normal(0, 0.2))
        hits += bool(lo[0] <= new[0] <= hi[0])
    assert 0.86 <= hits / trials <= 0.94


def test_akaike_weights():
    w = akaike_weights(np.array([10.0, 12.0, np.inf]))
    assert w[2] == 0 and w[0] / w[1] == pytest.approx(np.e)


def test_nonpositive_semilog_prediction_is_clipped():
    v = _truth("semilog", MAE)
    p = FluctuationLogPredictor({"form": "semilog", "min_slip_fraction": 0.5})
    fitted = p.fit(_table(v))
    out = p.predict(fitted, pd.DataFrame({"experiment": ["far"], "mae": [50.0]}))
    assert bool(out["clipped"].iloc[0])
    assert out["v_slip_pred"].iloc[0] == pytest.approx(0.5 * v.min())
    assert out["v_slip_lo"].iloc[0] >= 0


def test_zero_mae_leaves_only_exp_form():
    mae = MAE.copy()
    mae[0] = 0.0
    fitted = FluctuationLogPredictor().fit(_table(_truth("exp", mae), mae))
    assert fitted["form"] == "exp" and set(fitted["skipped"]) == {"semilog", "loglog"}


def test_bad_tables_raise_data_error():
    p = FluctuationLogPredictor()
    with pytest.raises(DataError, match="v_slip"):
        p.fit(pd.DataFrame({"experiment": ["a"], "mae": [0.1]}))
    v = _truth("semilog", MAE)
    v[2] = np.nan
    with pytest.raises(DataError, match="w2"):
        p.fit(_table(v))
    with pytest.raises(DataError, match="at least 2"):
        p.fit(_table(v[:1], MAE[:1]))


def test_two_walls_exact_line_without_interval():
    v = _truth("semilog", MAE[:2])
    p = FluctuationLogPredictor()
    fitted = p.fit(_table(v, MAE[:2]))
    assert fitted["form"] == "semilog" and "selection" in fitted["skipped"]
    out = p.predict(fitted, pd.DataFrame({"experiment": ["x"], "mae": [0.02]}))
    assert out["v_slip_pred"].iloc[0] == pytest.approx(_truth("semilog", np.array([0.02]))[0])
    assert np.isnan(out["v_slip_lo"].iloc[0]) and np.isnan(out["v_slip_hi"].iloc[0])


def test_slope_identified_only_when_the_data_determine_it():
    rng = np.random.default_rng(5)
    v = _truth("loglog", MAE) * np.exp(rng.normal(0, 0.05, MAE.size))
    fit = fit_line("loglog", MAE, v)
    assert slope_identified(fit, 0.9)  # a clear trend over six walls
    t90 = stats.t.ppf(0.95, MAE.size - 2)
    assert abs(fit.c) > t90 * fit.c_se
    # no trend: slip alternating around a constant, independent of the MAE
    flat = 1e-3 * np.exp(np.array([0.3, -0.3, 0.3, -0.3, 0.3, -0.3]))
    assert not slope_identified(fit_line("loglog", MAE, flat), 0.9)
    # two walls: the line passes through both, its slope has no error estimate
    two = fit_line("semilog", MAE[:2], _truth("semilog", MAE[:2]))
    assert not slope_identified(two, 0.9)
    p = FluctuationLogPredictor()
    out = p.predict(p.fit(_table(v)), _table(v))
    assert out["identified"].all()
    out2 = p.predict(p.fit(_table(_truth("semilog", MAE[:2]), MAE[:2])), _table(v))
    assert not out2["identified"].any()


def test_weighted_fit_discounts_an_uncertain_wall():
    """weights: sem — a wall with a large v_slip_sem barely moves the line, while OLS
    follows it; a wall's MAE error widens its prediction interval."""
    v = _truth("loglog", MAE) * np.exp(np.random.default_rng(3).normal(0, 0.02, MAE.size))
    v[2] *= 4.0  # an outlier ...
    sem = 0.02 * v
    sem[2] = 3.0 * v[2]  # ... that says it is uncertain
    t = _table(v).assign(v_slip_sem=sem, mae_sem=0.0)
    w = FluctuationLogPredictor({"form": "loglog", "weights": "sem"})
    fw = w.fit(t)
    fo = FluctuationLogPredictor({"form": "loglog"}).fit(t)
    assert fw["forms"]["loglog"]["weighted"] and not fo["forms"]["loglog"]["weighted"]
    assert fw["forms"]["loglog"]["c"] == pytest.approx(-1.1, abs=0.05)
    assert abs(fo["forms"]["loglog"]["c"] + 1.1) > 2 * abs(fw["forms"]["loglog"]["c"] + 1.1)
    x0 = pd.DataFrame({"experiment": ["a", "b"], "mae": [0.02, 0.02], "mae_sem": [0.0, 0.01]})
    p = w.predict(fw, x0)
    assert p["v_slip_hi"].iloc[1] / p["v_slip_lo"].iloc[1] > \
        p["v_slip_hi"].iloc[0] / p["v_slip_lo"].iloc[0]


def test_weighted_fit_recovers_intrinsic_scatter():
    """ML intrinsic scatter on many walls with known measurement errors."""
    rng = np.random.default_rng(11)
    mae = np.geomspace(0.004, 0.09, 400)
    meas = rng.uniform(0.05, 0.3, mae.size)  # per-wall error in ln v
    lnv = -11.0 - 1.1 * np.log(mae) + rng.normal(0, 0.2, mae.size) + rng.normal(0, meas)
    v = np.exp(lnv)
    fit = fit_line("loglog", mae, v, v_sem=meas * v)
    assert fit.weighted and fit.sigma_int == pytest.approx(0.2, rel=0.15)
    assert fit.c == pytest.approx(-1.1, abs=3 * fit.c_se)


def test_predicting_at_a_wall_with_mae_zero_is_nan_without_a_warning():
    v = 1e-3 * (MAE / MAE[0]) ** 1.5
    fit = fit_line("loglog", MAE, v)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a 0/0 of the MAE's relative error used to warn
        yhat, lo, hi = predict_line(fit, np.array([0.0, 0.02]), mae_sem=np.array([0.0, 0.001]))
    assert np.all(np.isfinite([yhat[1], lo[1], hi[1]])) and lo[1] < yhat[1] < hi[1]
    assert np.isnan(hi[0])
