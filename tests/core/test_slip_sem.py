"""The standard errors the slip relation is weighted with: v_slip_sem from time blocks."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from granlab.core.experiment import Experiment
from granlab.core.kinematics.profile import KinematicsOptions, velocity_profile
from granlab.plugins.twin.readers import truth_trajectories

RI, RO, D, DT = 0.05, 0.09, 0.01, 0.1


def _experiment():
    return Experiment.model_validate({
        "name": "sem",
        "geometry": {"kind": "annulus", "inner_radius_m": RI, "outer_radius_m": RO,
                     "centre_px": [500.0, 500.0]},
        "particles": {"diameters_m": [D]},
        "optics": {"pixel_size_m": 2e-4},
        "timing": {"frame_interval_s": DT},
    })


def _run(rng, frames=120, tau=3.0, amp=2e-3, v0=5e-3):
    """Disks on rings; the speed of every disk is v0 + a slow common fluctuation
    (AR(1), correlation time ``tau`` frames, std ``amp``) + small independent noise, so
    the particle speeds of one frame are far from independent samples."""
    radii = np.arange(RI + 0.5 * D, RO, 0.6 * D)
    per_ring = 40
    r = np.repeat(radii, per_ring)
    th = rng.uniform(0, 2 * np.pi, r.size)
    phi = np.exp(-1.0 / tau)
    u = amp * rng.standard_normal()
    rows = []
    speeds = []
    for k in range(frames):
        rows.append(pd.DataFrame({"frame": k, "particle": np.arange(r.size),
                                  "x": r * np.cos(th), "y": r * np.sin(th), "radius": D / 2}))
        v = v0 + u + 1e-4 * rng.standard_normal(r.size)
        speeds.append(v0 + u)
        th = th + v * DT / r
        u = phi * u + amp * np.sqrt(1 - phi**2) * rng.standard_normal()
    return pd.concat(rows, ignore_index=True), np.mean(speeds[:-1])


def test_block_sem_follows_run_to_run_scatter():
    """Blocks (15 frames) longer than the correlation time (3 frames): the block
    standard error predicts the scatter of v_slip between independent runs."""
    exp = _experiment()
    rng = np.random.default_rng(5)
    slips, block_sems, sample_sems, jack_sems, taus, dofs = [], [], [], [], [], []
    for _ in range(24):
        df, _ = _run(rng)
        traj = truth_trajectories(df, exp)
        _, summ = velocity_profile(traj, exp, KinematicsOptions(sem="samples"))
        slips.append(summ["v_slip_m_s"])
        block_sems.append(summ["v_slip_sem_m_s"])
        sample_sems.append(summ["v_slip_sem_samples_m_s"])
        assert summ["v_slip_sem_blocks"] == 8
        _, jack = velocity_profile(traj, exp, KinematicsOptions())  # sem: blocks
        assert jack["v_slip_m_s"] == summ["v_slip_m_s"]
        jack_sems.append(jack["v_slip_sem_m_s"])
        taus.append(jack["autocorrelation_time_frames_v_slip"])
        dofs.append(jack["v_slip_sem_dof"])
        assert jack["sem_window_frames_v_slip"] >= 1
        assert jack["v_slip_sem_method"].startswith("initial monotone sequence")
    scatter = np.std(slips, ddof=1)
    assert 0.6 < np.mean(block_sems) / scatter < 1.5
    # the default block jackknife (block length from the autocorrelation) does too
    assert 0.6 < np.mean(jack_sems) / scatter < 1.5
    # v_slip's correlation from the slip rings together: τ of the common AR(1) speed
    # fluctuation, (1 + φ)/(1 − φ) with φ = exp(−1/3), about 6 frames
    phi = np.exp(-1 / 3)
    assert np.median(taus) == pytest.approx((1 + phi) / (1 - phi), rel=0.35)
    assert all(3 < d < 119 for d in dofs)
    assert summ["v_slip_sem_dof"] == summ["v_slip_sem_blocks"] - 1  # sem: samples
    # the particle-speed standard error ignores the correlation: far too small
    assert np.mean(sample_sems) < 0.2 * scatter


def test_one_block_keeps_the_sample_sem():
    exp = _experiment()
    df, _ = _run(np.random.default_rng(1), frames=20)
    _, summ = velocity_profile(truth_trajectories(df, exp), exp,
                               KinematicsOptions(sem="samples", slip_sem_blocks=1))
    assert summ["v_slip_sem_m_s"] == pytest.approx(summ["v_slip_sem_samples_m_s"])
    assert summ["v_slip_sem_blocks"] == 0
