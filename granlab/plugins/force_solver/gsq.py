"""G^2 (gradient squared) measures of disks and the G^2-to-force relation.

``mean G^2`` over a disk grows with the total force Σ|F| (roughly linearly at moderate
fringe density, saturating beyond). Without a calibration file the relation is taken
from the forward model itself: random balanced loads on a disk of the same size are
rendered with the kernel and their mean G^2 recorded (:func:`model_g2_curve`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from granlab.core.imaging.photoelastic import DiskOptics, disk_model, disk_pixel_grid, gsquared


def disk_g2_stats(
    crop: np.ndarray, radius_px: float, frac_xy: tuple[float, float], beta: np.ndarray,
    rim_frac: float = 0.1, spot_frac: float = 0.3,
) -> tuple[float, np.ndarray]:
    """Mean G^2 over the disk (inside ``(1 - rim_frac) R``) and mean G^2 in a spot of
    radius ``spot_frac R`` centred ``spot_frac R`` inside the rim at each contact."""
    dx, dy, _ = disk_pixel_grid(radius_px, *frac_xy)
    g2 = gsquared(crop)
    inner = dx**2 + dy**2 <= ((1.0 - rim_frac) * radius_px - 1.0) ** 2
    mean = float(g2[inner].mean()) if inner.any() else 0.0
    spots = np.zeros(len(beta))
    for k, b in enumerate(beta):
        cx = (1.0 - spot_frac) * radius_px * np.cos(b)
        cy = -(1.0 - spot_frac) * radius_px * np.sin(b)
        sel = inner & ((dx - cx) ** 2 + (dy - cy) ** 2 <= (spot_frac * radius_px) ** 2)
        spots[k] = float(g2[sel].mean()) if sel.any() else 0.0
    return mean, spots


@lru_cache(maxsize=64)
def model_g2_curve(radius_px: int, field: str = "dark", rim_frac: float = 0.1,
                   n: int = 24, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(load, mean G^2) of kernel-rendered balanced disks of radius ``radius_px``.

    ``load`` is Σ ft / (2 R) (reduced total force per diameter, dimensionless), sorted;
    the intensity scale is 1. Cached per integer radius.
    """
    from .synthetic import balanced_contacts

    rng = np.random.default_rng(seed)
    loads, g2s = [], []
    for q in range(n):
        k = int(rng.integers(2, 7))
        load = 0.05 * (8.0 / 0.05) ** (q / (n - 1))
        beta, alpha, f = balanced_contacts(rng, k, 1.0, 0.3)
        ft = f / f.sum() * load * 2.0 * radius_px
        img, _ = disk_model(float(radius_px), 1.0, beta, alpha, ft, 1.0, DiskOptics(field))
        loads.append(load)
        g2s.append(disk_g2_stats(img, float(radius_px), (0.0, 0.0), beta, rim_frac)[0])
    g = np.maximum.accumulate(np.asarray(g2s))  # monotone for inversion
    return np.asarray(loads), g


def g2_total_force(mean_g2: float, scale: float, radius_px: float, field: str = "dark",
                   rim_frac: float = 0.1) -> float:
    """Reduced total force Σ ft of a disk from its mean G^2 (intensity scale ``scale``),
    by inverting :func:`model_g2_curve`."""
    loads, g2 = model_g2_curve(int(round(radius_px)), field, round(rim_frac, 3))
    target = mean_g2 / max(scale, 1e-6) ** 2
    load = float(np.interp(target, g2, loads))
    return load * 2.0 * radius_px


def g2_initial_guess(
    crops: list[np.ndarray], radius_px: np.ndarray, frac_xy: np.ndarray,
    betas: list[np.ndarray], field: str = "dark", rim_frac: float = 0.1,
    g2_per_load: float | np.ndarray | None = None, nan_to_zero: bool = False,
) -> tuple[list[np.ndarray], np.ndarray, list[np.ndarray]]:
    """Reduced contact forces guessed from G^2: total from the disk's mean G^2, split
    among contacts by the square root of their spot G^2.

    ``g2_per_load``: calibrated mean G^2 per unit Σ ft / (2R) (linear relation), one
    value or an (n,) array, one per disk (per-size calibration); None, or a NaN or
    non-positive entry, uses the kernel's own curve for that disk. ``nan_to_zero``: the
    crops' NaN pixels (outside the image) count as 0. Returns (guesses, mean G^2 per
    disk, spot G^2 per disk).
    """
    guesses = []
    per_load = np.broadcast_to(np.asarray(np.nan if g2_per_load is None else g2_per_load,
                                          float), (len(crops),))
    means, scales, spots_all = g2_disk_measures(crops, radius_px, frac_xy, betas, rim_frac,
                                                nan_to_zero=nan_to_zero)
    for i, (m, scale, spots) in enumerate(zip(means.tolist(), scales, spots_all)):
        r = float(radius_px[i])
        if np.isfinite(per_load[i]) and per_load[i] > 0:
            total = m / max(scale, 1e-6) ** 2 / per_load[i] * 2.0 * r
        else:
            total = g2_total_force(m, scale, r, field, rim_frac)
        w = np.sqrt(np.maximum(spots, 0.0)) + 1e-9
        guesses.append(np.maximum(total * w / w.sum(), 1e-3))
    return guesses, means, spots_all


def g2_disk_measures(crops: list[np.ndarray], radius_px: np.ndarray, frac_xy: np.ndarray,
                     betas: list[np.ndarray], rim_frac: float = 0.1, spot_frac: float = 0.3,
                     nan_to_zero: bool = False,
                     ) -> tuple[np.ndarray, list[float], list[np.ndarray]]:
    """What :func:`g2_initial_guess` measures on each disk, for all disks at once: the
    mean G^2 (n,) and contact-spot G^2 (list of (k_i,)) of :func:`disk_g2_stats`, and
    the intensity spread (list of n floats): 98th minus 2nd percentile of the crop's
    positive pixels, 1 without any (``nan_to_zero``: of ``np.nan_to_num`` of the
    crops). Crops on the :func:`disk_pixel_grid` layout of their radius are measured in
    stacks of equal size (the same values as disk by disk); others one by one."""
    n = len(crops)
    means, scales, spots = np.zeros(n), [1.0] * n, [np.zeros(0)] * n
    stacks: dict[tuple, list[int]] = {}
    for i, c in enumerate(crops):
        h = int(np.ceil(float(radius_px[i]))) + 1
        if c.shape == (2 * h + 1, 2 * h + 1):
            stacks.setdefault((h, c.dtype.str), []).append(i)
        else:
            c = np.nan_to_num(c) if nan_to_zero else c
            means[i], spots[i] = disk_g2_stats(c, float(radius_px[i]), tuple(
                map(float, frac_xy[i])), betas[i], rim_frac, spot_frac)
            inside = c[c > 0]
            scales[i] = float(np.subtract(*_percentiles(inside, (98, 2)))) if inside.size \
                else 1.0
    for (h, _), idx in stacks.items():
        stack = np.stack([crops[i] for i in idx])
        if nan_to_zero:
            np.nan_to_num(stack, copy=False)
        g2 = gsquared_stack(stack)
        inner, dx, dy, lim = _inner_masks(h, [radius_px[i] for i in idx],
                                          [frac_xy[i] for i in idx], rim_frac)
        for i, v in zip(idx, _segment_means(g2[inner], inner.sum(axis=(1, 2)))):
            means[i] = v
        for i, v in zip(idx, _spot_means(g2, dx, dy, lim, [radius_px[i] for i in idx],
                                         [betas[i] for i in idx], spot_frac)):
            spots[i] = v
        pos = stack > 0
        ends = np.cumsum(pos.sum(axis=(1, 2))).tolist()
        vals = stack[pos]
        for i, a, e in zip(idx, [0] + ends[:-1], ends):
            if e > a:
                p98, p2 = _percentiles(vals[a:e], (98, 2))
                scales[i] = float(p98 - p2)
    return means, scales, spots


def gsquared_stack(images: np.ndarray, chunk: int = 32) -> np.ndarray:
    """:func:`~granlab.core.imaging.photoelastic.gsquared` of each image of a stack
    (n, H, W), edges zero, ``chunk`` images at a time (bounded temporaries)."""
    im = np.asarray(images, float)
    g = np.zeros_like(im)
    for a in range(0, im.shape[0], chunk):
        g[a:a + chunk] = gsquared(im[a:a + chunk])
    return g


def _inner_masks(h: int, radii: list, fracs: list, rim_frac: float):
    """(g, S, S) masks inside ``(1 - rim_frac) R - 1`` of g disks on the
    :func:`disk_pixel_grid` layout of half-width ``h``; their dx (g, 1, S), dy (g, S, 1)
    offsets (px) and squared limits (g,)."""
    off = np.arange(-h, h + 1, dtype=float)
    fx = np.array([float(f[0]) for f in fracs])
    fy = np.array([float(f[1]) for f in fracs])
    dx = off[None, None, :] - fx[:, None, None]
    dy = off[None, :, None] - fy[:, None, None]
    lim = np.array([((1.0 - rim_frac) * float(r) - 1.0) ** 2 for r in radii])
    return dx**2 + dy**2 <= lim[:, None, None], dx, dy, lim


def _segment_means(values: np.ndarray, counts: np.ndarray) -> list[float]:
    """Means of consecutive runs of ``values`` of lengths ``counts`` (0 for an empty
    run), each summed as ``np.mean`` sums it."""
    ends = np.cumsum(counts).tolist()
    return [float(np.add.reduce(values[a:e]) / (e - a)) if e > a else 0.0
            for a, e in zip([0] + ends[:-1], ends)]


def _spot_means(g2, dx, dy, inner_lim, radii: list, betas: list, spot_frac: float) -> list:
    """Per disk of a stack, (k_i,) mean G^2 in the spots of :func:`disk_g2_stats` (inside
    the disk's ``inner_lim`` of squared offset, radius ``spot_frac R`` centred
    ``spot_frac R`` inside the rim at each contact), each spot cut from its bounding box."""
    k = [np.size(b) for b in betas]
    if sum(k) == 0:
        return [np.zeros(n) for n in k]
    disk = np.repeat(np.arange(len(k)), k)
    beta = np.concatenate([np.asarray(b, float).ravel() for b in betas])
    rad = [float(r) for r in radii]
    cx = np.repeat([(1.0 - spot_frac) * r for r in rad], k) * np.cos(beta)
    cy = np.repeat([-(1.0 - spot_frac) * r for r in rad], k) * np.sin(beta)
    lim = np.repeat([(spot_frac * r) ** 2 for r in rad], k)
    size = g2.shape[-1]
    h = (size - 1) // 2
    box = min(int(np.ceil(2 * spot_frac * max(rad))) + 4, size)
    reach = spot_frac * np.repeat(rad, k)
    fx, fy = -dx[disk, 0, h], -dy[disk, h, 0]
    c0 = np.clip(np.floor(h + fx + cx - reach).astype(np.int64) - 1, 0, size - box)
    r0 = np.clip(np.floor(h + fy + cy - reach).astype(np.int64) - 1, 0, size - box)
    cols = c0[:, None] + np.arange(box)[None, :]
    rows = r0[:, None] + np.arange(box)[None, :]
    xs = (cols - h).astype(float) - fx[:, None]  # dx, dy of the box's pixels
    ys = (rows - h).astype(float) - fy[:, None]
    sel = ((xs**2)[:, None, :] + (ys**2)[:, :, None] <= inner_lim[disk][:, None, None]) & \
        (((xs - cx[:, None]) ** 2)[:, None, :] + ((ys - cy[:, None]) ** 2)[:, :, None]
         <= lim[:, None, None])
    q, i, j = np.nonzero(sel)  # row-major within each box, as disk_g2_stats orders them
    values = g2[disk[q], rows[q, i], cols[q, j]]
    means = np.asarray(_segment_means(values, np.bincount(q, minlength=disk.size)))
    return np.split(means, np.cumsum(k)[:-1])


def _percentiles(values: np.ndarray, qs: tuple) -> list:
    """``np.percentile(values, q)`` (linear method) of each ``q`` of ``qs`` from one
    partition of the (m,) ``values``: the same order statistics and interpolation."""
    n = values.size
    picks = []
    for q in qs:
        v = (n - 1) * (q / 100)
        lo = -1 if v >= n - 1 else int(np.floor(v))
        picks.append((v, lo, -1 if lo == -1 else lo + 1))
    part = np.partition(values, sorted({i % n for _, a, b in picks for i in (a, b)}))
    out = []
    for v, lo, hi in picks:
        a, b, t = part[lo], part[hi], float(v - lo)
        diff = b - a
        out.append(b - diff * (1 - t) if t >= 0.5 else a + diff * t)
    return out


@lru_cache(maxsize=64)
def spot_g2_curve(radius_px: int, field: str = "dark", rim_frac: float = 0.1,
                  spot_frac: float = 0.3, n: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """(reduced force ft, spot G^2 at unit intensity scale) of one contact of a kernel-
    rendered diametral pair on a disk of radius ``radius_px``: the forward-model
    calibration of the contact-spot G^2 (:func:`disk_g2_stats`), monotone, cached per
    integer radius. ``ft`` spans 1e-3 to 3 fringe orders at the centre."""
    beta = np.array([0.0, np.pi])
    d = 2.0 * radius_px
    # centre fringe order N = 8 ft / (pi D)  (ft = f / (f_sigma * pixel))
    fts = np.geomspace(1e-3, 3.0, n) * np.pi * d / 8.0
    g2 = np.zeros(n)
    for q, t in enumerate(fts):
        img, _ = disk_model(float(radius_px), 1.0, beta, np.zeros(2), np.array([t, t]), 1.0,
                            DiskOptics(field))
        g2[q] = disk_g2_stats(img, float(radius_px), (0.0, 0.0), beta, rim_frac,
                              spot_frac)[1][0]
    return fts, np.maximum.accumulate(g2)


def spot_g2_forces(spots: np.ndarray, scale: float, radius_px: float, field: str = "dark",
                   rim_frac: float = 0.1, spot_frac: float = 0.3) -> np.ndarray:
    """Reduced contact forces (k,) from the measured spot G^2 of a disk's contacts and the
    frame's intensity ``scale``, by inverting :func:`spot_g2_curve` (0 below its range)."""
    fts, g2 = spot_g2_curve(int(round(radius_px)), field, round(rim_frac, 3),
                            round(spot_frac, 3))
    target = np.asarray(spots, float) / max(scale, 1e-9) ** 2
    out = np.interp(target, g2, fts, left=0.0)
    return np.where(target < g2[0], 0.0, out)
