"""Batched photoelastic inverse solver (numba): Levenberg–Marquardt per disk.

Each disk's residual vector is the masked image minus the model of
:func:`granlab.core.kernels.photoelastic.grid_model` (offset + scale * fringe), plus
three weighted rows of force and torque balance; the Jacobian is analytic. The LM
iterations run on the Cartesian force components, in which the stress is linear
(:mod:`granlab.plugins.forces.linear_lm`, geometry from
:func:`granlab.core.kernels.photoelastic.flamant_geometry`). Disks
are solved in one compiled call over a packed batch (no Python per disk); frames run
in parallel through the pipeline's executors. With ``SolverSettings.blur_px > 0`` every
polished start ends with a Levenberg–Marquardt pass on the blurred model
(:func:`granlab.plugins.forces.linear_lm.lm_blurred`), the optics blur of
:func:`granlab.core.kernels.photoelastic.disk_model`.

Units inside: pixels and the reduced force ``ft = f / (f_sigma * pixel_size)``.
"""

# ruff: noqa: NPY002  (numba implements only the legacy np.random API)
from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from granlab.core.kernels.photoelastic import grid_model
from granlab.plugins.forces.linear_lm import (
    fringe,
    gauss_taps,
    geometry,
    lm_blurred,
    lm_cartesian,
    to_cartesian,
)

_NO_CONTACT = -1
# random restarts use a cheaper local scan: every 2nd scan pixel, the fine sweep only
_RANDOM_SCAN_STRIDE = 2
_RANDOM_SCAN_SWEEPS = 1


@dataclass
class DiskBatch:
    """Disks packed for the compiled solver.

    Attributes
    ----------
    offsets : (n + 1,) int64, pixel ranges of each disk in ``xs``, ``ys``, ``data``.
    xs, ys : (P,) float64, pixel positions relative to the disk centre, px, cell axes
        (y up).
    data : (P,) float64, measured fringe intensity of the pixels.
    radius_px : (n,) float64.
    ncontact : (n,) int64, contacts of each disk (<= kmax).
    beta : (n, kmax) float64, rim angles, rad.
    ft0 : (n, kmax) float64, initial reduced forces (<= 0: unknown, the solver scans).
    alpha0 : (n, kmax) float64, initial angles, rad.
    warm : (n,) bool or None, disks whose (ft0, alpha0) is a previous solution (e.g. the
        same tracked disk in the previous frame): the solver starts Levenberg–Marquardt
        from it directly and falls back to the scans only if that fit is poor.
    frow, fcol : (P,) int64, grid row and column of each fitted pixel on the disk's
        bounding-box grid (:func:`disk_pixel_grid` layout, side ``ngrid``).
    eoffsets, exs, eys, erow, ecol : the "eval" pixels of each disk (every pixel inside
        the disk, px, cell axes, and their grid row/column): where the fringe is evaluated
        before the optics blur (``SolverSettings.blur_px > 0``).
    ngrid : (n,) int64, side of each disk's bounding-box grid.
    """

    offsets: np.ndarray
    xs: np.ndarray
    ys: np.ndarray
    data: np.ndarray
    radius_px: np.ndarray
    ncontact: np.ndarray
    beta: np.ndarray
    ft0: np.ndarray
    alpha0: np.ndarray
    warm: np.ndarray | None = None
    frow: np.ndarray | None = None
    fcol: np.ndarray | None = None
    eoffsets: np.ndarray | None = None
    exs: np.ndarray | None = None
    eys: np.ndarray | None = None
    erow: np.ndarray | None = None
    ecol: np.ndarray | None = None
    ngrid: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.radius_px.size)


@dataclass(frozen=True)
class SolverSettings:
    """Numerical settings of :func:`solve_batch` (see the stage options for meaning)."""

    dark: bool = True
    fit_intensity: bool = True
    balance_weight: float = 3.0
    max_iter: int = 40
    alpha_max: float = 1.2
    restart_residual: float = 0.45
    n_restarts: int = 12
    scan_points: int = 20
    scan_lo: float = 0.05
    scan_hi: float = 8.0
    scan_stride: int = 3
    tol: float = 1e-4
    blur_px: float = 0.0


@nb.njit(cache=True)
def _balanced_guess(beta, w, k):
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
def _intensity_guess(data):
    """Scale and offset from the data: offset ~ 2nd percentile, scale ~ 98th - 2nd."""
    srt = np.sort(data)
    n = srt.size
    lo = srt[int(0.02 * (n - 1))]
    hi = srt[int(0.98 * (n - 1))]
    return max(hi - lo, 1e-3), lo


@nb.njit(cache=True, fastmath=True)
def _scaled_cost(ds1, data, t, a, b, dark):
    """Pixel sum of squares of ``b + a * fringe`` at the phase ``t * ds1``."""
    c = 0.0
    for p in range(ds1.size):
        s = np.sin(np.pi * t * ds1[p])
        v = s * s if dark else 1.0 - s * s
        r = b + a * v - data[p]
        c += r * r
    return c


@nb.njit(cache=True)
def _fixed_cost(xs, ys, data, radius, beta, ft, alpha, a, b, dark):
    fr, _ = grid_model(xs, ys, radius, beta, alpha, ft, radius / 200.0, dark, False)
    r = b + a * fr - data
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
def _local_scans(xs, ys, data, radius, beta, ft, alpha, a, b, dark, near_r, nyq, amax,
                 stride, n_sweep):
    """Per-contact 2-D scans of (f, alpha) on the resolved pixels near each contact,
    the other contacts held fixed (coarse sweep, then a fine one)."""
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
                        sn = np.sin(np.pi * np.sqrt(aa * aa + bb * bb))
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
def _resolved(xs, ys, radius, beta, ft, fringes_per_px):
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
def _polish(xs, ys, data, radius, beta, f_init, a_init, wb, dark, fit_int, max_iter, amax,
            tol, a0, b0, nyquist):
    """Two LM passes on the resolved pixels: the data's own intensity, then (new mask)
    intensity refitted. Returns (ft, alpha, scale, offset, relative cost, relative
    pixel ss, iterations, converged)."""
    total_it = 0
    for rep in range(2):
        sel = _resolved(xs, ys, radius, beta, f_init, nyquist)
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
def _final(res, xs, ys, data, bz, radius, beta, wb, dark, fit_int, max_iter, amax, tol, a0,
           b0, nyquist):
    """With the optics blur (``bz[7]``, the taps, not empty): refit a polished result
    ``res`` (:func:`_polish` layout) with the blurred model on its resolved pixels."""
    frow, fcol, exs, eys, erow, ecol, ngrid, taps = bz
    if taps.size == 0:
        return res
    sel = _resolved(xs, ys, radius, beta, res[0], nyquist)
    ld = data[sel]
    blur = (erow, ecol, frow[sel], fcol[sel], ngrid, taps)
    ft, al, a, b, cost, ss, it, conv = lm_blurred(exs, eys, blur, ld, radius, beta, res[0],
                                                  res[1], wb, dark, fit_int, max_iter, amax,
                                                  tol, a0, b0)
    var = max(((ld - ld.mean()) ** 2).sum(), 1e-12)
    return ft, al, a, b, cost / var, ss / var, res[6] + it, conv


@nb.njit(cache=True)
def _solve_disk(xs, ys, data, bz, radius, beta, ft0, alpha0, wb, dark, fit_int, max_iter,
                amax, tol, restart_res, n_restarts, scan_n, scan_lo, scan_hi, stride, warm):
    k = beta.size
    nyquist = 0.5
    a0, b0 = _intensity_guess(data)
    fin = (xs, ys, data, bz, radius, beta, wb, dark, fit_int, max_iter, amax, tol, a0, b0,
           nyquist)
    if warm:
        w_res = _final(_polish(xs, ys, data, radius, beta, ft0, alpha0, wb, dark, fit_int,
                               max_iter, amax, tol, a0, b0, nyquist), *fin)
        if np.sqrt(w_res[5]) < restart_res:
            return w_res[0], w_res[1], w_res[2], w_res[3], np.sqrt(w_res[5]), w_res[7], \
                w_res[6], 1
    diam = 2.0 * radius
    have_guess = ft0.sum() > 0.0
    w = ft0.copy() if have_guess else np.ones(k)
    base = _balanced_guess(beta, w, k)
    base = base / base.sum()
    sx = xs[::stride].copy()
    sy = ys[::stride].copy()
    sd = data[::stride].copy()
    zero = np.zeros(k)
    if have_guess:  # blurred fringes have less G^2: the G^2 total is then low
        lo = 0.5 * ft0.sum()
        hi = (2.0 if bz[7].size == 0 else 4.0) * ft0.sum()
        npts = max(scan_n // 2, 5) if bz[7].size == 0 else scan_n
    else:
        lo = scan_lo * diam * k / 2.0
        hi = scan_hi * diam * k / 2.0
        npts = scan_n
    # the stress is linear in the forces: |S|(t * base) = t |S|(base) at fixed alpha
    a_scan = alpha0.copy() if have_guess else np.zeros(k)
    ma1, mb1 = geometry(sx, sy, radius, beta)
    _, _, _, ds1 = fringe(ma1, mb1, to_cartesian(beta, base, a_scan), dark)
    costs = np.empty(npts)
    totals = np.empty(npts)
    a_init0 = alpha0.copy() if have_guess else zero.copy()
    for q in range(npts):
        t = lo * (hi / lo) ** (q / max(npts - 1, 1))
        totals[q] = t
        costs[q] = _scaled_cost(ds1, sd, t, a0, b0, dark)
    order = np.argsort(costs)
    f_init, a_init = _local_scans(xs, ys, data, radius, beta, base * totals[order[0]],
                                  a_init0.copy(), a0, b0, dark, 0.6, nyquist, amax, stride, 2)
    ub = _polish(xs, ys, data, radius, beta, f_init, a_init, wb, dark, fit_int, max_iter, amax,
                 tol, a0, b0, nyquist)
    best_ft, best_al, best_a, best_b, best_cost, best_ss, total_it, best_conv = _final(ub, *fin)
    ub_cost = ub[4]
    n_lm = 2 if warm else 1
    if np.sqrt(best_ss) < restart_res or n_restarts <= 0:
        if warm and w_res[4] < best_cost:  # the (poor) warm fit may still be the best
            best_ft, best_al, best_a, best_b, best_cost, best_ss, _, best_conv = w_res
        return best_ft, best_al, best_a, best_b, np.sqrt(best_ss), best_conv, total_it, n_lm
    # cheap restarts on every 4th resolved pixel from random balanced guesses; a start
    # that clearly beats the best on that subsample is polished on all pixels
    sub = _resolved(xs, ys, radius, beta, best_ft, nyquist)[::4]
    qx = xs[sub]
    qy = ys[sub]
    qd = data[sub]
    qvar = max(((qd - qd.mean()) ** 2).sum(), 1e-12)
    wq = wb * np.sqrt(sub.size / xs.size)
    ref = _fixed_cost(qx, qy, qd, radius, beta, ub[0], ub[1], ub[2], ub[3], dark) / qvar
    np.random.seed(1234 + k)
    for s in range(n_restarts):
        n_alt = 2 * (npts - 1) + 1  # deterministic alternatives: the scale scan's
        if s == 0:  # next-best totals and alpha patterns; then random balanced guesses
            f_try = best_ft.copy()  # s = 0: rescan each contact from the best fit
            a_try = best_al.copy()
        elif s < n_alt:
            a_try = np.empty(k)
            for m in range(k):
                a_try[m] = 0.2 * (((m + s) % 3) - 1.0)
            f_try = base * totals[order[min((s - 1) // 2 + 1, npts - 1)]] if s % 2 == 1 \
                else best_ft.copy()
        else:
            # totals over a wide range: a G^2 guess can be off by 2x (blur, saturation)
            tot = totals[order[0]] * np.exp(np.random.uniform(-0.7, 1.4))
            f_try = _balanced_guess(beta, base * np.exp(0.5 * np.random.randn(k)), k)
            f_try = f_try * (tot / f_try.sum())
            a_try = np.random.uniform(-0.4, 0.4, k)
        st_s = stride if s < n_alt else _RANDOM_SCAN_STRIDE * stride
        sw_s = 2 if s < n_alt else _RANDOM_SCAN_SWEEPS
        f_try, a_try = _local_scans(xs, ys, data, radius, beta, f_try, a_try, a0, b0, dark,
                                    0.6, nyquist, amax, st_s, sw_s)
        ft, al, a, b, cost, ss, it, conv = lm_cartesian(qx, qy, qd, radius, beta, f_try, a_try,
                                                        wq, dark, fit_int, 12, amax, tol, a0, b0)
        total_it += it
        if ss / qvar >= ref:
            continue
        res = _polish(xs, ys, data, radius, beta, ft, al, wb, dark, fit_int, max_iter, amax,
                      tol, a0, b0, nyquist)
        total_it += res[6]
        n_lm += 1
        if res[4] >= ub_cost:  # not better than the best before the blur pass either
            continue
        ub_cost = res[4]
        fres = _final(res, *fin)
        total_it += fres[6] - res[6]
        if fres[4] < best_cost:
            best_ft, best_al, best_a, best_b, best_cost, best_ss, _, best_conv = fres
            ref = _fixed_cost(qx, qy, qd, radius, beta, res[0], res[1], res[2], res[3],
                              dark) / qvar
            if np.sqrt(best_ss) < restart_res:
                break
    if warm and w_res[4] < best_cost:
        best_ft, best_al, best_a, best_b, best_cost, best_ss, _, best_conv = w_res
    return best_ft, best_al, best_a, best_b, np.sqrt(best_ss), best_conv, total_it, n_lm


@nb.njit(cache=True)
def _solve_batch(offsets, xs, ys, data, radius, ncontact, beta, ft0, alpha0, wbal, dark,
                 fit_int, max_iter, amax, tol, restart_res, n_restarts, scan_n, scan_lo,
                 scan_hi, stride, warm, frow, fcol, eoffsets, exs, eys, erow, ecol, ngrid,
                 taps):
    n = radius.size
    kmax = beta.shape[1]
    ft_out = np.zeros((n, kmax))
    al_out = np.zeros((n, kmax))
    scale = np.ones(n)
    offset = np.zeros(n)
    resid = np.full(n, np.nan)
    conv = np.zeros(n, dtype=np.bool_)
    iters = np.zeros(n, dtype=np.int64)
    starts = np.zeros(n, dtype=np.int64)
    for i in range(n):
        k = ncontact[i]
        lo = offsets[i]
        hi = offsets[i + 1]
        if k == 0 or hi - lo < 8:
            continue
        elo = eoffsets[i]
        ehi = eoffsets[i + 1]
        bz = (frow[lo:hi], fcol[lo:hi], exs[elo:ehi], eys[elo:ehi], erow[elo:ehi],
              ecol[elo:ehi], ngrid[i], taps)
        wb = wbal * np.sqrt(hi - lo) / (2.0 * radius[i])
        res = _solve_disk(xs[lo:hi], ys[lo:hi], data[lo:hi], bz, radius[i],
                          beta[i, :k].copy(), ft0[i, :k].copy(), alpha0[i, :k].copy(), wb,
                          dark, fit_int, max_iter, amax, tol, restart_res, n_restarts, scan_n,
                          scan_lo, scan_hi, stride, warm[i])
        ft_out[i, :k] = res[0]
        al_out[i, :k] = res[1]
        scale[i] = res[2]
        offset[i] = res[3]
        resid[i] = res[4]
        conv[i] = res[5]
        iters[i] = res[6]
        starts[i] = res[7]
    return ft_out, al_out, scale, offset, resid, conv, iters, starts


def _blur_arrays(batch: DiskBatch, blur_px: float) -> tuple:
    """The grid arrays of ``batch`` and the blur taps (empty: no blur) for the solver."""
    taps = gauss_taps(float(blur_px)) if blur_px > 0 else np.zeros(0)
    if batch.frow is None or batch.eoffsets is None:
        if blur_px > 0:
            raise ValueError("blur_px > 0 needs a batch from pack_batch (grid coordinates)")
        z = np.zeros(0, np.int64)
        return (np.zeros(batch.xs.size, np.int64), np.zeros(batch.xs.size, np.int64),
                np.zeros(batch.n + 1, np.int64), np.zeros(0), np.zeros(0), z, z,
                np.zeros(batch.n, np.int64), taps)
    return (batch.frow.astype(np.int64), batch.fcol.astype(np.int64),
            batch.eoffsets.astype(np.int64), batch.exs.astype(np.float64),
            batch.eys.astype(np.float64), batch.erow.astype(np.int64),
            batch.ecol.astype(np.int64), batch.ngrid.astype(np.int64), taps)


def solve_batch(batch: DiskBatch, settings: SolverSettings = SolverSettings()) -> dict:
    """Solve every disk of ``batch``; returns arrays keyed ``ft`` (n, kmax) reduced
    forces, ``alpha`` (n, kmax) rad, ``scale``, ``offset``, ``residual`` (relative:
    sqrt(unexplained / total variance) of the masked pixels), ``lm_converged``,
    ``iterations``, ``starts``."""
    s = settings
    out = _solve_batch(
        batch.offsets.astype(np.int64), batch.xs.astype(np.float64),
        batch.ys.astype(np.float64), batch.data.astype(np.float64),
        batch.radius_px.astype(np.float64), batch.ncontact.astype(np.int64),
        batch.beta.astype(np.float64), batch.ft0.astype(np.float64),
        batch.alpha0.astype(np.float64), float(s.balance_weight), bool(s.dark),
        bool(s.fit_intensity), int(s.max_iter), float(s.alpha_max), float(s.tol),
        float(s.restart_residual), int(s.n_restarts), int(s.scan_points), float(s.scan_lo),
        float(s.scan_hi), int(s.scan_stride),
        np.zeros(batch.n, np.bool_) if batch.warm is None else batch.warm.astype(np.bool_),
        *_blur_arrays(batch, s.blur_px),
    )
    keys = ("ft", "alpha", "scale", "offset", "residual", "lm_converged", "iterations",
            "starts")
    return dict(zip(keys, out))


def pack_batch(
    crops: list[np.ndarray], radius_px: np.ndarray, frac_xy: np.ndarray,
    betas: list[np.ndarray], rim_frac: float = 0.1,
    ft0: list[np.ndarray] | None = None, alpha0: list[np.ndarray] | None = None,
    warm: np.ndarray | None = None,
) -> DiskBatch:
    """Pack bounding-box crops (as :func:`disk_pixel_grid` lays them out, margin 1 px)
    into a :class:`DiskBatch`, keeping the pixels inside ``(1 - rim_frac) R``.

    ``frac_xy`` (n, 2): sub-pixel offset of each centre from its grid's middle pixel.
    ``warm`` (n,) bool: ``ft0``/``alpha0`` of these disks are previous solutions.
    """
    from granlab.core.kernels.photoelastic import disk_pixel_grid

    n = len(crops)
    kmax = max([len(b) for b in betas] + [1])
    xs, ys, data, offsets = [], [], [], [0]
    frow, fcol, exs, eys, erow, ecol, eoffsets, ngrid = [], [], [], [], [], [], [0], []
    for c, r, (fx, fy) in zip(crops, radius_px, frac_xy):
        dx, dy, inside = disk_pixel_grid(float(r), float(fx), float(fy))
        if dx.shape != c.shape:
            raise ValueError(f"crop shape {c.shape} does not match the disk grid {dx.shape}")
        m = (dx**2 + dy**2 <= ((1.0 - rim_frac) * r) ** 2) & np.isfinite(c)
        xs.append(dx[m])
        ys.append(-dy[m])
        data.append(c[m])
        offsets.append(offsets[-1] + int(m.sum()))
        rows, cols = np.nonzero(m)
        frow.append(rows)
        fcol.append(cols)
        rows, cols = np.nonzero(inside)
        exs.append(dx[inside])
        eys.append(-dy[inside])
        erow.append(rows)
        ecol.append(cols)
        eoffsets.append(eoffsets[-1] + rows.size)
        ngrid.append(dx.shape[0])
    beta = np.zeros((n, kmax))
    f0 = np.zeros((n, kmax))
    a0 = np.zeros((n, kmax))
    nc = np.zeros(n, dtype=np.int64)
    for i, b in enumerate(betas):
        k = len(b)
        nc[i] = k
        beta[i, :k] = b
        if ft0 is not None and ft0[i] is not None:
            f0[i, :k] = ft0[i]
        if alpha0 is not None and alpha0[i] is not None:
            a0[i, :k] = alpha0[i]

    def cat(v, dtype=float):
        return np.concatenate(v).astype(dtype) if v else np.zeros(0, dtype)

    return DiskBatch(np.asarray(offsets, np.int64), cat(xs), cat(ys), cat(data),
                     np.asarray(radius_px, float), nc, beta, f0, a0,
                     None if warm is None else np.asarray(warm, bool).reshape(n),
                     cat(frow, np.int64), cat(fcol, np.int64), np.asarray(eoffsets, np.int64),
                     cat(exs), cat(eys), cat(erow, np.int64), cat(ecol, np.int64),
                     np.asarray(ngrid, np.int64))
