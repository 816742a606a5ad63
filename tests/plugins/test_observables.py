"""Built-in fluctuation observables and the fluidity predictor, on profiles with known
answers."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from granlab.core.errors import ConfigError, DataError
from granlab.core.fluctuations.profile import FluctuationOptions
from granlab.plugins.fluctuation_observable import (
    DiskTrackObservable,
    MaeDebiasedObservable,
    MaeObservable,
    RingCvObservable,
    SignedExcessObservable,
)
from granlab.plugins.slip_predictor.fluidity import FluidityFluctuationPredictor, outer_dv

D = 0.01
EXP = SimpleNamespace(mean_diameter_m=D, geometry=SimpleNamespace(
    inner_radius_m=0.15, outer_radius_m=0.15 + 10 * D))  # gap 10 d
WIN = FluctuationOptions(fit_start_d=1.0, excess_from_outer_d=3.0)  # bulk 1-7 d, wall 7-10 d


def _profile(near: float, mean: float = 2.0) -> pd.DataFrame:
    x = np.arange(0.5, 10.0, 0.5)
    f = np.where(x >= 7.0, 0.4 + near, 0.4)  # flat bulk; a step near the wall
    return pd.DataFrame({"dr": x * D, "F": f, "F_norm": f / mean,
                         "mean_intensity": np.full(x.size, mean), "n_pixels": 100})


def test_signed_excess_counts_only_excess_above_the_bulk():
    up = {"fluctuation_profile": _profile(+0.2)}
    down = {"fluctuation_profile": _profile(-0.2)}
    assert SignedExcessObservable({}).compute(up, EXP, WIN)["value"] == pytest.approx(0.1)
    assert SignedExcessObservable({}).compute(down, EXP, WIN)["value"] == 0.0
    # the unsigned MAE counts the deficit as much as the excess
    mae_down = MaeObservable({}).compute(down, EXP, WIN)["value"]
    assert mae_down == pytest.approx(0.1) and mae_down == pytest.approx(
        MaeObservable({}).compute(up, EXP, WIN)["value"])


def test_signed_excess_is_normalised_by_the_local_mean():
    prof = _profile(+0.2)
    prof.loc[prof["dr"] >= 7 * D, "mean_intensity"] = 4.0  # a brighter wall region
    tables = {"fluctuation_profile": prof}
    assert SignedExcessObservable({}).compute(tables, EXP, WIN)["value"] == pytest.approx(0.05)


def test_ring_cv_ratio_and_jackknife_sem():
    prof = _profile(+0.2)
    rng = np.random.default_rng(1)
    for g in range(6):
        prof[f"F_jk{g}"] = prof["F"] * (1 + 0.01 * rng.normal(size=len(prof)))
    out = RingCvObservable({}).compute({"fluctuation_profile": prof}, EXP, WIN)
    assert out["value"] == pytest.approx(0.6 / 0.4)
    assert 0 < out["sem"] < 0.05
    assert out["inner_region_d"] == [1.0, 7.0] and out["outer_region_d"] == [7.0, 10.0]


def _with_replicates(prof: pd.DataFrame, noise: float, seed: int = 2) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    for g in range(12):
        prof[f"F_norm_jk{g}"] = prof["F_norm"] + noise * rng.normal(size=len(prof))
    return prof


def test_debiased_mae_removes_the_noise_floor_only():
    big = {"fluctuation_profile": _with_replicates(_profile(+0.2), 0.002)}
    raw = MaeObservable({}).compute(big, EXP, WIN)["value"]
    out = MaeDebiasedObservable({}).compute(big, EXP, WIN)
    assert raw == pytest.approx(0.1)  # the step of F_norm, 0.2 / 2
    assert out["value"] == pytest.approx(0.1, rel=0.02) and out["value"] <= raw
    assert out["sem"] > 0 and out["outer_region_d"] == [7.0, 10.0]
    # deviations of the order of the noise are mostly removed, large ones kept
    for dev, low, high in ((0.02, 0.0, 0.5), (0.06, 0.95, 1.0)):
        prof = _with_replicates(_profile(0.0), 0.01)
        near = prof["dr"] >= 7 * D
        prof.loc[near, "F_norm"] += np.resize([1.0, -1.0], int(near.sum())) * dev
        tables = {"fluctuation_profile": prof}
        raw = MaeObservable({}).compute(tables, EXP, WIN)["value"]
        value = MaeDebiasedObservable({}).compute(tables, EXP, WIN)["value"]
        assert raw == pytest.approx(dev) and low * raw < value < high * raw


def test_debiased_mae_names_what_it_lacks():
    with pytest.raises(DataError, match="replicates"):
        MaeDebiasedObservable({}).compute({"fluctuation_profile": _profile(0.2)}, EXP, WIN)
    flat = {"fluctuation_profile": _with_replicates(_profile(0.0), 0.01)}
    with pytest.raises(DataError, match="no near-wall excess above the profile's noise"):
        MaeDebiasedObservable({}).compute(flat, EXP, WIN)


def test_profile_observables_name_what_they_lack():
    prof = _profile(0.1).drop(columns=["mean_intensity"])
    with pytest.raises(DataError, match="mean_intensity"):
        RingCvObservable({}).compute({"fluctuation_profile": prof}, EXP, WIN)
    with pytest.raises(ConfigError, match="near-wall region"):
        RingCvObservable({}).compute({"fluctuation_profile": _profile(0.1)}, EXP,
                                     FluctuationOptions(fit_start_d=1.0,
                                                        excess_from_outer_d=0.2))


def _tracks(cv_bulk: float, cv_wall: float, with_g2: bool):
    """Tracks 0-19 in the bulk (Δr 3 d), 20-39 at the wall (9 d); load 1 ± cv."""
    rows, contacts = [], []
    for p in range(40):
        x_d, cv = (3.0, cv_bulk) if p < 20 else (9.0, cv_wall)
        for k, frame in enumerate((0, 4, 8, 12)):
            s = 1.0 + cv * (1 if k % 2 else -1) * np.sqrt(3 / 4)  # sample std = cv
            rows.append({"frame": frame, "particle": p, "r": 0.15 + x_d * D, "g2": 5 * s})
            contacts += [{"frame": frame, "i": p, "j": -1, "f": 0.5 * s},
                         {"frame": frame, "i": p, "j": -2, "f": -0.5 * s}]
    traj = pd.DataFrame(rows)
    if not with_g2:
        traj = traj.drop(columns=["g2"])
    return {"trajectories": traj, "contacts": pd.DataFrame(contacts)}


@pytest.mark.parametrize("with_g2", [False, True])
def test_disk_load_along_tracks(with_g2):
    out = DiskTrackObservable({}).compute(_tracks(0.1, 0.3, with_g2), EXP, WIN)
    assert out["value"] == pytest.approx(3.0)
    assert out["n_tracks_wall"] == 20 and out["n_tracks_inner"] == 20
    assert ("g2" in out["source"]) == with_g2
    assert out["sem"] == pytest.approx(0.0, abs=1e-9)  # every track alike


def test_disk_tracks_need_matching_ids():
    t = _tracks(0.1, 0.3, False)
    t["contacts"]["i"] += 1000
    with pytest.raises(DataError, match="matches a tracked particle"):
        DiskTrackObservable({}).compute(t, EXP, WIN)


class _Model:
    def __init__(self, g):
        self.g = g

    def wall_fluidity(self, data):
        return (2.0, self.g[data.name])


def _wall(name, dv):
    r = np.linspace(0.15, 0.25, 8)
    vel = pd.DataFrame({"r": r, "dv2": np.full(r.size, dv**2), "v_theta": 0.01})
    meas = pd.DataFrame({"r": r, "pressure": np.full(r.size, 40.0)})
    return SimpleNamespace(name=name, velocity=vel, measured=meas, diameter_m=D,
                           areal_density_kg_m2=6.7)


def test_fluidity_predictor_follows_zhang_kamrin_from_the_other_walls():
    obs = {"a": 0.01, "b": 0.02, "c": 0.04, "d": 0.08, "x": 0.03}
    dv = {k: 0.05 * v**0.5 for k, v in obs.items()}  # δv = 0.05 obs^0.5 (m/s)
    g = {k: 0.8 * dv[k] / D for k in obs}  # g = c δv/d, c = 0.8
    others = {k: _wall(k, dv[k]) for k in "abcd"}
    table = pd.DataFrame({"experiment": list(obs), "mae": list(obs.values()),
                          "mae_sem": np.nan, "v_slip": 1e-3, "v_slip_sem": np.nan})
    pred = FluidityFluctuationPredictor({"form": "loglog"})
    target = _wall("x", float("nan"))  # its kinematics are never read
    (g_in, g_out), note = pred.blind_wall_g(_Model(g), others, table, "x", target)
    assert g_in == 2.0
    assert note["c_fluidity"] == pytest.approx(0.8)
    assert note["dv_outer_pred_m_s"] == pytest.approx(dv["x"], rel=1e-9)
    assert g_out == pytest.approx(g["x"], rel=1e-9)
    assert note["g_outer_dimensionless"] == pytest.approx(g["x"] * D * np.sqrt(6.7 / 40))
    assert outer_dv(others["a"].velocity, 3) == pytest.approx(dv["a"])
