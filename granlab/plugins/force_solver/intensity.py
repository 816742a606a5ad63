"""The frame's intensity model: one fringe scale and offset for every disk of a frame.

A disk's model is ``offset + scale * sin^2(pi (sigma1 - sigma2) / f_sigma)`` (dark field).
Below about one fringe order the fringe term is ~ ``(pi (sigma1 - sigma2) / f_sigma)^2``,
so a scale estimated from the disk's own pixels trades with the force (``scale * f^2``
is all the pixels determine): a weak disk whose brightest pixel is 5 % of the camera's
range would be fitted with a scale of 0.05 and a force inflated accordingly. The scale
and offset therefore come from the frame:

* ``offset`` (the black level of dark field): the median over the disks of each disk's
  2nd-percentile intensity inside the fitted region (every weakly loaded or unloaded disk
  has a zero-order region), unless given.
* ``scale``: given (a calibration), else first the image's saturation level
  (``saturation``, 1 for images scaled to [0, 1]: the brightest fringe of dark field
  reaches it), then, where at least ``min_strong`` disks show at least one full fringe
  order, the median of the scales those disks determine themselves
  (:func:`refined_scale`).

Only a disk whose own fit shows at least ``own_fringes`` fringe orders gets its own
intensity (the scale kept within x0.8-1.25 of the estimate from its pixels): its
fringes' maxima fix it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from granlab.core.imaging.photoelastic import disk_pixel_grid, flamant_geometry


@dataclass(frozen=True)
class IntensitySettings:
    """How the frame's intensity scale and offset are found (see the module docstring).

    ``scale`` / ``offset``: given values (None: estimated); ``saturation``: the image's
    saturation level (intensity units); ``own_fringes``: fringe orders a disk must show to
    get its own intensity; ``min_strong``: disks with their own intensity needed to
    refine the frame's scale; ``unloaded_floor``: signal (above the offset, intensity
    units) below which a disk shows no fringe even on a noise-free image (about two grey
    levels of an 8-bit image); ``unloaded_noise_factor``: ... or below this many times
    the background pixel noise.
    """

    scale: float | None = None
    offset: float | None = None
    saturation: float = 1.0
    own_fringes: float = 1.0
    min_strong: int = 3
    unloaded_floor: float = 2.0 / 255.0
    unloaded_noise_factor: float = 3.0


def disk_pixels(crop: np.ndarray, radius_px: float, frac_xy, rim_frac: float) -> np.ndarray:
    """Finite pixel values of a :func:`~.frame.crop_disk` crop inside ``(1 - rim_frac) R``."""
    dx, dy, _ = disk_pixel_grid(float(radius_px), float(frac_xy[0]), float(frac_xy[1]))
    m = (dx**2 + dy**2 <= ((1.0 - rim_frac) * radius_px) ** 2) & np.isfinite(crop)
    return crop[m]


def frame_offset(pixels: list[np.ndarray], dark: bool = True) -> float:
    """Black level of the frame: median over disks of their 2nd-percentile intensity
    (dark field); bright field: the 0.5th percentile of all disk pixels (the dark
    fringes)."""
    vals = [p for p in pixels if p.size >= 8]
    if not vals:
        return 0.0
    if dark:
        return float(np.median([np.percentile(p, 2) for p in vals]))
    return float(np.percentile(np.concatenate(vals), 0.5))


LEVEL_ROUNDING = 1e-6
"""Intensities reach the solver as float32 (an image read by the pipeline), whose grey
level ``k / 255`` lies up to 6e-8 above the float64 ``k / 255`` of the thresholds: a
signal within this of the threshold is at it (a disk whose brightest pixels sit exactly
at ``unloaded_floor`` is unloaded whether the image came as float32 or float64)."""

SIGNAL_PIXELS = 8
"""A disk's fringe signal is the mean of its this many brightest pixels: a weak contact
lights only a few pixels next to the rim."""


def _top_mean(p: np.ndarray) -> float:
    return float(np.partition(p, p.size - SIGNAL_PIXELS)[-SIGNAL_PIXELS:].mean())


def disk_signal(pixels: list[np.ndarray], offset: float, dark: bool = True) -> np.ndarray:
    """(n,) fringe signal of each disk: the mean of its ``SIGNAL_PIXELS`` brightest
    pixels above the larger of ``offset`` and its median (dark field; bright field: the
    98th - 2nd percentile spread). NaN for a disk with fewer than 8 pixels."""
    out = np.full(len(pixels), np.nan)
    for i, p in enumerate(pixels):
        if p.size >= 2 * SIGNAL_PIXELS:
            out[i] = (_top_mean(p) - max(offset, float(np.median(p)))) if dark else \
                (np.percentile(p, 98) - np.percentile(p, 2))
    return out


def background_signal(tiles: list | None) -> float:
    """The signal (:func:`disk_signal`) that noise alone gives a disk-sized region: the
    median over background tiles (:func:`~.frame.background_tiles`) of their top mean
    above their median. 0 without tiles."""
    vals = [_top_mean(t) - float(np.median(t)) for t in (tiles or [])
            if t.size >= 2 * SIGNAL_PIXELS]
    return float(np.median(vals)) if vals else 0.0


def unloaded_disks(signal: np.ndarray, noise: float, spread: float,
                   s: IntensitySettings) -> np.ndarray:
    """(n,) bool: disks whose fringe signal (:func:`disk_signal`) is at most
    ``max(unloaded_floor, unloaded_noise_factor * noise, 1.5 * spread)``, with ``noise``
    the background's pixel noise and ``spread`` the signal noise alone gives
    (:func:`background_signal`, clipping included): they show no fringe and carry no
    measurable force."""
    thr = max(s.unloaded_floor, s.unloaded_noise_factor * float(noise), 1.5 * float(spread))
    return np.isfinite(signal) & (signal <= thr + LEVEL_ROUNDING)


def max_fringe_order(xs: np.ndarray, ys: np.ndarray, radius_px: float, beta: np.ndarray,
                     ft: np.ndarray, alpha: np.ndarray) -> float:
    """Largest fringe order ``|sigma1 - sigma2| / f_sigma`` of a fitted disk on its pixels
    (px, cell axes), reduced forces ``ft`` at rim angles ``beta`` with angles ``alpha``."""
    if beta.size == 0 or xs.size == 0:
        return 0.0
    ma, mb = flamant_geometry(xs, ys, float(radius_px), beta, float(radius_px) / 200.0)
    ang = beta + np.pi + alpha
    pv = np.r_[ft * np.cos(ang), ft * np.sin(ang)]
    return float(np.sqrt((ma @ pv) ** 2 + (mb @ pv) ** 2).max())


def refined_scale(scales: np.ndarray, strong: np.ndarray, current: float,
                  s: IntensitySettings) -> float:
    """The frame's scale from the disks that determine their own (``strong``): their
    median fitted scale when there are at least ``min_strong`` of them, else ``current``."""
    v = scales[strong & np.isfinite(scales) & (scales > 0)]
    if s.scale is not None or v.size < s.min_strong:
        return current
    return float(np.median(v))
