"""One frame end to end: crops, contacts, G^2 guesses, batched solve, reconciliation."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd

from granlab.core.kernels.photoelastic import disk_pixel_grid

from .contacts import ContactList, detect_contacts
from .gsq import g2_initial_guess
from .neighbours import neighbour_pass as _neighbour_pass
from .previous import previous_guess
from .reconcile import reconcile, third_law_mismatch
from .resample import FitInputs, resample_inputs
from .solver import SolverSettings, pack_batch, solve_batch


def crop_disk(image: np.ndarray, x_px: float, y_px: float, radius_px: float):
    """Bounding-box crop of a disk on the :func:`disk_pixel_grid` layout (NaN outside the
    image) and the centre's sub-pixel offset (fx, fy) from the grid's middle pixel."""
    ix, iy = int(round(x_px)), int(round(y_px))
    fx, fy = x_px - ix, y_px - iy
    dx, _, _ = disk_pixel_grid(radius_px, fx, fy)
    h = (dx.shape[0] - 1) // 2
    out = np.full(dx.shape, np.nan)
    hh, ww = image.shape
    r0, r1 = max(iy - h, 0), min(iy + h + 1, hh)
    c0, c1 = max(ix - h, 0), min(ix + h + 1, ww)
    if r1 > r0 and c1 > c0:
        out[r0 - (iy - h):r1 - (iy - h), c0 - (ix - h):c1 - (ix - h)] = image[r0:r1, c0:c1]
    return out, (fx, fy)


def background_noise(fringe: np.ndarray, x_px: np.ndarray, y_px: np.ndarray,
                     radius_px: np.ndarray, margin_px: float = 3.0,
                     min_pairs: int = 200) -> float:
    """Pixel noise of the fringe channel from the background: pixels farther than
    ``margin_px`` from every disk, robust standard deviation of neighbouring-pixel
    differences (1.4826 MAD / sqrt 2). Never sees fringes; clipping and blur make it an
    underestimate (so what uses it errs on the safe side). 0 when fewer than
    ``min_pairs`` background pixel pairs exist.

    ``fringe`` (H, W); ``x_px``, ``y_px``, ``radius_px`` (n,). Returns the noise in the
    image's intensity units.
    """
    near = np.zeros(fringe.shape, np.uint8)
    for x, y, r in zip(x_px, y_px, radius_px):
        cv2.circle(near, (int(round(x)), int(round(y))), int(np.ceil(r + margin_px)), 1, -1)
    bg = (near == 0) & np.isfinite(fringe)
    pair = bg[:, 1:] & bg[:, :-1]
    if pair.sum() < min_pairs:
        return 0.0
    d = (fringe[:, 1:] - fringe[:, :-1])[pair]
    return 1.4826 * float(np.median(np.abs(d - np.median(d)))) / np.sqrt(2.0)


def _disk_std(crops: list, radius_px: np.ndarray, fracs: np.ndarray,
              rim_frac: float) -> np.ndarray:
    """Standard deviation of each crop inside the fitted region (NaN when too few pixels)."""
    std = np.full(len(crops), np.nan)
    for i, c in enumerate(crops):
        _, _, inside = disk_pixel_grid(float(radius_px[i]) * (1.0 - rim_frac),
                                       float(fracs[i, 0]), float(fracs[i, 1]))
        h = (c.shape[0] - inside.shape[0]) // 2
        c = c[h:h + inside.shape[0], h:h + inside.shape[1]] if h > 0 else c
        m = inside & np.isfinite(c)
        if m.sum() >= 8:
            std[i] = float(np.std(c[m]))
    return std


def solve_frame(
    fringe: np.ndarray, x_px: np.ndarray, y_px: np.ndarray, radius_px: np.ndarray,
    geometry: dict, force_unit_n: float, settings: SolverSettings | None = None,
    tol_frac: float = 0.4, spot_frac: float = 0.25, g2_threshold: float = 0.0,
    rim_frac: float = 0.1, max_residual: float = 0.55, g2_per_load: float | None = None,
    reconcile_balance: float = 1.0, contacts: ContactList | None = None,
    previous: pd.DataFrame | None = None, ids: np.ndarray | None = None,
    neighbour_pass: bool = True, neighbour_rounds: int = 2,
    neighbour_restarts: int | None = 0, unloaded_noise_factor: float = 3.0,
    resample_diameter_px: float | None = None,
) -> dict:
    """Solve all disks of one frame.

    ``force_unit_n`` = f_sigma * pixel_size (N per reduced force unit; a float or an (n,)
    array, one per disk, e.g. per-size calibration), ``g2_per_load`` likewise. Returns a
    dict of per-side arrays: ``disk``, ``other``, ``beta``, ``alpha``, ``f`` (reconciled, N),
    ``alpha_side``, ``f_side`` (one-sided), ``residual``, ``converged`` (of the side's
    disk), plus per-disk ``disk_residual``, ``disk_converged``, ``scale``, ``offset``
    and ``third_law_mismatch`` (per pair, before reconciliation).

    ``previous`` (a ``contacts`` table of the previous frame) with ``ids`` (the particle
    ids of the disks, row order): disks whose contacts all appear in it start from
    their previous solution (:func:`granlab.plugins.forces.previous.previous_guess`).

    ``neighbour_pass``: re-solve the disks that failed (residual > ``max_residual``) from
    their converged neighbours' sides of the shared contacts (third law), at most
    ``neighbour_rounds`` rounds with ``neighbour_restarts`` restarts (None: those of
    ``settings``); see :mod:`granlab.plugins.forces.neighbours`. The counts of that pass
    are in ``neighbour_pass`` of the result.

    A disk whose fringe-channel standard deviation is at most ``unloaded_noise_factor``
    times the background pixel noise (:func:`background_noise`) shows no measurable stress:
    it counts as converged (``disk_unloaded``), since its relative residual is ~1 by
    construction. 0 switches this off.

    ``resample_diameter_px``: disks wider than this are fitted on a coarser grid of
    about this many pixels per diameter (area-averaged; forces rescaled to N as usual;
    :mod:`granlab.plugins.forces.resample`). None or 0: every disk as recorded.
    """
    settings = settings or SolverSettings()
    n = len(x_px)
    unit = np.broadcast_to(np.asarray(force_unit_n, float), (n,))
    cl = contacts if contacts is not None else detect_contacts(
        x_px, y_px, radius_px, fringe, geometry, tol_frac, spot_frac, g2_threshold)
    crops, fracs, betas = [], [], []
    for i in range(n):
        c, fr = crop_disk(fringe, float(x_px[i]), float(y_px[i]), float(radius_px[i]))
        crops.append(c)
        fracs.append(fr)
        betas.append(cl.beta[cl.of(i)])
    fracs = np.asarray(fracs, float).reshape(n, 2)
    guesses, _, _ = g2_initial_guess([np.nan_to_num(c) for c in crops], radius_px, fracs,
                                     betas, "dark" if settings.dark else "bright", rim_frac,
                                     g2_per_load)
    g2_guess = guesses
    # large disks are fitted on a coarser grid (crops, radii, force unit, blur; the G^2
    # guesses from the recorded pixels, in reduced forces of the fit grid)
    native_crops, native_fracs, native_radius = crops, fracs, np.asarray(radius_px, float)
    fit, px_scale = resample_inputs(fringe, x_px, y_px, FitInputs(
        crops, fracs, native_radius, unit, settings), resample_diameter_px)
    crops, fracs, radius_px, unit, settings = fit.astuple()
    guesses = g2_guess = [g * s for g, s in zip(guesses, px_scale)]
    alphas, warm = None, None
    if previous is not None and ids is not None and len(previous):
        p_ft, p_al, warm = previous_guess(np.asarray(ids), cl, previous, unit)
        alphas = [a if w else None for a, w in zip(p_al, warm)]
        guesses = [p if w else g for p, g, w in zip(p_ft, guesses, warm)]
    batch = pack_batch(crops, np.asarray(radius_px, float), fracs, betas, rim_frac, guesses,
                       alphas, warm)
    out = solve_batch(batch, settings)
    stats = {"rounds": []}
    if neighbour_pass and n > 1:
        stats = _neighbour_pass(out, cl, crops, np.asarray(radius_px, float), fracs,
                                rim_frac, g2_guess, unit, settings, max_residual,
                                neighbour_rounds, neighbour_restarts)
    m = cl.disk.size
    alpha_side = np.zeros(m)
    f_side = np.zeros(m)
    for i in range(n):
        sides = cl.of(i)
        alpha_side[sides] = out["alpha"][i, :sides.size]
        f_side[sides] = out["ft"][i, :sides.size] * unit[i]
    res = out["residual"]
    conv = np.isfinite(res) & (res <= max_residual)
    # a disk whose fringe channel is flat to within the pixel noise carries no measurable
    # force: its relative residual is ~1 by construction (noise / noise), not a failure
    noise = background_noise(fringe, x_px, y_px, native_radius) \
        if unloaded_noise_factor > 0 else 0.0
    std = _disk_std(native_crops, native_radius, native_fracs, rim_frac)
    unloaded = (np.isfinite(std) & np.isfinite(res) & (noise > 0)
                & (std <= unloaded_noise_factor * noise))
    side_res = res[cl.disk] if m else np.zeros(0)
    # reconciliation weights from the fits: an unloaded disk's fit of noise does not
    # outweigh its loaded neighbour's side of a weak contact
    w = np.where(conv[cl.disk], 1.0 / (np.nan_to_num(side_res, nan=1.0) + 0.02) ** 2, 1e-3) \
        if m else np.zeros(0)
    conv = conv | unloaded
    mismatch = third_law_mismatch(cl.disk, cl.other, f_side, alpha_side, cl.beta)
    alpha_r, f_r = reconcile(cl.disk, cl.other, cl.beta, alpha_side, f_side, w,
                             reconcile_balance)
    return {"disk": cl.disk, "other": cl.other, "beta": cl.beta, "alpha": alpha_r, "f": f_r,
            "alpha_side": alpha_side, "f_side": f_side, "residual": side_res,
            "converged": conv[cl.disk] if m else np.zeros(0, bool), "disk_residual": res,
            "disk_converged": conv, "scale": out["scale"], "offset": out["offset"],
            "third_law_mismatch": mismatch, "spot_g2": cl.spot_g2, "neighbour_pass": stats,
            "disk_unloaded": unloaded, "fringe_noise": noise}
