"""Cheap pieces of the per-disk photoelastic inverse (numba): initial guesses, costs,
per-contact (f, alpha) scans and the resolved-pixel mask.

Used by :mod:`granlab.plugins.force_solver.disk_solve`. Units: pixels (cell axes, y up) and
the reduced force ``ft = f / (f_sigma * pixel_size)``.
"""

from __future__ import annotations

import numba as nb
import numpy as np

import granlab.core.engine.numba_cache  # noqa: F401 - stamps the kernels' disk cache
from granlab.core.imaging.photoelastic import grid_model, sin_pi
from granlab.plugins.force_solver.lean_numpy import median, order_statistic
from granlab.plugins.force_solver.linear_lm import blur_gather


@nb.njit(cache=True)
def balanced_guess(beta, w, k):
    """Radial forces (alpha = 0) closest to weights ``w`` that balance the disk."""
    nx = -np.cos(beta[:k])
    ny = -np.sin(beta[:k])
    a11 = (nx * nx).sum()
    a12 = (nx * ny).sum()
    a22 = (ny * ny).sum()
    bx = (nx * w[:k]).sum()
    by = (ny * w[:k]).sum()
    det = a11 * a22 - a12 * a12
    out = w[:k].copy()
    if det > 1e-9 * (a11 + a22) ** 2:
        lx = (a22 * bx - a12 * by) / det
        ly = (a11 * by - a12 * bx) / det
        out = w[:k] - lx * nx - ly * ny
    mean = w[:k].mean()
    for m in range(k):
        if out[m] < 0.05 * mean:
            out[m] = 0.05 * mean
    return out


@nb.njit(cache=True)
def intensity_guess(data):
    """Scale and offset from the data: offset ~ 2nd percentile, scale ~ 98th - 2nd."""
    n = data.size
    lo = order_statistic(data, int(0.02 * (n - 1)))
    hi = order_statistic(data, int(0.98 * (n - 1)))
    return max(hi - lo, 1e-3), lo


@nb.njit(cache=True, fastmath=True)
def scaled_cost(ds1, data, t, a, b, dark):
    """Pixel sum of squares of ``b + a * fringe`` at the phase ``t * ds1``."""
    c = 0.0
    for p in range(ds1.size):
        s = sin_pi(t * ds1[p])
        v = s * s if dark else 1.0 - s * s
        r = b + a * v - data[p]
        c += r * r
    return c


@nb.njit(cache=True)
def fixed_cost(d, ft, alpha, a, b, dark):
    """Pixel sum of squares of ``b + a * fringe`` at (ft, alpha) on the pixels of disk
    ``d`` (a :class:`~granlab.plugins.force_solver.kernel_types.Disk`)."""
    fr, _ = grid_model(d.xs, d.ys, d.radius, d.beta, alpha, ft, dark, np.bool_(False))
    r = b + a * fr - d.data
    return (r * r).sum()


@nb.njit(cache=True, fastmath=True)
def _contrib(xs, ys, radius, beta_m, alpha_m, ga, gb):
    """Stress components (A = sxx - syy, B = 2 sxy) of a unit reduced force at
    (beta_m, alpha_m) on pixels (xs, ys), written into ``ga``, ``gb``."""
    cb = np.cos(beta_m)
    sb = np.sin(beta_m)
    cd = np.cos(beta_m + np.pi + alpha_m)
    sd = np.sin(beta_m + np.pi + alpha_m)
    rho_min = radius / 200.0
    for p in range(xs.size):
        rx = xs[p] - radius * cb
        ry = ys[p] - radius * sb
        rho = max(np.sqrt(rx * rx + ry * ry), rho_min)
        ux = rx / rho
        uy = ry / rho
        g = -(2.0 / np.pi) * (ux * cd + uy * sd) / rho
        ga[p] = g * (ux * ux - uy * uy)
        gb[p] = g * 2.0 * ux * uy


@nb.njit(cache=True, fastmath=True)
def local_scans(d, ft, alpha, cfg, near_r, nyq, stride, n_sweep):
    """Per-contact 2-D scans of (f, alpha) on the pixels of disk ``d`` (a
    :class:`~granlab.plugins.force_solver.kernel_types.Disk`, its intensity fixed) within
    ``near_r`` R of each contact where the fringes are resolved (density below ``nyq``
    per px), every ``stride``-th pixel, the other contacts held fixed: ``n_sweep``
    sweeps, coarse to fine (``cfg``: field, angle bound). Returns (ft, alpha), (k,)."""
    xs = d.xs
    ys = d.ys
    data = d.data
    radius = d.radius
    beta = d.beta
    a = d.scale
    b = d.offset
    dark = cfg.dark
    amax = cfg.alpha_max
    k = beta.size
    n = xs.size
    ft = ft.copy()
    alpha = alpha.copy()
    ga_all = np.empty((k, n))
    gb_all = np.empty((k, n))
    for m in range(k):
        _contrib(xs, ys, radius, beta[m], alpha[m], ga_all[m], gb_all[m])
    cbx = radius * np.cos(beta)
    cby = radius * np.sin(beta)
    for sweep in range(n_sweep):
        last = sweep == n_sweep - 1
        span = 2.5 if sweep == 0 else (1.2 if last else 1.6)
        n_f = 31 if sweep == 0 else (7 if last else 11)
        n_a = 9 if sweep == 0 else (3 if last else 5)
        a_half = 0.6 if sweep == 0 else (0.1 if last else 0.3)
        for m in range(k):
            f_c = max(ft[m], 0.02 * radius)
            fmax = f_c * span
            keep = np.zeros(n, dtype=np.bool_)
            cnt = 0
            for p in range(0, n, stride):
                dx = xs[p] - cbx[m]
                dy = ys[p] - cby[m]
                r2 = dx * dx + dy * dy
                if r2 > (near_r * radius) ** 2 or r2 < 2.0 * fmax / (np.pi * nyq):
                    continue
                ok = True
                for j in range(k):
                    if j != m:
                        ex = xs[p] - cbx[j]
                        ey = ys[p] - cby[j]
                        if ex * ex + ey * ey < 2.0 * ft[j] / (np.pi * nyq):
                            ok = False
                            break
                if ok:
                    keep[p] = True
                    cnt += 1
            if cnt < 6:
                continue
            sel = np.flatnonzero(keep)
            lx = xs[sel]
            ly = ys[sel]
            ld = data[sel]
            ao = np.zeros(cnt)
            bo = np.zeros(cnt)
            for j in range(k):
                if j != m:
                    ao += ft[j] * ga_all[j][sel]
                    bo += ft[j] * gb_all[j][sel]
            ga = np.empty(cnt)
            gb = np.empty(cnt)
            best = 1e300
            best_f = ft[m]
            best_a = alpha[m]
            a_c = 0.0 if sweep == 0 else alpha[m]
            if not last and sweep > 0:
                a_c = 0.0
            for ia in range(n_a):
                al = a_c + a_half * (2.0 * ia / (n_a - 1) - 1.0)
                if al > amax or al < -amax:
                    continue
                _contrib(lx, ly, radius, beta[m], al, ga, gb)
                for q in range(n_f):
                    t = f_c * span ** (2.0 * q / (n_f - 1) - 1.0)
                    c = 0.0
                    for p in range(cnt):
                        aa = ao[p] + t * ga[p]
                        bb = bo[p] + t * gb[p]
                        sn = sin_pi(np.sqrt(aa * aa + bb * bb))
                        v = sn * sn if dark else 1.0 - sn * sn
                        r = b + a * v - ld[p]
                        c += r * r
                    if c < best:
                        best = c
                        best_f = t
                        best_a = al
            ft[m] = best_f
            alpha[m] = best_a
            _contrib(xs, ys, radius, beta[m], alpha[m], ga_all[m], gb_all[m])
    return ft, alpha


@nb.njit(cache=True)
def resolved(xs, ys, radius, beta, ft, fringes_per_px):
    """Indices of the pixels where every contact's fringes are resolved: the fringe
    density 2 ft / (pi rho^2) of a point load stays below ``fringes_per_px`` (all pixels
    if fewer than max(32, 4k) would be left)."""
    k = beta.size
    keep = np.ones(xs.size, dtype=np.bool_)
    for m in range(k):
        r2 = 2.0 * max(ft[m], 0.0) / (np.pi * fringes_per_px)
        cx = radius * np.cos(beta[m])
        cy = radius * np.sin(beta[m])
        for p in range(xs.size):
            dx = xs[p] - cx
            dy = ys[p] - cy
            if dx * dx + dy * dy < r2:
                keep[p] = False
    sel = np.flatnonzero(keep)
    if sel.size < max(32, 4 * k):  # forces so large that hardly a pixel is resolved
        return np.arange(xs.size)
    return sel



@nb.njit(cache=True)
def grid_g2(vals, row, col, ngrid):
    """Mean gradient squared (the kernel's 4-direction PeGS stencil) of values given at
    grid pixels (``row``, ``col``) of a square grid of side ``ngrid``, over the pixels
    whose 8 neighbours all have values."""
    img = np.full((ngrid + 2, ngrid + 2), np.nan)
    for p in range(vals.size):
        img[row[p] + 1, col[p] + 1] = vals[p]
    s = 0.0
    cnt = 0
    for p in range(vals.size):
        i = row[p] + 1
        j = col[p] + 1
        gx = img[i, j + 1] - img[i, j - 1]
        gy = img[i + 1, j] - img[i - 1, j]
        d1 = img[i + 1, j + 1] - img[i - 1, j - 1]
        d2 = img[i - 1, j + 1] - img[i + 1, j - 1]
        g = (gx * gx + gy * gy + 0.5 * (d1 * d1 + d2 * d2)) / 4.0
        if np.isfinite(g):
            s += g
            cnt += 1
    return s / max(cnt, 1)


@nb.njit(cache=True, inline="always")  # one call site: see docs/cluster.md
def _unit_fringe_g2(ds, t, dark, grid):
    """G^2 of the unit-scale model fringe at phase ``t * ds`` on the fitted pixels of
    ``grid`` (a :class:`~granlab.plugins.force_solver.kernel_types.Grid`); with blur taps,
    ``ds`` is on the eval pixels and the fringe is blurred first."""
    frow, fcol, _, _, erow, ecol, ngrid, taps = grid
    n = ds.size
    vals = np.empty((n, 1)) if taps.size > 0 else np.empty((0, 1))
    fr = np.empty(n)
    for p in range(n):
        s = sin_pi(t * ds[p])
        fr[p] = s * s if dark else 1.0 - s * s
    if taps.size > 0:
        vals[:, 0] = fr
        fr = blur_gather(vals, erow, ecol, frow, fcol, ngrid, taps)[:, 0].copy()
    return grid_g2(fr, frow, fcol, ngrid)


@nb.njit(cache=True, inline="always")  # one call site: see docs/cluster.md
def g2_matched_total(ds, g2_data, dark, lo, hi, n, grid):
    """The total ``t`` of a force pattern (unit-total phase ``ds``) whose model G^2 first
    reaches the data's ``g2_data`` (per unit intensity scale^2), on a log grid of ``n``
    totals in [lo, hi], log-interpolated; the grid's maximum-G^2 total if none does.
    Uses the disk's own contact geometry (and optics blur: ``grid``, a
    :class:`~granlab.plugins.force_solver.kernel_types.Grid`), unlike a global G^2 law."""
    prev_t = lo
    prev_g = -1.0
    best_t = lo
    best_g = -1.0
    for q in range(n):
        t = lo * (hi / lo) ** (q / max(n - 1, 1))
        g = _unit_fringe_g2(ds, t, dark, grid)
        if g >= g2_data:
            if prev_g <= 0.0:
                return t
            w = (np.log(g2_data) - np.log(prev_g)) / max(np.log(g) - np.log(prev_g), 1e-12)
            return prev_t * (t / prev_t) ** w
        if g > best_g:
            best_g = g
            best_t = t
        prev_t = t
        prev_g = g
    return best_t


@nb.njit(cache=True, inline="always")  # one call site: see docs/cluster.md
def grid_noise(vals, row, col, ngrid):
    """Pixel noise (standard deviation) of values given at grid pixels (``row``, ``col``)
    of a square grid of side ``ngrid``: the median absolute value of the mixed fourth
    difference d^4/dx^2 dy^2 (3x3 stencil [1 -2 1] x [1 -2 1], over the pixels whose 8
    neighbours all have values), scaled for white Gaussian noise (1.4826 / 6). The
    stencil cancels every polynomial of degree < 4 in x or y, so the fringes (smooth on
    most of the disk) add little; 0 if under 16 pixels qualify."""
    img = np.full((ngrid + 2, ngrid + 2), np.nan)
    for p in range(vals.size):
        img[row[p] + 1, col[p] + 1] = vals[p]
    dev = np.empty(vals.size)
    cnt = 0
    for p in range(vals.size):
        i = row[p] + 1
        j = col[p] + 1
        d = 0.0
        for di in range(-1, 2):
            wi = 1.0 if di != 0 else -2.0
            for dj in range(-1, 2):
                wj = 1.0 if dj != 0 else -2.0
                d += wi * wj * img[i + di, j + dj]
        if np.isfinite(d):
            dev[cnt] = abs(d)
            cnt += 1
    if cnt < 16:
        return 0.0
    return 1.4826 * median(dev[:cnt]) / 6.0
