"""The compiled loop over a packed batch of disks (numba), with the batch-level restart
threshold.

:func:`solve_packed` fits every disk of a
:class:`~granlab.plugins.force_solver.kernel_types.Batch` with one
:class:`~granlab.plugins.force_solver.kernel_types.Settings`
(:func:`granlab.plugins.force_solver.disk_solve.solve_disk`); it is called by
:func:`granlab.plugins.force_solver.solver.solve_batch`. Units: pixels and the reduced force
``ft = f / (f_sigma * pixel_size)``.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.typed import List

import granlab.core.engine.numba_cache  # noqa: F401 - stamps the kernels' disk cache
from granlab.plugins.force_solver.disk_solve import (
    NOISE_FLOOR,
    disk_view,
    noise_residual,
    restart_threshold,
    resume,
    solve_disk,
)
from granlab.plugins.force_solver.lean_numpy import median
from granlab.plugins.force_solver.scans import intensity_guess

# no multi-start for a disk whose fringe contrast is below this fraction of the batch median
_MULTI_MIN_CONTRAST = 0.25
# the model floor of the restart threshold needs this many disks below the plain threshold
_MIN_FLOOR_DISKS = 8


@nb.njit(cache=True)
def multistart_per_disk(b, n_multi):
    """Multi-start budget per disk of the packed batch ``b``
    (:func:`_multistart_per_disk`)."""
    return _multistart_per_disk(b.offsets, b.data, b.ncontact, n_multi)


@nb.njit(cache=True, inline="always")  # one call site: see docs/cluster.md
def _multistart_per_disk(offsets, data, ncontact, n_multi):
    """Multi-start budget per disk: ``n_multi``, or 0 for a disk whose fringe contrast
    (98th - 2nd percentile of its pixels) is below ``_MULTI_MIN_CONTRAST`` of the batch's
    median: such a disk shows a small fraction of a fringe order (or none: unloaded), where
    the landscape has no competing minima for the design to find."""
    n = ncontact.size
    out = np.zeros(n, np.int64)
    if n_multi <= 0:
        return out
    contrast = np.zeros(n)
    for i in range(n):
        if ncontact[i] > 0 and offsets[i + 1] - offsets[i] >= 8:
            contrast[i] = intensity_guess(data[offsets[i]:offsets[i + 1]])[0]
    loaded = contrast[contrast > 0]
    if loaded.size == 0:
        return out
    cut = _MULTI_MIN_CONTRAST * median(loaded)
    for i in range(n):
        if contrast[i] >= cut:
            out[i] = n_multi
    return out


def deferred_on(cfg) -> bool:
    """Whether the solve with kernel settings ``cfg`` defers restarts to the batch's model
    floor (:func:`_model_aware_restarts`, compiled only then)."""
    return bool(cfg.restart_model_factor > 0.0 and cfg.restart_noise_factor > 0.0)


def solve_packed(b, cfg):
    """Fit every disk of the packed batch ``b`` with the settings ``cfg``
    (:func:`granlab.plugins.force_solver.disk_solve.solve_disk`). Returns (ft (n, kmax),
    alpha (n, kmax), scale, offset, relative residual, LM converged, iterations, polished
    starts), NaN residual for a disk without contacts or pixels.

    Restart thresholds: with ``cfg.restart_model_factor`` <= 0 each disk restarts until
    its residual is below its noise-aware threshold
    (:func:`~granlab.plugins.force_solver.disk_solve.restart_threshold`). Else the disks are
    first fitted to the plain threshold ``cfg.restart_residual`` only; the batch's model
    floor is then the median, over the disks below it, of residual over noise residual
    (what a right fit reaches on these images: noise and model error, e.g. blur or
    compression the model leaves out); a disk restarts further only when its residual is
    above ``max(restart_noise_factor, restart_model_factor * floor)`` times its noise
    residual (:func:`_model_aware_restarts`).

    The loop over the disks is :func:`fit_packed`; the deferred restarts are a second
    compiled call made (and compiled) only when they are on (:func:`deferred_on`)."""
    out, noise, multi, kept, slot = fit_packed(b, cfg)
    if deferred_on(cfg):
        _model_aware_restarts(cfg, noise, multi, kept, slot, out)
    return out


@nb.njit(cache=True)
def fit_packed(b, cfg):
    """The first fit of every disk of :func:`solve_packed`. Returns (the result arrays,
    each disk's noise residual, multi-start sizes, the kept first starts and their slot
    per disk) for :func:`_model_aware_restarts` (the last four unused with deferred
    restarts off)."""
    n = b.radius.size
    kmax = b.beta.shape[1]
    ft_out = np.zeros((n, kmax))
    al_out = np.zeros((n, kmax))
    scale = np.ones(n)
    offset = np.zeros(n)
    resid = np.full(n, np.nan)
    conv = np.zeros(n, dtype=np.bool_)
    iters = np.zeros(n, dtype=np.int64)
    starts = np.zeros(n, dtype=np.int64)
    out = (ft_out, al_out, scale, offset, resid, conv, iters, starts)
    multi = multistart_per_disk(b, cfg.multistart)
    deferred = cfg.restart_model_factor > 0.0 and cfg.restart_noise_factor > 0.0
    noise = np.zeros(n)
    kept = List()  # deferred: (disk, first start, warm fit) of each fitted disk
    slot = np.full(n, -1, np.int64)
    for i in range(n):
        k = b.ncontact[i]
        if k == 0 or b.offsets[i + 1] - b.offsets[i] < 8:
            continue
        d = disk_view(b, i, cfg)
        if deferred:
            noise[i] = noise_residual(d.data, d.grid)
            thr = cfg.restart_residual
        else:
            thr = restart_threshold(d.data, d.grid, cfg.restart_residual,
                                    cfg.restart_noise_factor)
        fit, it, n_lm, first, w_fit = solve_disk(d, b.ft0[i, :k].copy(),
                                                 b.alpha0[i, :k].copy(), b.warm[i],
                                                 multi[i], cfg, thr)
        _store(out, i, fit, it, n_lm)
        if deferred and first[2].size > 0:  # (order empty: a good warm fit, no restarts)
            slot[i] = len(kept)
            kept.append((d, first, w_fit))
    return out, noise, multi, kept, slot


@nb.njit(cache=True)
def _store(out, i, fit, it, n_lm):
    """Write disk ``i``'s fit into the result arrays ``out`` of :func:`solve_packed`."""
    ft_out, al_out, scale, offset, resid, conv, iters, starts = out
    k = fit.ft.size
    ft_out[i, :k] = fit.ft
    al_out[i, :k] = fit.alpha
    scale[i] = fit.scale
    offset[i] = fit.offset
    resid[i] = np.sqrt(fit.ss)
    conv[i] = fit.converged
    iters[i] = it
    starts[i] = n_lm


@nb.njit(cache=True)
def model_floor(resid, noise, plain_res):
    """Median of ``resid / noise`` over the disks with a known noise residual whose
    residual is below ``plain_res``; 0 (unknown) with fewer than ``_MIN_FLOOR_DISKS``."""
    ok = np.isfinite(resid) & (noise > 0.0) & (resid < plain_res)
    if ok.sum() < _MIN_FLOOR_DISKS:
        return 0.0
    return median(resid[ok] / noise[ok])


@nb.njit(cache=True)
def _model_aware_restarts(cfg, noise, multi, kept, slot, out):
    """The deferred restarts of :func:`solve_packed`: every disk whose residual is above
    its threshold ``max(restart_noise_factor, restart_model_factor * floor)`` times its
    noise residual (:func:`model_floor`; the plain noise threshold where the floor is
    unknown) restarts from its first start (``kept[slot[i]]``) to that threshold (the
    deterministic restart sequence retraced, then continued); iterations and starts add
    up."""
    resid = out[4]
    floor = model_floor(resid, noise, cfg.restart_residual)
    factor = max(cfg.restart_noise_factor, cfg.restart_model_factor * floor)
    for i in range(resid.size):
        if slot[i] < 0 or noise[i] <= 0.0 or cfg.n_restarts <= 0:
            continue
        thr = min(cfg.restart_residual, max(factor * noise[i], NOISE_FLOOR))
        if resid[i] < thr:
            continue
        d, first, w_fit = kept[slot[i]]
        fit, it, n_lm = resume(d, first, w_fit, multi[i], thr, cfg)
        _store(out, i, fit, out[6][i] + it, out[7][i] + n_lm)
