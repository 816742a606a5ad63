"""A second pass for disks fitted with the optics blur whose first start and restarts all
failed (numba): the blurred-ranked multi-start design.

:func:`rescue_batch` runs after :func:`granlab.plugins.forces.disk_solve.solve_disk` has
fitted every disk of a batch, on the disks still above their restart threshold, if few
enough of the batch failed (a batch where most disks fail points at the model or the
contacts, not at the starts: e.g. forces out of balance, which no start fixes). Each such
disk gets :func:`granlab.plugins.forces.multistart.blurred_starts` (starts whose LM steps
use only the pixels of sparse fringes, ranked with the blurred model), the best polished
on the sparse fringes, the best few of those by the blurred cost refitted with the blur.

Units: pixels and the reduced force ``ft = f / (f_sigma * pixel_size)``.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from granlab.plugins.forces.disk_solve import (
    _MULTI_ALPHA,
    _MULTI_SHARE_SPREAD,
    disk_view,
    final_pass,
    polish,
    restart_threshold,
    scale_scan,
)
from granlab.plugins.forces.linear_lm import geometry, to_cartesian
from granlab.plugins.forces.multistart import blurred_rel_cost, blurred_starts
from granlab.plugins.forces.scans import intensity_guess

# the design's LM steps and polish use only pixels of sparse fringes (below this density
# per px at the design's middle total), which the blur leaves nearly intact: fitted there
# the unblurred model's landscape keeps the right basin, on every resolved pixel it does not
SPARSE_NYQ = 0.15
_DESIGN_STRIDE = 8  # every 8th sparse-fringe pixel for the design's LM steps
_RANK_STRIDE = 2  # every 2nd resolved pixel for the blurred ranking of the starts
_N_FINAL = 3  # polished starts refitted with the blur (the best by the blurred cost)


@nb.njit(cache=True)
def blurred_design(best, xs, ys, data, bz, radius, beta, base, lo, hi, wb, dark, fit_int,
                   max_iter, amax, tol, a0, b0, n_starts, n_keep, n_iter, restart_res):
    """The ``n_keep`` best of ``n_starts`` blurred-ranked design starts (totals
    ``lo``-``hi`` along the split ``base``), polished on the sparse-fringe pixels; the
    ``_N_FINAL`` best of those by the blurred cost refitted by
    :func:`granlab.plugins.forces.disk_solve.final_pass`. Returns (the best of them and
    ``best`` by pixel residual, in the ``final_pass`` layout; iterations; polished starts),
    stopping at the first below ``restart_res``."""
    f_st, a_st = blurred_starts(xs, ys, data, bz, radius, beta, base, lo, hi, wb, dark, amax,
                                tol, a0, b0, n_starts, n_iter, n_keep, _MULTI_SHARE_SPREAD,
                                _MULTI_ALPHA, SPARSE_NYQ, _DESIGN_STRIDE, _RANK_STRIDE)
    ema, emb = geometry(bz[2], bz[3], radius, beta)
    k = beta.size
    n = f_st.shape[0]
    pol_f = np.empty((n, k))
    pol_a = np.empty((n, k))
    pol_c = np.empty(n)
    it = 0
    for j in range(n):  # polished on the sparse fringes, screened with the blurred cost
        res = polish(xs, ys, data, radius, beta, f_st[j], a_st[j], wb, dark, fit_int,
                     max_iter, amax, tol, a0, b0, SPARSE_NYQ)
        it += res[6]
        pol_f[j] = res[0]
        pol_a[j] = res[1]
        pol_c[j] = blurred_rel_cost(ema, emb, xs, ys, data, bz, radius, beta,
                                    to_cartesian(beta, res[0], res[1]), wb, dark, a0, b0, 1)
    order = np.argsort(pol_c)
    n_fin = min(n, _N_FINAL)
    for j in range(n_fin):
        q = order[j]
        fres = final_pass((pol_f[q], pol_a[q], a0, b0, 0.0, 0.0, 0, False), xs, ys, data,
                          bz, radius, beta, wb, dark, fit_int, max_iter, amax, tol, a0, b0,
                          0.5)
        it += fres[6]
        if fres[5] < best[5]:
            best = fres
            if np.sqrt(best[5]) < restart_res:
                return best, it, j + 1
    return best, it, n_fin


@nb.njit(cache=True)
def _failed_fraction(budget, resid, restart_res):
    """Fraction of the disks with a design budget whose residual is above ``restart_res``."""
    solved = 0
    failed = 0
    for i in range(budget.size):
        if budget[i] > 0 and np.isfinite(resid[i]):
            solved += 1
            if resid[i] > restart_res:
                failed += 1
    return failed / max(solved, 1)


@nb.njit(cache=True)
def rescue_batch(offsets, xs, ys, data, radius, ncontact, beta, ft0, wbal, dark, fit_int,
                 max_iter, amax, tol, restart_res, n_restarts, scan_n, scan_lo, scan_hi,
                 stride, frow, fcol, eoffsets, exs, eys, erow, ecol, ngrid, taps, n_iter,
                 g2_match, noise_factor, blur_hi, budget, n_keep, max_fraction, min_res, out,
                 a0s, b0s):
    """Second pass over a solved batch (arguments as
    :func:`granlab.plugins.forces.solver._solve_batch`; ``out`` its result arrays, updated
    in place; ``budget`` (n,) the design size of each disk, 0 for none): with the blur
    (``taps`` not empty), ``n_restarts`` > 0 and at most ``max_fraction`` of the disks with
    a budget above ``restart_res``, every disk with a budget whose residual is above
    ``min_res`` and its restart threshold
    (:func:`~granlab.plugins.forces.disk_solve.restart_threshold`) gets
    :func:`blurred_design`; a better fit replaces its result."""
    ft_out, al_out, scale, offset, resid, conv, iters, starts = out
    if n_restarts <= 0 or taps.size == 0 or budget.size == 0 or budget.max() <= 0:
        return
    if _failed_fraction(budget, resid, restart_res) > max_fraction:
        return
    for i in range(radius.size):
        k = ncontact[i]
        if budget[i] <= 0 or k == 0 or offsets[i + 1] - offsets[i] < 8 \
                or not np.isfinite(resid[i]):
            continue
        px, py, d, bz, wb = disk_view(i, offsets, xs, ys, data, radius, frow, fcol, eoffsets,
                                      exs, eys, erow, ecol, ngrid, taps, wbal)
        thr = restart_threshold(d, bz, restart_res, noise_factor)
        if resid[i] < max(thr, min_res):
            continue
        b = beta[i, :k].copy()
        a0, b0 = intensity_guess(d) if a0s[i] <= 0.0 else (a0s[i], b0s[i])
        base, totals, _, _ = scale_scan(px, py, d, bz, radius[i], b, ft0[i, :k].copy(),
                                        np.zeros(k), dark, a0, b0, scan_n, scan_lo, scan_hi,
                                        stride, g2_match, blur_hi)
        best = (ft_out[i, :k].copy(), al_out[i, :k].copy(), scale[i], offset[i], 0.0,
                resid[i] ** 2, 0, conv[i])
        best, it, n_pol = blurred_design(best, px, py, d, bz, radius[i], b, base,
                                         totals.min(), totals.max(), wb, dark, fit_int,
                                         max_iter, amax, tol, a0, b0, budget[i], n_keep,
                                         n_iter, thr)
        iters[i] += it
        starts[i] += n_pol
        if np.sqrt(best[5]) < resid[i]:
            ft_out[i, :k] = best[0]
            al_out[i, :k] = best[1]
            scale[i] = best[2]
            offset[i] = best[3]
            resid[i] = np.sqrt(best[5])
            conv[i] = best[7]
