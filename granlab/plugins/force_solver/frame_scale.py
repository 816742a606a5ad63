"""The frame's intensity scale measured on a sample of its disks before the main fit.

Every loaded disk is first fitted with the frame's intensity scale and offset held fixed
(:func:`~.passes.pass_fringe`). Without a calibrated scale (``intensity_scale``) the
starting value is the image's saturation level minus the black level, an upper bound:
on a frame whose brightest fringes stay below saturation (exposure, optics blur) every
disk showing a fringe order is then fitted at too high a scale. Such fits fail or stop
in a biased minimum, spend their restarts in vain, and are all refitted once the
own-intensity pass has refined the scale.

:func:`frame_scale` measures the scale first: a sample of the frame's most loaded disks
(:func:`scale_sample`) is fitted with each disk's own intensity, and the median of the
scales of those whose fit is good and shows at least ``own_fringes`` fringe orders
(:func:`~.intensity.refined_scale`, at least ``min_strong`` of them) becomes the frame's
scale of the main fit. The own-intensity pass still refines it from every strong disk.

Units: intensity as the fringe channel; pixels of the fit grid.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .blur_estimate import by_load
from .intensity import max_fringe_order, refined_scale

#: disks fitted with their own intensity to measure the frame's scale
SCALE_SAMPLE = 12

#: the sample is spread over this top fraction of the loaded disks by G^2 load per radius
#: (strong fringes fix the scale; the very densest are the hardest fits)
SCALE_TOP_FRACTION = 0.25


def fit_pixels(st, i: int, rim_frac: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xs, ys, data) of disk ``i``'s fitted pixels of the frame state ``st`` (px, cell
    axes, y up; pixels inside ``(1 - rim_frac) R`` with a finite value)."""
    r = float(st.radius_px[i])
    off = np.arange(-int(np.ceil(r)) - 1, int(np.ceil(r)) + 2, dtype=float)
    dx, dy = off - float(st.fracs[i, 0]), off - float(st.fracs[i, 1])  # disk_pixel_grid's
    c = st.crops[i]
    m = ((dx**2)[None, :] + (dy**2)[:, None] <= ((1.0 - rim_frac) * r) ** 2) & np.isfinite(c)
    rows, cols = np.nonzero(m)
    return dx[cols], -dy[rows], c[m]


def scale_sample(g2_guess: list, radius_px: np.ndarray, loaded: np.ndarray,
                 n_sample: int = SCALE_SAMPLE) -> np.ndarray:
    """Indices of at most ``n_sample`` disks of ``loaded`` spread evenly over the top
    ``SCALE_TOP_FRACTION`` of them by mean G^2 guess per radius (reduced force / px,
    proportional to the centre fringe order; at least ``n_sample`` disks from the top).

    ``g2_guess`` list of (k_i,) reduced contact-force guesses; ``radius_px`` (n,);
    ``loaded`` (m,) candidate disk indices. Returns (<= n_sample,) int indices."""
    if loaded.size == 0 or n_sample <= 0:
        return np.zeros(0, np.int64)
    n_top = max(int(np.ceil(SCALE_TOP_FRACTION * loaded.size)), n_sample)
    top = by_load(g2_guess, radius_px, loaded)[:n_top]
    pick = np.unique(np.linspace(0, top.size - 1, min(n_sample, top.size)).round().astype(int))
    return np.asarray(loaded[top[pick]], np.int64)


def frame_scale(st, s, loaded: np.ndarray, solve_subset) -> None:
    """The scale pass of the frame solver (module docstring): ``st.scale`` from the
    sample's own-intensity fits, the record in ``st.log["scale"]``. Off (the scale kept)
    with a given ``intensity_scale``, without ``fit_intensity``, in bright field, or with
    fewer than ``min_strong`` strong disks in the sample.

    ``st``, ``s``: the frame's :class:`~.passes.FrameState` and
    :class:`~.passes.FrameSettings`; ``loaded`` the loaded disks' indices;
    ``solve_subset(st, idx, s, fit_intensity, start)`` fits the disks ``idx``."""
    if s.intensity.scale is not None or not s.solver.fit_intensity or not s.solver.dark:
        return
    sample = scale_sample(st.g2_guess, st.radius_px, loaded)
    if sample.size < s.intensity.min_strong:
        return
    own = st.own.copy()
    st.own[sample] = True
    fit = solve_subset(st, sample, s, True, None)
    st.own = own
    strong = np.zeros(sample.size, bool)
    for row, i in enumerate(sample):
        k = st.betas[i].size
        xs, ys, _ = fit_pixels(st, i, s.rim_frac)
        order = max_fringe_order(xs, ys, st.radius_px[i], st.betas[i], fit["ft"][row, :k],
                                 fit["alpha"][row, :k])
        res = fit["residual"][row]
        strong[row] = order >= s.intensity.own_fringes and res <= s.max_residual
    before = st.scale
    st.scale = refined_scale(fit["scale"], strong, st.scale, s.intensity)
    st.log["scale"] = {"sample": int(sample.size), "strong": int(strong.sum()),
                       "scale_before": round(float(before), 5),
                       "scale": round(float(st.scale), 5)}


def own_refit(st, idx: np.ndarray, s, solve_subset) -> dict:
    """The own-intensity refit of the disks ``idx`` (``st.own[idx]`` set): a disk whose
    fixed-intensity fit is good (relative residual below ``restart_residual``) starts
    Levenberg-Marquardt from it, with the first start's scans as fallback and no
    restarts (where the refit is not better the good fit is kept); the others get the
    full solve (scans, restarts) as in the first fit. Returns the batch result arrays
    (rows as ``idx``) of ``solve_subset(st, idx, s, fit_intensity, start)``."""
    res = st.out["residual"][idx]
    warm = np.isfinite(res) & (res < s.solver.restart_residual)
    kmax = max([st.betas[i].size for i in idx] + [1])
    out: dict = {}
    for sel in (np.flatnonzero(warm), np.flatnonzero(~warm)):
        if sel.size == 0:
            continue
        part = idx[sel]
        if warm[sel[0]]:
            start = ([st.out["ft"][i, :st.betas[i].size].copy() for i in part],
                     [st.out["alpha"][i, :st.betas[i].size].copy() for i in part])
            new = solve_subset(st, part, replace(s, solver=replace(s.solver, n_restarts=0)),
                               True, start)
        else:
            new = solve_subset(st, part, s, True, None)
        for key, v in new.items():
            if key not in out:
                out[key] = np.zeros((idx.size, kmax) if v.ndim == 2 else idx.size, v.dtype)
            if v.ndim == 2:
                out[key][sel, :v.shape[1]] = v
            else:
                out[key][sel] = v
    return out
