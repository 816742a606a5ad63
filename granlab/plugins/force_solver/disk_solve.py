"""The per-disk driver of the photoelastic inverse (numba).

:func:`solve_disk` fits one disk of a packed batch in this order, stopping as soon as the
relative residual is below the disk's restart threshold (:func:`restart_threshold`):

1. a warm start (a previous solution, e.g. the same tracked disk in the previous frame);
2. the first start: a 1-D scan of the total force along the balanced G^2 split
   (:func:`scale_scan`), per-contact (f, alpha) scans, a Levenberg–Marquardt
   :func:`polish` and, with the optics blur, the blurred :func:`final_pass`;
3. the restarts (:func:`restart_guess`): the scale scan's next-best totals and the best
   fit's forces with other angles, then random balanced guesses; each start is first
   refined on a quarter of the pixels and polished only when it beats the best there;
4. when the restarts fail, the best few of the cheap multi-start design
   (:func:`granlab.plugins.force_solver.multistart.cheap_starts`).

Every kernel takes the disk as a :class:`~granlab.plugins.force_solver.kernel_types.Disk` and
the settings as one :class:`~granlab.plugins.force_solver.kernel_types.Settings`. Units: pixels
and the reduced force ``ft = f / (f_sigma * pixel_size)``.
"""

# ruff: noqa: NPY002  (numba implements only the legacy np.random API)
from __future__ import annotations

import numba as nb
import numpy as np

import granlab.core.engine.numba_cache  # noqa: F401 - stamps the kernels' disk cache
from granlab.plugins.force_solver.kernel_types import Blur, Disk, Fit, Grid
from granlab.plugins.force_solver.lean_numpy import argsort
from granlab.plugins.force_solver.linear_lm import (
    fringe,
    geometry,
    lm_blurred,
    lm_cartesian,
    to_cartesian,
)
from granlab.plugins.force_solver.multistart import cheap_starts
from granlab.plugins.force_solver.scans import (
    balanced_guess,
    fixed_cost,
    g2_matched_total,
    grid_g2,
    grid_noise,
    intensity_guess,
    local_scans,
    resolved,
    scaled_cost,
)

# fringe density (per px) up to which the fit's pixels count as resolved
NYQUIST = 0.5
# the per-contact scans look at pixels within this fraction of R of the contact
_NEAR_R = 0.6
# random restarts use a cheaper local scan: every 2nd scan pixel, the fine sweep only
_RANDOM_SCAN_STRIDE = 2
_RANDOM_SCAN_SWEEPS = 1
# Levenberg–Marquardt iterations of a restart on the quarter of the pixels
_RESTART_ITER = 12
# the noise-aware restart threshold never goes below this relative residual
NOISE_FLOOR = 0.02
# restarts spent on a fit that is below ``restart_res`` but above the noise-aware threshold
# (a partial fit, or on real images model error, which the noise estimate cannot tell apart)
_NOISE_RESTARTS = 12


@nb.njit(cache=True)
def disk_view(b, i, cfg):
    """Disk ``i`` of the packed batch ``b`` (a
    :class:`~granlab.plugins.force_solver.kernel_types.Batch`) as a
    :class:`~granlab.plugins.force_solver.kernel_types.Disk`: its fitted pixels, rim angles,
    balance-row weight (``cfg.balance_weight`` scaled by the square root of its pixel
    count over its diameter), intensity (the batch's row, or from its own pixels,
    :func:`intensity_guess`, where the row's scale is <= 0) and grid."""
    lo = b.offsets[i]
    hi = b.offsets[i + 1]
    elo = b.eoffsets[i]
    ehi = b.eoffsets[i + 1]
    grid = Grid(b.frow[lo:hi], b.fcol[lo:hi], b.exs[elo:ehi], b.eys[elo:ehi],
                b.erow[elo:ehi], b.ecol[elo:ehi], b.ngrid[i], b.taps)
    wb = cfg.balance_weight * np.sqrt(hi - lo) / (2.0 * b.radius[i])
    data = b.data[lo:hi]
    a0, b0 = intensity_guess(data) if b.scale0[i] <= 0.0 else (b.scale0[i], b.offset0[i])
    k = b.ncontact[i]
    return Disk(b.xs[lo:hi], b.ys[lo:hi], data, b.radius[i], b.beta[i, :k].copy(), wb, a0,
                b0, grid)


@nb.njit(cache=True)
def subset(d, sel, wb):
    """The pixels ``sel`` of disk ``d`` with balance weight ``wb`` (the grid stays the
    full disk's)."""
    return Disk(d.xs[sel], d.ys[sel], d.data[sel], d.radius, d.beta, wb, d.scale,
                d.offset, d.grid)


@nb.njit(cache=True)
def noise_residual(data, grid):
    """The relative residual a right fit would have from the disk's pixel noise alone:
    :func:`grid_noise` of ``data`` on ``grid`` over the data's standard deviation (0 if
    the batch has no pixel grid, the disk has under 16 pixels or no contrast)."""
    if grid.ngrid <= 0 or data.size < 16:
        return 0.0
    sd = data.std()
    if sd <= 0.0:
        return 0.0
    return grid_noise(data, grid.frow, grid.fcol, grid.ngrid) / sd


@nb.njit(cache=True)
def restart_threshold(data, grid, restart_res, noise_factor):
    """Relative residual below which a fit stops restarting: ``noise_factor`` times the
    residual a right fit would have from the disk's pixel noise (:func:`noise_residual`),
    at least ``NOISE_FLOOR``, capped by ``restart_res`` (which alone is used if
    ``noise_factor`` <= 0 or the noise is unknown)."""
    if noise_factor <= 0.0:
        return restart_res
    rel = noise_residual(data, grid)
    if rel <= 0.0:
        return restart_res
    return min(restart_res, max(noise_factor * rel, NOISE_FLOOR))


@nb.njit(cache=True, inline="always")  # inlined into its callers: see docs/cluster.md
def polish(d, ft, alpha, cfg, nyquist):
    """Two LM passes on the pixels of ``d`` resolved at fringe density ``nyquist``: on
    every 4th of them with the intensity fixed, then on all (new mask) with the intensity
    refitted if ``cfg.fit_intensity``. Returns a :class:`Fit` (cost and pixel ss relative
    to the data's variance)."""
    total_it = 0
    for rep in range(2):
        sel = resolved(d.xs, d.ys, d.radius, d.beta, ft, nyquist)
        if rep == 0:  # a warm start on every 4th pixel
            sel = sel[::4].copy()
        free = cfg.fit_intensity and rep == 1
        wr = d.wb * np.sqrt(sel.size / d.xs.size) if rep == 0 else d.wb
        q = subset(d, sel, wr)
        fit = lm_cartesian(q, ft, alpha, free, cfg.max_iter, cfg)
        total_it += fit.iterations
        ft = fit.ft
        alpha = fit.alpha
    ld = q.data
    var = max(((ld - ld.mean()) ** 2).sum(), 1e-12)
    return Fit(fit.ft, fit.alpha, fit.scale, fit.offset, fit.cost / var, fit.ss / var,
               total_it, fit.converged)


@nb.njit(cache=True, inline="always")  # inlined into its callers: see docs/cluster.md
def final_pass(res, d, cfg, nyquist):
    """With the optics blur (``d.grid.taps`` not empty): refit a polished :class:`Fit`
    ``res`` with the blurred model on the pixels resolved at ``nyquist``; else ``res``."""
    g = d.grid
    if g.taps.size == 0:
        return res
    sel = resolved(d.xs, d.ys, d.radius, d.beta, res.ft, nyquist)
    ld = d.data[sel]
    blur = Blur(g.erow, g.ecol, g.frow[sel], g.fcol[sel], g.ngrid, g.taps)
    fit = lm_blurred(g, blur, ld, d, res.ft, res.alpha, cfg)
    var = max(((ld - ld.mean()) ** 2).sum(), 1e-12)
    return Fit(fit.ft, fit.alpha, fit.scale, fit.offset, fit.cost / var, fit.ss / var,
               res.iterations + fit.iterations, fit.converged)


@nb.njit(cache=True, inline="always")  # one call site: see docs/cluster.md
def g2_total(d, ft0, dark):
    """Total reduced force of disk ``d`` from G^2 matched with its own contact geometry:
    radial forces split as ``ft0`` (balanced), the model's G^2 (blurred with the optics
    taps of ``d.grid``) matched with the data's on the fitted pixels; totals searched over
    0.2-10x ``ft0.sum()``."""
    g = d.grid
    k = d.beta.size
    base = balanced_guess(d.beta, ft0, k)
    base = base / base.sum()
    pv = to_cartesian(d.beta, base, np.zeros(k))
    if g.taps.size > 0:
        ma, mb = geometry(g.exs, g.eys, d.radius, d.beta)
    else:
        ma, mb = geometry(d.xs, d.ys, d.radius, d.beta)
    _, _, _, ds = fringe(ma, mb, pv, dark)
    g2d = grid_g2(d.data, g.frow, g.fcol, g.ngrid) / (d.scale * d.scale)
    t0 = ft0.sum()
    return g2_matched_total(ds, g2d, dark, 0.2 * t0, 10.0 * t0, np.int64(24), g)


@nb.njit(cache=True)
def scale_scan(d, ft0, alpha0, cfg):
    """1-D scan of the total force along the balanced G^2 split (alpha from ``alpha0``
    if a guess is given, else 0) on every ``cfg.scan_stride``-th pixel; with a G^2 guess
    the totals span x0.5-x2 of it (x0.5-x``cfg.blur_scan_hi`` with the optics blur; with
    ``cfg.g2_match`` around the total of :func:`g2_total`), without one
    ``cfg.scan_lo``-``cfg.scan_hi`` R per contact. Returns (base split, scanned totals,
    their cost order, alpha of the scan)."""
    k = d.beta.size
    radius = d.radius
    stride = cfg.scan_stride
    blurred = d.grid.taps.size > 0
    have_guess = ft0.sum() > 0.0
    base = balanced_guess(d.beta, ft0.copy() if have_guess else np.ones(k), k)
    base = base / base.sum()
    if have_guess:  # blurred fringes have less G^2: the G^2 total is then low
        lo = 0.5 * ft0.sum()
        hi = (cfg.blur_scan_hi if blurred else 2.0) * ft0.sum()
        npts = cfg.scan_points if blurred else max(cfg.scan_points // 2, 5)
        if cfg.g2_match and d.grid.ngrid > 0:  # the total from G^2, this disk's geometry
            t_g2 = g2_total(d, ft0, cfg.dark)
            lo = 0.5 * t_g2
            hi = (2.5 if blurred else 2.0) * t_g2
    else:
        lo = cfg.scan_lo * radius * k
        hi = cfg.scan_hi * radius * k
        npts = cfg.scan_points
    a_scan = alpha0.copy() if have_guess else np.zeros(k)
    # the stress is linear in the forces: |S|(t * base) = t |S|(base) at fixed alpha
    ma1, mb1 = geometry(d.xs[::stride].copy(), d.ys[::stride].copy(), radius, d.beta)
    _, _, _, ds1 = fringe(ma1, mb1, to_cartesian(d.beta, base, a_scan), cfg.dark)
    sd = d.data[::stride].copy()
    costs = np.empty(npts)
    totals = np.empty(npts)
    for q in range(npts):
        totals[q] = lo * (hi / lo) ** (q / max(npts - 1, 1))
        costs[q] = scaled_cost(ds1, sd, totals[q], d.scale, d.offset, cfg.dark)
    return base, totals, argsort(costs), a_scan


@nb.njit(cache=True)
def restart_guess(s, k, beta, base, totals, order, best_ft, best_al):
    """Deterministic restart ``s`` (>= 0): s = 0 the best fit (its contacts rescanned),
    odd s the scale scan's next-best totals, even s the best fit's forces, each with
    one of three alpha patterns (+-0.2 rad, 0); beyond 2 (scan points - 1), random
    balanced guesses (total x0.5-x4 of the best scanned one, random alpha)."""
    npts = totals.size
    if s == 0:
        return best_ft.copy(), best_al.copy()
    if s < 2 * (npts - 1) + 1:
        a_try = np.empty(k)
        for m in range(k):
            a_try[m] = 0.2 * (((m + s) % 3) - 1.0)
        if s % 2 == 1:
            return base * totals[order[min((s - 1) // 2 + 1, npts - 1)]], a_try
        return best_ft.copy(), a_try
    # totals over a wide range: a G^2 guess can be off by 2x (blur, saturation)
    tot = totals[order[0]] * np.exp(np.random.uniform(-0.7, 1.4))
    f_try = balanced_guess(beta, base * np.exp(0.5 * np.random.randn(k)), k)
    return f_try * (tot / f_try.sum()), np.random.uniform(-0.4, 0.4, k)


@nb.njit(cache=True, inline="always")  # inlined into its callers: see docs/cluster.md
def first_start(d, ft0, alpha0, cfg):
    """The first start of :func:`solve_disk`: :func:`scale_scan`, the per-contact scans
    from its best total, :func:`polish`. Returns (base split, scanned totals, their cost
    order, the polished fit, the same after :func:`final_pass`)."""
    base, totals, order, a_scan = scale_scan(d, ft0, alpha0, cfg)
    f_init, a_init = local_scans(d, base * totals[order[0]], a_scan.copy(), cfg, _NEAR_R,
                                 NYQUIST, cfg.scan_stride, np.int64(2))
    ub = polish(d, f_init, a_init, cfg, NYQUIST)
    return base, totals, order, ub, final_pass(ub, d, cfg, NYQUIST)


@nb.njit(cache=True, inline="always")  # inlined into its callers: see docs/cluster.md
def solve_disk(d, ft0, alpha0, warm, n_multi, cfg, restart_res):
    """Fit disk ``d``: (warm start from ``ft0, alpha0``,) first start, restarts, then
    the ``n_multi`` cheap multi-start design (module docstring), until the relative
    residual is below ``restart_res`` (at most ``cfg.restart_residual``, e.g. the
    noise-aware threshold of :func:`restart_threshold`).

    Returns (the best :class:`Fit`, total LM iterations, polished starts, the first
    start of :func:`first_start` (its cost order empty where a good warm fit made it
    unnecessary), the warm fit (cost +inf without one)), the last two for
    :func:`resume`."""
    plain_res = cfg.restart_residual  # the plain threshold: past it, restarts are capped
    w_res = Fit(ft0, alpha0, d.scale, d.offset, np.inf, np.inf, 0, False)
    if warm:
        w_res = final_pass(polish(d, ft0, alpha0, cfg, NYQUIST), d, cfg, NYQUIST)
        if np.sqrt(w_res.ss) < plain_res:  # a warm start: the plain threshold (speed)
            return w_res, w_res.iterations, 1, (ft0, ft0, np.zeros(0, np.int64), w_res,
                                                w_res), w_res
    first = first_start(d, ft0, alpha0, cfg)
    best = first[4]
    total_it = best.iterations
    n_lm = 2 if warm else 1
    if np.sqrt(best.ss) >= restart_res and cfg.n_restarts > 0:
        best, n_it, n_pol = restarts(d, first, n_multi, restart_res, cfg)
        total_it += n_it
        n_lm += n_pol
    if w_res.cost < best.cost:  # the (poor) warm fit may still be the best
        best = w_res
    return best, total_it, n_lm, first, w_res


@nb.njit(cache=True)
def resume(d, first, warm_fit, n_multi, restart_res, cfg):
    """The restarts of :func:`solve_disk` again from its ``first`` start with a lower
    threshold ``restart_res`` (the deterministic sequence retraced, then continued); the
    warm fit ``warm_fit`` (cost +inf: none) kept if still the best. Returns (best
    :class:`Fit`, iterations, polished starts)."""
    best, n_it, n_pol = restarts(d, first, n_multi, restart_res, cfg)
    if warm_fit.cost < best.cost:
        best = warm_fit
    return best, n_it, n_pol


@nb.njit(cache=True, inline="always")  # one call site: see docs/cluster.md
def restarts(d, first, n_multi, restart_res, cfg):
    """Restarts of disk ``d`` after its ``first`` start ((base, totals, order, polished,
    best) of :func:`first_start`): ``cfg.n_restarts`` guesses of :func:`restart_guess`,
    then the best few of ``n_multi`` cheap multi-start designs, each refined on every 4th
    resolved pixel and polished where it beats the best there; until the best is below
    ``restart_res`` (after ``_NOISE_RESTARTS`` when it is already below
    ``cfg.restart_residual``). Returns (best :class:`Fit`, iterations, polished starts)."""
    base, totals, order, ub, best = first
    k = d.beta.size
    sub = resolved(d.xs, d.ys, d.radius, d.beta, best.ft, NYQUIST)[::4].copy()
    q = subset(d, sub, d.wb * np.sqrt(sub.size / d.xs.size))
    qvar = max(((q.data - q.data.mean()) ** 2).sum(), 1e-12)
    ref = fixed_cost(q, ub.ft, ub.alpha, ub.scale, ub.offset, cfg.dark) / qvar
    ub_cost = ub.cost
    np.random.seed(1234 + k)
    n_restarts = cfg.n_restarts
    n_keep = min(cfg.multistart_keep, n_multi)
    ms_f = np.zeros((0, k))
    ms_a = np.zeros((0, k))
    n_alt = 2 * (totals.size - 1) + 1
    total_it = 0
    n_lm = 0
    for s in range(n_restarts + n_keep):
        if s >= _NOISE_RESTARTS and np.sqrt(best.ss) < cfg.restart_residual:
            break  # below the plain threshold, only the noise-aware one: few restarts
        if s < n_restarts:
            f_try, a_try = restart_guess(s, k, d.beta, base, totals, order, best.ft,
                                         best.alpha)
            if s < n_alt:
                f_try, a_try = local_scans(d, f_try, a_try, cfg, _NEAR_R, NYQUIST,
                                           cfg.scan_stride, np.int64(2))
            else:
                f_try, a_try = local_scans(d, f_try, a_try, cfg, _NEAR_R, NYQUIST,
                                           _RANDOM_SCAN_STRIDE * cfg.scan_stride,
                                           np.int64(_RANDOM_SCAN_SWEEPS))
        else:  # the restarts failed: the best few of the cheap multi-start design
            if ms_f.shape[0] == 0:
                half = np.arange(0, q.xs.size, 2)
                ms_f, ms_a = cheap_starts(subset(q, half, d.wb * np.sqrt(half.size
                                                                         / d.xs.size)),
                                          base, totals.min(), totals.max(), cfg, n_multi,
                                          n_keep)
            f_try = ms_f[s - n_restarts].copy()
            a_try = ms_a[s - n_restarts].copy()
        fit = lm_cartesian(q, f_try, a_try, cfg.fit_intensity, np.int64(_RESTART_ITER), cfg)
        total_it += fit.iterations
        if fit.ss / qvar >= ref:
            continue
        res = polish(d, fit.ft, fit.alpha, cfg, NYQUIST)
        total_it += res.iterations
        n_lm += 1
        if res.cost >= ub_cost:  # not better than the best before the blur pass either
            continue
        ub_cost = res.cost
        fres = final_pass(res, d, cfg, NYQUIST)
        total_it += fres.iterations - res.iterations
        if fres.cost < best.cost:
            best = fres
            ref = fixed_cost(q, res.ft, res.alpha, res.scale, res.offset, cfg.dark) / qvar
            if np.sqrt(best.ss) < restart_res:
                break
    return best, total_it, n_lm
