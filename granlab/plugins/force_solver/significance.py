"""Which contacts' forces the fringes determine at all: a likelihood-ratio test.

A weak contact lights only a few grey levels near its spot (the fringe intensity grows
as the square of the load), so a disk whose fringes are not quite balanced by its
strong contacts can put a small force on any other contact at almost no cost in the
residual: the image does not tell that force from zero. This pass tests, per fitted
disk, the hypothesis ``f = 0`` for its contacts against the fit with every force free,
with the statistic of the angle test (:mod:`.tangential`): ``(cost_0 - cost_1) /
(sigma^2 c)``, ``sigma^2`` the free fit's residual variance per pixel (never below the
pixel noise squared) and ``c`` its residuals' correlation area
(:func:`~.tangential.correlation_area`), against the chi-square quantile at
``1 - level`` with two degrees of freedom per contact (its two force components).

Each contact is first tested alone; the contacts that pass (the test does not reject
``f = 0``) are then added, weakest first, to a set whose forces are held at 0 together,
while the joint hypothesis for the whole set is not rejected. The disk is refitted
with the other contacts only. A contact so treated is ``undetermined``: no force on
that side, and the third-law reconciliation gives its contact a force only where the
other disk's pixels determine it (:func:`granlab.plugins.force_solver.frame.solve_frame`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.stats import chi2

from .angles import disk_pixels
from .tangential import DiskPixels, correlation_area, refit
from .uncertainty import contact_sem


@dataclass(frozen=True)
class ForceTest:
    """Outcome of :func:`force_test` for one disk: the chosen forces and angles (k,)
    (zero for the undetermined contacts), its intensity (scale, offset), which
    contacts are undetermined (k,) bool, each contact's own statistic (k,) and the
    threshold of one contact (chi-square, 2 degrees of freedom)."""

    ft: np.ndarray
    alpha: np.ndarray
    scale: float
    offset: float
    undetermined: np.ndarray
    statistic: np.ndarray
    threshold: float


def _cost_without(px: DiskPixels, drop: np.ndarray, start, intensity: tuple,
                  alpha_max: float) -> tuple[float, object]:
    """Cost of the disk refitted with the contacts ``drop`` (k,) bool at zero force
    (and the fit, None where no contact is left)."""
    keep = ~drop
    if keep.any():
        sub = replace(px, beta=px.beta[keep])
        fit = refit(sub, start[0][keep], start[1][keep], intensity, np.zeros(keep.sum(), bool),
                    alpha_max)
        return fit.cost, fit
    scale, offset, own = intensity
    base = float(offset) if px.dark else float(offset) + float(scale)
    res = px.data - (np.mean(px.data) if own else base)
    return float(res @ res), None


def force_test(px: DiskPixels, ft: np.ndarray, alpha: np.ndarray, intensity: tuple,
               grid: tuple, settings: tuple) -> ForceTest:
    """The likelihood-ratio test of ``f = 0`` for the contacts of one fitted disk.

    ``px``: the disk's fit inputs; ``ft``, ``alpha`` (k,): the solver's reduced forces
    and angles (rad); ``intensity`` (scale, offset, fitted); ``grid`` = (rows, cols) of
    the fitted pixels on the disk's grid; ``settings`` = (level, alpha_max, noise):
    significance level, the angle bound (rad), the pixel noise floor (intensity units).
    """
    level, alpha_max, noise = settings
    k = px.beta.size
    free = refit(px, ft, alpha, intensity, np.zeros(k, bool), alpha_max)
    dof = max(px.data.size - 2 * k - (2 if intensity[2] else 0), 1)
    sigma2 = max(free.rss / dof, float(noise) ** 2, 1e-18)
    c = correlation_area(free.residual, *grid)
    start = (free.ft, free.alpha)
    stat = np.zeros(k)
    for m in np.flatnonzero(free.ft > 0):
        drop = np.zeros(k, bool)
        drop[m] = True
        stat[m] = max(_cost_without(px, drop, start, intensity, alpha_max)[0] - free.cost,
                      0.0) / (sigma2 * c)
    thr = float(chi2.ppf(1.0 - level, 2))
    out = ForceTest(free.ft, free.alpha, free.scale, free.offset, free.ft <= 0, stat, thr)
    drop = out.undetermined.copy()
    for m in np.argsort(stat):
        if drop[m] or stat[m] > thr:
            continue
        trial = drop.copy()
        trial[m] = True
        cost, fit = _cost_without(px, trial, start, intensity, alpha_max)
        joint = max(cost - free.cost, 0.0) / (sigma2 * c)
        if joint > float(chi2.ppf(1.0 - level, 2 * int((trial & (free.ft > 0)).sum()))):
            break
        drop = trial
        f_new, a_new = np.zeros(k), np.zeros(k)
        if fit is not None:
            f_new[~drop], a_new[~drop] = fit.ft, fit.alpha
        sc, off = (fit.scale, fit.offset) if fit is not None else (free.scale, free.offset)
        out = ForceTest(f_new, a_new, sc, off, drop.copy(), stat, thr)
    return out


def pass_significance(st, s) -> None:
    """Contact forces the fringes do not tell from zero set to 0 (the disks refitted
    with their other contacts; flagged in ``st.undetermined``)."""
    st.undetermined = np.zeros(st.out["ft"].shape, bool)
    if not s.force_level or s.force_level <= 0 or st.fit_ok is None:
        return
    floor = max(st.noise, s.intensity.unloaded_floor / np.sqrt(12.0) / 2.0)
    ncon = np.array([b.size for b in st.betas])
    todo = np.flatnonzero(~st.unloaded & (ncon >= 1) & (st.method == "fringe") & st.fit_ok)
    n_und = n_test = 0
    for i in todo:
        k = ncon[i]
        ft, al = st.out["ft"][i, :k].copy(), st.out["alpha"][i, :k].copy()
        if not np.all(np.isfinite(ft)):
            continue
        px, grid = disk_pixels(st, i, s)
        if px.xs.size < 8 * k:
            continue
        inten = (st.out["scale"][i], st.out["offset"][i], bool(st.own[i]))
        out = force_test(px, ft, al, inten, grid, (s.force_level, s.solver.alpha_max, floor))
        n_test += k
        und = out.undetermined
        if not und.any():
            continue
        st.out["ft"][i, :k], st.out["alpha"][i, :k] = out.ft, out.alpha
        if inten[2]:
            st.out["scale"][i], st.out["offset"][i] = out.scale, out.offset
        st.undetermined[i, :k] = und
        n_und += int(und.sum())
        _update_sem(st, i, px, s, floor)
    st.log["significance"] = {"tested": n_test, "undetermined": n_und}


def _update_sem(st, i: int, px: DiskPixels, s, floor: float) -> None:
    """Standard errors of disk ``i``'s determined contacts at the refitted solution;
    NaN for its undetermined ones."""
    k = px.beta.size
    keep = ~st.undetermined[i, :k]
    st.sem_n[i, :k] = np.nan
    st.sem_t[i, :k] = np.nan
    if not keep.any():
        return
    sn, stt = contact_sem(px.xs, px.ys, px.data, px.radius_px, px.beta[keep],
                          st.out["ft"][i, :k][keep], st.out["alpha"][i, :k][keep],
                          (st.out["scale"][i], st.out["offset"][i], bool(st.own[i])),
                          px.balance_weight, floor, s.solver.dark)
    st.sem_n[i, np.flatnonzero(keep)] = sn
    st.sem_t[i, np.flatnonzero(keep)] = stt


def determined(st, s) -> np.ndarray:
    """(n,) bool: every contact's standard errors within ``uncertainty_rel`` of the disk's
    mean contact force, and the fit good (relative residual at most ``max_residual``, or
    an RMS residual within twice the pixel noise: a weak disk's pixels are mostly noise)."""
    ncon = np.array([b.size for b in st.betas], int).reshape(-1)
    ft = st.out["ft"]
    keep = np.arange(ft.shape[1])[None, :] < ncon[:, None]
    if st.undetermined is not None:  # the undetermined contacts (no force) are not counted
        und = np.zeros(keep.shape, bool)
        w = min(st.undetermined.shape[1], ft.shape[1])
        und[:, :w] = st.undetermined[:, :w]
        keep &= ~und
    count = keep.sum(axis=1)
    # summed in order, as np.mean sums fewer than 8 values; more: by np.mean itself
    mean_f = np.cumsum(np.where(keep, ft, 0.0), axis=1)[:, -1] / np.maximum(count, 1) \
        if ft.shape[1] else np.zeros(st.n)
    for i in np.flatnonzero(count >= 8):
        mean_f[i] = float(np.mean(ft[i][keep[i]]))
    mean_f[count == 0] = 0.0
    sem = np.maximum(st.sem_n, st.sem_t)
    within = np.all((sem <= s.uncertainty_rel * mean_f[:, None]) | ~keep, axis=1)
    return ~st.unloaded & (ncon > 0) & (mean_f > 0) & within & np.asarray(st.fit_ok, bool)
