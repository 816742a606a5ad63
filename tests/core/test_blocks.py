"""Block standard errors of the profiles: kinematics, stresses, fluctuations."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from granlab.core.experiment import Experiment
from granlab.core.kinematics.kernels import ring_block_replicates, ring_profile
from granlab.core.kinematics.profile import KinematicsOptions, velocity_profile


def _ar1(rng, t, cols, phi):
    x = np.empty((t, cols))
    x[0] = rng.standard_normal(cols)
    for k in range(1, t):
        x[k] = phi * x[k - 1] + np.sqrt(1 - phi**2) * rng.standard_normal(cols)
    return x


def test_ring_block_replicates_match_direct_recomputation():
    rng = np.random.default_rng(2)
    r = rng.uniform(0.0, 1.0, 5000)
    v = rng.normal(3.0, 1.0, r.size) * (1 + r)
    block = rng.integers(0, 6, r.size)
    edges = np.linspace(0, 1, 6)
    rep = ring_block_replicates(r, v, edges, block, 6)
    for g in range(6):
        st = ring_profile(r[block != g], v[block != g], edges)
        np.testing.assert_allclose(rep["mean"][g], st["mean"], rtol=1e-10)
        np.testing.assert_allclose(rep["var"][g], st["var"], rtol=1e-8)


def _experiment():
    return Experiment.model_validate({
        "name": "blocks", "geometry": {"kind": "annulus", "inner_radius_m": 0.1,
                                       "outer_radius_m": 0.2, "centre_px": [0.0, 0.0]},
        "particles": {"diameters_m": [0.01], "density_kg_m3": 1060.0, "thickness_m": 0.006},
        "optics": {"pixel_size_m": 1e-4}, "timing": {"frame_interval_s": 0.1},
        "drive": {"inner_wall_speed_m_s": 0.01}, "frames": None})


def _rigid_rotation_with_collective_noise(seed, frames=600, n=200, phi=0.9):
    """Disks on fixed radii turning with v = 0.005 (1 + a(t)) m/s, a an AR(1) (τ = 19
    frames, 10 %): every ring's mean speed wanders with a(t)."""
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.106, 0.194, n)
    th = rng.uniform(0, 2 * np.pi, n)
    a = 0.1 * _ar1(rng, frames, 1, phi)[:, 0]
    rows = []
    for t in range(frames):
        rows.append(pd.DataFrame({"frame": t, "particle": np.arange(n), "r": r,
                                  "theta": np.mod(th, 2 * np.pi)}))
        th = th + 0.005 * (1 + a[t]) * 0.1 / r + 1e-4 * rng.standard_normal(n) / r
    df = pd.concat(rows, ignore_index=True)
    x, y = df["r"] * np.cos(df["theta"]), df["r"] * np.sin(df["theta"])
    return df.assign(x=x, y=y, x_px=x / 1e-4, y_px=-y / 1e-4, radius_px=50.0,
                     radius=0.005, size_class=0, score=1.0)


def test_kinematics_block_errors_see_the_correlated_flow():
    """The collective fluctuation makes all samples of a frame move together: the block
    SEM of v is several times the particle-speed SEM, the block length follows the
    measured autocorrelation time and is recorded."""
    traj = _rigid_rotation_with_collective_noise(3)
    exp = _experiment()
    prof, summ = velocity_profile(traj, exp, KinematicsOptions())
    naive, _ = velocity_profile(traj, exp, KinematicsOptions(sem="samples"))
    ok = np.isfinite(prof["v_sem"])
    assert np.median(prof["v_sem"][ok] / naive["v_sem"][ok]) > 3
    assert summ["sem_method"] == "gamma (flat-top window)"
    assert summ["autocorrelation_time_frames"] > 8
    assert summ["sem_window_frames"] >= summ["autocorrelation_time_frames"]
    assert summ["sem_groups"] == 299 and summ["sem_group_frames"] == 2  # 599 > 500 pairs
    assert np.isfinite(prof["dv2_sem"][ok]).all() and (prof["gamma_dot_sem"][ok] > 0).all()
    assert summ["v_slip_sem_m_s"] > 3 * summ["v_slip_sem_samples_m_s"]


def _ar1_sem(phi: float, t: int) -> float:
    """Exact standard error of the mean of t samples of a unit-variance AR(1)."""
    var = (1 + phi) / (1 - phi) - 2 * phi * (1 - phi**t) / (t * (1 - phi) ** 2)
    return float(np.sqrt(var / t))


def test_stress_block_sems_of_ar1_frames_are_the_analytic_sem():
    """The coarse-grainer's τ and P errors (block jackknife of per-frame rows) on AR(1)
    per-frame stresses: the analytic SEM within 10 % (24 bins: each bin's own
    autocorrelation time scatters by ~12 %); std/√n_frames 3x too small."""
    from granlab.plugins.coarse_grainer.errors import block_sems

    phi, t, bins = 0.8, 1500, 24
    rng = np.random.default_rng(12)
    s_rt = 2.0 + 0.3 * _ar1(rng, t, bins, phi)
    p = 40.0 + 1.5 * _ar1(rng, t, bins, phi)
    rows = pd.DataFrame({"frame": np.repeat(np.arange(t), bins),
                         "r": np.tile(0.1 + 0.01 * np.arange(bins), t),
                         "sigma_rt": s_rt.ravel(), "pressure": p.ravel()})
    sems, info = block_sems(rows)
    exact = _ar1_sem(phi, t)
    assert np.sqrt(np.mean(sems["tau"] ** 2)) / (0.3 * exact) == pytest.approx(1, abs=0.1)
    assert np.sqrt(np.mean(sems["pressure"] ** 2)) / (1.5 * exact) == pytest.approx(
        1, abs=0.1)
    assert info["autocorrelation_time_frames_pressure"] == pytest.approx(9.0, rel=0.3)
    naive = np.mean(s_rt.std(axis=0, ddof=1)) / np.sqrt(t)
    assert naive < 0.5 * 0.3 * exact


def _rings_with_own_ar1(seed, frames=600, per_ring=16, phi=0.8, amp=0.1):
    """Disks on 13 ring centres (0.65 d rings); every ring turns at v = 0.005 (1 +
    a_k(t)) m/s with its own AR(1) a_k (std ``amp``), plus 1 mm/s per-disk noise."""
    rng = np.random.default_rng(seed)
    radii = 0.1 + 0.0065 * (np.arange(1, 14) + 0.5)
    r = np.repeat(radii, per_ring)
    th = rng.uniform(0, 2 * np.pi, r.size)
    a = amp * _ar1(rng, frames, radii.size, phi)
    rows = []
    for t in range(frames):
        rows.append(pd.DataFrame({"frame": t, "particle": np.arange(r.size), "r": r,
                                  "theta": np.mod(th, 2 * np.pi)}))
        v = 0.005 * (1 + np.repeat(a[t], per_ring)) + 1e-3 * rng.standard_normal(r.size)
        th = th + v * 0.1 / r
    df = pd.concat(rows, ignore_index=True)
    x, y = df["r"] * np.cos(df["theta"]), df["r"] * np.sin(df["theta"])
    return df.assign(x=x, y=y, x_px=x / 1e-4, y_px=-y / 1e-4, radius_px=50.0,
                     radius=0.005, size_class=0, score=1.0)


def test_kinematics_block_sem_is_the_analytic_sem_of_correlated_rings():
    """Each ring's speed follows its own AR(1) (10 %, φ = 0.8, τ = 9 frames): the ring
    mean's error is 0.1 v SEM(a) ⊕ noise/√n; the block v_sem matches it within 12 %
    (pooled over 13 rings and 2 runs), the particle-speed one is > 2.5x too small."""
    exp = _experiment()
    exact = np.hypot(0.1 * 0.005 * _ar1_sem(0.8, 599), 1e-3 / np.sqrt(599 * 16))
    block, naive = [], []
    for seed in (30, 31):
        traj = _rings_with_own_ar1(seed)
        prof, summ = velocity_profile(traj, exp, KinematicsOptions())
        ok = np.isfinite(prof["v_sem"].to_numpy()) & (prof["n"].to_numpy() > 0)
        assert ok.sum() == 13 and summ["autocorrelation_time_frames"] > 4
        block.append(prof["v_sem"].to_numpy()[ok] ** 2)
        samp, _ = velocity_profile(traj, exp, KinematicsOptions(sem="samples"))
        naive.append(samp["v_sem"].to_numpy()[ok] ** 2)
    assert np.sqrt(np.mean(block)) / exact == pytest.approx(1.0, abs=0.12)
    assert np.sqrt(np.mean(naive)) < exact / 2.5


def _ring_sum_rows(rng, t, rings, phi, s_a, s_pix, n_pix) -> pd.DataFrame:
    """Per-frame ring sums of pixels 0.4 + a_k(t) + noise (a_k: AR(1), std s_a)."""
    mean = 0.4 + s_a * _ar1(rng, t, rings, phi)
    sum_e = np.sqrt(n_pix) * s_pix * rng.standard_normal((t, rings))
    sum_e2 = s_pix**2 * (n_pix + np.sqrt(2 * n_pix) * rng.standard_normal((t, rings)))
    frame = np.repeat(np.arange(t), rings)
    return pd.DataFrame({
        "frame": frame, "ring": np.tile(np.arange(rings), t),
        "r": np.tile(0.1 + 0.005 * np.arange(rings), t),
        "dr": np.tile(0.005 * np.arange(rings), t), "count": n_pix,
        "sum": (n_pix * mean + sum_e).ravel(),
        "sumsq": (n_pix * mean**2 + 2 * mean * sum_e + sum_e2).ravel(),
        "sum_fstd": s_pix, "sum_fstd2": s_pix**2, "n_frames": 1, "block": frame // 5})


def test_fluctuation_F_sem_is_the_analytic_sem_of_a_correlated_brightness():
    """Ring pixels = 0.4 + a_k(t) + pixel noise, a_k an AR(1) per ring (std 0.05,
    φ = 0.9): F² = σ_pix² + the time variance of a, whose error for an AR(1) is
    σ_a² √(2 (1 + φ²) / ((1 − φ²) T)); F_sem (delete-one-group jackknife of the ring
    sums, with their autocorrelation) matches SEM(F²)/(2F) within 15 % pooled over 20
    rings and 4 runs."""
    from granlab.core.fluctuations.profile import FluctuationStage

    phi, t, rings, n_pix, s_pix, s_a = 0.9, 800, 20, 1000.0, 0.1, 0.05
    got, want = [], []
    for seed in range(13, 17):
        rows = _ring_sum_rows(np.random.default_rng(seed), t, rings, phi, s_a, s_pix,
                              n_pix)
        stage = FluctuationStage({"sem_block_frames": 5})
        prof = stage.conclude(stage.merge([rows]), None)
        sem_f2 = np.hypot(s_a**2 * np.sqrt(2 * (1 + phi**2) / ((1 - phi**2) * t)),
                          s_pix**2 * np.sqrt(2 / (n_pix * t)))
        want.append((sem_f2 / (2 * prof["F"].to_numpy())) ** 2)
        got.append(prof["F_sem"].to_numpy() ** 2)
        assert prof["sem_groups_used"].iloc[0] == 160  # one replicate per block
    assert np.sqrt(np.mean(got) / np.mean(want)) == pytest.approx(1.0, abs=0.15)


def test_mu_sem_comes_from_the_ratio_when_tau_and_p_move_together():
    """σ_rθ = 0.3 P + small noise, P an AR(1) (10 %): μ = τ/P barely moves, so its
    error is the noise's (0.2 SEM_AR1 / 40 within 15 %), while the error propagated
    from independent τ and P would be > 5x larger; rheology uses the ratio's error."""
    from granlab.core.rheology.measure import measure_rheology
    from granlab.plugins.coarse_grainer.common import time_average

    phi, t, bins = 0.8, 1500, 6
    rng = np.random.default_rng(14)
    p = 40.0 + 4.0 * _ar1(rng, t, bins, phi)
    s_rt = 0.3 * p + 0.2 * _ar1(rng, t, bins, phi)
    r = 0.1 + 0.0065 * (np.arange(bins) + 0.5)
    rows = pd.DataFrame({"frame": np.repeat(np.arange(t), bins), "r": np.tile(r, t),
                         "dr": np.tile(r - 0.1, t), "sigma_rt": s_rt.ravel(),
                         "sigma_rr": p.ravel(), "sigma_tt": p.ravel(),
                         "pressure": p.ravel()})
    exp = _experiment()
    st = time_average(rows, exp, 0.01)
    exact = 0.2 * _ar1_sem(phi, t) / 40.0
    assert np.sqrt(np.mean(st["mu_sem"] ** 2)) / exact == pytest.approx(1.0, abs=0.15)
    indep = np.hypot(st["tau_sem"], st["tau"] / st["pressure"] * st["pressure_sem"])
    assert np.all(indep / st["pressure"] > 5 * st["mu_sem"])
    vel = pd.DataFrame({"dr": r - 0.1, "r": r, "v_theta": 0.01 * np.exp(-(r - 0.1) / 0.02),
                        "v_sem": 1e-4, "n": 1000, "dv2": 1e-6, "dv2_sem": 1e-7,
                        "gamma_dot": -0.5, "gamma_dot_sem": 0.01})
    meas = measure_rheology(vel, st, exp)
    np.testing.assert_allclose(meas["mu_sem"], st["mu_sem"], rtol=1e-6)
