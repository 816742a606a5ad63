"""The slip step: per-wall table, fit, leave-one-wall-out validation, files written."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from _runfixture import LAM_TRUE, MAE, WALLS, _ToyPlugin, make_run, registry, toy_speed

from granlab.core.engine.registry import Registry, make_plugin_manager
from granlab.core.engine.runview import open_run
from granlab.core.errors import ConfigError
from granlab.core.hookspecs import hookimpl
from granlab.core.slip.loo import profile_errors
from granlab.core.slip.predict import SlipOptions, coerce_options, run_slip, slip_table
from granlab.core.stages import SlipPredictor


@pytest.fixture(scope="module")
def reg():
    return registry()


@pytest.fixture(scope="module")
def slip_run(tmp_path_factory, reg):
    run_dir = make_run(tmp_path_factory.mktemp("run"))
    run = open_run(run_dir)
    result = run_slip(run, reg, SlipOptions(model="toy-decay",
                                            options={"form": "semilog", "weights": "none"}))
    return run_dir, run, result


def test_slip_table_reads_results(tmp_path):
    run = open_run(make_run(tmp_path))
    t = slip_table(run)
    assert list(t["experiment"]) == WALLS
    np.testing.assert_allclose(t["mae"], MAE)
    for exp, v in zip(t["experiment"], t["v_slip"]):
        assert v == pytest.approx(run.results(exp)["kinematics"]["v_slip_m_s"])


def test_loo_slip_matches_independent_fit(slip_run):
    _, run, result = slip_run
    t = slip_table(run)
    walls = {w["experiment"]: w for w in result["walls"]}
    for i, exp in enumerate(t["experiment"]):
        others = t.drop(index=i)
        c, a = np.polyfit(np.log(others["mae"]), others["v_slip"], 1)
        expected = a + c * np.log(t["mae"].iloc[i])
        assert walls[exp]["v_slip_loo"] == pytest.approx(expected, rel=1e-9)
        lo, hi = walls[exp]["v_slip_loo_lo"], walls[exp]["v_slip_loo_hi"]
        assert lo < walls[exp]["v_slip_loo"] < hi
        ratio = walls[exp]["v_slip_loo"] / walls[exp]["v_slip"]
        assert walls[exp]["slip_factor"] == pytest.approx(max(ratio, 1 / ratio))


def test_loo_profiles_and_errors(slip_run):
    run_dir, run, result = slip_run
    prof = pd.read_parquet(run_dir / "slip" / "loo_profiles.parquet")
    assert set(prof["experiment"]) == set(WALLS)
    walls = {w["experiment"]: w for w in result["walls"]}
    for exp, g in prof.groupby("experiment"):
        r = g["r"].to_numpy()
        # both runs use the parameters refitted without the wall; the reference run the
        # measured slip, the LOO run the predicted one
        lam = result["model"]["loo_params"][exp]["lam"]
        assert lam != LAM_TRUE and lam == pytest.approx(LAM_TRUE, rel=0.1)
        np.testing.assert_allclose(g["v_ref"], toy_speed(r, lam, walls[exp]["v_slip"]),
                                   rtol=1e-9)
        np.testing.assert_allclose(g["v_loo"], toy_speed(r, lam, walls[exp]["v_slip_loo"]),
                                   rtol=1e-9)
        meas = g["v_measured"].to_numpy()
        rmse = np.sqrt(np.mean(np.log(g["v_loo"] / meas) ** 2))
        assert walls[exp]["rmse_log_v_loo"] == pytest.approx(rmse, rel=1e-9)
        assert walls[exp]["rmse_ratio"] == pytest.approx(
            rmse / walls[exp]["rmse_log_v_ref"], rel=1e-9)
        # 4 % noise in v, plus the offset of v_slip (mean of the 3 outer bins) from v(R_o)
        assert 0.01 < walls[exp]["rmse_log_v_ref"] < 0.2
        tail = g.sort_values("r").iloc[-3:]
        assert walls[exp]["v_outer_factor_ref"] == pytest.approx(
            np.exp(abs(np.log(tail["v_ref"].mean() / tail["v_measured"].mean()))))
    s = result["summary"]
    f = np.array([walls[w]["slip_factor"] for w in WALLS])
    assert s["n_slip_within_factor"] == int(np.sum(f <= 1.5))
    assert s["n_walls"] == 6
    # the left-out fits carry the predictor's "identified" flag; the summary counts them
    ident = [bool(walls[w]["loo_identified"]) for w in WALLS]
    assert s["n_loo_identified"] == sum(ident)
    assert result["model"]["name"] == "toy-decay"


def test_files_are_json_clean(slip_run):
    run_dir, run, result = slip_run
    text = (run_dir / "slip" / "slip.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text)["summary"] == result["summary"]
    t = pd.read_parquet(run_dir / "slip" / "slip.parquet")
    assert list(t["experiment"]) == WALLS
    assert not [p for p in (run_dir / "slip").iterdir() if p.name.endswith(".tmp")]
    assert run.slip()["status"] == "ok"


def test_skipped_with_two_walls(tmp_path, reg):
    run = open_run(make_run(tmp_path, n_walls=2))
    result = run_slip(run, reg, SlipOptions(model="toy-decay"))
    assert result["status"] == "skipped"
    assert json.loads((tmp_path / "slip" / "slip.json").read_text())["status"] == "skipped"


def test_no_model_still_fits_slip(tmp_path, reg):
    run = open_run(make_run(tmp_path, with_model=False))
    result = run_slip(run, reg, None)
    assert result["status"] == "ok"
    assert "model" not in result and "v_slip_loo" in result["walls"][0]
    assert "rmse_log_v_loo" not in result["walls"][0]


def test_options_from_config_and_errors():
    cfg = {"stages": {"slip_predictor": {"plugin": "fluctuation-log",
                                         "options": {"form": "loglog"}}},
           "models": [{"name": "local"}, {"name": "bouzid"}]}
    o = coerce_options(None, cfg)
    assert o.options == {"form": "loglog"} and o.model == "local"
    o2 = coerce_options(None, {"models": ["local", "nonlocal-kk"]})
    assert o2.model == "nonlocal-kk"
    o3 = coerce_options({"plugin": "fluctuation-log", "options": {}, "models": ["bouzid"]})
    assert o3.model == "bouzid" and o3.plugin == "fluctuation-log"
    with pytest.raises(ConfigError, match="stages.slip_predictor.bogus"):
        coerce_options({"bogus": 1})


class MeanSlip(SlipPredictor):
    """A baseline predictor: the mean slip of the training walls."""

    name, version = "mean-slip", "1"

    def fit(self, table):
        return {"mean": float(table["v_slip"].mean())}

    def predict(self, fitted, table):
        m = fitted["mean"]
        return pd.DataFrame({"experiment": table["experiment"], "v_slip_pred": m,
                             "v_slip_lo": m / 2, "v_slip_hi": m * 2})


class _MeanPlugin:
    @hookimpl
    def register_slip_predictors(self, register):
        register(MeanSlip)


def test_another_predictor_same_tables(tmp_path):
    pm = make_plugin_manager(load_entry_points=False,
        default_plugins=(
            "granlab.plugins.slip_predictor",
        ),
                             extra_plugins=[_ToyPlugin(), _MeanPlugin()])
    run = open_run(make_run(tmp_path))
    result = run_slip(run, Registry(pm), {"plugin": "mean-slip", "options": {},
                                          "models": ["toy-decay"]})
    t = slip_table(run)
    walls = {w["experiment"]: w for w in result["walls"]}
    for i, exp in enumerate(t["experiment"]):
        assert walls[exp]["v_slip_loo"] == pytest.approx(t["v_slip"].drop(index=i).mean())
        assert walls[exp]["rmse_log_v_loo"] > 0
    assert result["predictor"]["name"] == "mean-slip"
    assert result["summary"]["n_walls"] == 6


def test_three_walls_loo_on_pairs(tmp_path, reg):
    """The reduced demo has 3 walls: each is predicted from the line through the other two."""
    run = open_run(make_run(tmp_path, n_walls=3))
    result = run_slip(run, reg, SlipOptions(model="toy-decay"))
    t = slip_table(run)
    walls = {w["experiment"]: w for w in result["walls"]}
    for i, exp in enumerate(t["experiment"]):
        o = t.drop(index=i)
        c = np.diff(o["v_slip"].to_numpy())[0] / np.diff(np.log(o["mae"].to_numpy()))[0]
        expected = o["v_slip"].iloc[0] + c * (np.log(t["mae"].iloc[i]) - np.log(o["mae"].iloc[0]))
        assert walls[exp]["v_slip_loo"] == pytest.approx(expected)
        assert walls[exp]["v_slip_loo_lo"] is None
    assert result["summary"]["n_walls"] == 3
    assert 0 <= result["summary"]["fraction_slip_within_factor"] <= 1


def test_profile_errors_floor_stopped_flow():
    """A model that stops the flow near the wall is penalised at the floor, not dropped."""
    meas = np.array([1e-2, 1e-3, 1e-4, 1e-5])
    prof = pd.DataFrame({"experiment": "w", "dr": np.arange(4.0), "r": 1 + np.arange(4.0),
                         "v_measured": meas, "v_sem": 0.0,
                         "v_loo": [1e-2, 1e-3, 0.0, -1e-4], "v_ref": meas})
    e = profile_errors(prof, outer_bins=2, v_floor_fraction=1e-3).iloc[0]
    floor = 1e-5
    expected = np.sqrt(np.mean(np.log(np.array([1e-2, 1e-3, floor, floor]) / meas) ** 2))
    assert e["rmse_log_v_loo"] == pytest.approx(expected)
    assert e["n_floored_loo"] == 2 and e["rmse_log_v_ref"] == 0
    assert e["v_outer_factor_loo"] == pytest.approx(np.mean(meas[2:]) / floor)


def test_model_failure_on_one_wall_is_recorded(tmp_path):
    from _runfixture import ToyDecay

    from granlab.core.errors import DataError

    class Fragile(ToyDecay):
        def predict(self, params, data):
            if data.name == "LO":
                raise DataError("no solution for LO")
            return super().predict(params, data)

    class _FragilePlugin:
        @hookimpl
        def register_rheology_models(self, register):
            register(Fragile, name="toy-decay")

    pm = make_plugin_manager(load_entry_points=False,
        default_plugins=(
            "granlab.plugins.slip_predictor",
        ),
                             extra_plugins=[_FragilePlugin()])
    run = open_run(make_run(tmp_path))
    result = run_slip(run, Registry(pm), SlipOptions(model="toy-decay", refit_model=False))
    assert "no solution for LO" in result["model"]["skipped_walls"]["LO"]
    walls = {w["experiment"]: w for w in result["walls"]}
    assert walls["LO"].get("rmse_log_v_loo") is None and walls["SI"]["rmse_log_v_loo"] > 0
    assert walls["LO"]["v_slip_loo"] > 0


def test_refit_model_from_plugin_options(tmp_path, reg):
    """``refit_model`` set in the predictor's options (the config route) reaches the LOO,
    which then refits the model on the five other walls for each left-out wall."""
    o = coerce_options({"plugin": "fluctuation-log", "options": {"refit_model": True},
                        "models": ["toy-decay"]})
    assert o.refit_model and o.model == "toy-decay"
    assert coerce_options({"plugin": "fluctuation-log", "options": {}}).refit_model
    kept = coerce_options({"plugin": "fluctuation-log", "options": {"refit_model": False}})
    assert not kept.refit_model
    run = open_run(make_run(tmp_path))
    result = run_slip(run, reg, o)
    notes = result["model"]
    assert notes["refit"] and set(notes["loo_params"]) == set(WALLS)
    # the toy profiles follow lam = 4 d on every wall (4 % noise): each refit recovers
    # it, and each from different data
    lams = [p["lam"] for p in notes["loo_params"].values()]
    assert lams == pytest.approx([LAM_TRUE] * len(lams), rel=0.1)
    assert len(set(lams)) == len(lams)


def test_nonpositive_slip_is_censored(tmp_path, reg):
    """A wall whose measured slip is <= 0 keeps every form available (it enters at its
    detection limit) and is flagged; with ``nonpositive: drop`` it leaves the fit."""
    run = open_run(make_run(tmp_path))
    t = slip_table(run)
    t.loc[1, "v_slip"] = -0.2 * t.loc[1, "v_slip"]
    reg_p = reg.create("slip_predictor", "fluctuation-log", {})
    fitted = reg_p.fit(t)
    assert fitted["censored"] == [t.loc[1, "experiment"]]
    assert set(fitted["forms"]) == {"semilog", "exp", "loglog"}
    dropped = reg.create("slip_predictor", "fluctuation-log", {"nonpositive": "drop"}).fit(t)
    assert dropped["dropped"] == [t.loc[1, "experiment"]] and dropped["n"] == 5


def test_refits_side_by_side_give_the_same_result(tmp_path, reg):
    """The refits without each wall through a process pool's ``map`` (what the slip step
    passes with several workers) give what one refit at a time gives."""
    from granlab.core.engine.executors import ProcessExecutor

    o = coerce_options({"plugin": "fluctuation-log", "options": {"refit_model": True},
                        "models": ["toy-decay"]})
    run = open_run(make_run(tmp_path))
    one = run_slip(run, reg, o)
    calls = []

    with ProcessExecutor(2) as ex:
        def mapper(fn, items):
            calls.append(len(items))
            return ex.map(fn, items, "refits")

        both = run_slip(run, reg, o, mapper)
    assert calls and calls[0] == len(WALLS)  # every wall's refit went through the pool
    assert both["model"]["loo_params"] == one["model"]["loo_params"]
    assert json.dumps(both["walls"], sort_keys=True) == json.dumps(one["walls"], sort_keys=True)


def _two_packings_of_one_wall(tmp_path):
    """The fixture's run with LI relabelled as a second packing of wall SO."""
    import yaml

    run_dir = make_run(tmp_path)
    path = run_dir / "experiments" / "LI" / "experiment.yaml"
    spec = yaml.safe_load(path.read_text())
    spec["geometry"]["outer_wall"] = "SO"
    path.write_text(yaml.safe_dump(spec))
    return run_dir


@pytest.mark.parametrize("leave_out", ["wall", "experiment"])
def test_packings_of_one_wall_are_left_out_together(tmp_path, reg, leave_out):
    run = open_run(_two_packings_of_one_wall(tmp_path))
    result = run_slip(run, reg, SlipOptions(
        model="toy-decay", leave_out=leave_out, compare=False,
        options={"form": "semilog", "weights": "none"}))
    t = slip_table(run, leave_out)
    walls = {w["experiment"]: w for w in result["walls"]}
    same = {"SO", "LI"}
    for i, exp in enumerate(t["experiment"]):
        drop = same if leave_out == "wall" and exp in same else {exp}
        train = t[~t["experiment"].isin(drop)]
        c, a = np.polyfit(np.log(train["mae"]), train["v_slip"], 1)
        assert walls[exp]["v_slip_loo"] == pytest.approx(a + c * np.log(t["mae"].iloc[i]),
                                                         rel=1e-9), exp
    given, params = result["model"]["given"], result["model"]["loo_params"]
    if leave_out == "wall":
        assert given["SO"]["left_out_with"] == ["LI"]
        assert given["LI"]["left_out_with"] == ["SO"]
        assert params["SO"] == params["LI"]  # one refit without both packings
        assert "left_out_with" not in given["SI"]
    else:
        assert not any("left_out_with" in g for g in given.values())
        assert params["SO"] != params["LI"]
