"""A second pass for disks fitted with the optics blur whose first start and restarts all
failed (numba): the blurred-ranked multi-start design.

:func:`rescue_batch` runs after :func:`granlab.plugins.force_solver.disk_solve.solve_disk` has
fitted every disk of a batch, on the disks still above their restart threshold, if few
enough of the batch failed (a batch where most disks fail points at the model or the
contacts, not at the starts: e.g. forces out of balance, which no start fixes). Each such
disk gets :func:`granlab.plugins.force_solver.multistart.blurred_starts` (starts whose LM steps
use only the pixels of sparse fringes, ranked with the blurred model), the best polished
on the sparse fringes, the best few of those by the blurred cost refitted with the blur.

Units: pixels and the reduced force ``ft = f / (f_sigma * pixel_size)``.
"""

from __future__ import annotations

import numba as nb
import numpy as np

import granlab.core.engine.numba_cache  # noqa: F401 - stamps the kernels' disk cache
from granlab.plugins.force_solver.disk_solve import (
    NYQUIST,
    disk_view,
    final_pass,
    polish,
    restart_threshold,
    scale_scan,
)
from granlab.plugins.force_solver.kernel_types import Fit
from granlab.plugins.force_solver.lean_numpy import argsort
from granlab.plugins.force_solver.linear_lm import geometry, to_cartesian
from granlab.plugins.force_solver.multistart import SPARSE_NYQ, blurred_rel_cost, blurred_starts

_N_FINAL = 3  # polished starts refitted with the blur (the best by the blurred cost)


@nb.njit(cache=True, inline="always")  # one call site: see docs/cluster.md
def blurred_design(best, d, base, lo, hi, cfg, n_starts, restart_res):
    """The ``cfg.blur_multistart_keep`` best of ``n_starts`` blurred-ranked design starts
    of disk ``d`` (totals ``lo``-``hi`` along the split ``base``), polished on the
    sparse-fringe pixels; the ``_N_FINAL`` best of those by the blurred cost refitted by
    :func:`granlab.plugins.force_solver.disk_solve.final_pass`. Returns (the best of them and
    the :class:`Fit` ``best`` by pixel residual; iterations; polished starts), stopping at
    the first below ``restart_res``."""
    f_st, a_st = blurred_starts(d, base, lo, hi, cfg, n_starts, cfg.blur_multistart_keep)
    ema, emb = geometry(d.grid.exs, d.grid.eys, d.radius, d.beta)
    k = d.beta.size
    n = f_st.shape[0]
    pol_f = np.empty((n, k))
    pol_a = np.empty((n, k))
    pol_c = np.empty(n)
    it = 0
    one = np.int64(1)
    for j in range(n):  # polished on the sparse fringes, screened with the blurred cost
        res = polish(d, f_st[j], a_st[j], cfg, SPARSE_NYQ)
        it += res.iterations
        pol_f[j] = res.ft
        pol_a[j] = res.alpha
        pol_c[j] = blurred_rel_cost(ema, emb, d, to_cartesian(d.beta, res.ft, res.alpha),
                                    cfg.dark, one)
    order = argsort(pol_c)
    n_fin = min(n, _N_FINAL)
    for j in range(n_fin):
        q = order[j]
        start = Fit(pol_f[q], pol_a[q], d.scale, d.offset, 0.0, 0.0, 0, False)
        fres = final_pass(start, d, cfg, NYQUIST)
        it += fres.iterations
        if fres.ss < best.ss:
            best = fres
            if np.sqrt(best.ss) < restart_res:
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
def rescue_batch(b, cfg, budget, out):
    """Second pass over a solved batch ``b`` (a
    :class:`~granlab.plugins.force_solver.kernel_types.Batch`, settings ``cfg``; ``out`` the
    result arrays of :func:`granlab.plugins.force_solver.batch_kernels.solve_packed`, updated
    in place;
    ``budget`` (n,) the design size of each disk, 0 for none): with the blur (``b.taps``
    not empty), ``cfg.n_restarts`` > 0 and at most ``cfg.blur_multistart_max_fraction``
    of the disks with a budget above ``cfg.restart_residual``, every disk with a budget
    whose residual is above ``cfg.blur_multistart_min_residual`` and its restart
    threshold (:func:`~granlab.plugins.force_solver.disk_solve.restart_threshold`) gets
    :func:`blurred_design`; a better fit replaces its result."""
    ft_out, al_out, scale, offset, resid, conv, iters, starts = out
    if cfg.n_restarts <= 0 or b.taps.size == 0 or budget.size == 0 or budget.max() <= 0:
        return
    if _failed_fraction(budget, resid, cfg.restart_residual) \
            > cfg.blur_multistart_max_fraction:
        return
    for i in range(b.radius.size):
        k = b.ncontact[i]
        if budget[i] <= 0 or k == 0 or b.offsets[i + 1] - b.offsets[i] < 8 \
                or not np.isfinite(resid[i]):
            continue
        d = disk_view(b, i, cfg)
        thr = restart_threshold(d.data, d.grid, cfg.restart_residual,
                                cfg.restart_noise_factor)
        if resid[i] < max(thr, cfg.blur_multistart_min_residual):
            continue
        base, totals, _, _ = scale_scan(d, b.ft0[i, :k].copy(), np.zeros(k), cfg)
        best = Fit(ft_out[i, :k].copy(), al_out[i, :k].copy(), scale[i], offset[i], 0.0,
                   resid[i] ** 2, 0, conv[i])
        best, it, n_pol = blurred_design(best, d, base, totals.min(), totals.max(), cfg,
                                         budget[i], thr)
        iters[i] += it
        starts[i] += n_pol
        if np.sqrt(best.ss) < resid[i]:
            ft_out[i, :k] = best.ft
            al_out[i, :k] = best.alpha
            scale[i] = best.scale
            offset[i] = best.offset
            resid[i] = np.sqrt(best.ss)
            conv[i] = best.converged
