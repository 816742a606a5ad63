"""One frame end to end: contacts, crops, G^2 guesses, the passes of :mod:`.passes`,
per-contact uncertainties and the third-law reconciliation."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pandas as pd

from .contacts import ContactList, detect_contacts
from .gsq import g2_initial_guess
from .passes import (
    FIT_GRID_PASSES,
    PASSES,
    FrameSettings,
    FrameState,
    frame_settings,
    pass_unloaded,
)
from .previous import previous_guess
from .reconcile import reconcile_nt, third_law_mismatch
from .resample import FitInputs, resample_inputs
from .significance import determined
from .solver import SolverSettings


def crop_disk(image: np.ndarray, x_px: float, y_px: float, radius_px: float):
    """Bounding-box crop of a disk on the
    :func:`~granlab.core.imaging.photoelastic.disk_pixel_grid` layout (NaN outside the
    image) and the centre's sub-pixel offset (fx, fy) from the grid's middle pixel."""
    ix, iy = int(round(x_px)), int(round(y_px))
    fx, fy = x_px - ix, y_px - iy
    h = int(np.ceil(radius_px)) + 1  # the grid's half-width (margin 1 px)
    out = np.full((2 * h + 1, 2 * h + 1), np.nan)
    hh, ww = image.shape
    r0, r1 = max(iy - h, 0), min(iy + h + 1, hh)
    c0, c1 = max(ix - h, 0), min(ix + h + 1, ww)
    if r1 > r0 and c1 > c0:
        out[r0 - (iy - h):r1 - (iy - h), c0 - (ix - h):c1 - (ix - h)] = image[r0:r1, c0:c1]
    return out, (fx, fy)


def _background_mask(fringe: np.ndarray, x_px, y_px, radius_px, margin_px: float) -> np.ndarray:
    near = np.zeros(fringe.shape, np.uint8)
    for x, y, r in zip(x_px, y_px, radius_px):
        cv2.circle(near, (int(round(x)), int(round(y))), int(np.ceil(r + margin_px)), 1, -1)
    return (near == 0) & np.isfinite(fringe)


def background_tiles(fringe: np.ndarray, x_px: np.ndarray, y_px: np.ndarray,
                     radius_px: np.ndarray, margin_px: float = 3.0,
                     max_tiles: int = 400, mask: np.ndarray | None = None) -> list[np.ndarray]:
    """Background pixel values of square tiles (side the median disk diameter) at least
    half of whose pixels lie farther than ``margin_px`` from every disk: samples of what
    noise alone gives a disk-sized region, clipping included (at most ``max_tiles``,
    evenly spread). ``mask``: the background pixels (H, W) bool, if already known."""
    bg = _background_mask(fringe, x_px, y_px, radius_px, margin_px) if mask is None else mask
    side = max(int(2 * np.median(radius_px)) if len(radius_px) else 16, 8)
    h, w = fringe.shape
    nr, nc = max((h - side) // side + 1, 0), max((w - side) // side + 1, 0)
    if nr == 0 or nc == 0:
        return []
    count = bg[:nr * side, :nc * side].reshape(nr, side, nc, side).sum(axis=(1, 3))
    at = np.argwhere(count / (side * side) >= 0.5)  # row by row, as the tiles are cut
    at = at[::max(1, len(at) // max_tiles)] * side
    return [fringe[r0:r0 + side, c0:c0 + side][bg[r0:r0 + side, c0:c0 + side]]
            for r0, c0 in at.tolist()]


def background_noise(fringe: np.ndarray, x_px: np.ndarray, y_px: np.ndarray,
                     radius_px: np.ndarray, margin_px: float = 3.0,
                     min_pairs: int = 200, mask: np.ndarray | None = None) -> float:
    """Pixel noise of the fringe channel from the background: pixels farther than
    ``margin_px`` from every disk, robust standard deviation of neighbouring-pixel
    differences (1.4826 MAD / sqrt 2). Never sees fringes; clipping and blur make it an
    underestimate (so what uses it errs on the safe side). 0 when fewer than
    ``min_pairs`` background pixel pairs exist.

    ``fringe`` (H, W); ``x_px``, ``y_px``, ``radius_px`` (n,); ``mask``: the background
    pixels (H, W) bool, if already known. Returns the noise in the image's intensity
    units.
    """
    bg = _background_mask(fringe, x_px, y_px, radius_px, margin_px) if mask is None else mask
    pair = bg[:, 1:] & bg[:, :-1]
    if pair.sum() < min_pairs:
        return 0.0
    d = (fringe[:, 1:] - fringe[:, :-1])[pair]
    return 1.4826 * float(np.median(np.abs(d - np.median(d)))) / np.sqrt(2.0)


def prepare_disks(fringe: np.ndarray, x_px: np.ndarray, y_px: np.ndarray,
                  radius_px: np.ndarray, cl: ContactList) -> tuple[list, np.ndarray, list]:
    """The one place where the disks' crops, sub-pixel offsets (n, 2) and contact rim
    angles are prepared for the fit (:func:`crop_disk` layout)."""
    crops, fracs = [], []
    for i in range(len(x_px)):
        c, fr = crop_disk(fringe, float(x_px[i]), float(y_px[i]), float(radius_px[i]))
        crops.append(c)
        fracs.append(fr)
    betas = [cl.beta[sides] for sides in cl.groups(len(x_px))]
    return crops, np.asarray(fracs, float).reshape(len(x_px), 2), betas


def solve_frame(
    fringe: np.ndarray, x_px: np.ndarray, y_px: np.ndarray, radius_px: np.ndarray,
    geometry: dict, force_unit_n, settings: FrameSettings | SolverSettings | None = None,
    *, contacts: ContactList | None = None, previous: pd.DataFrame | None = None,
    ids: np.ndarray | None = None, **options,
) -> dict:
    """Solve all disks of one frame.

    ``fringe`` (H, W): the fringe channel, intensity scaled so that the image's saturation
    is ``settings.intensity.saturation`` (1 for [0, 1] images). ``force_unit_n`` =
    f_sigma * pixel_size (N per reduced force unit; a float or an (n,) array, one per
    disk). ``settings``: a :class:`FrameSettings` (or a bare :class:`SolverSettings`);
    keyword ``options`` override its fields (``tol_frac``, ``max_residual``, ...,
    ``unloaded_noise_factor``, ``blur_px``). Without ``settings`` the defaults of
    :class:`FrameSettings` apply, which model no optics blur, while the ``photoelastic``
    stage measures it per frame by default: pass ``blur_px="auto"``, or the stage's own
    settings (its ``frame_settings(experiment)``), to solve as the stage does.
    ``contacts``: the contact list (default: detected); ``previous`` (a ``contacts``
    table of the previous frame) with ``ids`` (the disks' particle ids): disks whose
    contacts all appear in it start from their previous solution
    (:func:`granlab.plugins.force_solver.previous.previous_guess`).

    Returns a dict of per-side arrays: ``disk``, ``other``, ``beta``, ``alpha``, ``f``
    (reconciled, N), ``f_n_sem``, ``f_t_sem`` (N), ``method`` (``fringe``, ``g2`` or
    ``unloaded``), ``alpha_side``, ``f_side`` (one-sided), ``alpha_zeroed`` (the side's
    angle set to 0: the fringes do not determine it, :mod:`.angles`), ``residual``,
    ``converged`` (of
    the side's disk), ``spot_g2``; per disk ``disk_residual``, ``disk_converged``,
    ``disk_unloaded``, ``disk_method``, ``scale``, ``offset``; per pair
    ``third_law_mismatch`` (before reconciliation); and ``intensity`` (the frame's scale
    and offset), ``fringe_noise``, ``passes`` (counts per pass), ``blur_px`` (the optics
    blur modelled, px: :func:`frame_blur_px`), ``summary`` (:func:`force_summary`, with
    ``blur_px``).
    """
    s = frame_settings(settings, **options)
    n = len(x_px)
    radius_px = np.asarray(radius_px, float)
    unit = np.broadcast_to(np.asarray(force_unit_n, float), (n,))
    cl = contacts if contacts is not None else detect_contacts(
        x_px, y_px, radius_px, fringe, geometry, s.tol_frac, s.spot_frac, s.g2_threshold)
    st = _state(fringe, x_px, y_px, radius_px, unit, cl, s)
    pass_unloaded(st, s)
    # a disk without fringes carries no force at any of its contacts, so its neighbours'
    # sides of them are not fitted either (zero, method unloaded)
    dropped = st.unloaded[cl.disk] | (cl.other >= 0) & st.unloaded[np.maximum(cl.other, 0)]
    if dropped.any():
        st = _state(fringe, x_px, y_px, radius_px, unit, _subset(cl, ~dropped), s, st)
    if previous is not None and ids is not None and len(previous):
        p_ft, p_al, warm = previous_guess(np.asarray(ids), st.cl, previous, unit)
        st.alphas = [a if w else np.zeros(b.size) for a, w, b in zip(p_al, warm, st.betas)]
        st.guesses = [p if w else g for p, g, w in zip(p_ft, st.g2_guess, warm)]
        st.warm = np.asarray(warm, bool)
    native = None
    for step in PASSES:
        if step is pass_unloaded:
            continue
        if step in FIT_GRID_PASSES and native is None:
            native, s = to_fit_grid(st, s, x_px, y_px)
        elif step not in FIT_GRID_PASSES and native is not None:
            s = to_recorded_grid(st, s, native)
            native = None
        s = step(st, s) or s  # the blur pass returns the settings that model the blur
    if native is not None:
        s = to_recorded_grid(st, s, native)
    res = _assemble(st, s)
    return _with_zero_sides(res, cl, dropped) if dropped.any() else res


def _state(fringe, x_px, y_px, radius_px, unit, cl: ContactList, s: FrameSettings,
           unloaded: FrameState | None = None) -> FrameState:
    """A fresh :class:`FrameState` for the contacts ``cl`` (crops, G^2 guesses, empty
    outputs, the background's noise); ``unloaded``: a state whose unloaded pass ran,
    whose crops and intensity model are kept."""
    if unloaded is None:
        crops, fracs, betas = prepare_disks(fringe, x_px, y_px, radius_px, cl)
        g2_guess = _g2_guess(crops, radius_px, fracs, betas, s, np.arange(len(x_px)))
    else:  # the G^2 guesses of the disks whose contacts are all kept stay as they were
        crops, fracs = unloaded.crops, unloaded.fracs
        betas = [cl.beta[sides] for sides in cl.groups(len(x_px))]
        g2_guess = list(unloaded.g2_guess)
        redo = np.array([i for i, (b, o) in enumerate(zip(betas, unloaded.betas))
                         if b.shape != o.shape or not np.array_equal(b, o)], int)
        if redo.size:
            for i, g in zip(redo, _g2_guess(crops, radius_px, fracs, betas, s, redo)):
                g2_guess[i] = g
    st = FrameState(fringe, radius_px, unit, cl, crops, fracs, betas, g2_guess,
                    list(g2_guess))
    n, kmax = len(x_px), max([b.size for b in betas] + [1])
    st.out = {"ft": np.zeros((n, kmax)), "alpha": np.zeros((n, kmax)),
              "scale": np.zeros(n), "offset": np.zeros(n), "residual": np.full(n, np.nan)}
    st.method = np.full(n, "none", dtype=object)
    st.own = np.zeros(n, bool)
    st.sem_n = np.full((n, kmax), np.nan)
    st.sem_t = np.full((n, kmax), np.nan)
    if unloaded is None:
        bg = _background_mask(fringe, x_px, y_px, radius_px, 3.0)
        st.noise = background_noise(fringe, x_px, y_px, radius_px, mask=bg)
        st.background = background_tiles(fringe, x_px, y_px, radius_px, mask=bg)
        return st
    for key in ("noise", "background", "bg_signal", "scale", "offset", "signal",
                "unloaded", "method", "log"):
        setattr(st, key, getattr(unloaded, key))
    return st


def _g2_guess(crops: list, radius_px: np.ndarray, fracs: np.ndarray, betas: list,
              s: FrameSettings, idx: np.ndarray) -> list:
    """:func:`~.gsq.g2_initial_guess` of the disks ``idx`` (crops with NaN as 0)."""
    per_load = None if s.g2_per_load is None else \
        np.broadcast_to(np.asarray(s.g2_per_load, float), (len(crops),))[idx]
    guess, _, _ = g2_initial_guess([crops[i] for i in idx], radius_px[idx], fracs[idx],
                                   [betas[i] for i in idx],
                                   "dark" if s.solver.dark else "bright", s.rim_frac,
                                   per_load, nan_to_zero=True)
    return guess


def _subset(cl: ContactList, keep: np.ndarray) -> ContactList:
    return ContactList(cl.disk[keep], cl.other[keep], cl.beta[keep], cl.spot_g2[keep])


_SIDE_KEYS = ("disk", "other", "beta", "alpha", "f", "f_n_sem", "f_t_sem", "method",
              "alpha_side", "f_side", "residual", "converged", "spot_g2")


def _with_zero_sides(res: dict, cl: ContactList, dropped: np.ndarray) -> dict:
    """``res`` with the sides ``dropped`` from the fit (contacts of unloaded disks) added
    back at zero force (method ``unloaded``), sides ordered as ``cl``."""
    d = cl.disk[dropped]
    zero = np.zeros(d.size)
    extra = {"disk": d, "other": cl.other[dropped], "beta": cl.beta[dropped],
             "alpha": zero, "f": zero, "f_n_sem": zero, "f_t_sem": zero,
             "method": np.full(d.size, "unloaded"), "alpha_side": zero, "f_side": zero,
             "residual": res["disk_residual"][d], "converged": res["disk_converged"][d],
             "spot_g2": cl.spot_g2[dropped]}
    out = dict(res)
    for key in _SIDE_KEYS:
        out[key] = np.concatenate([np.asarray(res[key]), extra[key]])
    order = np.lexsort((out["beta"], out["disk"]))
    for key in _SIDE_KEYS:
        out[key] = out[key][order]
    return out


def to_fit_grid(st: FrameState, s: FrameSettings, x_px: np.ndarray,
                y_px: np.ndarray) -> tuple[tuple | None, FrameSettings]:
    """Move the disks wider than ``s.resample_diameter_px`` to their coarser fit grid
    (:func:`~.resample.resample_inputs`): crops, offsets, radii, force unit (/ scale),
    the optics blur, and the reduced-force guesses (x scale). Returns what
    :func:`to_recorded_grid` needs to move back (None: nothing resampled)."""
    fit, scale = resample_inputs(st.fringe, x_px, y_px, FitInputs(
        st.crops, st.fracs, st.radius_px, st.unit, s.solver), s.resample_diameter_px)
    if not (scale < 1.0).any():
        return None, s
    native = (st.crops, st.fracs, st.radius_px, st.unit, s.solver, scale)
    st.grid_scale = float(np.median(scale[scale < 1.0]))  # fit-grid px per recorded px
    st.crops, st.fracs, st.radius_px, st.unit, solver = fit.astuple()
    st.guesses = [g * k for g, k in zip(st.guesses, scale)]
    st.g2_guess = [g * k for g, k in zip(st.g2_guess, scale)]
    return native, replace(s, solver=solver)


def to_recorded_grid(st: FrameState, s: FrameSettings, native: tuple) -> FrameSettings:
    """Undo :func:`to_fit_grid`: the recorded pixels again, and the fitted reduced forces
    and their standard errors in the recorded grid's unit (/ scale)."""
    st.crops, st.fracs, st.radius_px, st.unit, solver, scale = native
    k = scale[:, None]
    st.out["ft"] = st.out["ft"] / k
    st.sem_n, st.sem_t = st.sem_n / k, st.sem_t / k
    st.guesses = [g / c for g, c in zip(st.guesses, scale)]
    st.g2_guess = [g / c for g, c in zip(st.g2_guess, scale)]
    return replace(s, solver=solver)


def reconcile_weights(ok: np.ndarray, unloaded: np.ndarray, sem_n: np.ndarray,
                      sem_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(w_n, w_t) per side for :func:`~.reconcile.reconcile_nt`: a determined side's
    normal and tangential components by their inverse variances; an unloaded disk's
    sides (no fringe: no force) outweigh its neighbour's; the rest barely count."""
    def inv_var(sem):
        return np.where(ok, (1.0 / np.maximum(np.nan_to_num(sem, nan=np.inf), 1e-12)) ** 2,
                        0.0)

    w_n, w_t = inv_var(sem_n), inv_var(sem_t)
    top = float(max(w_n.max(), w_t.max())) if w_n.size else 0.0
    top = top if top > 0 else 1.0
    out = []
    for w in (w_n, w_t):
        w = np.where(ok, w, 1e-3 * top)
        out.append(np.where(unloaded, 10.0 * top, w))
    return out[0], out[1]


def undetermined_contacts(cl: ContactList, und: np.ndarray, loaded: np.ndarray) -> np.ndarray:
    """(m,) bool: the sides whose contact gets no force -- some side of it is
    ``und`` (the fringes do not tell its force from zero, :mod:`.significance`) and no
    other side of it is ``loaded`` (m,) bool (a force from its own disk's pixels)."""
    if not np.any(und):
        return np.zeros(cl.disk.size, bool)
    key = np.where(cl.other >= 0, np.minimum(cl.disk, cl.other) * (cl.disk.max() + 2)
                   + np.maximum(cl.disk, cl.other), -1 - np.arange(cl.disk.size))
    support = np.asarray(loaded, bool) & ~und
    pairs = set(key[und].tolist()) - set(key[support].tolist())
    return np.isin(key, list(pairs))


def _assemble(st: FrameState, s: FrameSettings) -> dict:
    """Per-side result of a solved :class:`FrameState`, reconciled (third law)."""
    cl, m = st.cl, st.cl.disk.size
    d, col = cl.disk, cl.rank()  # each side's disk and its column in the disk's arrays
    alpha_side = st.out["alpha"][d, col]
    f_side = st.out["ft"][d, col] * st.unit[d]
    zeroed = np.zeros(m, bool) if st.zeroed is None else st.zeroed[d, col].astype(bool)
    und = np.zeros(m, bool) if st.undetermined is None else \
        st.undetermined[d, col].astype(bool)
    sem_n = st.sem_n[d, col] * st.unit[d]
    sem_t = st.sem_t[d, col] * st.unit[d]
    ok = determined(st, s)
    res = st.out["residual"]
    conv = ok | st.unloaded
    sem_n[st.unloaded[cl.disk]] = 0.0
    sem_t[st.unloaded[cl.disk]] = 0.0
    mismatch = third_law_mismatch(cl.disk, cl.other, f_side, alpha_side, cl.beta)
    hold = undetermined_contacts(cl, und, f_side > 0)
    alpha_r, f_r = reconcile_nt(cl.disk, cl.other, cl.beta, alpha_side, f_side,
                                reconcile_weights(ok[cl.disk] & ~und,
                                                  st.unloaded[cl.disk] | hold, sem_n, sem_t),
                                s.reconcile_balance)
    zero = st.unloaded[cl.disk] | np.isin(cl.other, np.flatnonzero(st.unloaded)) | hold
    f_r = np.where(zero, 0.0, f_r)
    alpha_r = np.where(zero, 0.0, alpha_r)
    method = st.method[cl.disk].astype(str) if m else np.zeros(0, str)
    method = np.where(und, "undetermined", method) if m else method
    out = {"disk": cl.disk, "other": cl.other, "beta": cl.beta, "alpha": alpha_r, "f": f_r,
           "f_n_sem": sem_n, "f_t_sem": sem_t, "method": method,
           "alpha_side": alpha_side, "f_side": f_side, "alpha_zeroed": zeroed,
           "residual": res[cl.disk] if m else np.zeros(0),
           "converged": conv[cl.disk] if m else np.zeros(0, bool), "disk_residual": res,
           "disk_converged": conv, "disk_unloaded": st.unloaded,
           "disk_method": st.method.astype(str), "scale": st.out["scale"],
           "offset": st.out["offset"], "third_law_mismatch": mismatch, "spot_g2": cl.spot_g2,
           "neighbour_pass": st.log.get("neighbour_pass", {"rounds": []}),
           "fringe_noise": st.noise, "intensity": (st.scale, st.offset), "passes": st.log,
           "blur_px": frame_blur_px(st, s)}
    out["summary"] = force_summary(out, s.mu_p, s.solver.alpha_max)
    out["summary"]["blur_px"] = out["blur_px"]
    return out


def frame_blur_px(st: FrameState, s: FrameSettings) -> float:
    """The optics blur modelled in the frame's fit, px of the recorded image: the one
    measured on the frame (``blur_auto``; measured on the fit grid, / its scale), else
    the solver's ``blur_px``."""
    if st.blur_px is not None:
        return round(float(st.blur_px) / st.grid_scale, 4)
    return float(s.solver.blur_px)


def force_summary(res: dict, mu_p: float, alpha_max: float) -> dict:
    """Fractions over the force-carrying contact sides (f > 0) of a :func:`solve_frame`
    result: ``above_mu_p`` (|f_t| > mu_p f_n), ``at_alpha_bound`` (|alpha| within 1 % of
    ``alpha_max``), ``median_ft_over_fn``, ``alpha_zeroed`` (one-sided angles set to 0 by
    the angle test); ``converged`` (fraction of disks); ``undetermined`` (number of
    sides whose force the fringes do not tell from zero, all sides)."""
    f, a = np.asarray(res["f"]), np.asarray(res["alpha"])
    on = f > 0
    fn, ft = f[on] * np.cos(a[on]), np.abs(f[on] * np.sin(a[on]))

    def frac(v):
        return float(np.mean(v)) if v.size else float("nan")

    return {"sides_with_force": int(on.sum()), "above_mu_p": frac(ft > mu_p * fn),
            "mu_p": float(mu_p), "at_alpha_bound": frac(np.abs(a[on]) >= 0.99 * alpha_max),
            "median_ft_over_fn": float(np.median(ft / np.maximum(fn, 1e-300)))
            if on.any() else float("nan"),
            "alpha_zeroed": frac(np.asarray(res.get("alpha_zeroed", np.zeros(f.size, bool)),
                                            bool)[on]),
            "converged": frac(np.asarray(res["disk_converged"])),
            "undetermined": int(np.sum(np.asarray(res["method"]) == "undetermined"))}
