"""The angle test (granlab.plugins.force_solver.tangential): a contact's force angle is kept
only where the fringes reject alpha = 0.

Single disks rendered with the kernel (``disk_model``), balanced loads, 8-bit noisy
images; the test starts from a wrong fit (angles off by 0.6 rad), as the solver leaves
where the fringes do not determine them.
"""

import numpy as np
import pytest

from granlab.core.imaging.photoelastic import DiskOptics, disk_model, disk_pixel_grid
from granlab.plugins.force_solver.synthetic import balanced_contacts, force_for_fringes
from granlab.plugins.force_solver.tangential import (
    DiskPixels,
    angle_test,
    correlation_area,
    refit,
)
from granlab.plugins.force_solver.uncertainty import contact_sem

S, FS, R = 2e-4, 100.0, 25.0
UNIT = FS * S  # N per reduced force unit


def normal_contacts(beta, f_mean):
    """Radial (alpha = 0) forces on rim angles ``beta`` in balance (k = 3: unique)."""
    a = np.array([np.cos(beta), np.sin(beta)])
    f = np.abs(np.linalg.svd(a)[2][-1])
    return beta, np.zeros(beta.size), f / f.mean() * f_mean


def render(order, alpha_max, seed, noise=0.01, k=4):
    """One balanced disk at ``order`` fringe orders, noisy 8-bit; its pixels and truth
    (``alpha_max`` 0: three radial contacts)."""
    rng = np.random.default_rng(seed)
    f_mean = force_for_fringes(order, 2 * R, S, FS)
    if alpha_max == 0:
        beta, alpha, f = normal_contacts(np.array([0.3, 2.5, 4.3]) + seed, f_mean)
    else:
        beta, alpha, f = balanced_contacts(rng, k, f_mean, alpha_max)
    img, _ = disk_model(R, S, beta, alpha, f, FS, DiskOptics("dark", 0.2, -0.3))
    img = np.round(np.clip(img + rng.normal(0, noise, img.shape), 0, 1) * 255) / 255
    dx, dy, _ = disk_pixel_grid(R, 0.2, -0.3)
    m = dx**2 + dy**2 <= (0.9 * R) ** 2
    rows, cols = np.nonzero(m)
    wb = 3.0 * np.sqrt(m.sum()) / (2 * R)
    px = DiskPixels(dx[m], -dy[m], img[m], R, beta, True, None, wb)
    return px, (rows, cols), beta, alpha, f / UNIT


def _wald(px, ft, al, noise):
    _, sem_t = contact_sem(px.xs, px.ys, px.data, R, px.beta, ft, al, (1.0, 0.0, False),
                           px.balance_weight, noise)
    return np.abs(ft * np.sin(al)) / sem_t, sem_t


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pure_normal_weak_load_gets_zero_angles(seed):
    px, grid, beta, alpha, ft = render(0.05, 0.0, seed)  # alpha = 0 exactly
    assert np.all(alpha == 0.0)
    wrong = 0.6 * (-1.0) ** np.arange(beta.size)
    start = refit(px, ft, wrong, (1.0, 0.0, False), np.zeros(beta.size, bool), 1.2)
    wald, _ = _wald(px, start.ft, start.alpha, 0.01)
    out = angle_test(px, start.ft, start.alpha, (1.0, 0.0, False), grid,
                     (0.01, 1.2, 0.01, wald))
    assert out.zeroed.all()
    assert np.all(out.fit.alpha == 0.0)
    # the normal forces stay right, and the tangential uncertainty is stated
    assert np.median(np.abs(out.fit.ft / ft - 1.0)) < 0.1
    _, sem_t = contact_sem(px.xs, px.ys, px.data, R, beta, out.fit.ft, out.fit.alpha,
                           (1.0, 0.0, False), px.balance_weight, 0.01)
    assert np.all(np.isfinite(sem_t)) and np.all(sem_t > 0)


@pytest.mark.parametrize("seed", [3, 4])
def test_real_tangential_load_kept_at_a_fringe(seed):
    px, grid, beta, alpha, ft = render(1.5, 0.35, seed)
    assert np.abs(alpha).max() > 0.15
    free = refit(px, ft, alpha, (1.0, 0.0, False), np.zeros(beta.size, bool), 1.2)
    wald, _ = _wald(px, free.ft, free.alpha, 0.01)
    out = angle_test(px, free.ft, free.alpha, (1.0, 0.0, False), grid,
                     (0.01, 1.2, 0.01, wald))
    big = np.abs(alpha) > 0.1
    assert not out.zeroed[big].any()
    assert np.max(np.abs(out.fit.alpha[big] - alpha[big])) < 0.05


def test_refit_with_angles_fixed_is_worse_where_they_are_not_zero():
    px, _, beta, alpha, ft = render(1.5, 0.35, 3)
    free = refit(px, ft, alpha, (1.0, 0.0, False), np.zeros(beta.size, bool), 1.2)
    zero = refit(px, ft, alpha, (1.0, 0.0, False), np.ones(beta.size, bool), 1.2)
    assert np.all(zero.alpha == 0.0)
    assert zero.rss > 5 * free.rss
    np.testing.assert_allclose(free.ft, ft, rtol=0.03)


def test_correlation_area():
    rng = np.random.default_rng(0)
    rows, cols = np.nonzero(np.ones((60, 60), bool))
    white = rng.normal(size=rows.size)
    assert correlation_area(white, rows, cols) < 1.3
    from scipy.ndimage import gaussian_filter

    smooth = gaussian_filter(rng.normal(size=(60, 60)), 2.0).ravel()
    # a Gaussian blur of width s correlates over 2 pi (sqrt 2 s)^2 = 50 px^2
    assert 25 < correlation_area(smooth, rows, cols) < 100


def test_reconcile_nt_weighted_mean_of_a_pair_and_loose_tangents_follow_the_partner():
    from granlab.plugins.force_solver.reconcile import reconcile_nt, side_vectors

    # two disks touching along x (sides 0/1), each with a wall contact opposite
    disk, other = np.array([0, 1, 0, 1]), np.array([1, 0, -1, -2])
    beta = np.array([0.0, np.pi, np.pi, 0.0])
    alpha = np.array([0.0, 0.3, 0.0, 0.0])
    f = np.array([1.0, 1.2, 1.1, 0.9])
    w = np.array([1.0, 2.0, 1.0, 1.0])
    # equal component weights, no balance rows: the pair's force on disk 0 is the
    # weighted mean of side 0's vector and minus side 1's (weights 1 and 2)
    a1, f1 = reconcile_nt(disk, other, beta, alpha, f, (w, w), 0.0)
    est = side_vectors(beta, alpha, f)
    np.testing.assert_allclose(side_vectors(beta, a1, f1)[0], (est[0] - 2.0 * est[1]) / 3.0,
                               atol=1e-9)
    # side 1 fits its normal force well but not its tangential one: the pair's
    # tangential force comes from side 0 (zero), the normal from both
    w_t = np.array([1.0, 1e-6, 1.0, 1.0])
    a2, f2 = reconcile_nt(disk, other, beta, alpha, f, (w, w_t), 0.0)
    assert abs(a2[0]) < 1e-3 and abs(a2[1]) < 1e-3
    fn1 = 1.2 * np.cos(0.3)
    assert f2[0] == pytest.approx((1.0 + 2.0 * fn1) / 3.0, rel=1e-3)


@pytest.mark.parametrize("order,alpha_max,seed", [(0.05, 0.0, 0), (0.05, 0.0, 2),
                                                  (1.5, 0.35, 3), (1.5, 0.35, 4),
                                                  (0.4, 0.35, 5)])
def test_screened_test_decides_as_the_full_one(order, alpha_max, seed):
    """The quadratic screen (settings' 5th entry) refits fewer hypotheses, never others:
    a pure normal load has every angle zeroed, a tangential load keeps its angles, and
    the screened and the full test zero the same contacts with the same forces."""
    px, grid, beta, alpha, ft = render(order, alpha_max, seed)
    wrong = 0.6 * (-1.0) ** np.arange(beta.size) if alpha_max == 0 else alpha
    start = refit(px, ft, wrong, (1.0, 0.0, False), np.zeros(beta.size, bool), 1.2)
    wald, _ = _wald(px, start.ft, start.alpha, 0.01)
    full = angle_test(px, start.ft, start.alpha, (1.0, 0.0, False), grid,
                      (0.01, 1.2, 0.01, wald, 0.0))
    cheap = angle_test(px, start.ft, start.alpha, (1.0, 0.0, False), grid,
                       (0.01, 1.2, 0.01, wald, 4.0))
    np.testing.assert_array_equal(cheap.zeroed, full.zeroed)
    np.testing.assert_allclose(cheap.fit.ft, full.fit.ft, rtol=1e-3, atol=1e-6 * ft.max())
    if alpha_max == 0:
        assert cheap.zeroed.all()
    else:
        assert not cheap.zeroed[np.abs(alpha) > 0.1].any()


def test_blur_matrix_is_the_two_gaussian_passes():
    from scipy.ndimage import gaussian_filter1d

    from granlab.plugins.force_solver.angle_screen import blur_matrix

    rng = np.random.default_rng(1)
    n = 31
    inside = (np.add.outer((np.arange(n) - 15.0) ** 2, (np.arange(n) - 15.0) ** 2) <= 14**2)
    er, ec = np.nonzero(inside)
    fit = inside & (rng.random((n, n)) < 0.7)
    fr, fc = np.nonzero(fit)
    for sigma in (0.6, 1.3):
        vals = rng.normal(size=(er.size, 3))
        grid = np.zeros((n, n, 3))
        grid[er, ec] = vals
        for axis in (1, 0):
            grid = gaussian_filter1d(grid, sigma, axis=axis, mode="constant", truncate=3.0)
        b = blur_matrix((sigma, n, (er, ec), (fr, fc), None))
        np.testing.assert_allclose(b @ vals, grid[fr, fc], atol=1e-12)
