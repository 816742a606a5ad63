"""Per-frame camera corrections: dark frame, flat field, lens, channel registration.

:func:`correct_frame` is what :func:`granlab.core.imaging.frames.prepare_image` calls when an
experiment has a ``camera`` block (docs/camera.md). The order follows the light path
backwards: the dark frame and the flat field are sensor images (raw pixel grid), so
they are divided out first; then the lens undistortion map (``cv2.remap``, the map is
computed once per lens and frame size); then the fringe channel is shifted (and scaled)
back onto the particle channel.

Flat field: ``corrected = (raw - dark) / (flat - dark) * mean(flat - dark)`` per
channel, so a uniform scene comes out uniform at the flat's mean level. A channel whose
flat is (nearly) zero everywhere (e.g. the blue channel of a two-colour setup) is left
as it is.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from granlab.core.errors import ConfigError, DataError
from granlab.core.imaging.camera import (
    CameraBlock,
    LensModel,
    check_size,
    load_lens,
    undistort_image,
)

_CHANNELS = {"red": 0, "green": 1, "blue": 2}
_CACHE: dict = {}


def _scale(img: np.ndarray) -> float:
    if img.dtype == np.uint8:
        return 1.0 / 255.0
    if img.dtype == np.uint16:
        return 1.0 / 65535.0
    if img.dtype.kind == "f":
        return 1.0
    raise DataError(f"unsupported frame dtype {img.dtype}")


def _read_image(path: Path, what: str) -> np.ndarray:
    """(H, W, 3) float32 in [0, 1] from an image file (8/16-bit, grey or colour)."""
    key = ("image", str(path), path.stat().st_mtime_ns if path.exists() else 0)
    if key in _CACHE:
        return _CACHE[key]
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise ConfigError(f"cannot read the {what} image {path}", path=str(path),
                          field=f"camera.{what}")
    if raw.ndim == 2:
        raw = np.repeat(raw[:, :, None], 3, axis=2)
    rgb = raw[:, :, :3][:, :, ::-1]
    out = np.ascontiguousarray(rgb, np.float32) * np.float32(_scale(raw))
    _CACHE[key] = out
    return out


def lens_of(block: CameraBlock, experiment: Any) -> LensModel | None:
    """The lens of a camera block (reading its JSON file once), or None."""
    if block.lens is None or isinstance(block.lens, LensModel):
        return block.lens
    path = experiment.resolve(block.lens)
    key = ("lens", str(path), path.stat().st_mtime_ns if path.exists() else 0)
    if key not in _CACHE:
        _CACHE[key] = load_lens(path)
    return _CACHE[key]


def flat_gain(flat: np.ndarray, dark: np.ndarray | None) -> np.ndarray:
    """(H, W, 3) float32 gain ``mean(flat - dark) / (flat - dark)`` per channel (1 for
    channels without light in the flat)."""
    sig = flat - (dark if dark is not None else 0.0)
    gain = np.ones_like(sig, np.float32)
    for c in range(sig.shape[2]):
        s = sig[:, :, c]
        level = float(s.mean())
        if level <= 1e-3:
            continue
        gain[:, :, c] = level / np.maximum(s, 0.02 * level)
    return gain


def _flat_terms(block: CameraBlock, experiment: Any, shape: tuple[int, ...]):
    dark = _read_image(experiment.resolve(block.dark), "dark") if block.dark else None
    gain = None
    if block.flat:
        fpath = experiment.resolve(block.flat)
        key = ("gain", str(fpath), fpath.stat().st_mtime_ns if fpath.exists() else 0,
               block.dark)
        if key not in _CACHE:
            _CACHE[key] = flat_gain(_read_image(fpath, "flat"), dark)
        gain = _CACHE[key]
    for name, arr in (("dark", dark), ("flat", gain)):
        if arr is not None and arr.shape[:2] != tuple(shape[:2]):
            raise DataError(f"the {name} image is {arr.shape[1]}x{arr.shape[0]} px, the frame "
                            f"{shape[1]}x{shape[0]} px", field=f"camera.{name}")
    return dark, gain


def register_channel(channel: np.ndarray, shift_px: tuple[float, float],
                     scale: float = 1.0) -> np.ndarray:
    """Undo a shift ``(dx, dy)`` px and magnification ``scale`` (about the frame centre)
    of one (H, W) channel: the returned channel has the content of ``channel`` at
    ``centre + scale (p - centre) + shift`` moved to ``p``."""
    h, w = channel.shape
    cx, cy = 0.5 * (w - 1), 0.5 * (h - 1)
    m = np.array([[scale, 0.0, cx + shift_px[0] - scale * cx],
                  [0.0, scale, cy + shift_px[1] - scale * cy]])
    return cv2.warpAffine(channel, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def correct_frame(img: np.ndarray, experiment: Any, undistort: bool | None = None
                  ) -> np.ndarray:
    """Apply the experiment's ``camera`` block to one (H, W, 3) raw frame.

    ``undistort``: remap the frame through the lens; None follows ``camera.apply``
    (``frames``: yes, ``points``: no, the stages then work on the raw frame,
    :mod:`granlab.core.imaging.pointmode`). Returns the frame in its own dtype when only
    the lens is corrected (the remap runs on the integer pixels, the fast path), else
    float32 in [0, 1].
    """
    block: CameraBlock | None = getattr(experiment, "camera", None)
    if block is None:
        return img
    if block.flat or block.dark:
        dark, gain = _flat_terms(block, experiment, img.shape)
        out = img.astype(np.float32) * np.float32(_scale(img))
        if dark is not None:
            out -= dark
        if gain is not None:
            out *= gain
        img = out
    lens = lens_of(block, experiment)
    if undistort is None:
        undistort = block.apply == "frames"
    if lens is not None and not lens.is_identity:
        check_size(lens, img)  # in points mode too: the lens is of another camera
        if undistort:
            img = undistort_image(img, lens)
    shift, scale = block.fringe_shift_px, block.fringe_scale
    if any(shift) or scale != 1.0:
        c = _CHANNELS.get(experiment.optics.fringe_channel)
        if c is None:
            raise ConfigError("fringe registration needs a colour fringe_channel, not gray",
                              field="camera.fringe_shift_px")
        img = np.array(img, copy=True)
        img[:, :, c] = register_channel(np.ascontiguousarray(img[:, :, c]), shift, scale)
    return img
