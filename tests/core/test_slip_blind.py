"""The leave-one-wall-out prediction never sees the predicted wall's kinematics."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from _runfixture import WALLS, make_run

from granlab.core.engine.registry import Registry, make_plugin_manager
from granlab.core.engine.runview import open_run
from granlab.core.slip.predict import SlipOptions, run_slip

N_WALLS = 4
LEFT_OUT = WALLS[1]
PARAMS = {"A": 0.6, "b": 1.5, "mu_s": 0.3}
MODEL_OPTIONS = {"n_nodes": 201, "richardson": False}


def _registry() -> Registry:
    pm = make_plugin_manager(load_entry_points=False, strict=True,
                             default_plugins=("granlab.plugins.slip_predictor",
                                              "granlab.plugins.fluctuation_observable",
                                              "granlab.plugins.rheology_model"))
    return Registry(pm)


def _nonlocal_run(tmp_path):
    run_dir = make_run(tmp_path, n_walls=N_WALLS)
    m = run_dir / "models" / "nonlocal-kk"
    m.mkdir(parents=True)
    (m / "fit.json").write_text(json.dumps({"model": "nonlocal-kk", "params": PARAMS,
                                            "options": MODEL_OPTIONS}))
    cfg = run_dir / "config.yaml"
    import yaml
    config = yaml.safe_load(cfg.read_text())
    config["models"] = [{"name": "nonlocal-kk", "options": MODEL_OPTIONS}]
    config["stages"]["fit"] = {"options": {"n_starts": 1, "max_nfev": 60}}
    cfg.write_text(yaml.safe_dump(config))
    return run_dir


def _scramble_kinematics(run_dir, exp: str, seed: int = 11) -> None:
    """Noise in place of every number ``exp``'s tracking produced."""
    rng = np.random.default_rng(seed)
    d = run_dir / "experiments" / exp
    vel = pd.read_parquet(d / "velocity_profile.parquet")
    for col in ("v_theta", "v_sem", "dv2", "gamma_dot", "gamma_dot_sem"):
        vel[col] = rng.uniform(1e-4, 3e-2, len(vel))
    vel["n"] = rng.integers(1, 900, len(vel))
    vel.to_parquet(d / "velocity_profile.parquet", index=False)
    meas = pd.read_parquet(d / "rheology_measured.parquet")
    for col in ("I", "I_sem", "theta_T", "theta_T_sem"):
        meas[col] = rng.uniform(1e-4, 1e-1, len(meas))
    meas.to_parquet(d / "rheology_measured.parquet", index=False)
    res = json.loads((d / "results.json").read_text())
    res["kinematics"]["v_slip_m_s"] *= 3.0
    (d / "results.json").write_text(json.dumps(res))


def _loo(run_dir, **opts) -> tuple[np.ndarray, dict]:
    result = run_slip(open_run(run_dir), _registry(),
                      SlipOptions(model="nonlocal-kk", **opts))
    prof = pd.read_parquet(run_dir / "slip" / "loo_profiles.parquet")
    g = prof[prof["experiment"] == LEFT_OUT].sort_values("r")
    assert LEFT_OUT not in result["model"]["skipped_walls"], result["model"]["skipped_walls"]
    return g["v_loo"].to_numpy(float), result


@pytest.mark.slow
def test_noise_in_the_left_out_walls_kinematics_changes_nothing(tmp_path):
    clean = _nonlocal_run(tmp_path / "clean")
    noisy = _nonlocal_run(tmp_path / "noisy")
    _scramble_kinematics(noisy, LEFT_OUT)
    v_clean, res = _loo(clean)
    v_noisy, res_noisy = _loo(noisy)
    assert np.isfinite(v_clean).all() and (v_clean > 0).any()
    np.testing.assert_allclose(v_noisy, v_clean, rtol=1e-12, atol=0)
    given = res["model"]["given"][LEFT_OUT]
    assert given["params"] == "refitted on the other walls"
    assert given["kinematics"] == "none of this wall"
    assert given["g_outer_1_s"] > 0 and given["g_inner_1_s"] > 0
    assert res_noisy["model"]["given"][LEFT_OUT]["g_outer_1_s"] == given["g_outer_1_s"]
    # the other walls' predictions do depend on the scrambled wall (it is in their
    # training set): the test's noise does reach the step
    walls = {w["experiment"]: w for w in res["walls"]}
    walls_noisy = {w["experiment"]: w for w in res_noisy["walls"]}
    assert walls[WALLS[0]]["v_slip_loo"] != walls_noisy[WALLS[0]]["v_slip_loo"]


@pytest.mark.slow
def test_not_blind_uses_the_walls_kinematics(tmp_path):
    """The check above has teeth: with the wall's own measured fluidity and the
    parameters fitted on all walls, the same noise changes the prediction."""
    clean = _nonlocal_run(tmp_path / "clean")
    noisy = _nonlocal_run(tmp_path / "noisy")
    _scramble_kinematics(noisy, LEFT_OUT)
    opts = {"blind": False, "refit_model": False}
    v_clean, res = _loo(clean, **opts)
    v_noisy, _ = _loo(noisy, **opts)
    assert not np.allclose(v_noisy, v_clean, rtol=1e-3)
    assert res["model"]["given"][LEFT_OUT]["params"] == "fitted on all walls"


def test_report_states_what_each_prediction_was_given():
    from granlab.plugins.report_section.wall import _given_table

    model = {"name": "nonlocal-kk", "refit": True, "blind": True,
             "given": {"SO": {"g_inner_1_s": 2.5, "g_outer_1_s": 0.125}}}
    text = _given_table("fluctuation-log", model)
    assert "refitted on the other walls" in text and "no kinematics of this wall" in text
    assert "| SO | 2.5 | 0.125 |" in text.replace("0.1250", "0.125")
    together = dict(model, given={"SO": {"left_out_with": ["SO-b"]}, "SO-b": {
        "left_out_with": ["SO"]}, "SI": {}})
    assert "Left out together (packings of one outer wall): SO with SO-b; SO-b with SO." \
        in _given_table("fluctuation-log", together)
    assert "Left out together" not in text
    weak = _given_table("fluctuation-log", {"name": "local", "refit": False, "blind": False})
    assert "this one included" in weak and "measured γ̇/μ at both walls" in weak


def test_spearman_with_bootstrap_interval():
    from granlab.core.slip.predict import rank_correlation

    x = np.array([0.08, 0.06, 0.045, 0.02, 0.012, 0.007])
    r = rank_correlation(x, -np.log(x))
    assert r["rho"] == pytest.approx(-1.0) and r["n"] == 6
    assert r["ci"][1] == pytest.approx(-1.0) and r["ci"][0] <= -0.5
    mixed = rank_correlation(x, np.array([1.0, 3.0, 2.0, 6.0, 4.0, 5.0]))
    assert -1 < mixed["rho"] < 0 and mixed["ci"][0] < mixed["rho"] < mixed["ci"][1]
    assert rank_correlation(x[:2], x[:2])["rho"] is None


def test_spearman_interval_resamples_whole_walls():
    """Three packings of each of five walls, near copies of one another: the runs are not
    fifteen independent walls, and the interval with the walls given is as wide as five
    walls' data allow, not fifteen's."""
    from granlab.core.slip.predict import rank_correlation

    rng = np.random.default_rng(2)
    wx, wy = np.array([1.0, 2.0, 3.0, 4.0, 5.0]), np.array([2.0, 1.0, 4.0, 3.0, 5.0])
    x = np.repeat(wx, 3) + rng.normal(0, 0.01, 15)
    y = np.repeat(wy, 3) + rng.normal(0, 0.01, 15)
    walls = np.repeat(["SI", "SO", "LI", "LO", "smooth"], 3)
    runs = rank_correlation(x, y)
    clustered = rank_correlation(x, y, groups=walls)
    assert clustered["rho"] == runs["rho"] and clustered["n"] == 15
    assert clustered["n_walls"] == 5 and "n_walls" not in runs
    width = lambda r: r["ci"][1] - r["ci"][0]  # noqa: E731
    assert width(clustered) > 1.5 * width(runs)
    assert clustered["ci"][0] < 0.2 < runs["ci"][0]  # five walls do not exclude ρ = 0
    from granlab.core.slip.compare import mean_interval

    mean, ci_runs = mean_interval(x, 2000)
    mean_w, ci_walls = mean_interval(x, 2000, groups=walls)
    assert mean_w == mean == pytest.approx(x.mean())
    assert ci_walls[1] - ci_walls[0] > 1.3 * (ci_runs[1] - ci_runs[0])  # √3 expected
    # one run per wall: the same plain bootstrap as without groups
    one = rank_correlation(wx, wy, groups=["a", "b", "c", "d", "e"])
    assert one == rank_correlation(wx, wy)


def test_model_that_needs_the_walls_kinematics_is_skipped(tmp_path):
    """kim-kamrin predicts v from the measured I and θ: blind, it has no speed for the
    left-out wall, and the wall is skipped with the reason instead of failing the step."""
    from granlab.core.slip.blind import blind_profiles
    from granlab.core.slip.loo import experiment_data
    from granlab.plugins.rheology_model.models import KimKamrin

    run = open_run(make_run(tmp_path, n_walls=4))
    data = experiment_data(run, WALLS[0], 1e-3)
    blind = blind_profiles(data, None)
    assert blind.velocity["v_theta"].isna().all() and blind.measured["I"].isna().all()
    assert (blind.measured["mu"] == data.measured["mu"]).all()
    assert (blind.velocity["n"] == 0).all() and blind.extra["blind"]
    pred = KimKamrin({}).predict({"p": 0.125, "a": 0.5, "n": 0.1}, blind)
    assert "v_theta" not in pred.columns
    from granlab.core.errors import DataError
    from granlab.core.slip.loo import _speed_prediction

    with pytest.raises(DataError, match="predicts no speed from this wall's stresses"):
        _speed_prediction(KimKamrin({}), {"p": 0.125, "a": 0.5, "n": 0.1}, blind,
                          "from this wall's stresses and the other walls' boundary values")


@pytest.mark.slow
def test_new_predictors_and_observables_never_see_the_left_out_wall(tmp_path):
    """The fluidity predictor with the ring CV as observable, and every predictor ×
    observable of the comparison: the left-out wall's noise changes none of its
    predictions (slip, outer-wall g, profile)."""
    clean = _nonlocal_run(tmp_path / "clean")
    noisy = _nonlocal_run(tmp_path / "noisy")
    _scramble_kinematics(noisy, LEFT_OUT)
    opts = {"plugin": "fluidity-fluctuation", "observable": "ring-cv", "n_boot": 100,
            "scan": False, "observables": ("mae", "ring-cv")}
    v_clean, res = _loo(clean, **opts)
    v_noisy, res_noisy = _loo(noisy, **opts)
    assert np.isfinite(v_clean).all() and (v_clean > 0).any()
    np.testing.assert_allclose(v_noisy, v_clean, rtol=1e-12, atol=0)
    given = res["model"]["given"][LEFT_OUT]
    assert given["c_fluidity"] > 0 and "Zhang & Kamrin" in given["g_outer_from"]
    assert res_noisy["model"]["given"][LEFT_OUT]["g_outer_1_s"] == given["g_outer_1_s"]
    rows = {(r["predictor"], r["observable"]): r for r in res["comparison"]["ranking"]}
    rows_noisy = {(r["predictor"], r["observable"]): r
                  for r in res_noisy["comparison"]["ranking"]}
    assert len(rows) == 4 and not any("error" in r for r in rows.values())
    for key, r in rows.items():
        mine, theirs = r["walls"][LEFT_OUT], rows_noisy[key]["walls"][LEFT_OUT]
        assert mine["v_slip_loo"] == theirs["v_slip_loo"], key
        assert mine["g_outer_1_s"] == theirs["g_outer_1_s"], key
    # the two predictors give the left-out wall different outer-wall fluidities
    g_log = rows[("fluctuation-log", "ring-cv")]["walls"][LEFT_OUT]["g_outer_1_s"]
    g_fluid = rows[("fluidity-fluctuation", "ring-cv")]["walls"][LEFT_OUT]["g_outer_1_s"]
    assert g_fluid == pytest.approx(given["g_outer_1_s"]) and g_fluid != g_log
