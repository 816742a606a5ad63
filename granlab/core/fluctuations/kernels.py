"""Force-fluctuation kernels: per-ring intensity sums of one frame (numba, one pass).

Plain array functions, no I/O. Used by :mod:`granlab.core.fluctuations.profile`.
"""

from __future__ import annotations

import numba
import numpy as np

import granlab.core.engine.numba_cache  # noqa: F401 - stamps the kernels' disk cache


def ring_map(
    shape: tuple[int, int], centre_px: tuple[float, float], pixel_size_m: float,
    edges_m: np.ndarray,
) -> tuple[np.ndarray, int, int]:
    """Ring index of every pixel in the bounding box of the outer ring edge.

    Parameters
    ----------
    shape : (H, W) of the image.
    centre_px : (x_px, y_px) of the cell centre.
    pixel_size_m : m per px.
    edges_m : (n+1,) ring edges in m (radius from the centre).

    Returns
    -------
    (map, row0, col0): ``map`` int16 (h, w), -1 outside all rings; the box starts at
    image row ``row0`` and column ``col0``.
    """
    h_img, w_img = shape
    cx, cy = centre_px
    rmax_px = float(edges_m[-1]) / pixel_size_m + 1.0
    row0, row1 = max(int(np.floor(cy - rmax_px)), 0), min(int(np.ceil(cy + rmax_px)) + 1, h_img)
    col0, col1 = max(int(np.floor(cx - rmax_px)), 0), min(int(np.ceil(cx + rmax_px)) + 1, w_img)
    ys = (np.arange(row0, max(row1, row0)) - cy) * pixel_size_m
    xs = (np.arange(col0, max(col1, col0)) - cx) * pixel_size_m
    r = np.hypot(xs[None, :], ys[:, None])
    idx = np.searchsorted(edges_m, r, side="right") - 1
    idx[(idx < 0) | (idx >= len(edges_m) - 1)] = -1
    return idx.astype(np.int16), row0, col0


@numba.njit(cache=True, nogil=True, inline="always")
def _pixel(image, y, x, c):
    if c >= 0:
        return np.float64(image[y, x, c])
    return (np.float64(image[y, x, 0]) + image[y, x, 1] + image[y, x, 2]) / 3.0


@numba.njit(cache=True, nogil=True)
def _row_span(rmap, y):
    """First and one-past-last column of row ``y`` inside the outer ring edge."""
    w = rmap.shape[1]
    x0 = 0
    while x0 < w and rmap[y, x0] < 0:
        x0 += 1
    x1 = w
    while x1 > x0 and rmap[y, x1 - 1] < 0:
        x1 -= 1
    return x0, x1


@numba.njit(cache=True, nogil=True)
def _sums(image, channels, rmap, origin, threshold, mask, use_mask, n_rings):
    fringe_c, particle_c = channels  # channel indices (or -1: gray)
    row0, col0 = origin  # top-left pixel of the ring-map box
    count = np.zeros(n_rings, np.float64)
    s1 = np.zeros(n_rings, np.float64)
    s2 = np.zeros(n_rings, np.float64)
    for y in range(rmap.shape[0]):
        x0, x1 = _row_span(rmap, y)
        for x in range(x0, x1):
            k = rmap[y, x]
            if k < 0:
                continue
            if use_mask:
                m = 1.0 if mask[y, x] != 0 else 0.0
            else:  # branch-free: the test is a 0/1 weight
                m = np.float64(_pixel(image, row0 + y, col0 + x, particle_c) > threshold)
            g = _pixel(image, row0 + y, col0 + x, fringe_c) * m
            count[k] += m
            s1[k] += g
            s2[k] += g * g
    return count.astype(np.int64), s1, s2


@numba.njit(cache=True, nogil=True)
def _hist_sums(image, fringe_c, particle_c, rmap, row0, col0, n_rings, n_bins):
    count = np.zeros((n_rings, n_bins), np.float64)
    s1 = np.zeros((n_rings, n_bins), np.float64)
    s2 = np.zeros((n_rings, n_bins), np.float64)
    for y in range(rmap.shape[0]):
        x0, x1 = _row_span(rmap, y)
        for x in range(x0, x1):
            k = rmap[y, x]
            if k < 0:
                continue
            p = _pixel(image, row0 + y, col0 + x, particle_c)
            b = min(max(int(p * n_bins), 0), n_bins - 1)
            g = _pixel(image, row0 + y, col0 + x, fringe_c)
            count[k, b] += 1.0
            s1[k, b] += g
            s2[k, b] += g * g
    return count, s1, s2


def ring_sums_otsu(
    image: np.ndarray, fringe_channel: int, particle_channel: int, rmap: np.ndarray,
    row0: int, col0: int, n_rings: int, n_bins: int = 256,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """:func:`ring_sums` with Otsu's threshold of the particle channel, in one pass.

    The pass accumulates the sums per ring and per particle-intensity bin (``n_bins``
    bins on [0, 1]); Otsu's threshold of the annulus' particle-channel histogram then
    selects the bins that are particle pixels. Returns count, s1, s2 (n_rings,) and the
    threshold (a bin edge).
    """
    c, s1, s2 = _hist_sums(image, int(fringe_channel), int(particle_channel), rmap,
                           int(row0), int(col0), int(n_rings), int(n_bins))
    b = otsu_bin(c.sum(axis=0))
    return (c[:, b:].sum(axis=1).astype(np.int64), s1[:, b:].sum(axis=1),
            s2[:, b:].sum(axis=1), b / n_bins)


def otsu_bin(hist: np.ndarray) -> int:
    """First foreground bin by Otsu's method on histogram counts (n_bins,).

    The between-class variance is maximal over the whole empty gap between two well
    separated modes: the middle of that plateau is taken, not its first edge.
    """
    p = np.asarray(hist, float) / max(float(np.sum(hist)), 1.0)
    centres = (np.arange(len(p)) + 0.5) / len(p)
    w0 = np.cumsum(p)
    m0 = np.cumsum(p * centres)
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (m0[-1] * w0 - m0) ** 2 / (w0 * (1.0 - w0))
    between[~np.isfinite(between)] = -1.0
    top = np.flatnonzero(between >= between.max() * (1.0 - 1e-9))
    return int(round(0.5 * (top[0] + top[-1]))) + 1


def ring_sums(
    image: np.ndarray, channels: tuple[int, int], rmap: np.ndarray,
    row0: int, col0: int, n_rings: int, threshold: float = 0.5,
    mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-ring count, sum and sum of squares of the fringe intensity over particle pixels.

    Parameters
    ----------
    image : (H, W, 3) float32 in [0, 1].
    channels : (fringe channel, particle channel), each an index 0-2 or -1 for the mean
        (gray).
    rmap, row0, col0 : from :func:`ring_map`.
    threshold : a pixel is a particle pixel if its particle channel exceeds it.
    mask : optional (h, w) uint8 over the ring-map box; when given it replaces the
        threshold (nonzero = particle pixel).

    Returns
    -------
    count (n_rings,) int64, s1 and s2 (n_rings,) float64 (intensity units).
    """
    fringe_channel, particle_channel = channels
    use_mask = mask is not None
    m = mask if use_mask else np.zeros((1, 1), np.uint8)
    return _sums(image, (int(fringe_channel), int(particle_channel)), rmap,
                 (int(row0), int(col0)), float(threshold), m, use_mask, int(n_rings))


def otsu_threshold(values: np.ndarray, bins: int = 256) -> float:
    """Otsu's threshold of ``values`` in [0, 1] (a bin edge; see :func:`otsu_bin`)."""
    hist, _ = np.histogram(np.clip(values, 0.0, 1.0), bins=bins, range=(0.0, 1.0))
    return otsu_bin(hist) / bins


def disk_mask(
    shape: tuple[int, int], x_px: np.ndarray, y_px: np.ndarray, radius_px: np.ndarray,
    margin_px: float = 1.0,
) -> np.ndarray:
    """uint8 (h, w) mask, 1 inside the disks shrunk by ``margin_px``."""
    import cv2

    m = np.zeros(shape, np.uint8)
    for x, y, r in zip(np.asarray(x_px), np.asarray(y_px), np.asarray(radius_px)):
        rr = r - margin_px
        if rr > 0:
            cv2.circle(m, (int(round(x * 16)), int(round(y * 16))), int(round(rr * 16)), 1,
                       thickness=-1, lineType=cv2.LINE_8, shift=4)
    return m
