"""Camera lens model: distortion of points, undistortion maps of images (docs/camera.md).

The lens is OpenCV's pinhole + Brown–Conrady model. A point at undistorted pixel
position ``u`` has normalised coordinates ``x = (u_x - c_x)/f_x``, ``y = (u_y - c_y)/f_y``
and is imaged at ``x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)``
(``y_d`` likewise, ``r² = x² + y²``), back in pixels ``u_d = c + f x_d``. The
undistorted image uses the same camera matrix, so the pixel size at the principal
point (``optics.pixel_size_m``) is that of the corrected frame everywhere.

The ``camera`` block of ``experiment.yaml`` (:class:`CameraBlock`) names the lens, a
flat field and dark frame and the fringe-channel registration; :func:`correct_frame`
applies all of them to one raw frame.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from granlab.core.errors import ConfigError, DataError

__all__ = ["CameraBlock", "LensModel", "distort_points", "undistort_points",
           "undistortion_maps", "distortion_maps", "undistort_image", "radial_lens",
           "edge_distortion", "load_lens", "save_lens"]


class LensModel(BaseModel):
    """Camera matrix and distortion coefficients (OpenCV convention), in pixels."""

    model_config = ConfigDict(extra="forbid")

    size_px: tuple[int, int] = Field(description="image (width, height), px")
    focal_px: tuple[float, float] = Field(description="(f_x, f_y), px")
    centre_px: tuple[float, float] = Field(description="principal point (c_x, c_y), px")
    dist: tuple[float, float, float, float, float] = Field(
        (0.0, 0.0, 0.0, 0.0, 0.0), description="(k1, k2, p1, p2, k3)")
    source: str = Field("", description="how it was obtained (checkerboard, cell, twin)")
    rms_px: float | None = Field(None, description="rms residual of the calibration, px")

    @property
    def matrix(self) -> np.ndarray:
        (fx, fy), (cx, cy) = self.focal_px, self.centre_px
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def coefficients(self) -> np.ndarray:
        return np.asarray(self.dist, float)

    @property
    def is_identity(self) -> bool:
        return not np.any(self.coefficients)


class CameraBlock(BaseModel):
    """``camera:`` of experiment.yaml; file paths are relative to the experiment."""

    model_config = ConfigDict(extra="forbid")

    lens: LensModel | str | None = Field(
        None, description="lens model, inline or a JSON file (granlab calibrate-camera)")
    flat: str | None = Field(None, description="flat-field image (per channel), relative")
    dark: str | None = Field(None, description="dark-frame image, relative")
    fringe_shift_px: tuple[float, float] = Field(
        (0.0, 0.0), description="(dx, dy) of the fringe channel relative to the particle "
        "channel, px (the correction shifts it back)")
    fringe_scale: float = Field(1.0, gt=0, description="magnification of the fringe "
                                "channel relative to the particle channel, about the centre")
    apply: Literal["frames", "points"] = Field(
        "points", description="how the lens is undone: frames (every frame remapped before "
        "the stages see it) or points (stages see the raw frame; disk positions, radii, "
        "rim angles and forces are mapped between raw and undistorted pixels)")

    def files(self) -> list[str]:
        """The relative paths this block reads (hashed into the experiment's key)."""
        return [p for p in (self.lens, self.flat, self.dark) if isinstance(p, str)]


def radial_lens(size_px: tuple[int, int], k1: float, k2: float = 0.0,
                centre_px: tuple[float, float] | None = None, source: str = "") -> LensModel:
    """A purely radial lens with ``f = max(W, H)/2``: normalised radius 1 at the
    middle of the frame's longer edge, so ``k1 + k2`` is the relative radial
    displacement there (``-0.01``: 1 % barrel distortion at the edge)."""
    w, h = int(size_px[0]), int(size_px[1])
    f = 0.5 * max(w, h)
    c = centre_px if centre_px is not None else (0.5 * (w - 1), 0.5 * (h - 1))
    return LensModel(size_px=(w, h), focal_px=(f, f), centre_px=(float(c[0]), float(c[1])),
                     dist=(float(k1), float(k2), 0.0, 0.0, 0.0), source=source)


def _normalised(lens: LensModel, x_px: np.ndarray, y_px: np.ndarray):
    (fx, fy), (cx, cy) = lens.focal_px, lens.centre_px
    return (np.asarray(x_px, float) - cx) / fx, (np.asarray(y_px, float) - cy) / fy


def _apply(lens: LensModel, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k1, k2, p1, p2, k3 = lens.dist
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def distort_points(lens: LensModel, x_px: np.ndarray, y_px: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Where the lens images undistorted pixel positions: arrays (n,) px → (n,) px."""
    x, y = _normalised(lens, x_px, y_px)
    xd, yd = _apply(lens, x, y)
    (fx, fy), (cx, cy) = lens.focal_px, lens.centre_px
    return cx + fx * xd, cy + fy * yd


def undistort_points(lens: LensModel, x_px: np.ndarray, y_px: np.ndarray,
                     iterations: int = 30, tol_px: float = 1e-6
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`distort_points` by fixed-point iteration: distorted positions
    (n,) px → undistorted (n,) px (converges for any lens that keeps the frame
    one-to-one; ``tol_px`` is the largest remaining step)."""
    xd, yd = _normalised(lens, x_px, y_px)
    x, y = xd.copy(), yd.copy()
    tol = tol_px / max(lens.focal_px)
    for _ in range(iterations):
        ex, ey = _apply(lens, x, y)
        dx, dy = xd - ex, yd - ey
        x, y = x + dx, y + dy
        if np.max(np.abs(dx), initial=0.0) < tol and np.max(np.abs(dy), initial=0.0) < tol:
            break
    (fx, fy), (cx, cy) = lens.focal_px, lens.centre_px
    return cx + fx * x, cy + fy * y


_MAPS: dict = {}


def _cached(key: tuple, make):
    if key not in _MAPS:
        if len(_MAPS) > 6:
            _MAPS.clear()
        _MAPS[key] = make()
    return _MAPS[key]


def undistortion_maps(lens: LensModel, size_px: tuple[int, int] | None = None):
    """Fixed-point ``cv2.remap`` maps (CV_16SC2 + CV_16UC1) from the raw frame to the
    undistorted one, computed once per lens and frame size (width, height)."""
    size = tuple(size_px or lens.size_px)

    def make():
        return cv2.initUndistortRectifyMap(lens.matrix, lens.coefficients, None, lens.matrix,
                                           size, cv2.CV_16SC2)
    return _cached(("undistort", lens.model_dump_json(), size), make)


def distortion_maps(lens: LensModel, size_px: tuple[int, int] | None = None):
    """float32 maps (map_x, map_y) (H, W) that render an undistorted image through the
    lens: each raw pixel samples the undistorted position it sees (digital twin)."""
    size = tuple(size_px or lens.size_px)

    def make():
        w, h = size
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
        ux, uy = undistort_points(lens, xx.ravel(), yy.ravel())
        return ux.reshape(h, w).astype(np.float32), uy.reshape(h, w).astype(np.float32)
    return _cached(("distort", lens.model_dump_json(), size), make)


def undistort_image(image: np.ndarray, lens: LensModel) -> np.ndarray:
    """The undistorted frame, (H, W[, C]) of the same dtype (bilinear, black outside)."""
    h, w = image.shape[:2]
    m1, m2 = undistortion_maps(lens, (w, h))
    return cv2.remap(image, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def edge_distortion(lens: LensModel) -> float:
    """Relative radial displacement half the frame's longer side away from the
    principal point, along that side (the middle of the edge for a centred lens;
    negative: barrel)."""
    w, h = lens.size_px
    c = np.array(lens.centre_px)
    p = c + (np.array([0.5 * w, 0.0]) if w >= h else np.array([0.0, 0.5 * h]))
    xd, yd = distort_points(lens, np.array([p[0]]), np.array([p[1]]))
    return float(np.hypot(xd[0] - c[0], yd[0] - c[1]) / np.hypot(*(p - c)) - 1.0)


def save_lens(lens: LensModel, path: str | Path) -> Path:
    """Write the lens model as JSON (what ``camera.lens`` of experiment.yaml names)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(lens.model_dump(mode="json"), indent=1))
    return p


def load_lens(path: str | Path) -> LensModel:
    """Read a lens JSON; ConfigError naming the file and field when it is invalid."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"lens file not found: {p}", path=str(p), field="camera.lens") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"cannot read lens file: {exc}", path=str(p),
                          field="camera.lens") from None
    try:
        return LensModel.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(x) for x in err["loc"])
        raise ConfigError(f"{loc}: {err['msg']}", path=str(p), field=f"camera.lens.{loc}") from None


def check_size(lens: LensModel, image: np.ndarray) -> None:
    """DataError unless the frame has the lens's calibrated size."""
    h, w = image.shape[:2]
    if (w, h) != tuple(lens.size_px):
        raise DataError(f"frame is {w}x{h} px but the lens was calibrated for "
                        f"{lens.size_px[0]}x{lens.size_px[1]} px", field="camera.lens")

