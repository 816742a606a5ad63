"""Standard errors of the stress profile: per-frame series (Γ-method), force errors."""

from __future__ import annotations

import numpy as np
import pytest
from test_stress import RI, experiment, lattice_contacts

from granlab.core.stages import FrameData, StageContext
from granlab.plugins.coarse_grainer.common import annulus_bins, frame_rows, time_average
from granlab.plugins.coarse_grainer.errors import with_force_variance
from granlab.plugins.coarse_grainer.ring_virial import (
    RingVirialCoarseGrainer,
    RingVirialOptions,
    ring_virial_frames,
)


def test_force_errors_propagate_into_pressure_variance():
    """Ring-virial P = Σ l·f / (2A): a contact at the bond midpoint has l·ê_n = -a/2 and
    l·ê_t = 0, so Var P = Σ_ring (a/2)² s_n² / (4 A²), whatever s_t."""
    a = 0.005
    c, p = lattice_contacts(lambda x, y: (300 + 0 * x, 0 * x, 300 + 0 * x), a)
    s_n, s_t = 0.1, 0.05
    c = c.assign(f_n_sem=s_n, f_t_sem=s_t)
    exp = experiment(d=a)
    opt = RingVirialOptions()
    rows = ring_virial_frames(c, p, exp, opt)
    out = with_force_variance(rows, c, lambda cc: ring_virial_frames(cc, p, exp, opt),
                              draws=400, seed=1)
    edges, _ = annulus_bins(exp, opt.ring_width_d)
    area = np.pi * (edges[1:] ** 2 - edges[:-1] ** 2)
    ring = np.searchsorted(edges, np.hypot(p["x"], p["y"]), side="right") - 1
    per_disk = c.groupby("i").size().reindex(np.arange(len(p)), fill_value=0).to_numpy()
    n_c = np.bincount(ring[(ring >= 0) & (ring < len(area))],
                      per_disk[(ring >= 0) & (ring < len(area))], len(area))
    expected = n_c * (a / 2) ** 2 * s_n**2 / (4 * area**2)
    got = out["pressure_force_var"].to_numpy()
    inner = n_c > 50
    np.testing.assert_allclose(got[inner], expected[inner], rtol=0.2)
    assert out["n_force_sem_missing"].iloc[0] == 0
    # without force errors in the table: NaN, and the time average keeps the frame part
    plain = with_force_variance(rows, c.drop(columns=["f_n_sem"]), None, 8, 0)
    assert plain["pressure_force_var"].isna().all()


def test_force_sem_reaches_the_profile_and_inf_is_counted():
    a = 0.005
    c, p = lattice_contacts(lambda x, y: (300 + 0 * x, 0 * x, 300 + 0 * x), a)
    c = c.assign(f_n_sem=0.2, f_t_sem=0.2)
    c.loc[c.index[:5], "f_n_sem"] = np.inf
    exp = experiment(d=a)
    stage = RingVirialCoarseGrainer({"force_error_draws": 16})
    ctx = StageContext(experiment=exp)
    rows = [stage.process_frame(FrameData(frame=f, tables={
        "contacts": c.assign(frame=f), "trajectories": p.assign(frame=f)}), ctx)
        for f in range(3)]
    prof = stage.conclude(stage.merge(rows), ctx)
    ok = prof["pressure"] > 0
    assert (prof["pressure_sem_forces"][ok] > 0).all()
    # identical frames: no scatter over frames. The measured frames carry their force
    # errors, so the force part is reported beside the error, not added to it (it
    # would count force noise that changes between frames twice)
    np.testing.assert_allclose(prof["pressure_sem"][ok], 0.0, atol=1e-12)
    np.testing.assert_allclose(prof["pressure_sem"], prof["pressure_sem_frames"])
    assert rows[0]["n_force_sem_missing"].iloc[0] == 5


def test_block_sem_follows_the_autocorrelation():
    """AR(1) per-frame pressure (φ = 0.8, τ = 9 frames): the Γ-method error matches the
    true error of the time mean, σ √(τ/T); the naive std/√T is 3× too small."""
    exp = experiment()
    _, r_c = annulus_bins(exp, 0.65)
    t_frames, phi, sigma = 4000, 0.8, 5.0
    rng = np.random.default_rng(5)
    x = np.empty((t_frames, len(r_c)))
    x[0] = sigma * rng.standard_normal(len(r_c))
    for t in range(1, t_frames):
        x[t] = phi * x[t - 1] + sigma * np.sqrt(1 - phi**2) * rng.standard_normal(len(r_c))
    comps = {"sigma_rr": 100 + x, "sigma_tt": 100 + x, "sigma_rt": 30 + 0 * x,
             "sigma_asym": 0 * x}
    rows = frame_rows(np.arange(t_frames), r_c, RI, comps)
    prof = time_average(rows, exp, 0.0)
    true_sem = sigma * np.sqrt((1 + phi) / (1 - phi) / t_frames)
    assert np.median(prof["pressure_sem"]) == pytest.approx(true_sem, rel=0.15)
    naive = np.median(prof["pressure_std"] / np.sqrt(prof["n_frames"]))
    assert naive < 0.45 * true_sem
    assert prof["autocorrelation_time_frames_pressure"].iloc[0] == pytest.approx(9.0, rel=0.3)
    assert prof["sem_window_frames_pressure"].iloc[0] >= 9  # the window spans the decay
    assert prof["pressure_autocorr_frames"].to_numpy() == pytest.approx(9.0, rel=0.4)
