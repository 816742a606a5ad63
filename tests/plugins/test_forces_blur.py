"""The optics blur in the photoelastic solver: the blurred model, and blur-aware fits of
blurred, noisy kernel-rendered disks (50 px per diameter, 2–6 contacts, |alpha| <= 0.4)."""

import numpy as np

from granlab.core.imaging.photoelastic import _gauss_blur, disk_pixel_grid
from granlab.plugins.force_solver.gsq import g2_initial_guess
from granlab.plugins.force_solver.linear_lm import blur_gather, gauss_taps
from granlab.plugins.force_solver.solver import SolverSettings, pack_batch, solve_batch
from granlab.plugins.force_solver.synthetic import synthetic_disks

S, FS = 2e-4, 250.0


def _solve(disks, settings):
    crops = [d["image"] for d in disks]
    radii = np.array([d["radius_px"] for d in disks])
    fracs = np.array([[d["x0_frac"], d["y0_frac"]] for d in disks])
    betas = [d["beta"] for d in disks]
    guess = g2_initial_guess(crops, radii, fracs, betas)[0]
    out = solve_batch(pack_batch(crops, radii, fracs, betas, 0.1, guess), settings)
    ferr, aerr, worst = [], [], []
    for i, d in enumerate(disks):
        k = len(d["beta"])
        e = np.abs(out["ft"][i, :k] * FS * S - d["f"]) / d["f"]
        ferr += list(e)
        aerr += list(np.abs(out["alpha"][i, :k] - d["alpha"]))
        worst.append(e.max())
    return out, np.array(ferr), np.array(aerr), np.array(worst)


def test_blur_gather_is_the_kernels_gaussian_blur():
    rng = np.random.default_rng(1)
    radius, fx, fy = 24.6, 0.3, -0.2
    dx, dy, inside = disk_pixel_grid(radius, fx, fy)
    field = np.where(inside, rng.uniform(0, 1, dx.shape), 0.0)
    fit = dx**2 + dy**2 <= (0.9 * radius) ** 2
    er, ec = np.nonzero(inside)
    fr, fc = np.nonzero(fit)
    vals = np.stack([field[inside], 2.0 * field[inside]], axis=1)
    for sigma in (0.5, 0.8, 1.6):
        out = blur_gather(vals, er, ec, fr, fc, dx.shape[0], gauss_taps(sigma))
        ref = _gauss_blur(field, sigma)[fit]
        np.testing.assert_allclose(out[:, 0], ref, atol=1e-12)
        np.testing.assert_allclose(out[:, 1], 2.0 * ref, atol=1e-12)
    assert abs(gauss_taps(0.8).sum() - 1.0) < 1e-12 and gauss_taps(0.8).size == 5


def test_blurred_disks_are_recovered_exactly_only_with_the_blur_modelled():
    disks = synthetic_disks(6, seed=4, pixel_size_m=S, f_sigma_n_per_m=FS, k_range=(2, 4),
                            blur_px=1.2)
    blind, fe0, _, _ = _solve(disks, SolverSettings(n_restarts=4))
    aware, fe1, ae1, _ = _solve(disks, SolverSettings(n_restarts=4, blur_px=1.2))
    good = aware["residual"] < 1e-3  # disks that reached the global minimum
    assert good.mean() >= 0.5
    idx = np.repeat(np.arange(len(disks)), [len(d["beta"]) for d in disks])
    assert np.median(fe1[good[idx]]) < 1e-4 and np.median(ae1[good[idx]]) < 1e-4
    # the same disks fitted without the blur: a biased fit, residual far above zero
    assert np.median(blind["residual"][good]) > 0.05
    assert np.median(fe0[good[idx]]) > 10 * np.median(fe1[good[idx]])


def test_blur_aware_fit_of_noisy_blurred_disks():
    # the twin's default optics: blur 0.8 px, noise 0.015 of full scale
    disks = synthetic_disks(20, seed=5, pixel_size_m=S, f_sigma_n_per_m=FS, noise=0.015,
                            blur_px=0.8)
    st = SolverSettings(blur_px=0.8)
    out, ferr, aerr, worst = _solve(disks, st)
    assert np.median(ferr) <= 0.02  # target 0.10; without the blur model ~0.01
    assert np.median(aerr) <= 0.01
    conv = out["residual"] <= 0.35  # stricter than the stage's default max_residual (0.55)
    # a correct blur-aware fit leaves only the pixel noise: relative residual ~0.05
    assert np.median(out["residual"][worst < 0.01]) < 0.1
    # measured: 0.95 on these 20 disks (0.9 before the blurred-ranked multi-start design,
    # 0.8 before the noise-aware restarts, 40 restarts and the x8 blurred scale scan;
    # benchmarks/RESULTS.md: 0.965 on 5 x 40 disks at the stage's max_residual)
    assert conv.mean() >= 0.9
    # "converged" means right: no converged disk has a force off by more than 10 %
    assert np.all(worst[conv] < 0.10)


def test_stage_models_the_experiments_blur():
    from scipy.ndimage import gaussian_filter

    from granlab.core.stages import FrameData, StageContext
    from granlab.plugins.force_solver import PhotoelasticSolver

    from ._forces_frame import chain_frame, experiment, render_frame, trajectories

    f_n = 0.4  # N: about one fringe order at the disk centres
    _, disks, contacts = chain_frame(f_n)
    img = render_frame((80, 140), disks, contacts)
    img[..., 1] = gaussian_filter(img[..., 1], 1.0, truncate=3.0)
    exp = experiment(box=(20.0, 120.0, -30.0, 110.0), blur_px=1.0)
    assert PhotoelasticSolver({}).settings(exp).blur_px == 1.0  # from optics.blur_px
    assert PhotoelasticSolver({"blur_px": 0.0}).settings(exp).blur_px == 0.0
    assert PhotoelasticSolver({}).settings(experiment()).blur_px == 0.0  # unset: none
    frame = FrameData(frame=0, image=img, tables={"trajectories": trajectories(disks, exp)})
    err = {}
    for blur in (None, 0.0):
        stage = PhotoelasticSolver({"blur_px": blur})
        ctx = StageContext(experiment=exp)
        stage.prepare(ctx)
        out = stage.process_frame(frame, ctx)
        err[blur] = float(np.max(np.abs(out["f_side"] - f_n) / f_n))
        if blur is None:
            assert out["converged"].all()
            assert out["residual"].max() < 0.05
    assert err[None] < 1e-3 and err[0.0] > 10 * err[None]  # without the blur: biased


def test_blurred_model_jacobian_matches_finite_differences():
    from granlab.plugins.force_solver.kernel_types import Blur
    from granlab.plugins.force_solver.linear_lm import (
        _blurred_model,
        blurred_fringe,
        geometry,
        to_cartesian,
    )

    radius = 25.0
    dx, dy, inside = disk_pixel_grid(radius, 0.1, 0.2)
    fit = dx**2 + dy**2 <= (0.9 * radius) ** 2
    er, ec = np.nonzero(inside)
    fr_, fc = np.nonzero(fit)
    blur = Blur(er, ec, fr_, fc, dx.shape[0], gauss_taps(0.8))
    beta = np.array([0.3, 2.0, 4.1])
    pv = to_cartesian(beta, np.array([30.0, 45.0, 25.0]), np.array([0.2, -0.3, 0.1]))
    ma, mb = geometry(dx[inside], -dy[inside], radius, beta)
    for dark in (True, False):
        f0, jac = _blurred_model(ma, mb, pv, dark, blur)
        np.testing.assert_array_equal(f0, blurred_fringe(ma, mb, pv, dark, blur))
        for c in range(pv.size):
            h = np.zeros(pv.size)
            h[c] = 1e-6
            num = (blurred_fringe(ma, mb, pv + h, dark, blur)
                   - blurred_fringe(ma, mb, pv - h, dark, blur)) / 2e-6
            np.testing.assert_allclose(jac[:, c], num, atol=1e-5 * np.abs(num).max())


def _grid(radius=24.0):
    dx, dy, inside = disk_pixel_grid(radius, 0.0, 0.0)
    rows, cols = np.nonzero(inside)
    return dx[inside], -dy[inside], rows, cols, dx.shape[0]


def test_grid_noise_estimates_white_noise_and_ignores_smooth_fields():
    from granlab.plugins.force_solver.scans import grid_noise

    x, y, rows, cols, n = _grid()
    rng = np.random.default_rng(3)
    smooth = 0.3 + 1e-3 * x**2 - 2e-3 * x * y + 5e-5 * y**3  # degree < 4 in x and in y
    assert grid_noise(smooth, rows, cols, n) < 1e-9
    for sigma in (0.01, 0.05):
        est = grid_noise(smooth + rng.normal(0.0, sigma, x.size), rows, cols, n)
        assert abs(est / sigma - 1.0) < 0.1
    # on blurred, noisy rendered disks (noise 0.015 added after the blur): the fringes
    # inflate it a little (median of 10 disks measured 0.016)
    disks = synthetic_disks(10, seed=3, pixel_size_m=S, f_sigma_n_per_m=FS, noise=0.015,
                            blur_px=0.8)
    b = pack_batch([d["image"] for d in disks], np.array([d["radius_px"] for d in disks]),
                   np.array([[d["x0_frac"], d["y0_frac"]] for d in disks]),
                   [d["beta"] for d in disks])
    est = [grid_noise(b.data[lo:hi], b.frow[lo:hi], b.fcol[lo:hi], b.ngrid[i])
           for i, (lo, hi) in enumerate(zip(b.offsets[:-1], b.offsets[1:]))]
    assert 0.9 * 0.015 < np.median(est) < 1.3 * 0.015


def test_noise_aware_restarts_recover_accepted_partial_fits():
    from granlab.plugins.force_solver.disk_solve import restart_threshold
    from granlab.plugins.force_solver.kernel_types import Grid

    x, y, rows, cols, n = _grid()
    vals = np.random.default_rng(0).normal(0.5, 0.1, x.size)
    bz = Grid(rows, cols, x, y, rows, cols, n, np.zeros(0))
    assert restart_threshold(vals, bz, 0.45, 0.0) == 0.45  # off: the plain threshold
    assert restart_threshold(vals, bz, 0.45, 3.0) == 0.45  # pure noise: capped
    fringes = 0.2 * vals + 0.5 * np.sin(x / 4.0)  # pixel noise 0.02 on a smooth pattern
    expect = 3.0 * 0.02 / np.std(fringes)  # ~0.17
    assert abs(restart_threshold(fringes, bz, 0.45, 3.0) / expect - 1.0) < 0.15
    # two noisy 5-contact disks whose fit stops at a partial minimum (one contact off by
    # 12-13 %, residual 0.41-0.45 < restart_residual, accepted as converged) without the
    # noise-aware trigger; with it the restarts go on and reach the truth
    disks = synthetic_disks(40, seed=1, pixel_size_m=S, f_sigma_n_per_m=FS, noise=0.015,
                            blur_px=0.8)
    for i in (21, 31):
        plain, _, _, w0 = _solve([disks[i]], SolverSettings(blur_px=0.8,
                                                           restart_noise_factor=0.0))
        aware, _, _, w1 = _solve([disks[i]], SolverSettings(blur_px=0.8))
        assert plain["residual"][0] < 0.45 and w0[0] > 0.1
        assert aware["residual"][0] < 0.1 and w1[0] < 0.01


def test_blurred_design_recovers_disks_every_restart_misses():
    # 6-contact noisy blurred disks carrying ~4-6x their G^2 total: the first start and
    # all 40 restarts end in far-wrong minima (residual 0.8-1.2, forces 52-98 % off); the
    # blurred-ranked design (starts fitted on the sparse fringes) reaches the truth
    cases = [(synthetic_disks(40, seed=1, pixel_size_m=S, f_sigma_n_per_m=FS, noise=0.015,
                              blur_px=0.8)[18]),
             (synthetic_disks(40, seed=5, pixel_size_m=S, f_sigma_n_per_m=FS, noise=0.015,
                              blur_px=0.8)[19])]
    for d in cases:
        off, _, _, w0 = _solve([d], SolverSettings(blur_px=0.8, blur_multistart=0))
        on, _, _, w1 = _solve([d], SolverSettings(blur_px=0.8,
                                                  blur_multistart_max_fraction=1.0))
        assert off["residual"][0] > 0.55 and w0[0] > 0.5  # flagged failed (max_residual)
        assert on["residual"][0] < 0.1 and w1[0] < 0.01
        assert on["starts"][0] > off["starts"][0]
        # alone in its batch the disk is 100 % of the batch failing: above the default
        # max fraction (0.25), so the design does not run (a model problem, not a start one)
        capped, _, _, _ = _solve([d], SolverSettings(blur_px=0.8))
        np.testing.assert_array_equal(capped["ft"], off["ft"])
        assert capped["starts"][0] == off["starts"][0]


def test_blurred_design_replaces_an_accepted_partial_fit():
    # a partial fit (residual 0.40 < restart_residual, one force 16 % off: "converged but
    # wrong") above the noise-aware threshold is not a failure for the batch's fraction,
    # and the design refits it to the truth
    d = synthetic_disks(40, seed=7, pixel_size_m=S, f_sigma_n_per_m=FS, noise=0.015,
                        blur_px=0.8)[25]
    off, _, _, w0 = _solve([d], SolverSettings(blur_px=0.8, blur_multistart=0))
    on, _, _, w1 = _solve([d], SolverSettings(blur_px=0.8))
    assert 0.3 < off["residual"][0] < 0.45 and w0[0] > 0.1
    assert on["residual"][0] < 0.1 and w1[0] < 0.01


def test_blurred_design_leaves_unblurred_fits_alone():
    disks = synthetic_disks(6, seed=2, pixel_size_m=S, f_sigma_n_per_m=FS, k_range=(4, 6))
    a, _, _, _ = _solve(disks, SolverSettings())
    b, _, _, _ = _solve(disks, SolverSettings(blur_multistart=0))
    for key in ("ft", "alpha", "residual", "starts"):
        np.testing.assert_array_equal(a[key], b[key])


def test_blurred_relative_cost_is_zero_at_the_truth_only():
    from granlab.plugins.force_solver.kernel_types import Disk, Grid
    from granlab.plugins.force_solver.linear_lm import geometry, to_cartesian
    from granlab.plugins.force_solver.multistart import blurred_rel_cost

    d = synthetic_disks(1, seed=3, pixel_size_m=S, f_sigma_n_per_m=FS, k_range=(4, 4),
                        blur_px=0.8)[0]
    b = pack_batch([d["image"]], np.array([d["radius_px"]]),
                   np.array([[d["x0_frac"], d["y0_frac"]]]), [d["beta"]])
    disk = Disk(b.xs, b.ys, b.data, float(d["radius_px"]), d["beta"].astype(float), 1.0,
                float(b.data.max()), 0.0,
                Grid(b.frow, b.fcol, b.exs, b.eys, b.erow, b.ecol, int(b.ngrid[0]),
                     gauss_taps(0.8)))
    ema, emb = geometry(b.exs, b.eys, d["radius_px"], d["beta"])
    ft = d["f"] / (FS * S)

    def cost(f):
        pv = to_cartesian(d["beta"], f, d["alpha"])
        return blurred_rel_cost(ema, emb, disk, pv, True, 1)

    assert cost(ft) < 1e-8  # the blurred model is the renderer: exact at the truth
    assert cost(1.2 * ft) > 1e-2
