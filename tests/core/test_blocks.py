"""Block standard errors: autocorrelation time, block jackknife, kinematics profiles."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from granlab.core.experiment import Experiment
from granlab.core.kernels.blocks import (
    autocorrelation_time,
    block_length,
    frame_blocks,
    jackknife_sem,
)
from granlab.core.kernels.kinematics import ring_block_replicates, ring_profile
from granlab.core.kinematics import KinematicsOptions, velocity_profile


def _ar1(rng, t, cols, phi):
    x = np.empty((t, cols))
    x[0] = rng.standard_normal(cols)
    for k in range(1, t):
        x[k] = phi * x[k - 1] + np.sqrt(1 - phi**2) * rng.standard_normal(cols)
    return x


def test_autocorrelation_time_of_ar1_and_white_noise():
    rng = np.random.default_rng(0)
    tau, rho = autocorrelation_time(_ar1(rng, 3000, 8, 0.9))
    assert tau == pytest.approx(19.0, rel=0.2)  # (1 + φ)/(1 − φ)
    assert rho[0] == pytest.approx(1.0) and rho[1] == pytest.approx(0.9, abs=0.03)
    tau_w, _ = autocorrelation_time(rng.standard_normal((3000, 8)))
    assert tau_w == pytest.approx(1.0, abs=0.15)
    assert block_length(19.0, 3000) == 38 and block_length(19.0, 100) == 10
    assert block_length(0.5, 100) == 2


def test_frame_blocks_and_jackknife_of_a_mean():
    frames = np.repeat(np.arange(20), 3)
    block, n = frame_blocks(frames, 4)
    assert n == 5 and np.all(np.diff(block) >= 0) and np.bincount(block).tolist() == [12] * 5
    # for a mean, the delete-one-block jackknife equals the SEM of the block means
    rng = np.random.default_rng(1)
    means = rng.normal(size=10)
    reps = np.array([np.delete(means, g).mean() for g in range(10)])
    assert jackknife_sem(reps) == pytest.approx(means.std(ddof=1) / np.sqrt(10))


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
    assert summ["sem_method"] == "block jackknife"
    assert summ["autocorrelation_time_frames"] > 8
    assert summ["sem_block_frames"] == min(int(np.ceil(2 * summ[
        "autocorrelation_time_frames"])), 60)
    assert summ["sem_blocks"] == 600 // summ["sem_block_frames"]
    assert np.isfinite(prof["dv2_sem"][ok]).all() and (prof["gamma_dot_sem"][ok] > 0).all()
    assert summ["v_slip_sem_m_s"] > 3 * summ["v_slip_sem_samples_m_s"]
