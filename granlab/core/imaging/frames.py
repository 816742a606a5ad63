"""Frame sources and image preparation (docs/architecture.md, "Images").

:func:`open_frames` picks the image reader of an experiment (``frames.reader`` by
name, or the first registered image reader whose ``can_read`` accepts the path) and
returns its lazy :class:`~granlab.core.stages.FrameSource`. :func:`prepare_image`
turns one raw frame into the float32 RGB image every per-frame stage receives, with
the red/green leak correction of ``experiment.optics``.

Leak model: the camera records ``R = r + a g`` and ``G = g + b r`` with
``a = leak_green_into_red`` and ``b = leak_red_into_green``; the clean channels are
the exact inverse ``r = (R - a G)/(1 - a b)``, ``g = (G - b R)/(1 - a b)`` (for small
leaks this is PeGS' "subtract a fraction of one channel from the other").
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from granlab.core.errors import ConfigError, DataError
from granlab.core.experiment import Experiment
from granlab.core.imaging.correction import correct_frame
from granlab.core.stages import FrameSource

__all__ = ["check_frame", "open_frames", "prepare_image", "unmix_leak"]


def open_frames(experiment: Experiment, registry: Any) -> FrameSource:
    """Open the frames of ``experiment`` lazily with the right image reader.

    Parameters
    ----------
    experiment
        The experiment; ``experiment.frames.path`` (relative to its directory) names a
        directory of images, a multi-page TIFF or a video file.
    registry
        A :class:`granlab.core.engine.registry.Registry` holding the image readers.

    Raises
    ------
    ConfigError
        no frames configured, path missing, unknown reader, or no reader accepts it.
    """
    if experiment.frames is None:
        raise ConfigError("this experiment has no frames", field="frames",
                          path=str(experiment.yaml_path))
    path = experiment.resolve(experiment.frames.path, "frames.path")
    if not path.exists():
        raise ConfigError(f"frames path {path} does not exist", field="frames.path",
                          path=str(experiment.yaml_path))
    name = experiment.frames.reader
    if name != "auto":
        cls = registry.get("reader", name, where="frames.reader")
        if getattr(cls, "kind", "") != "images":
            raise ConfigError(f"reader {name!r} does not read images", field="frames.reader",
                              path=str(experiment.yaml_path))
        return cls().open(path)
    for cls in registry.readers("images"):
        if cls.can_read(path):
            return cls().open(path)
    known = ", ".join(c.name for c in registry.readers("images")) or "none"
    raise ConfigError(f"no image reader accepts {path} (image readers: {known})",
                      field="frames.reader", path=str(experiment.yaml_path))


def check_frame(raw: np.ndarray, reference: tuple[tuple[int, ...], str], index: int,
                label: str) -> np.ndarray:
    """``raw`` if it has the shape and dtype of frame 0 (``reference``), else DataError.

    A frame of another size, bit depth or channel count among the frames of one
    experiment is bad data (a stray file, a camera setting changed mid-run): the
    detector would find some disks on it and the run would go on without a word.
    """
    arr = np.asarray(raw)
    shape, dtype = reference
    if tuple(arr.shape) != tuple(shape) or str(arr.dtype) != dtype:
        raise DataError(f"frame {index} is {_describe(arr.shape, str(arr.dtype))} but frame 0 "
                        f"is {_describe(shape, dtype)}: every frame of an experiment must "
                        "have the size, channels and bit depth of the first", path=label,
                        frame=index)
    return arr


def _describe(shape: tuple[int, ...], dtype: str) -> str:
    if len(shape) < 2:
        return f"an array of shape {tuple(shape)} ({dtype})"
    ch = shape[2] if len(shape) > 2 else 1
    return f"{shape[1]}x{shape[0]} px, {ch} channel(s), {dtype}"


def unmix_leak(red: np.ndarray, green: np.ndarray, leak_green_into_red: float,
               leak_red_into_green: float) -> tuple[np.ndarray, np.ndarray]:
    """Invert the two-channel leak. Arrays (H, W) float; returns clean (red, green)."""
    a, b = float(leak_green_into_red), float(leak_red_into_green)
    det = 1.0 - a * b
    if det <= 0:
        raise ConfigError("leak fractions make the channel mixing singular",
                          field="optics.leak_red_into_green")
    return (red - a * green) / det, (green - b * red) / det


def prepare_image(raw: np.ndarray, experiment: Experiment, undistort: bool | None = None
                  ) -> np.ndarray:
    """Raw frame → (H, W, 3) float32 RGB in [0, 1], camera- and leak-corrected (the
    experiment's ``camera`` block first: dark, flat, lens, registration; docs/camera.md).

    Parameters
    ----------
    raw
        (H, W, 3) or (H, W, 4) RGB(A) or (H, W) grey, uint8, uint16 or float in [0, 1].
    experiment
        Supplies ``optics.leak_green_into_red`` and ``optics.leak_red_into_green``.
    undistort
        Remap through the camera lens; None follows ``camera.apply`` (``points``: the
        raw frame, for stages whose coordinates are mapped instead).
    """
    img = np.asarray(raw)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise DataError(f"a frame must be (H, W), (H, W, 3) or (H, W, 4), got {img.shape}")
    img = np.ascontiguousarray(img[:, :, :3])
    if experiment.camera is not None:  # dark, flat, lens, registration (docs/camera.md)
        img = correct_frame(img, experiment, undistort)
    if img.dtype == np.uint8:
        scale = 1.0 / 255.0
    elif img.dtype == np.uint16:
        scale = 1.0 / 65535.0
    elif img.dtype.kind == "f":
        scale = 1.0
    else:
        raise DataError(f"unsupported frame dtype {img.dtype}")
    opt = experiment.optics
    a, b = float(opt.leak_green_into_red), float(opt.leak_red_into_green)
    out = img.astype(np.float32)
    if a or b:
        det = 1.0 - a * b
        if det <= 0:
            raise ConfigError("leak fractions make the channel mixing singular",
                              field="optics.leak_red_into_green")
        # one pass over the pixels: [r, g, b_] = M @ [R, G, B] (see unmix_leak)
        m = np.array([[1 / det, -a / det, 0], [-b / det, 1 / det, 0], [0, 0, 1]], np.float32)
        out = cv2.transform(out, m * np.float32(scale))
    elif scale != 1.0:
        out *= np.float32(scale)
    np.clip(out, 0.0, 1.0, out=out)
    return out
