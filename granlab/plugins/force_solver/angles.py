"""The angle pass of the frame solver: tangential forces only where the fringes
determine them (:mod:`.tangential`).

For every fitted disk with at least two contacts, the likelihood-ratio test of
:func:`~.tangential.angle_test` sets to 0 the force angles whose non-zero value the
fringes do not support at the significance level ``FrameSettings.angle_level``, and
refits the disk's forces with those angles held at 0. A contact so treated is flagged
(``alpha_zeroed``); its ``f_t_sem`` (computed afterwards at the new solution) states
how large a tangential force the image leaves possible.
"""

from __future__ import annotations

import numpy as np

from granlab.core.imaging.photoelastic import disk_pixel_grid

from .tangential import DiskPixels, angle_test
from .uncertainty import contact_sem

#: a hypothesis whose quadratic statistic (:mod:`.angle_screen`) exceeds this many times
#: its threshold is rejected without a refit
SCREEN_FACTOR = 4.0

#: fringe density (orders per px) above which a point load's fringes are unresolved:
#: those pixels are left out, as in the solver's fit
RESOLVED_FRINGES_PER_PX = 0.5


def disk_pixels(st, i: int, s) -> tuple[DiskPixels, tuple]:
    """Disk ``i`` of a :class:`~.passes.FrameState` as :class:`DiskPixels` (the resolved
    fitted pixels, the blur of ``s.solver.blur_px``), and the grid (rows, cols) of its
    pixels."""
    r = float(st.radius_px[i])
    dx, dy, inside = disk_pixel_grid(r, float(st.fracs[i, 0]), float(st.fracs[i, 1]))
    c = st.crops[i]
    k = st.betas[i].size
    m = (dx**2 + dy**2 <= ((1.0 - s.rim_frac) * r) ** 2) & np.isfinite(c)
    ft = np.maximum(st.out["ft"][i, :k], 0.0)
    for bm, fm in zip(st.betas[i], ft):
        near2 = 2.0 * fm / (np.pi * RESOLVED_FRINGES_PER_PX)
        keep = (dx - r * np.cos(bm)) ** 2 + (-dy - r * np.sin(bm)) ** 2 >= near2
        if (m & keep).sum() >= max(32, 4 * k):
            m &= keep
    rows, cols = np.nonzero(m)
    blur = None
    if s.solver.blur_px and s.solver.blur_px > 0:
        er, ec = np.nonzero(inside)
        blur = (float(s.solver.blur_px), dx.shape[0], (er, ec), (rows, cols),
                (dx[inside], -dy[inside]))
    xs, ys = dx[m], -dy[m]
    wb = s.solver.balance_weight * np.sqrt(xs.size) / (2.0 * r)
    return DiskPixels(xs, ys, c[m], r, st.betas[i], s.solver.dark, blur, wb), (rows, cols)


def pass_angles(st, s) -> None:
    """Force angles the fringes do not determine set to 0 (the disks refitted)."""
    st.zeroed = np.zeros(st.out["alpha"].shape, bool)
    if not s.angle_level or s.angle_level <= 0:
        return
    floor = max(st.noise, s.intensity.unloaded_floor / np.sqrt(12.0) / 2.0)
    ncon = np.array([b.size for b in st.betas])
    todo = np.flatnonzero(~st.unloaded & (ncon >= 2) & (st.method == "fringe"))
    n_zero = n_test = 0
    for i in todo:
        k = ncon[i]
        ft, al = st.out["ft"][i, :k].copy(), st.out["alpha"][i, :k].copy()
        if not np.all(np.isfinite(ft)) or ft.max() <= 0:
            continue
        px, grid = disk_pixels(st, i, s)
        if px.xs.size < 8 * k:
            continue
        inten = (st.out["scale"][i], st.out["offset"][i], bool(st.own[i]))
        _, sem_t = contact_sem(px.xs, px.ys, px.data, px.radius_px, px.beta, ft, al, inten,
                               px.balance_weight, floor, px.dark)
        wald = np.abs(ft * np.sin(al)) / np.maximum(sem_t, 1e-300)
        out = angle_test(px, ft, al, inten, grid,
                          (s.angle_level, s.solver.alpha_max, floor, wald, SCREEN_FACTOR))
        n_test += k
        if not out.zeroed.any():
            continue
        fit = out.fit
        st.out["ft"][i, :k], st.out["alpha"][i, :k] = fit.ft, fit.alpha
        if inten[2]:
            st.out["scale"][i], st.out["offset"][i] = fit.scale, fit.offset
        res = st.out["residual"][i]
        if np.isfinite(res):  # the relative residual grows with the pixel RSS
            st.out["residual"][i] = res * np.sqrt(max(fit.rss / max(out.free.rss, 1e-300),
                                                      1.0))
        st.zeroed[i, :k] = out.zeroed
        n_zero += int(out.zeroed.sum())
    st.log["angles"] = {"tested": n_test, "zeroed": n_zero}
