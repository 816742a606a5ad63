"""Points mode of the camera block (``camera.apply: points``, docs/camera.md).

In points mode no frame is remapped: a per-frame stage that reads pixels gets the raw
frame (dark frame, flat field and channel registration applied, the lens not) and its
tables with the pixel columns moved onto the raw frame; the coordinate columns of what
it returns are moved back, so that every stored table stays in undistorted cell
coordinates, as in frames mode. :func:`granlab.core.engine.chunks.frame_data` calls
:func:`tables_to_raw`, the chunk loop :func:`output_from_raw`.

The mapping, for a lens ``D`` (:func:`granlab.core.imaging.camera.distort_points`) with
Jacobian ``J`` at the undistorted position ``u`` (``m = sqrt(|det J|)``, the local
magnification of the lens):

- ``particles`` / ``trajectories`` rows: ``(x_px, y_px) -> D(u)``, ``radius_px -> m radius_px``
  on the way in; the inverse (:func:`granlab.core.imaging.camera.undistort_points`,
  ``radius_px / m``, ``x, y`` moved by the same pixel step, ``r, theta`` recomputed) on
  the way out. Cell-frame columns in metres stay as they are on the way in.
- ``contacts`` rows: a rim direction ``beta`` seen on the raw frame is mapped through
  ``J^-1`` at the disk, the contact point ``x_c, y_c`` redone from the disk's cell
  position and radius, and the forces (``f``, ``f_n``, ``f_t`` and their standard
  errors) divided by ``m``: a solver measures a force in units of
  ``f_sigma x pixel size`` from a disk whose fringes the lens magnified by ``m``.
- cell geometry in pixels (wall circles, ring maps): :func:`raw_walls` and
  :func:`raw_label_map`.

What the mapping cannot undo is the lens's anisotropy: ``J`` stretches the radial
direction by ``1 + 3 k1 rho^2`` and the tangential one by ``1 + k1 rho^2``, so a round
disk is a slight ellipse on the raw frame (``2 |k1| rho^2``, 2 % at the edge of a 1 %
lens); docs/camera.md gives what that does to forces.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import pandas as pd

from granlab.core.imaging.camera import LensModel, distort_points, distortion_maps, undistort_points
from granlab.core.imaging.correction import lens_of
from granlab.core.imaging.geometry import fit_circle, to_polar
from granlab.core.slip.walls import wall_at_radius

__all__ = ["points_lens", "lens_jacobian", "local_scale", "tables_to_raw",
           "output_from_raw", "raw_walls", "raw_label_map", "raw_mask"]

_FORCE_COLUMNS = ("f", "f_n", "f_t", "f_side", "f_n_sem", "f_t_sem")


def points_lens(experiment: Any) -> LensModel | None:
    """The experiment's lens when its camera block asks for points mode (and the lens
    distorts at all), else None (frames mode, no lens, or no camera block)."""
    block = getattr(experiment, "camera", None)
    if block is None or block.apply != "points":
        return None
    lens = lens_of(block, experiment)
    return None if lens is None or lens.is_identity else lens


def lens_jacobian(lens: LensModel, x_px: np.ndarray, y_px: np.ndarray,
                  step_px: float = 0.5) -> np.ndarray:
    """(n, 2, 2) Jacobian ``d(raw)/d(undistorted)`` of the lens at undistorted pixel
    positions (n,), by central differences of ``step_px``; rows (x, y), columns (x, y)."""
    x, y = np.asarray(x_px, float), np.asarray(y_px, float)
    jac = np.empty((x.size, 2, 2))
    for k, (dx, dy) in enumerate(((step_px, 0.0), (0.0, step_px))):
        xp, yp = distort_points(lens, x + dx, y + dy)
        xm, ym = distort_points(lens, x - dx, y - dy)
        jac[:, 0, k] = (xp - xm) / (2 * step_px)
        jac[:, 1, k] = (yp - ym) / (2 * step_px)
    return jac


def local_scale(lens: LensModel, x_px: np.ndarray, y_px: np.ndarray) -> np.ndarray:
    """(n,) local magnification ``sqrt(|det J|)`` of the lens at undistorted positions."""
    jac = lens_jacobian(lens, x_px, y_px)
    return np.sqrt(np.abs(np.linalg.det(jac)))


def _disk_rows_to_raw(df: pd.DataFrame, lens: LensModel) -> pd.DataFrame:
    x, y = df["x_px"].to_numpy(float), df["y_px"].to_numpy(float)
    xd, yd = distort_points(lens, x, y)
    out = df.assign(x_px=xd, y_px=yd)
    if "radius_px" in df.columns:
        out["radius_px"] = df["radius_px"].to_numpy(float) * local_scale(lens, x, y)
    return out


def tables_to_raw(tables: dict[str, pd.DataFrame], lens: LensModel
                  ) -> dict[str, pd.DataFrame]:
    """One frame's input tables with their pixel columns on the raw frame: every table
    with ``x_px``/``y_px`` columns (particles, trajectories) is moved; others as they are."""
    return {name: _disk_rows_to_raw(df, lens) if {"x_px", "y_px"} <= set(df.columns)
            and len(df) else df for name, df in tables.items()}


def _disk_rows_from_raw(df: pd.DataFrame, lens: LensModel, s: float) -> pd.DataFrame:
    xd, yd = df["x_px"].to_numpy(float), df["y_px"].to_numpy(float)
    ux, uy = undistort_points(lens, xd, yd)
    out = df.assign(x_px=ux, y_px=uy)
    scale = local_scale(lens, ux, uy)
    for col in ("radius_px", "radius"):
        if col in df.columns:
            out[col] = df[col].to_numpy(float) / scale
    if {"x", "y"} <= set(df.columns):  # the cell frame is affine in pixels (y up)
        out["x"] = df["x"].to_numpy(float) + (ux - xd) * s
        out["y"] = df["y"].to_numpy(float) - (uy - yd) * s
        r, th = to_polar(out["x"].to_numpy(), out["y"].to_numpy())
        if "r" in df.columns:
            out["r"] = r
        if "theta" in df.columns:
            out["theta"] = th
    return out


def _contacts_from_raw(df: pd.DataFrame, disks: pd.DataFrame | None, lens: LensModel,
                       experiment: Any) -> pd.DataFrame:
    if disks is None or not len(disks) or "particle" not in disks.columns:
        return df
    s = experiment.optics.pixel_size_m
    row = pd.Series(np.arange(len(disks)), index=disks["particle"].to_numpy())
    k = row.reindex(df["i"].to_numpy()).to_numpy()
    ok = np.isfinite(k)
    k = np.where(ok, k, 0).astype(int)
    x0, y0, _, _ = experiment.cell_coordinates(np.zeros(1), np.zeros(1))
    xi, yi = disks["x"].to_numpy(float)[k], disks["y"].to_numpy(float)[k]
    ux, uy = (xi - x0[0]) / s, -(yi - y0[0]) / s  # undistorted pixels of disk i
    jac = lens_jacobian(lens, ux, uy)
    beta = df["beta"].to_numpy(float)
    d_raw = np.stack([np.cos(beta), -np.sin(beta)], axis=1)  # image axes, rows down
    d_und = np.linalg.solve(jac, d_raw[:, :, None])[:, :, 0]
    new_beta = np.where(ok, np.arctan2(-d_und[:, 1], d_und[:, 0]), beta)
    out = df.assign(beta=new_beta)
    rad = disks["radius"].to_numpy(float)[k] if "radius" in disks.columns else None
    if rad is not None:
        out["x_c"] = np.where(ok, xi + rad * np.cos(new_beta), df["x_c"].to_numpy(float))
        out["y_c"] = np.where(ok, yi + rad * np.sin(new_beta), df["y_c"].to_numpy(float))
    scale = np.where(ok, np.sqrt(np.abs(np.linalg.det(jac))), 1.0)
    for col in _FORCE_COLUMNS:
        if col in df.columns:
            out[col] = df[col].to_numpy(float) / scale
    return out


def output_from_raw(part: pd.DataFrame, inputs: dict[str, pd.DataFrame], lens: LensModel,
                    experiment: Any) -> pd.DataFrame:
    """A stage's rows for one raw frame, moved back into undistorted coordinates.

    Parameters
    ----------
    part
        What ``process_frame`` returned: rows with ``x_px``/``y_px`` (particles) are
        undistorted, rows with ``beta``/``x_c``/``y_c`` (contacts) have their rim angle,
        contact point and forces mapped (see the module docstring); others unchanged.
    inputs
        The frame's input tables as the stage got them; contacts are matched to
        ``inputs["trajectories"]`` by ``i`` = ``particle`` (undistorted cell positions).
    """
    if part is None or not len(part):
        return part
    cols = set(part.columns)
    if {"x_px", "y_px"} <= cols:
        return _disk_rows_from_raw(part, lens, experiment.optics.pixel_size_m)
    if {"beta", "x_c", "y_c", "i"} <= cols:
        return _contacts_from_raw(part, inputs.get("trajectories"), lens, experiment)
    return part


def raw_walls(geometry: dict, lens: LensModel | None) -> dict:
    """An annulus wall geometry (``centre_px``, ``inner_radius_px``, ``outer_radius_px``,
    undistorted pixels) as the raw frame shows it: the circles fitted to the distorted
    walls (a radial lens centred on the cell keeps them circles). Unchanged for no lens
    or another geometry kind. Catalogue wall outlines (``inner_wall``/``outer_wall``,
    :func:`granlab.core.slip.walls.wall_at_radius`) are moved to the raw radii too."""
    if lens is None or geometry.get("kind") != "annulus":
        return geometry
    cx, cy = geometry["centre_px"]
    phi = np.linspace(0.0, 2 * np.pi, 720, endpoint=False)
    fits = []
    for key in ("inner_radius_px", "outer_radius_px"):
        r = float(geometry[key])
        fits.append(fit_circle(*distort_points(lens, cx + r * np.cos(phi),
                                               cy + r * np.sin(phi))))
    centre = (0.5 * (fits[0][0] + fits[1][0]), 0.5 * (fits[0][1] + fits[1][1]))
    out = dict(geometry, centre_px=centre, inner_radius_px=fits[0][2],
               outer_radius_px=fits[1][2])
    for key, (_, _, r_px) in zip(("inner_wall", "outer_wall"), fits):
        if out.get(key) is not None and out.get("pixel_size_m"):
            out[key] = wall_at_radius(out[key], r_px * out["pixel_size_m"])
    return out


def raw_label_map(labels: np.ndarray, row0: int, col0: int, shape: tuple[int, int],
                  lens: LensModel) -> tuple[np.ndarray, int, int]:
    """A label map (h, w) int16 (-1: none) placed at (row0, col0) of an undistorted
    frame of ``shape`` (H, W), resampled onto the raw frame (each raw pixel takes the
    label of the undistorted position it sees, nearest); returns (map, row0, col0) of
    the raw map's bounding box of labelled pixels."""
    h, w = shape
    full = np.full((h, w), -1, np.int16)
    full[row0:row0 + labels.shape[0], col0:col0 + labels.shape[1]] = labels
    mx, my = distortion_maps(lens, (w, h))
    raw = cv2.remap(full, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=-1)
    rows, cols = np.flatnonzero((raw >= 0).any(axis=1)), np.flatnonzero((raw >= 0).any(axis=0))
    if not rows.size:
        return raw[:0, :0], 0, 0
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    return np.ascontiguousarray(raw[r0:r1, c0:c1]), int(r0), int(c0)


def raw_mask(mask: np.ndarray, lens: LensModel) -> np.ndarray:
    """An (H, W) bool mask of the undistorted frame as the lens images it on the raw
    frame (each raw pixel takes the value at the undistorted position it sees)."""
    h, w = mask.shape
    mx, my = distortion_maps(lens, (w, h))
    return cv2.remap(mask.astype(np.uint8), mx, my, cv2.INTER_NEAREST,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
