"""Rendering of two-colour (or single-channel fringe) frames (docs/twin.md,
docs/photoelastic.md).

Red channel: bright disks on a dark background, uneven illumination, darker rims,
blur, noise. Green channel: dark-field (or bright-field) photoelastic fringes of the
TRUE contact forces, drawn by the project's one forward model
(:func:`granlab.core.imaging.photoelastic.render_disk_fringes`), then blur and noise.
Each channel leaks into the other (``raw_red = red + leak_g2r * green``,
``raw_green = green + leak_r2g * red``, before noise), the model that
``granlab.core.imaging.frames.prepare_image`` undoes with the experiment's leak fractions.

Pixel geometry follows :mod:`granlab.core.imaging.geometry`: column = x_px, row = y_px
(rows grow downward); a disk at cell (x, y) is drawn at ``cell_to_px``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np
from numba import njit

import granlab.core.engine.numba_cache  # noqa: F401 - stamps the kernels' disk cache
from granlab.core.imaging.photoelastic import render_disk_fringes

from .camera import through_camera


@dataclass(frozen=True)
class RenderOptions:
    """Look of the frames. Intensities are fractions of full scale (255)."""

    f_sigma_n_per_m: float = 60.0  #: fringe constant f_sigma, N/m
    field: str = "dark"  #: dark or bright field polariscope
    background: float = 0.06  #: red level of the background
    disk_level: float = 0.78  #: red level of a disk centre under mean light
    rim_depth: float = 0.45  #: relative darkening at the disk rim (red)
    rim_width_px: float = 2.5  #: e-folding width of the dark rim, px
    illumination: float = 0.18  #: relative light fall-off from centre to corners
    illumination_tilt: float = 0.06  #: relative linear gradient across the image
    green_level: float = 0.85  #: green level of a fully bright fringe
    blur_sigma_px: float = 0.8  #: Gaussian blur of both channels, px
    noise_sigma: float = 0.015  #: additive Gaussian noise, fraction of full scale
    leak_red_into_green: float = 0.05  #: fraction of red added to green
    leak_green_into_red: float = 0.03  #: fraction of green added to red
    camera: Any = None  #: TwinCamera or a mapping of its fields (twin/camera.py)
    #: ``rgb`` (red disks + green fringes) or ``gray``: one fringe channel, (H, W) uint8
    channels: str = "rgb"
    #: camera gamma: a recorded value is ``intensity ** (1 / camera_gamma)`` (1: linear)
    camera_gamma: float = 1.0
    #: JPEG quality 1-100 of an 8-bit compression round trip (0: none)
    jpeg_quality: int = 0

    def __post_init__(self) -> None:
        if self.channels not in ("rgb", "gray"):
            raise ValueError(f"render option channels={self.channels!r}: 'rgb' or 'gray'")
        if not self.camera_gamma > 0:
            raise ValueError(f"render option camera_gamma={self.camera_gamma}: must be > 0")
        if not 0 <= int(self.jpeg_quality) <= 100:
            raise ValueError(f"render option jpeg_quality={self.jpeg_quality}: 0 (none) "
                             "to 100")

    def to_dict(self) -> dict:
        return asdict(self)


def illumination_field(shape: tuple[int, int], opts: RenderOptions) -> np.ndarray:
    """Smooth multiplicative light field (H, W) float32, about 1 at the centre."""
    h, w = shape
    ys = np.linspace(-1.0, 1.0, 65, dtype=np.float32)[:, None]
    xs = np.linspace(-1.0, 1.0, 65, dtype=np.float32)[None, :]
    low = 1.0 - opts.illumination * 0.5 * (xs**2 + ys**2) + opts.illumination_tilt * (
        0.8 * xs - 0.6 * ys)
    return cv2.resize(low.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)


@njit(cache=True)
def _composite(red, green, fringe, cx, cy, rad, r0, c0, bg, level, rim_depth, rim_w, g_level):
    """Draw one disk (box origin r0, c0) into red and its fringe box into green (max)."""
    h, w = red.shape
    nb = fringe.shape[0]
    for a in range(nb):
        row = r0 + a
        if row < 0 or row >= h:
            continue
        for b in range(nb):
            col = c0 + b
            if col < 0 or col >= w:
                continue
            inner = rad - np.sqrt((col - cx) ** 2 + (row - cy) ** 2)
            cover = min(max(inner + 0.5, 0.0), 1.0)
            if cover <= 0.0:
                continue
            shade = 1.0 - rim_depth * np.exp(-max(inner, 0.0) / rim_w)
            v = bg + (level - bg) * cover * shade
            if v > red[row, col]:
                red[row, col] = v
            g = g_level * fringe[a, b] * cover
            if g > green[row, col]:
                green[row, col] = g


def render_frame(
    shape: tuple[int, int],
    x_px: np.ndarray,
    y_px: np.ndarray,
    radius_px: np.ndarray,
    pixel_size_m: float,
    contacts: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    opts: RenderOptions,
    rng: np.random.Generator,
) -> np.ndarray:
    """One RGB frame, (H, W, 3) uint8; with ``opts.channels == "gray"`` the fringe channel
    alone, (H, W) uint8 (``background + green_level * fringe``, lit, no leaks).

    Parameters
    ----------
    shape
        (H, W) of the image, px.
    x_px, y_px, radius_px
        (n,) disk centres (column, row) and radii, px.
    pixel_size_m
        m per px.
    contacts
        per disk, (beta, alpha, f) arrays (rad, rad, N) of its contacts, kernel
        conventions (cell frame, beta CCW from +x).
    opts
        look of the frame.
    rng
        noise source.
    """
    h, w = shape
    gray = opts.channels == "gray"
    red, green = _buffers(shape)
    red.fill(opts.background)
    green.fill(0.0)
    for k in range(len(x_px)):
        rad = float(radius_px[k])
        cx, cy = float(x_px[k]), float(y_px[k])
        ix, iy = int(np.floor(cx + 0.5)), int(np.floor(cy + 0.5))
        hb = int(np.ceil(rad)) + 1
        if iy + hb < 0 or ix + hb < 0 or iy - hb >= h or ix - hb >= w:
            continue
        beta, alpha, f = contacts[k]
        if len(beta) or opts.field == "bright":
            fringe, _ = render_disk_fringes(rad, pixel_size_m, beta, alpha, f,
                                            opts.f_sigma_n_per_m, opts.field,
                                            (cx - ix, cy - iy))
        else:
            fringe = np.zeros((2 * hb + 1, 2 * hb + 1))
        _composite(red, green, fringe, cx, cy, rad, iy - hb, ix - hb, opts.background,
                   opts.disk_level, opts.rim_depth, opts.rim_width_px, opts.green_level)
    light = _light(shape, opts)
    if gray:
        green += opts.background
    _mix(red, green, light, 0.0 if gray else opts.leak_green_into_red,
         0.0 if gray else opts.leak_red_into_green)
    if opts.blur_sigma_px > 0:
        cv2.GaussianBlur(red, (0, 0), opts.blur_sigma_px, dst=red)
        cv2.GaussianBlur(green, (0, 0), opts.blur_sigma_px, dst=green)
    if opts.camera:  # lens, vignetting, channel offset (granlab.plugins.twin.camera)
        red, green = through_camera(red, green, opts.camera)
    out = np.empty((h, w, 3), np.uint8)
    _quantize(red, green, out, opts.noise_sigma, 1.0 / float(opts.camera_gamma), rng)
    if gray:
        out = np.ascontiguousarray(out[:, :, 1])
    return jpeg_roundtrip(out, int(opts.jpeg_quality)) if opts.jpeg_quality else out


def jpeg_roundtrip(image: np.ndarray, quality: int) -> np.ndarray:
    """An 8-bit image (H, W) or RGB (H, W, 3) through JPEG compression at ``quality``
    (1-100, OpenCV's encoder, 4:2:0 chroma) and back: same shape, uint8."""
    if image.dtype != np.uint8:
        raise ValueError(f"jpeg_roundtrip needs uint8, got {image.dtype}")
    rgb = image.ndim == 3
    src = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if rgb else image
    ok, buf = cv2.imencode(".jpg", src, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    dec = cv2.imdecode(buf, cv2.IMREAD_COLOR if rgb else cv2.IMREAD_GRAYSCALE)
    return cv2.cvtColor(dec, cv2.COLOR_BGR2RGB) if rgb else dec


_BUFFERS: dict = {}
_LIGHTS: dict = {}


def _buffers(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Reused float32 canvases (fresh large allocations cost more than the drawing)."""
    if shape not in _BUFFERS:
        _BUFFERS.clear()
        _BUFFERS[shape] = (np.empty(shape, np.float32), np.empty(shape, np.float32))
    return _BUFFERS[shape]


def _light(shape: tuple[int, int], opts: RenderOptions) -> np.ndarray:
    key = (shape, opts.illumination, opts.illumination_tilt)
    if key not in _LIGHTS:
        _LIGHTS.clear()
        _LIGHTS[key] = illumination_field(shape, opts)
    return _LIGHTS[key]


@njit(cache=True)
def _mix(red, green, light, leak_g2r, leak_r2g):
    """In place: light both channels, then leak each into the other."""
    h, w = red.shape
    for a in range(h):
        for b in range(w):
            r = red[a, b] * light[a, b]
            g = green[a, b] * light[a, b]
            red[a, b] = r + leak_g2r * g
            green[a, b] = g + leak_r2g * r


@njit(cache=True)
def _quantize(red, green, out, sigma, inv_gamma, gen):
    """Add noise of standard deviation ``sigma`` (fraction of full scale, on the linear
    signal), apply the camera gamma (``v ** inv_gamma`` of the clipped value) and write
    8-bit RGB (blue = 0). The noise is triangular (sum of two uniforms, a cheap
    near-Gaussian); ``gen`` is a numpy Generator."""
    h, w = red.shape
    s = sigma * np.sqrt(6.0)
    for a in range(h):
        for b in range(w):
            nr = s * (gen.random() + gen.random() - 1.0)
            ng = s * (gen.random() + gen.random() - 1.0)
            r = min(max(red[a, b] + nr, 0.0), 1.0)
            g = min(max(green[a, b] + ng, 0.0), 1.0)
            if inv_gamma != 1.0:
                r = r ** inv_gamma
                g = g ** inv_gamma
            out[a, b, 0] = np.uint8(r * 255.0 + 0.5)
            out[a, b, 1] = np.uint8(g * 255.0 + 0.5)
            out[a, b, 2] = 0


def group_contacts(n: int, i: np.ndarray, beta: np.ndarray, alpha: np.ndarray,
                   f: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per-disk (beta, alpha, f) lists from contact rows with disk index ``i`` in [0, n)."""
    order = np.argsort(i, kind="stable")
    i_s = i[order]
    starts = np.searchsorted(i_s, np.arange(n + 1))
    b, a, ff = beta[order], alpha[order], f[order]
    return [(b[starts[k]:starts[k + 1]], a[starts[k]:starts[k + 1]], ff[starts[k]:starts[k + 1]])
            for k in range(n)]
