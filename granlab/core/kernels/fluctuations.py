"""Force-fluctuation kernels: per-ring intensity sums of one frame (numba, one pass).

Plain array functions, no I/O. Used by :mod:`granlab.core.fluctuations`.
"""

from __future__ import annotations

import numba
import numpy as np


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


@numba.njit(cache=True, nogil=True)
def _sums(image, fringe_c, particle_c, rmap, row0, col0, threshold, mask, use_mask, n_rings):
    count = np.zeros(n_rings, np.int64)
    s1 = np.zeros(n_rings, np.float64)
    s2 = np.zeros(n_rings, np.float64)
    h, w = rmap.shape
    for y in range(h):
        for x in range(w):
            k = rmap[y, x]
            if k < 0:
                continue
            if use_mask:
                if mask[y, x] == 0:
                    continue
            else:
                if particle_c >= 0:
                    p = image[row0 + y, col0 + x, particle_c]
                else:
                    p = (image[row0 + y, col0 + x, 0] + image[row0 + y, col0 + x, 1]
                         + image[row0 + y, col0 + x, 2]) / 3.0
                if p <= threshold:
                    continue
            if fringe_c >= 0:
                g = np.float64(image[row0 + y, col0 + x, fringe_c])
            else:
                g = (np.float64(image[row0 + y, col0 + x, 0]) + image[row0 + y, col0 + x, 1]
                     + image[row0 + y, col0 + x, 2]) / 3.0
            count[k] += 1
            s1[k] += g
            s2[k] += g * g
    return count, s1, s2


def ring_sums(
    image: np.ndarray, fringe_channel: int, particle_channel: int, rmap: np.ndarray,
    row0: int, col0: int, n_rings: int, threshold: float = 0.5,
    mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-ring count, sum and sum of squares of the fringe intensity over particle pixels.

    Parameters
    ----------
    image : (H, W, 3) float32 in [0, 1].
    fringe_channel, particle_channel : channel index 0-2, or -1 for the mean (gray).
    rmap, row0, col0 : from :func:`ring_map`.
    threshold : a pixel is a particle pixel if its particle channel exceeds it.
    mask : optional (h, w) uint8 over the ring-map box; when given it replaces the
        threshold (nonzero = particle pixel).

    Returns
    -------
    count (n_rings,) int64, s1 and s2 (n_rings,) float64 (intensity units).
    """
    use_mask = mask is not None
    m = mask if use_mask else np.zeros((1, 1), np.uint8)
    return _sums(image, int(fringe_channel), int(particle_channel), rmap, int(row0),
                 int(col0), float(threshold), m, use_mask, int(n_rings))


def otsu_threshold(values: np.ndarray, bins: int = 256) -> float:
    """Otsu's threshold of ``values`` in [0, 1] (between-class variance maximum)."""
    hist, edges = np.histogram(np.clip(values, 0.0, 1.0), bins=bins, range=(0.0, 1.0))
    p = hist.astype(float) / max(hist.sum(), 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(p)
    m0 = np.cumsum(p * centres)
    mt = m0[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mt * w0 - m0) ** 2 / (w0 * (1.0 - w0))
    between[~np.isfinite(between)] = -1.0
    return float(edges[int(np.argmax(between)) + 1])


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
