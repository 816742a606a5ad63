"""Frames as stages see them: :class:`FrameData` (one frame handed to a per-frame
stage), :class:`FrameSource` (a lazily read sequence of frames, what an image reader
opens) and :class:`CalibrationInputs` (what a camera calibration may use).

The stage interfaces that take them are in :mod:`granlab.core.stages`.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

_CHANNEL_INDEX = {"red": 0, "green": 1, "blue": 2}


@dataclass
class FrameData:
    """One frame handed to :meth:`PerFrameStage.process_frame`.

    ``image`` is (H, W, 3) float32 RGB in [0, 1], already leak-corrected, or None for
    stages that need no image. ``tables`` holds this frame's rows of the upstream
    tables the stage declared in ``input_tables``. ``lens`` is None unless the
    experiment's camera block says ``apply: points``: then ``image`` is the raw
    (distorted) frame, the pixel columns of ``tables`` (``x_px``, ``y_px``,
    ``radius_px``) are on it, and cell geometry drawn in pixels (wall circles, ring
    maps) must go through this lens (:mod:`granlab.core.imaging.pointmode`); the
    coordinates a stage returns are mapped back for it.
    """

    frame: int
    image: np.ndarray | None = None
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    source: str = ""
    lens: Any = None

    def channel(self, name: str) -> np.ndarray:
        """(H, W) float32 channel ``red``/``green``/``blue`` or ``gray`` (mean)."""
        if self.image is None:
            raise ValueError("this frame carries no image")
        if name == "gray":
            return self.image.mean(axis=2)
        return self.image[:, :, _CHANNEL_INDEX[name]]


class FrameSource(abc.ABC):
    """A lazily read sequence of frames (what an image reader opens)."""

    path: Path

    @abc.abstractmethod
    def __len__(self) -> int:
        """Number of frames."""

    @abc.abstractmethod
    def read(self, index: int) -> np.ndarray:
        """Frame ``index`` as (H, W, 3) uint8 or uint16 RGB; DataError if undecodable."""

    def label(self, index: int) -> str:
        """File (and page) of frame ``index``, for error messages."""
        return f"{self.path}[{index}]"

    def reference(self) -> tuple[tuple[int, ...], str]:
        """(shape, dtype) of frame 0 as :meth:`read` returns it: every frame of the
        source must match (checked by the core for each frame it reads). Computed once
        per source object; a reader may override it with a header-only answer."""
        ref = self.__dict__.get("_reference")
        if ref is None:
            first = np.asarray(self.read(0))
            ref = self.__dict__["_reference"] = (tuple(first.shape), str(first.dtype))
        return ref

    def close(self) -> None:  # noqa: B027 - optional hook, nothing to release by default
        pass


@dataclass
class CalibrationInputs:
    """What a :class:`CameraCalibration` may use: the experiment's raw frames (no lens
    correction applied), ``image(index)``, raw frame ``index`` as the (H, W, 3) float32
    image stages see (flat field applied, no lens), and ``detect(index)``, the
    configured detector's ``particles`` rows of it (``x_px``, ``y_px``, ``radius_px``)."""

    source: FrameSource | None
    image: Callable[[int], np.ndarray] | None = None
    detect: Callable[[int], pd.DataFrame] | None = None
