"""The ``hough`` detector: OpenCV Hough circles per size class + sub-pixel refinement."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from granlab.core.errors import ConfigError
from granlab.core.experiment import Experiment
from granlab.core.imaging.pointmode import raw_mask
from granlab.core.kinematics.profile import apply_geometry_fit
from granlab.core.options import option
from granlab.core.schemas import validate_table
from granlab.core.slip.walls import get_wall
from granlab.core.stages import Detector, FrameData, StageContext

from . import kernels as K


def class_radii_px(experiment: Experiment) -> np.ndarray:
    return 0.5 * np.asarray(experiment.particles.diameters_m) / experiment.optics.pixel_size_m


_MASKS: dict = {}


def cell_mask(shape: tuple[int, int], experiment: Experiment, lens: Any = None
              ) -> np.ndarray | None:
    """Pixels inside the cell (annulus/box), or None (geometry none or centre to fit);
    ``lens`` (a raw frame, ``camera.apply: points``): the cell as the lens images it.

    Masks are cached by shape, geometry and lens (a pure function of them)."""
    key = (tuple(shape), experiment.geometry.model_dump_json(), experiment.optics.pixel_size_m,
           lens.model_dump_json() if lens is not None else None)
    if key not in _MASKS:
        if len(_MASKS) > 8:
            _MASKS.clear()
        mask = _cell_mask(shape, experiment)
        _MASKS[key] = raw_mask(mask, lens) if mask is not None and lens is not None else mask
    return _MASKS[key]


def wall_reach_m(wall_name: str | None) -> float:
    """How far a wall's cavities reach beyond its nominal radius (m): the depth of its
    features when they are innies (disks sit in the holes), else 0."""
    if not wall_name:
        return 0.0
    try:
        feature = get_wall(wall_name).feature
    except ConfigError:
        return 0.0
    return feature.depth_m if feature.kind == "innies" else 0.0


def _cell_mask(shape: tuple[int, int], experiment: Experiment) -> np.ndarray | None:
    geo = experiment.geometry
    s = experiment.optics.pixel_size_m
    if geo.kind == "annulus" and geo.centre_px != "fit":
        # the granular layer reaches into the cavities of innie walls (S.I. holes):
        # a mask at the nominal radii cuts those disks off
        r_in = geo.inner_radius_m - wall_reach_m(geo.inner_wall)
        r_out = geo.outer_radius_m + wall_reach_m(geo.outer_wall)
        return K.annulus_mask(shape, experiment.centre_px(), r_in / s, r_out / s)
    if geo.kind == "box" and geo.box_walls not in (None, "fit"):
        b = geo.box_walls
        return K.box_mask(shape, b.left_px, b.right_px, b.top_px, b.bottom_px)
    return None


def hough_ranges(radii_px: np.ndarray, tolerance: float, per_class: bool
                 ) -> list[tuple[float, float]]:
    """Radius ranges (px) of the Hough calls: each class radius ± ``tolerance``
    (relative), overlapping ranges merged into one call; one range over all radii when
    ``per_class`` is False. Each call costs a Canny and gradient pass over the image, and
    the refinement finds a seed's radius (hence its class) by itself."""
    r = np.sort(np.asarray(radii_px, float))
    spans = [(v * (1 - tolerance), v * (1 + tolerance)) for v in r]
    if not per_class:
        return [(spans[0][0], spans[-1][1])]
    out = [spans[0]]
    for lo, hi in spans[1:]:
        if lo <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], hi))
        else:
            out.append((lo, hi))
    return out


def classify(radius_px: np.ndarray, radii_px: np.ndarray, tolerance: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """(size class, accepted) from the nearest class radius within ``tolerance``."""
    rel = np.abs(radius_px[:, None] / radii_px[None, :] - 1.0)
    cls = np.argmin(rel, axis=1)
    return cls, rel[np.arange(len(cls)), cls] <= tolerance


def particles_table(frame: int, x_px, y_px, radius_px, size_class, score,
                    experiment: Experiment, stage: str, plugin: str) -> pd.DataFrame:
    exp = experiment
    if exp.geometry.kind == "annulus" and exp.geometry.centre_px == "fit":
        exp = exp.with_centre((0.0, 0.0))  # provisional; conclude() fits the centre
    x, y, r, th = exp.cell_coordinates(np.asarray(x_px), np.asarray(y_px))
    df = pd.DataFrame({
        "frame": np.full(len(x), frame, np.int64), "particle": np.full(len(x), -1, np.int64),
        "x_px": x_px, "y_px": y_px, "radius_px": radius_px, "x": x, "y": y, "r": r,
        "theta": th, "radius": np.asarray(radius_px) * experiment.optics.pixel_size_m,
        "size_class": np.asarray(size_class, np.int64), "score": score,
    })
    return validate_table(df, "particles", stage=stage, plugin=plugin)


def fit_centre_conclude(table: pd.DataFrame, experiment: Experiment) -> pd.DataFrame:
    """For ``centre_px: fit``: fit the annulus to all detections and redo cell coords."""
    geo = experiment.geometry
    if geo.kind != "annulus" or geo.centre_px != "fit" or len(table) < 6:
        return table
    from granlab.plugins.reader.annulus_fit import fit_annulus

    fit = fit_annulus(table["x_px"], table["y_px"], table["radius_px"])
    s = experiment.optics.pixel_size_m
    fit.update(inner_radius_m=fit["inner_radius_px"] * s,
               outer_radius_m=fit["outer_radius_px"] * s, source="detector")
    exp = apply_geometry_fit(experiment, fit)
    x, y, r, th = exp.cell_coordinates(table["x_px"].to_numpy(), table["y_px"].to_numpy())
    out = table.assign(x=x, y=y, r=r, theta=th)
    out.attrs["geometry_fit"] = fit
    return out


class HoughDetector(Detector):
    """Hough circles per size class on the particle channel, masked to the cell, then
    ray edge-profile refinement of centre and radius, duplicate suppression and size
    classification (see docs/stages/detector.md)."""

    name = "hough"
    version = "2"
    lens_aware = True  # camera.apply: points (cell mask through FrameData.lens)
    description = "OpenCV Hough circles per size class + sub-pixel edge refinement"

    class Options(Detector.Options):
        hough_radius_px: float = option(
            12.0, "the image is resized for the Hough transform so that the smallest disk "
            "radius is at most this (speed); refinement always uses full resolution",
            unit="px", gt=4)
        radius_tolerance: float = option(
            0.15, "Hough radius search range around each class radius (relative)", gt=0, lt=1)
        canny_high: float = option(60.0, "upper Canny threshold of the Hough transform "
                                   "(channel stretched to 0..255)", gt=0)
        accumulator: float = option(
            0.3, "Hough accumulator threshold as a fraction of the rim length 2πr of the "
            "Hough image", gt=0, le=1)
        per_class: bool = option(True, "one Hough pass per size class, classes whose radius "
                                 "ranges overlap sharing one (False: one pass over all "
                                 "radii)")
        n_rays: int = option(32, "rays of the edge-profile refinement", ge=12)
        refine_iterations: int = option(2, "refinement iterations (0: raw Hough)", ge=0)
        min_quality: float = option(0.4, "minimum fraction of rays with a consistent edge",
                                    ge=0, le=1)
        class_tolerance: float = option(0.12, "refined radius must be within this relative "
                                        "distance of a class radius", gt=0)
        duplicate_overlap: float = option(0.5, "centres closer than this × the smaller "
                                          "radius are duplicates", gt=0, le=2)
        second_pass: bool = option(True, "run Hough again with the found disks painted out "
                                   "(finds disks pressed into their neighbours)")
        second_pass_accumulator: float = option(
            0.2, "accumulator threshold of the second pass (fraction of 2πr)", gt=0, le=1)

    def detect_arrays(self, channel: np.ndarray, experiment: Experiment, lens: Any = None
                      ) -> dict[str, np.ndarray]:
        """Array-level detection on one (H, W) float particle channel (px outputs;
        ``lens``: the channel is a raw frame, see :func:`cell_mask`).

        A second Hough pass runs on the image with the disks of the first pass painted
        out (option ``second_pass``): disks pressed into their neighbours lose part of
        their rim to the merged edges and are missed by one pass over the full image.
        """
        o = self.options
        radii = class_radii_px(experiment)
        # one contiguous copy of a channel view serves both passes' refinement
        channel = np.ascontiguousarray(channel, np.float32)
        mask = cell_mask(channel.shape, experiment, lens)
        scale = K.hough_scale(float(radii.min()), o.hough_radius_px)
        small = K.downscale(K.to_uint8(channel, mask), scale)  # one resize serves both passes
        first = self._one_pass(small, scale, channel, radii, mask, o.accumulator)
        if not o.second_pass or not len(first["x_px"]):
            return first
        painted = K.paint_out(small, first["x_px"], first["y_px"], first["radius_px"], scale)
        second = self._one_pass(painted, scale, channel, radii, mask,
                                o.second_pass_accumulator)
        both = {k: np.concatenate([first[k], second[k]]) for k in first}
        # first-pass disks win any overlap with a second-pass one
        prio = np.concatenate([np.full(len(first["x_px"]), 2.0), np.ones(len(second["x_px"]))])
        keep = K.suppress_duplicates(both["x_px"], both["y_px"], both["radius_px"],
                                     prio + both["score"] * 1e-3, o.duplicate_overlap)
        return {k: v[keep] for k, v in both.items()}

    def _one_pass(self, small8: np.ndarray, scale: float, channel: np.ndarray,
                  radii: np.ndarray, mask: np.ndarray | None, accumulator: float
                  ) -> dict[str, np.ndarray]:
        o = self.options
        bounds = hough_ranges(radii, o.radius_tolerance, o.per_class)
        im = K.hough_image(small8)  # one blur serves every size class
        cands = [K.hough_circles(im, lo, hi, 0.7 * lo, o.canny_high,
                                 accumulator * 2 * np.pi * lo * scale, scale)
                 for lo, hi in bounds]
        c = np.concatenate(cands) if cands else np.empty((0, 4))
        if len(cands) > 1 and len(c):
            # passes of neighbouring classes find the same disks: keep one seed per disk
            # (the refinement finds the radius, hence the class, by itself)
            seed = K.suppress_duplicates(c[:, 0], c[:, 1], np.full(len(c), radii.min()),
                                         -c[:, 3], o.duplicate_overlap)
            c = c[seed]
        # seeds in raster order: the refinement's samples then walk the image in order
        c = c[np.lexsort((c[:, 0], np.round(c[:, 1] / (4 * radii.min()))))]
        if o.refine_iterations > 0 and len(c):
            ref = K.refine_circles(channel, c[:, 0], c[:, 1], c[:, 2], n_rays=o.n_rays,
                                   iterations=o.refine_iterations)
            x, y, r, q = ref["x"], ref["y"], ref["r"], ref["quality"]
        else:
            x, y, r, q = c[:, 0], c[:, 1], c[:, 2], np.ones(len(c))
        cls, ok = classify(r, radii, o.class_tolerance)
        ok &= q >= o.min_quality
        if mask is not None:
            xi = np.clip(np.round(x).astype(int), 0, channel.shape[1] - 1)
            yi = np.clip(np.round(y).astype(int), 0, channel.shape[0] - 1)
            ok &= mask[yi, xi]
        idx = np.flatnonzero(ok)
        keep = idx[K.suppress_duplicates(x[idx], y[idx], r[idx], q[idx],
                                         o.duplicate_overlap)]
        return {"x_px": x[keep], "y_px": y[keep], "radius_px": r[keep],
                "size_class": cls[keep], "score": q[keep]}

    def process_frame(self, frame: FrameData, ctx: StageContext) -> pd.DataFrame:
        ch = frame.channel(ctx.experiment.optics.particle_channel)
        d = self.detect_arrays(ch, ctx.experiment, frame.lens)
        return particles_table(frame.frame, d["x_px"], d["y_px"], d["radius_px"],
                               d["size_class"], d["score"], ctx.experiment, "detection",
                               self.name)

    def conclude(self, table: pd.DataFrame, ctx: StageContext) -> pd.DataFrame:
        return fit_centre_conclude(table, ctx.experiment)
