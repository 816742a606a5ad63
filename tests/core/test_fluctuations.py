"""Fluctuation profile: streamed ring statistics against an in-memory reference, fit, MAE."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from granlab.core.errors import ConfigError, DataError
from granlab.core.experiment import Experiment
from granlab.core.fluctuations import kernels as KF
from granlab.core.fluctuations.profile import FluctuationOptions, FluctuationStage, fluctuation_fit
from granlab.core.schemas import validate_table
from granlab.core.stages import FrameData, StageContext

PX = 5e-4  # m / px
RI, RO, D = 0.03, 0.08, 0.005  # 60 px .. 160 px, disks of 10 px


def experiment():
    return Experiment.model_validate({
        "name": "fluct",
        "geometry": {"kind": "annulus", "inner_radius_m": RI, "outer_radius_m": RO,
                     "centre_px": [170.3, 168.8]},
        "particles": {"diameters_m": [D]},
        "optics": {"pixel_size_m": PX, "particle_channel": "red",
                   "fringe_channel": "green"},
        "timing": {"frame_interval_s": 0.1},
    })


def disks(rng, n=400):
    r = np.sqrt(rng.uniform((RI + D / 2) ** 2, (RO - D / 2) ** 2, n))
    th = rng.uniform(0, 2 * np.pi, n)
    x_px = 170.3 + r * np.cos(th) / PX
    y_px = 168.8 - r * np.sin(th) / PX
    return x_px, y_px, np.full(n, D / 2 / PX * 0.9)


def frames(rng, n_frames=6, shape=(340, 345)):
    """Images: red disks on a dark background; green noise whose std grows near the
    outer wall (like a rough wall) on top of a linear decrease from the inner wall."""
    x_px, y_px, rad = disks(rng)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    r = np.hypot(xx - 170.3, -(yy - 168.8)) * PX
    dr_d = (r - RI) / D
    sd = 0.2 - 0.01 * dr_d + 0.15 * np.exp(-(RO - r) / (1.5 * D))
    mask = KF.disk_mask(shape, x_px, y_px, rad, margin_px=0.0).astype(bool)
    out = []
    for _ in range(n_frames):
        img = np.zeros(shape + (3,), np.float32)
        img[..., 0] = np.where(mask, 0.8, 0.05) + rng.normal(0, 0.02, shape)
        img[..., 1] = np.where(mask, 0.4 + np.clip(sd, 0, None) * rng.normal(size=shape),
                               0.0)
        out.append(img)
    return out, mask, (x_px, y_px, rad)


def run(stage, imgs, exp, tables=None):
    ctx = StageContext(experiment=exp)
    stage.prepare(ctx)
    parts = [stage.process_frame(FrameData(frame=k, image=im, tables=tables or {}), ctx)
             for k, im in enumerate(imgs)]
    return parts, stage.conclude(stage.merge(parts), ctx), ctx


def reference(imgs, mask, exp, width_d=0.57):
    """Direct computation with the whole (small) stack in memory."""
    h, w = mask.shape
    yy, xx = np.mgrid[0:h, 0:w]
    r = np.hypot(xx - 170.3, yy - 168.8) * PX
    edges = RI + width_d * D * np.arange(int(np.floor((RO - RI) / (width_d * D) + 1e-9)) + 1)
    ring = np.searchsorted(edges, r, side="right") - 1
    stack = np.stack([im[..., 1] for im in imgs])
    sel = mask & (ring >= 0) & (ring < len(edges) - 1)
    F = np.array([stack[:, sel & (ring == k)].astype(float).std(ddof=1)
                  for k in range(len(edges) - 1)])
    mean_all = stack[:, sel].astype(float).mean()
    return F, F / mean_all


def test_streamed_profile_equals_in_memory_reference():
    rng = np.random.default_rng(0)
    exp = experiment()
    imgs, mask, _ = frames(rng)
    parts, prof, _ = run(FluctuationStage({"particle_threshold": 0.4}), imgs, exp)
    validate_table(prof, "fluctuation_profile")
    F, Fn = reference(imgs, mask, exp)
    assert len(prof) == len(F)
    assert np.allclose(prof["F"], F, rtol=1e-9)
    assert np.allclose(prof["F_norm"], Fn, rtol=1e-9)
    assert np.allclose(prof["dr"], (np.arange(len(F)) + 0.5) * 0.57 * D)
    assert (prof["n_frames"] == len(imgs)).all()
    # the merge is associative: chunks merged, then merged again, give the same profile
    st = FluctuationStage({"particle_threshold": 0.4})
    ctx = StageContext(experiment=exp)
    chunked = st.conclude(st.merge([st.merge(parts[:2]), st.merge(parts[2:])]), ctx)
    assert np.allclose(chunked["F"], prof["F"], rtol=1e-12)


def test_otsu_and_disk_masks_select_the_particles():
    rng = np.random.default_rng(1)
    exp = experiment()
    imgs, mask, (x, y, rad) = frames(rng, n_frames=3)
    F, _ = reference(imgs, mask, exp)
    _, otsu, _ = run(FluctuationStage(), imgs, exp)
    assert np.allclose(otsu["F"], F, rtol=1e-3)
    traj = pd.DataFrame({"frame": 0, "particle": np.arange(len(x)), "x_px": x, "y_px": y,
                         "radius_px": rad})
    st = FluctuationStage({"particle_mask": "disks", "disk_margin_px": 0.0})
    assert st.input_tables == ("trajectories",)
    _, dprof, _ = run(st, imgs, exp, {"trajectories": traj})
    assert np.allclose(dprof["F"], F, rtol=1e-3)
    with pytest.raises(DataError):
        run(st, imgs[:1], exp)


def test_ring_sums_kernel_counts_and_channels():
    img = np.zeros((20, 20, 3), np.float32)
    img[..., 0] = 1.0
    img[..., 1] = np.arange(400, dtype=np.float32).reshape(20, 20) / 400
    rmap = np.full((20, 20), -1, np.int16)
    rmap[5:10, :] = 0
    rmap[10:12, 3:6] = 1
    n, s1, s2 = KF.ring_sums(img, (1, 0), rmap, 0, 0, 2, 0.5)
    assert n.tolist() == [100, 6]
    assert np.isclose(s1[0], img[5:10, :, 1].sum()) and np.isclose(s2[1], (img[10:12, 3:6, 1]
                                                                            ** 2).sum())
    n0, _, _ = KF.ring_sums(img, (1, 0), rmap, 0, 0, 2, 1.5)  # nothing above the threshold
    assert n0.sum() == 0


def test_fit_recovers_line_and_excess():
    exp = experiment()
    gap_d = (RO - RI) / D  # 10 d
    dr_d = np.arange(0.25, gap_d, 0.5)
    line = 0.5 - 0.02 * dr_d
    excess = np.where(dr_d > gap_d - 3, 0.1, 0.0)
    prof = pd.DataFrame({"dr": dr_d * D, "F": line + excess, "F_norm": line + excess,
                         "n_pixels": 100})
    opt = FluctuationOptions(fit_start_d=1.0, fit_stop_from_outer_d=4.0,
                             excess_from_outer_d=4.0)
    fit = fluctuation_fit(prof, exp, opt)
    assert np.isclose(fit["slope_per_d"], -0.02) and np.isclose(fit["intercept"], 0.5)
    assert np.isclose(fit["slope"], -0.02 / D)
    in_exc = dr_d >= gap_d - 4
    assert np.isclose(fit["mae"], excess[in_exc].mean())
    assert fit["inner_region_d"] == [1.0, 6.0] and fit["outer_region_d"] == [6.0, 10.0]
    flat = fluctuation_fit(prof.assign(F_norm=line), exp, opt)
    assert flat["mae"] < 1e-12
    with pytest.raises(ConfigError):
        fluctuation_fit(prof, exp, FluctuationOptions(fit_start_d=5.9,
                                                      fit_stop_from_outer_d=4.0))


def test_rough_wall_gives_larger_mae_than_smooth():
    """End to end on synthetic images: an excess of near-wall noise raises the MAE."""
    rng = np.random.default_rng(2)
    exp = experiment()
    imgs, mask, _ = frames(rng, n_frames=3)
    _, rough, _ = run(FluctuationStage(), imgs, exp)
    smooth_imgs = []
    yy, xx = np.mgrid[0:mask.shape[0], 0:mask.shape[1]]
    r = np.hypot(xx - 170.3, yy - 168.8) * PX
    sd = 0.2 - 0.01 * (r - RI) / D
    for im in imgs:
        s = im.copy()
        s[..., 1] = np.where(mask, 0.4 + np.clip(sd, 0, None) * rng.normal(size=mask.shape),
                             0.0)
        smooth_imgs.append(s)
    _, smooth, _ = run(FluctuationStage(), smooth_imgs, exp)
    opt = FluctuationOptions(fit_stop_from_outer_d=3.0, excess_from_outer_d=3.0)
    m_rough = fluctuation_fit(rough, exp, opt)["mae"]
    m_smooth = fluctuation_fit(smooth, exp, opt)["mae"]
    assert m_rough > 5 * m_smooth


def test_bad_image_is_a_data_error():
    st = FluctuationStage()
    ctx = StageContext(experiment=experiment())
    with pytest.raises(DataError):
        st.process_frame(FrameData(frame=3, image=np.zeros((10, 10), np.float32)), ctx)
    with pytest.raises(ConfigError):
        FluctuationStage({"ring_width": 1})


@pytest.fixture(scope="module")
def twin_frames(tmp_path_factory):
    from granlab.plugins.twin import synth

    return synth(tmp_path_factory.mktemp("twinfl") / "SI", wall="SI", cell="mini", frames=3,
                 px_per_d=30, seed=1)


def test_twin_frames_streamed_equals_reference(twin_frames):
    """On rendered twin frames read through the reader and prepare_image."""
    from granlab.core.engine.registry import Registry, make_plugin_manager
    from granlab.core.experiment import load_experiment
    from granlab.core.imaging.frames import open_frames, prepare_image

    exp = load_experiment(twin_frames)
    src = open_frames(exp, Registry(make_plugin_manager(load_entry_points=False)))
    imgs = [prepare_image(src.read(k), exp) for k in range(len(src))]
    st = FluctuationStage({"particle_threshold": 0.4})
    _, prof, _ = run(st, imgs, exp)
    # in-memory reference with the same particle test
    h, w = imgs[0].shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    cx, cy = exp.centre_px()
    r = np.hypot(xx - cx, yy - cy) * exp.optics.pixel_size_m
    r_in = exp.geometry.inner_radius_m
    width = 0.57 * exp.mean_diameter_m
    n = int(np.floor((exp.geometry.outer_radius_m - r_in) / width + 1e-9))
    edges = r_in + width * np.arange(n + 1)
    ring = np.searchsorted(edges, r, side="right") - 1
    red = np.stack([im[..., 0] for im in imgs])
    green = np.stack([im[..., 1] for im in imgs]).astype(float)
    sel = (red > 0.4) & ((ring >= 0) & (ring < n))[None]
    F = np.array([green[sel & (ring == k)[None]].std(ddof=1) if (sel & (ring == k)[None])
                  .sum() > 1 else np.nan for k in range(n)])
    ok = np.isfinite(F)
    assert ok.sum() >= n - 2
    assert np.allclose(prof["F"].to_numpy()[ok], F[ok], rtol=1e-6)
    assert np.allclose(prof["F_norm"].to_numpy()[ok], F[ok] / green[sel].mean(), rtol=1e-6)
    # disks from the truth particles give nearly the same profile
    t = pd.read_parquet(twin_frames / "truth" / "particles.parquet")
    dst = FluctuationStage({"particle_mask": "disks"})
    ctx = StageContext(experiment=exp)
    parts = [dst.process_frame(FrameData(frame=k, image=im, tables={
        "trajectories": t[t["frame"] == k]}), ctx) for k, im in enumerate(imgs)]
    dprof = dst.conclude(dst.merge(parts), ctx)
    both = ok & np.isfinite(dprof["F"].to_numpy())
    assert np.allclose(dprof["F"].to_numpy()[both], F[both], rtol=0.2)


def _noisy_runs(n_runs, excess, seed=7, n_frames=16):
    """Independent runs of frames whose pixels share, per frame, a common brightness
    change (all rings together) and a per-ring one; ``excess`` adds per-ring noise in
    the last 3 d (a wall excess). Returns the profiles."""
    exp = experiment()
    shape = (340, 345)
    rng = np.random.default_rng(seed)
    x_px, y_px, rad = disks(rng)
    mask = KF.disk_mask(shape, x_px, y_px, rad, margin_px=0.0).astype(bool)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    r = np.hypot(xx - 170.3, yy - 168.8) * PX
    edges = RI + 0.57 * D * np.arange(18)
    ring = np.clip(np.searchsorted(edges, r) - 1, 0, 16)
    near = (RO - r) < 3 * D
    profs = []
    for _ in range(n_runs):
        imgs = []
        for _ in range(n_frames):
            per_ring = rng.normal(0, 0.03, 17)[ring] * (1 + excess * near)
            img = np.zeros(shape + (3,), np.float32)
            img[..., 0] = np.where(mask, 0.8, 0.05)
            img[..., 1] = np.where(mask, 0.4 + rng.normal(0, 0.1) + per_ring
                                   + rng.normal(0, 0.01, shape), 0.0)
            imgs.append(img)
        st = FluctuationStage({"particle_threshold": 0.4, "sem_block_frames": 2})
        profs.append(run(st, imgs, exp)[1])
    return exp, profs


def test_jackknife_sem_matches_run_to_run_scatter():
    """F_sem and mae_sem (replicates and their autocorrelation) predict the scatter between
    independent runs when the frames, not the pixels, are the independent samples, and
    the common brightness change of a frame (which moves all rings together and cancels
    in the MAE) does not inflate mae_sem."""
    exp, profs = _noisy_runs(16, excess=1.5)
    opt = FluctuationOptions(fit_start_d=1.0, excess_from_outer_d=3.0)
    F = np.array([p["F_norm"].to_numpy() for p in profs])
    sems = np.array([p["F_norm_sem"].to_numpy() for p in profs])
    ratio = np.nanmean(sems, axis=0) / np.std(F, axis=0, ddof=1)
    good = np.isfinite(ratio)
    assert good.sum() >= 5 and 0.6 < np.median(ratio[good]) < 1.6
    fits = [fluctuation_fit(p, exp, opt) for p in profs]
    maes = np.array([f["mae"] for f in fits])
    est = np.mean([f["mae_sem"] for f in fits])
    assert 0.6 < est / np.std(maes, ddof=1) < 1.6
    assert all(p.filter(like="F_norm_jk").shape[1] == 8 for p in profs)


def test_mae_noise_is_the_mae_of_noise_alone():
    """Without any wall excess the measured MAE is noise: mae_noise predicts it."""
    exp, profs = _noisy_runs(10, excess=0.0, seed=3)
    opt = FluctuationOptions(fit_start_d=1.0, excess_from_outer_d=3.0)
    fits = [fluctuation_fit(p, exp, opt) for p in profs]
    ratio = np.mean([f["mae"] for f in fits]) / np.mean([f["mae_noise"] for f in fits])
    assert 0.6 < ratio < 1.6
    bare = profs[0][["dr", "F", "F_norm", "n_pixels"]]
    assert fluctuation_fit(bare, exp, opt)["mae_sem"] is None


def _block_sums(sigma_t: np.ndarray, rings: int = 6) -> pd.DataFrame:
    """Ring sums per block whose F (pixel std) follows ``sigma_t`` block by block."""
    n = 1000.0
    rows = []
    for b, s in enumerate(sigma_t):
        for k in range(rings):
            rows.append({"block": b, "ring": k, "count": n, "sum": 0.5 * n,
                         "sumsq": n * 0.25 + (n - 1) * s**2})
    return pd.DataFrame(rows)


def test_replicate_groups_and_their_autocorrelation_time():
    """One delete-one replicate per block up to ``sem_groups`` blocks, runs of blocks
    beyond; correlated blocks (AR(1), φ = 0.9: τ = 19 blocks of 5 frames) give a long
    autocorrelation time of F's replicate series, independent blocks one of ~1 block."""
    from granlab.core.fluctuations.profile import _f_of_sums, _replicates
    from granlab.core.kinematics.autocorr import replicate_sem

    rng = np.random.default_rng(4)
    x = np.empty(200)
    x[0] = 0.0
    for t in range(1, 200):
        x[t] = 0.9 * x[t - 1] + np.sqrt(1 - 0.81) * rng.standard_normal()
    rings = np.arange(6)

    def sums(tab):
        return tuple(tab.groupby("ring")[c].sum().to_numpy(float)
                     for c in ("count", "sum", "sumsq"))

    corr = _block_sums(0.1 + 0.01 * x)
    (reps, _), info = _replicates(corr, rings, sums(corr),
                                  FluctuationOptions(sem_block_frames=5))
    assert len(reps) == 200 and info["sem_groups_used"] == 200
    assert info["sem_group_frames"] == 5
    tau = replicate_sem(reps)[1] * info["sem_group_frames"]
    assert np.median(tau) > 5 * 8
    (few, _), info50 = _replicates(corr, rings, sums(corr),
                                   FluctuationOptions(sem_block_frames=5, sem_groups=50))
    assert len(few) == 50 and info50["sem_group_frames"] == 20
    # a replicate leaves its group's pixels out of the pooled sums
    n, s1, s2 = sums(corr)
    keep = corr[corr["block"] >= 4]
    np.testing.assert_allclose(few[0], _f_of_sums(*sums(keep))[0], rtol=1e-12)
    white = _block_sums(0.1 + 0.01 * rng.standard_normal(200))
    (w_reps, _), _ = _replicates(white, rings, sums(white),
                                 FluctuationOptions(sem_block_frames=5))
    assert np.median(replicate_sem(w_reps)[1] * 5) < 1.5 * 5
