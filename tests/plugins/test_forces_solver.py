"""The batched inverse solver on kernel-rendered disks (50 px per diameter, 2–6
contacts, |alpha| <= 0.4, forces in balance) and its helpers."""

import numpy as np
import pytest

from granlab.plugins.force_solver.gsq import g2_initial_guess
from granlab.plugins.force_solver.kernel_types import Problem
from granlab.plugins.force_solver.linear_lm import (
    _lm_loop,
    _no_blur,
    balance_rows,
    fringe,
    geometry,
    project,
    to_cartesian,
    to_polar,
)
from granlab.plugins.force_solver.reconcile import reconcile, side_vectors, third_law_mismatch
from granlab.plugins.force_solver.solver import SolverSettings, jit_kernels, pack_batch, solve_batch
from granlab.plugins.force_solver.synthetic import balance_residual, synthetic_disks

S, FS = 2e-4, 250.0


def _solve(disks, settings=None):
    crops = [d["image"] for d in disks]
    radii = np.array([d["radius_px"] for d in disks])
    fracs = np.array([[d["x0_frac"], d["y0_frac"]] for d in disks])
    betas = [d["beta"] for d in disks]
    guess = g2_initial_guess(crops, radii, fracs, betas)[0]
    out = solve_batch(pack_batch(crops, radii, fracs, betas, 0.1, guess),
                      settings or SolverSettings())
    ferr, aerr = [], []
    for i, d in enumerate(disks):
        k = len(d["beta"])
        ferr += list(np.abs(out["ft"][i, :k] * FS * S - d["f"]) / d["f"])
        aerr += list(np.abs(out["alpha"][i, :k] - d["alpha"]))
    return out, np.array(ferr), np.array(aerr)


def test_synthetic_disks_are_balanced():
    for d in synthetic_disks(6, seed=3, pixel_size_m=S, f_sigma_n_per_m=FS):
        assert np.abs(balance_residual(d["beta"], d["alpha"], d["f"])).max() < 1e-8 * d["f"].sum()
        assert np.all(np.abs(d["alpha"]) <= 0.4 + 1e-9) and 2 <= len(d["beta"]) <= 6


def test_noise_free_accuracy():
    disks = synthetic_disks(24, seed=11, pixel_size_m=S, f_sigma_n_per_m=FS)
    out, ferr, aerr = _solve(disks)
    assert np.median(ferr) <= 0.02
    assert np.median(aerr) <= 0.03
    # measured (benchmarks/RESULTS.md): ~90 % exact at the default 12 restarts, ~95 % at 40
    assert np.mean(out["residual"] < 0.05) >= 0.7


def test_noisy_accuracy():
    disks = synthetic_disks(16, seed=5, pixel_size_m=S, f_sigma_n_per_m=FS, noise=0.015,
                            blur_px=0.8)
    out, ferr, aerr = _solve(disks)
    assert np.median(ferr) <= 0.10
    assert np.median(aerr) <= 0.05


def test_a_disk_without_fringes_is_flagged_not_raised():
    rng = np.random.default_rng(0)
    d = synthetic_disks(1, seed=2, pixel_size_m=S, f_sigma_n_per_m=FS)[0]
    noise = np.where(d["image"] != 0, rng.uniform(0, 1, d["image"].shape), 0.0)
    out = solve_batch(pack_batch([noise], np.array([d["radius_px"]]), np.zeros((1, 2)),
                                 [d["beta"]], 0.1), SolverSettings(n_restarts=1))
    assert out["residual"][0] > 0.55  # above the stage's max_residual -> converged = false
    assert np.isfinite(out["ft"]).all()


def test_reconcile_enforces_third_law_and_balance():
    # two disks side by side between two walls; one-sided estimates disagree by 20 %
    disk = np.array([0, 0, 1, 1])
    other = np.array([-3, 1, 0, -4])
    beta = np.array([np.pi, 0.0, np.pi, 0.0])
    alpha = np.array([0.0, 0.05, -0.02, 0.0])
    f = np.array([1.0, 1.1, 0.9, 1.0])
    mm = third_law_mismatch(disk, other, f, alpha, beta)
    assert mm.size == 1 and mm[0] > 0.15
    a_r, f_r = reconcile(disk, other, beta, alpha, f, np.ones(4), 1.0)
    assert f_r[1] == pytest.approx(f_r[2]) and a_r[1] == pytest.approx(a_r[2])
    assert third_law_mismatch(disk, other, f_r, a_r, beta)[0] < 1e-9
    for i in (0, 1):
        v = side_vectors(beta[disk == i], a_r[disk == i], f_r[disk == i]).sum(axis=0)
        assert np.hypot(*v) < 0.05
    # weights: a better-fitted side dominates the pair's force
    a_w, f_w = reconcile(disk, other, beta, alpha, f, np.array([1.0, 100.0, 0.01, 1.0]), 0.0)
    assert f_w[1] == pytest.approx(1.1, rel=0.01)


def test_warm_start_from_a_previous_solution():
    # previous frame's solution = truth perturbed by a small deformation step
    disks = synthetic_disks(8, seed=21, pixel_size_m=S, f_sigma_n_per_m=FS, k_range=(4, 6))
    rng = np.random.default_rng(4)
    crops = [d["image"] for d in disks]
    radii = np.array([d["radius_px"] for d in disks])
    fracs = np.array([[d["x0_frac"], d["y0_frac"]] for d in disks])
    betas = [d["beta"] for d in disks]
    ft0 = [d["f"] / (FS * S) * rng.uniform(0.93, 1.07, d["f"].size) for d in disks]
    al0 = [d["alpha"] + rng.uniform(-0.05, 0.05, d["f"].size) for d in disks]
    warm = solve_batch(pack_batch(crops, radii, fracs, betas, 0.1, ft0, al0,
                                  np.ones(len(disks), bool)), SolverSettings())
    for i, d in enumerate(disks):
        k = len(d["beta"])
        np.testing.assert_allclose(warm["ft"][i, :k] * FS * S, d["f"], rtol=1e-4)
        np.testing.assert_allclose(warm["alpha"][i, :k], d["alpha"], atol=1e-4)
    assert (warm["starts"] == 1).all()  # no scans, no restarts
    # a wrong previous solution (forces 3x too large) falls back to the full search: at
    # least as good as the same guess given as a plain (G^2-like) guess
    bad = [3.0 * f for f in ft0[:3]]
    args = (crops[:3], radii[:3], fracs[:3], betas[:3], 0.1, bad, al0[:3])
    out = solve_batch(pack_batch(*args, np.ones(3, bool)), SolverSettings())
    plain = solve_batch(pack_batch(*args), SolverSettings())
    assert np.all(out["residual"] <= plain["residual"] + 1e-9)
    assert np.all(out["starts"] >= 2)


def test_cartesian_model_matches_the_kernel():
    from granlab.core.imaging.photoelastic import grid_model

    rng = np.random.default_rng(8)
    xs, ys = rng.uniform(-20, 20, (2, 300))
    beta = np.array([0.3, 2.0, 4.1])
    alpha = np.array([0.2, -0.3, 0.1])
    ft = np.array([40.0, 55.0, 30.0])
    ref = grid_model(xs, ys, 25.0, beta, alpha, ft, True, False)[0]
    pv = to_cartesian(beta, ft, alpha)
    np.testing.assert_allclose(fringe(*geometry(xs, ys, 25.0, beta), pv, True)[0], ref,
                               atol=1e-9)
    f2, a2 = to_polar(beta, pv)
    np.testing.assert_allclose(f2, ft)
    np.testing.assert_allclose(a2, alpha, atol=1e-12)
    # projection onto |alpha| <= 0.25: inside unchanged, outside onto the cone's edge
    q = pv.copy()
    project(beta, q, 0.25)
    fq, aq = to_polar(beta, q)
    np.testing.assert_allclose(aq, [0.2, -0.25, 0.1], atol=1e-12)
    assert fq[1] == pytest.approx(55.0 * np.cos(0.05)) and fq[0] == pytest.approx(40.0)


def test_lm_holds_a_contact_on_the_angle_bound():
    # the data's second contact pushes at -0.6 rad, beyond the bound 0.4: the constrained
    # optimum has it on the cone's edge; LM started there reaches that optimum in a few
    # iterations (projected steps without the held constraint stopped 3 % above it)
    rng = np.random.default_rng(3)
    xs, ys = rng.uniform(-24.0, 24.0, (2, 1500))
    keep = xs**2 + ys**2 < 23.0**2
    xs, ys = xs[keep], ys[keep]
    beta = np.array([0.3, 2.0, 4.1])
    ma, mb = geometry(xs, ys, 25.0, beta)
    truth = to_cartesian(beta, np.array([40.0, 55.0, 30.0]), np.array([0.2, -0.6, 0.1]))
    data = fringe(ma, mb, truth, True)[0]
    prob = Problem(ma, mb, balance_rows(beta, 0.0), data, beta, _no_blur(), True, False,
                   0.4, 1e-4, 1.0, 0.0)
    start = to_cartesian(beta, np.array([44.0, 50.0, 33.0]), np.array([0.1, -0.4, 0.0]))
    st, iterations, converged = _lm_loop(prob, start, 40)
    _, alpha = to_polar(beta, st.pv)
    assert converged and iterations <= 12
    assert abs(alpha[1] + 0.4) < 1e-9
    long_st, _, _ = _lm_loop(prob, st.pv, 200)  # no lower cost left to find
    assert st.cost <= long_st.cost * (1.0 + 1e-3)


def test_converged_means_right_and_the_converged_fraction():
    # 48 noise-free disks; "converged" as the stage flags it (residual <= max_residual 0.55)
    disks = synthetic_disks(24, seed=12, pixel_size_m=S, f_sigma_n_per_m=FS) + \
        synthetic_disks(24, seed=14, pixel_size_m=S, f_sigma_n_per_m=FS)
    out, _, _ = _solve(disks)
    worst = np.array([np.max(np.abs(out["ft"][i, :len(d["beta"])] * FS * S - d["f"]) / d["f"])
                      for i, d in enumerate(disks)])
    conv = out["residual"] <= 0.55
    assert not np.any(conv & (worst > 0.10))  # no converged disk is wrong
    assert not np.any(~conv & (worst < 0.01))  # no right disk is flagged
    # target 0.95; measured 0.875 on this set (with and without the multi-start design),
    # 0.97 mean over the benchmark's 5 x 40 disks (0.945 without it)
    assert conv.mean() >= 0.85


_SIGNATURES = '''
import json, numba, numpy as np
from granlab.plugins.force_solver import (batch_kernels, blur_rescue, disk_solve, linear_lm,
                                    multistart, scans, solver)
from granlab.core.imaging import photoelastic
from granlab.plugins.force_solver.synthetic import synthetic_disks
solver.warm_up(solver.SolverSettings(blur_px=0.8))
solver.warm_up(solver.SolverSettings(fit_intensity=False, restart_model_factor=2.0))
d = synthetic_disks(2, seed=5, k_range=(2, 4), noise=0.02)
b = solver.pack_batch([x["image"] for x in d], np.array([x["radius_px"] for x in d]),
                      np.array([[x["x0_frac"], x["y0_frac"]] for x in d]),
                      [x["beta"] for x in d], 0.1, [x["f"] / 0.05 for x in d],
                      [x["alpha"] for x in d], np.array([True, False]),
                      np.array([0.9, 0.05]))
solver.solve_batch(b, solver.SolverSettings(max_iter=np.int32(20), tol=np.float32(1e-4)))
out = {}
for m in (batch_kernels, blur_rescue, disk_solve, linear_lm, multistart, scans, solver,
          photoelastic):
    for k, v in vars(m).items():
        if isinstance(v, numba.core.registry.CPUDispatcher) and v.__module__ == m.__name__:
            out[m.__name__.rsplit(".", 1)[-1] + "." + k] = len(v.signatures)
print(json.dumps(out))
'''


def test_every_solver_kernel_compiles_for_one_signature():
    """Blur on and off, warm starts, intensity rows, settings given as numpy scalars: the
    kernels see one type per argument (no literal flags, no non-contiguous slices)."""
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ)
    res = subprocess.run([sys.executable, "-c", _SIGNATURES], capture_output=True,
                         text=True, env=env, check=True)
    sigs = json.loads(res.stdout.strip().splitlines()[-1])
    assert sigs["batch_kernels.fit_packed"] == 1
    assert sigs["blur_rescue.rescue_batch"] == 1  # the blurred pass ran (blur_px > 0)
    assert sigs["batch_kernels._model_aware_restarts"] == 1  # restart_model_factor > 0
    assert {k: v for k, v in sigs.items() if v > 1} == {}


_DEFAULTS = '''
import json
from granlab.plugins.force_solver import batch_kernels, disk_solve, solver
s = solver.SolverSettings()
solver.warm_up(s)
print(json.dumps({"deferred": len(batch_kernels._model_aware_restarts.signatures),
                  "resume": len(disk_solve.resume.signatures),
                  "fit": len(batch_kernels.fit_packed.signatures),
                  "listed": [k.__name__ for k in solver.jit_kernels(s)]}))
'''


def test_deferred_restarts_compile_only_when_on():
    """With the default settings (restart_model_factor 0) the solve never compiles (or
    loads) the deferred restarts, and the stage's kernel list leaves them out."""
    import json
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", _DEFAULTS], capture_output=True, text=True,
                         check=True)
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["fit"] == 1
    assert got["deferred"] == 0 and got["resume"] == 0
    assert "_model_aware_restarts" not in got["listed"] and "fit_packed" in got["listed"]
    on = SolverSettings(restart_model_factor=2.0)
    assert "_model_aware_restarts" in [k.__name__ for k in jit_kernels(on)]


def test_model_floor_is_the_median_noise_ratio_of_the_fits_below_the_plain_threshold():
    from granlab.plugins.force_solver.batch_kernels import model_floor

    noise = np.full(10, 0.05)
    resid = np.array([0.1, 0.2, 0.15, 0.25, 0.3, 0.2, 0.1, 0.15, 0.5, np.nan])
    # eight disks below 0.45: residual / noise 2..6, median 3.5; the failed and the
    # unsolved disk are left out
    assert model_floor(resid, noise, 0.45) == pytest.approx(3.5)
    noise[:2] = 0.0  # unknown noise: left out too, then too few disks for a floor
    assert model_floor(resid, noise, 0.45) == 0.0
