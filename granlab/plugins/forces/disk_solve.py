"""The per-disk driver of the photoelastic inverse (numba): the first start (scale scan,
per-contact scans, Levenberg–Marquardt polish), the blurred final pass, the restarts and,
when they all fail, the cheap multi-start design.

:func:`solve_disk` is called by :func:`granlab.plugins.forces.solver.solve_batch` for
every disk of a packed batch. Units: pixels and the reduced force
``ft = f / (f_sigma * pixel_size)``.
"""

# ruff: noqa: NPY002  (numba implements only the legacy np.random API)
from __future__ import annotations

import numba as nb
import numpy as np

from granlab.plugins.forces.linear_lm import (
    fringe,
    geometry,
    lm_blurred,
    lm_cartesian,
    to_cartesian,
)
from granlab.plugins.forces.multistart import cheap_starts
from granlab.plugins.forces.scans import (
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

# random restarts use a cheaper local scan: every 2nd scan pixel, the fine sweep only
_RANDOM_SCAN_STRIDE = 2
_RANDOM_SCAN_SWEEPS = 1
# the multi-start design: per-contact shares within exp(+-1) of the G^2 split, |alpha| <= 0.4
_MULTI_SHARE_SPREAD = 1.0
_MULTI_ALPHA = 0.4
# the noise-aware restart threshold never goes below this relative residual
_NOISE_FLOOR = 0.02
# restarts spent on a fit that is below ``restart_res`` but above the noise-aware threshold
# (a partial fit, or on real images model error, which the noise estimate cannot tell apart)
_NOISE_RESTARTS = 12


@nb.njit(cache=True)
def disk_view(i, offsets, xs, ys, data, radius, frow, fcol, eoffsets, exs, eys, erow, ecol,
              ngrid, taps, wbal):
    """Disk ``i`` of a packed batch (:class:`granlab.plugins.forces.solver.DiskBatch`
    arrays): its pixels (xs, ys, data), the grid/blur tuple ``bz`` that
    :func:`solve_disk` takes, and its balance-row weight (``wbal`` scaled by the square
    root of its pixel count over its diameter)."""
    lo = offsets[i]
    hi = offsets[i + 1]
    elo = eoffsets[i]
    ehi = eoffsets[i + 1]
    bz = (frow[lo:hi], fcol[lo:hi], exs[elo:ehi], eys[elo:ehi], erow[elo:ehi],
          ecol[elo:ehi], ngrid[i], taps)
    wb = wbal * np.sqrt(hi - lo) / (2.0 * radius[i])
    return xs[lo:hi], ys[lo:hi], data[lo:hi], bz, wb


@nb.njit(cache=True)
def restart_threshold(data, bz, restart_res, noise_factor):
    """Relative residual below which a fit stops restarting: ``noise_factor`` times the
    residual a right fit would have from the disk's pixel noise (:func:`grid_noise` over
    the data's standard deviation), at least ``_NOISE_FLOOR``, capped by ``restart_res``
    (which alone is used if ``noise_factor`` <= 0 or the batch has no pixel grid)."""
    if noise_factor <= 0.0 or bz[6] <= 0 or data.size < 16:
        return restart_res
    sd = data.std()
    if sd <= 0.0:
        return restart_res
    rel = grid_noise(data, bz[0], bz[1], bz[6]) / sd
    return min(restart_res, max(noise_factor * rel, _NOISE_FLOOR))


@nb.njit(cache=True)
def polish(xs, ys, data, radius, beta, f_init, a_init, wb, dark, fit_int, max_iter, amax,
           tol, a0, b0, nyquist):
    """Two LM passes on the resolved pixels: the data's own intensity, then (new mask)
    intensity refitted. Returns (ft, alpha, scale, offset, relative cost, relative
    pixel ss, iterations, converged)."""
    total_it = 0
    for rep in range(2):
        sel = resolved(xs, ys, radius, beta, f_init, nyquist)
        if rep == 0:  # a warm start on every 4th pixel
            sel = sel[::4]
        lx = xs[sel]
        ly = ys[sel]
        ld = data[sel]
        free = fit_int and rep == 1
        wr = wb * np.sqrt(sel.size / xs.size) if rep == 0 else wb
        ft, al, a, b, cost, ss, it, conv = lm_cartesian(lx, ly, ld, radius, beta, f_init,
                                                        a_init, wr, dark, free, max_iter, amax,
                                                        tol, a0, b0)
        total_it += it
        f_init = ft
        a_init = al
    var = max(((ld - ld.mean()) ** 2).sum(), 1e-12)
    return ft, al, a, b, cost / var, ss / var, total_it, conv


@nb.njit(cache=True)
def final_pass(res, xs, ys, data, bz, radius, beta, wb, dark, fit_int, max_iter, amax, tol,
               a0, b0, nyquist):
    """With the optics blur (``bz[7]``, the taps, not empty): refit a polished result
    ``res`` (:func:`polish` layout) with the blurred model on its resolved pixels."""
    frow, fcol, exs, eys, erow, ecol, ngrid, taps = bz
    if taps.size == 0:
        return res
    sel = resolved(xs, ys, radius, beta, res[0], nyquist)
    ld = data[sel]
    blur = (erow, ecol, frow[sel], fcol[sel], ngrid, taps)
    ft, al, a, b, cost, ss, it, conv = lm_blurred(exs, eys, blur, ld, radius, beta, res[0],
                                                  res[1], wb, dark, fit_int, max_iter, amax,
                                                  tol, a0, b0)
    var = max(((ld - ld.mean()) ** 2).sum(), 1e-12)
    return ft, al, a, b, cost / var, ss / var, res[6] + it, conv


@nb.njit(cache=True)
def g2_total(xs, ys, data, bz, radius, beta, ft0, dark, a0):
    """Total reduced force of the disk from G^2 matched with its own contact geometry:
    radial forces split as ``ft0`` (balanced), the model's G^2 (blurred with the optics
    taps ``bz[7]``) matched with the data's on the fitted pixels; totals searched over
    0.2-10x ``ft0.sum()``."""
    frow, fcol, exs, eys, erow, ecol, ngrid, taps = bz
    k = beta.size
    base = balanced_guess(beta, ft0, k)
    base = base / base.sum()
    pv = to_cartesian(beta, base, np.zeros(k))
    if taps.size > 0:
        ma, mb = geometry(exs, eys, radius, beta)
    else:
        ma, mb = geometry(xs, ys, radius, beta)
    _, _, _, ds = fringe(ma, mb, pv, dark)
    g2d = grid_g2(data, frow, fcol, ngrid) / (a0 * a0)
    t0 = ft0.sum()
    return g2_matched_total(ds, g2d, dark, 0.2 * t0, 10.0 * t0, 24, frow, fcol, ngrid, erow,
                            ecol, taps)


@nb.njit(cache=True)
def scale_scan(xs, ys, data, bz, radius, beta, ft0, alpha0, dark, a0, b0, scan_n, scan_lo,
               scan_hi, stride, g2_match, blur_hi):
    """1-D scan of the total force along the balanced G^2 split (alpha from ``alpha0``
    if a guess is given, else 0) on every ``stride``-th pixel; with a G^2 guess the
    totals span x0.5-x2 of it (x0.5-x``blur_hi`` with the optics blur). Returns (base split,
    scanned totals, their cost order, alpha of the scan)."""
    k = beta.size
    blurred = bz[7].size > 0
    have_guess = ft0.sum() > 0.0
    base = balanced_guess(beta, ft0.copy() if have_guess else np.ones(k), k)
    base = base / base.sum()
    if have_guess:  # blurred fringes have less G^2: the G^2 total is then low
        lo = 0.5 * ft0.sum()
        hi = (blur_hi if blurred else 2.0) * ft0.sum()
        npts = scan_n if blurred else max(scan_n // 2, 5)
        if g2_match and bz[6] > 0:  # the total from G^2 with this disk's own geometry
            t_g2 = g2_total(xs, ys, data, bz, radius, beta, ft0, dark, a0)
            lo = 0.5 * t_g2
            hi = (2.5 if blurred else 2.0) * t_g2
    else:
        lo = scan_lo * radius * k
        hi = scan_hi * radius * k
        npts = scan_n
    a_scan = alpha0.copy() if have_guess else np.zeros(k)
    # the stress is linear in the forces: |S|(t * base) = t |S|(base) at fixed alpha
    ma1, mb1 = geometry(xs[::stride].copy(), ys[::stride].copy(), radius, beta)
    _, _, _, ds1 = fringe(ma1, mb1, to_cartesian(beta, base, a_scan), dark)
    sd = data[::stride].copy()
    costs = np.empty(npts)
    totals = np.empty(npts)
    for q in range(npts):
        totals[q] = lo * (hi / lo) ** (q / max(npts - 1, 1))
        costs[q] = scaled_cost(ds1, sd, totals[q], a0, b0, dark)
    return base, totals, np.argsort(costs), a_scan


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


@nb.njit(cache=True)
def solve_disk(xs, ys, data, bz, radius, beta, ft0, alpha0, wb, dark, fit_int, max_iter,
               amax, tol, restart_res, n_restarts, scan_n, scan_lo, scan_hi, stride, warm,
               n_multi, multi_keep, multi_iter, g2_match, noise_factor, blur_hi, a0_in,
               b0_in):
    """Fit one disk: (warm start,) first start, deterministic restarts, then the cheap
    multi-start design (:func:`granlab.plugins.forces.multistart.cheap_starts`), until
    the relative residual is below ``restart_res`` (or the lower noise-aware threshold of
    :func:`restart_threshold`, ``noise_factor`` > 0). Returns (ft, alpha, scale, offset,
    relative residual, LM converged, iterations, polished starts). ``a0_in``, ``b0_in``:
    the intensity scale and offset of the disk (from the frame); ``a0_in`` <= 0 takes
    them from the disk's own pixels (:func:`intensity_guess`, right only for a disk that
    shows a full fringe)."""
    k = beta.size
    nyquist = 0.5
    a0, b0 = intensity_guess(data) if a0_in <= 0.0 else (a0_in, b0_in)
    plain_res = restart_res  # the plain threshold: past it, restarts are capped
    restart_res = restart_threshold(data, bz, restart_res, noise_factor)
    fin = (xs, ys, data, bz, radius, beta, wb, dark, fit_int, max_iter, amax, tol, a0, b0,
           nyquist)
    if warm:
        w_res = final_pass(polish(xs, ys, data, radius, beta, ft0, alpha0, wb, dark, fit_int,
                                  max_iter, amax, tol, a0, b0, nyquist), *fin)
        if np.sqrt(w_res[5]) < plain_res:  # a warm start: the plain threshold (speed)
            return w_res[0], w_res[1], w_res[2], w_res[3], np.sqrt(w_res[5]), w_res[7], \
                w_res[6], 1
    base, totals, order, a_scan = scale_scan(xs, ys, data, bz, radius, beta, ft0, alpha0,
                                             dark, a0, b0, scan_n, scan_lo, scan_hi, stride,
                                             g2_match, blur_hi)
    f_init, a_init = local_scans(xs, ys, data, radius, beta, base * totals[order[0]],
                                 a_scan.copy(), a0, b0, dark, 0.6, nyquist, amax, stride, 2)
    ub = polish(xs, ys, data, radius, beta, f_init, a_init, wb, dark, fit_int, max_iter, amax,
                tol, a0, b0, nyquist)
    best_ft, best_al, best_a, best_b, best_cost, best_ss, total_it, best_conv = \
        final_pass(ub, *fin)
    ub_cost = ub[4]
    n_lm = 2 if warm else 1
    if np.sqrt(best_ss) < restart_res or n_restarts <= 0:
        if warm and w_res[4] < best_cost:  # the (poor) warm fit may still be the best
            best_ft, best_al, best_a, best_b, best_cost, best_ss, _, best_conv = w_res
        return best_ft, best_al, best_a, best_b, np.sqrt(best_ss), best_conv, total_it, n_lm
    # cheap restarts on every 4th resolved pixel; a start that beats the best on that
    # subsample is polished on all pixels
    sub = resolved(xs, ys, radius, beta, best_ft, nyquist)[::4]
    qx = xs[sub]
    qy = ys[sub]
    qd = data[sub]
    qvar = max(((qd - qd.mean()) ** 2).sum(), 1e-12)
    wq = wb * np.sqrt(sub.size / xs.size)
    ref = fixed_cost(qx, qy, qd, radius, beta, ub[0], ub[1], ub[2], ub[3], dark) / qvar
    np.random.seed(1234 + k)
    n_keep = min(multi_keep, n_multi)
    ms_f = np.zeros((0, k))
    ms_a = np.zeros((0, k))
    n_alt = 2 * (totals.size - 1) + 1
    for s in range(n_restarts + n_keep):
        if s >= _NOISE_RESTARTS and np.sqrt(best_ss) < plain_res:
            break  # below the plain threshold, only the noise-aware one: few restarts
        if s < n_restarts:
            f_try, a_try = restart_guess(s, k, beta, base, totals, order, best_ft, best_al)
            f_try, a_try = local_scans(xs, ys, data, radius, beta, f_try, a_try, a0, b0, dark,
                                       0.6, nyquist, amax,
                                       stride if s < n_alt else _RANDOM_SCAN_STRIDE * stride,
                                       2 if s < n_alt else _RANDOM_SCAN_SWEEPS)
        else:  # the restarts failed: the best few of the cheap multi-start design
            if ms_f.shape[0] == 0:
                ms_f, ms_a = cheap_starts(qx[::2], qy[::2], qd[::2], radius, beta, base,
                                          totals.min(), totals.max(),
                                          wb * np.sqrt(qx[::2].size / xs.size), dark, amax,
                                          tol, a0, b0, n_multi, multi_iter, n_keep,
                                          _MULTI_SHARE_SPREAD, _MULTI_ALPHA)
            f_try = ms_f[s - n_restarts].copy()
            a_try = ms_a[s - n_restarts].copy()
        ft, al, a, b, cost, ss, it, conv = lm_cartesian(qx, qy, qd, radius, beta, f_try, a_try,
                                                        wq, dark, fit_int, 12, amax, tol, a0, b0)
        total_it += it
        if ss / qvar >= ref:
            continue
        res = polish(xs, ys, data, radius, beta, ft, al, wb, dark, fit_int, max_iter, amax,
                     tol, a0, b0, nyquist)
        total_it += res[6]
        n_lm += 1
        if res[4] >= ub_cost:  # not better than the best before the blur pass either
            continue
        ub_cost = res[4]
        fres = final_pass(res, *fin)
        total_it += fres[6] - res[6]
        if fres[4] < best_cost:
            best_ft, best_al, best_a, best_b, best_cost, best_ss, _, best_conv = fres
            ref = fixed_cost(qx, qy, qd, radius, beta, res[0], res[1], res[2], res[3],
                             dark) / qvar
            if np.sqrt(best_ss) < restart_res:
                break
    if warm and w_res[4] < best_cost:
        best_ft, best_al, best_a, best_b, best_cost, best_ss, _, best_conv = w_res
    return best_ft, best_al, best_a, best_b, np.sqrt(best_ss), best_conv, total_it, n_lm
