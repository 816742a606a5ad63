"""A small fake run directory in the documented layout, for the slip/report/check tests.

Six walls whose slip follows v = a + c ln MAE (plus a little scatter), speed profiles of a
toy rheology model (exponential decay of v - v_slip from the inner wall over ``lam`` d)
with 4 % multiplicative noise, stress, rheology and fluctuation tables, one fitted model.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from granlab.core.engine.registry import Registry, make_plugin_manager
from granlab.core.hookspecs import hookimpl
from granlab.core.stages import Parameter, RheologyModel

R_I, R_O, D = 0.15, 0.28, 0.01
V_IN = 0.011
WALLS = ["SI", "SO", "leafspring", "LI", "smooth", "LO"]
MAE = np.array([0.080, 0.060, 0.045, 0.020, 0.012, 0.007])
SLIP_A, SLIP_C = -8.0e-4, -6.0e-4  # v = a + c ln MAE  (m/s)
SLIP_SCATTER = np.array([1.04, 0.97, 1.02, 0.96, 1.03, 0.99])
LAM_TRUE = 4.0


def true_slip() -> np.ndarray:
    return (SLIP_A + SLIP_C * np.log(MAE)) * SLIP_SCATTER


def toy_speed(r: np.ndarray, lam: float, v_slip: float) -> np.ndarray:
    """v(r) = v_slip + (V_IN - v_slip) (e^{-x} - e^{-X}) / (1 - e^{-X}), x = (r-R_i)/(lam d)."""
    x, big = (r - R_I) / (lam * D), (R_O - R_I) / (lam * D)
    return v_slip + (V_IN - v_slip) * (np.exp(-x) - np.exp(-big)) / (1 - np.exp(-big))


class ToyDecay(RheologyModel):
    """Speed decays exponentially from the inner wall to the slip at the outer wall."""

    name = "toy-decay"
    version = "1"
    parameters = (Parameter("lam", 5.0, 0.5, 50.0, "d", "decay length"),)

    def predict(self, params, data):
        m = data.measured
        r = m["r"].to_numpy(float)
        v = toy_speed(r, float(params["lam"]), data.v_slip_m_s)
        return pd.DataFrame({"dr": m["dr"].to_numpy(float), "r": r, "v_theta": v})


class _ToyPlugin:
    @hookimpl
    def register_rheology_models(self, register):
        register(ToyDecay)


def registry() -> Registry:
    pm = make_plugin_manager(load_entry_points=False, strict=True,
                             default_plugins=(
                                 "granlab.plugins.slip_predictor",
                                 "granlab.plugins.fluctuation_observable",
                                 "granlab.plugins.report_section",
                             ),
                             extra_plugins=[_ToyPlugin()])
    return Registry(pm)


EXPERIMENT = {
    "geometry": {"kind": "annulus", "inner_radius_m": R_I, "outer_radius_m": R_O,
                 "centre_px": [700.0, 700.0], "inner_wall": "inner-SI"},
    "particles": {"diameters_m": [0.009, 0.011], "fractions": [0.5, 0.5]},
    "optics": {"pixel_size_m": 0.0002},
    "timing": {"frame_interval_s": 0.1},
    "drive": {"inner_wall_speed_m_s": V_IN},
}


def _write_pq(path: Path, df: pd.DataFrame) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    df.to_parquet(path, index=False)


def _experiment_tables(k: int, v_slip: float, rng: np.random.Generator) -> dict:
    dr = np.arange(0.325, (R_O - R_I) / D - 0.3, 0.65) * D
    r = R_I + dr
    v = toy_speed(r, LAM_TRUE, v_slip) * np.exp(rng.normal(0, 0.04, r.size))
    gd = 0.5 * (np.gradient(v, r) - v / r)
    vel = pd.DataFrame({"dr": dr, "r": r, "v_theta": v, "v_sem": 0.04 * v,
                        "dv2": (0.3 * v) ** 2, "gamma_dot": gd, "gamma_dot_sem": 0.1 * abs(gd),
                        "n": np.full(r.size, 500)})
    p = 40.0 * (R_I / r)
    tau = 0.35 * p * (R_I / r)
    stress = pd.DataFrame({"dr": dr, "r": r, "tau": tau, "pressure": p, "tau_std": 0.1 * tau,
                           "pressure_std": 0.1 * p, "n_frames": np.full(r.size, 50)})
    mu = tau / p
    i_num = abs(gd) * D / np.sqrt(p / 6.7)
    meas = pd.DataFrame({"dr": dr, "r": r, "mu": mu, "mu_sem": 0.02 * mu, "I": i_num,
                         "I_sem": 0.1 * i_num, "theta_T": 6.7 * vel["dv2"] / (2 * p),
                         "theta_T_sem": 0.01 * np.ones(r.size)})
    fdr = np.arange(0.285, (R_O - R_I) / D - 0.3, 0.57) * D
    x = fdr / D
    base = 0.5 - 0.02 * x
    excess = np.where(x > 8.5, MAE[k], 0.0)
    fl = pd.DataFrame({"dr": fdr, "F": base + excess, "F_norm": base + excess,
                       "n_pixels": np.full(x.size, 3000), "mean_intensity": np.ones(x.size)})
    return {"velocity_profile": vel, "stress_profile": stress, "rheology_measured": meas,
            "fluctuation_profile": fl}


def make_run(run_dir: Path, n_walls: int = 6, seed: int = 3, with_model: bool = True) -> Path:
    """Write the fake run; returns its directory."""
    rng = np.random.default_rng(seed)
    run_dir.mkdir(parents=True, exist_ok=True)
    slips = true_slip()
    exps, preds = [], []
    for k, wall in enumerate(WALLS[:n_walls]):
        d = run_dir / "experiments" / wall
        d.mkdir(parents=True, exist_ok=True)
        spec = json.loads(json.dumps(EXPERIMENT))
        spec["name"] = wall
        spec["geometry"]["outer_wall"] = wall
        (d / "experiment.yaml").write_text(yaml.safe_dump(spec))
        tables = _experiment_tables(k, float(slips[k]), rng)
        for name, df in tables.items():
            _write_pq(d / f"{name}.parquet", df)
        vel = tables["velocity_profile"]
        v_slip_meas = float(vel["v_theta"].iloc[-3:].mean())
        res = {"kinematics": {"v_slip_m_s": v_slip_meas, "v_slip_sem_m_s": 0.03 * v_slip_meas},
               "fluctuations": {"slope": -0.02, "intercept": 0.5, "mae": float(MAE[k]),
                                "mae_debiased": 0.8 * float(MAE[k]),
                                "mae_debiased_sem": 0.1 * float(MAE[k]),
                                "inner_region_d": [0.0, 8.5], "outer_region_d": [8.5, 13.0]}}
        (d / "results.json").write_text(json.dumps(res))
        exps.append({"name": wall, "path": str(d)})
        preds.append(pd.DataFrame({"experiment": wall, "dr": vel["dr"], "r": vel["r"],
                                   "v_theta": toy_speed(vel["r"].to_numpy(), LAM_TRUE,
                                                        v_slip_meas)}))
    config = {"experiments": exps,
              "stages": {"slip_predictor": {"plugin": "fluctuation-log", "options": {}}},
              "models": [{"name": "toy-decay", "options": {}}]}
    (run_dir / "config.yaml").write_text(yaml.safe_dump(config))
    manifest = {"granlab_version": "0.1.0", "created": "2026-01-01T00:00:00Z",
                "plugins": {"slip_predictor": "fluctuation-log"},
                "inputs": {w: {"experiment.yaml": f"{i:064x}"} for i, w in enumerate(WALLS)}}
    (run_dir / "manifest.json").write_text(json.dumps(manifest))
    if with_model:
        m = run_dir / "models" / "toy-decay"
        m.mkdir(parents=True, exist_ok=True)
        fit = {"model": "toy-decay",
               "params": {"lam": {"value": LAM_TRUE, "ci_low": 3.8, "ci_high": 4.2,
                                  "unit": "d"}},
               "N": 120, "k": 1, "chi2_red": 1.1, "rmse_log_v": 0.04, "aic": 10.0, "bic": 12.0,
               "per_experiment": {w: {"rmse_log_v": 0.04, "chi2_red": 1.1, "N": 20}
                                  for w in WALLS[:n_walls]}}
        (m / "fit.json").write_text(json.dumps(fit))
        _write_pq(m / "predictions.parquet", pd.concat(preds, ignore_index=True))
    return run_dir
