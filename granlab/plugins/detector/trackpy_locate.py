"""The ``trackpy-locate`` detector: trackpy.locate as the peer of ``hough``."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from granlab.core.experiment import Experiment
from granlab.core.options import option
from granlab.core.stages import Detector, FrameData, StageContext

from .hough import cell_mask, class_radii_px, classify, fit_centre_conclude, particles_table


class TrackpyLocateDetector(Detector):
    """trackpy's Crocker–Grier feature finder (``trackpy.locate``) on the particle channel.

    The feature diameter is the odd integer nearest ``diameter_factor`` × the smallest
    class diameter; the radius is ``√2 × size`` (trackpy's radius of gyration of a
    uniform disk is R/√2); size classes by the nearest class radius.
    """

    name = "trackpy-locate"
    version = "1"
    lens_aware = True  # camera.apply: points (cell mask through FrameData.lens)
    description = "trackpy.locate (Crocker–Grier centroids) as a peer detector"

    class Options(Detector.Options):
        diameter_factor: float = option(
            0.9, "trackpy feature diameter as a fraction of the smallest disk diameter",
            gt=0.1, le=2)
        separation_factor: float = option(
            0.9, "minimum separation as a fraction of the smallest disk diameter", gt=0)
        minmass_fraction: float = option(
            0.2, "minmass as a fraction of the median feature mass", ge=0, lt=1)
        preprocess: bool = option(False, "trackpy band-pass preprocessing")
        blur_fraction: float = option(
            0.3, "Gaussian blur (std, fraction of the smallest radius) applied first so a "
            "flat-topped disk becomes a peaked blob trackpy can centre (0: none)", ge=0)
        class_tolerance: float = option(0.35, "relative radius tolerance of a class", gt=0)

    def detect_arrays(self, channel: np.ndarray, experiment: Experiment, lens: Any = None
                      ) -> dict[str, np.ndarray]:
        """Array-level detection on one (H, W) float channel (``lens``: a raw frame)."""
        import trackpy as tp

        o = self.options
        radii = class_radii_px(experiment)
        diam = int(round(2 * radii.min() * o.diameter_factor)) | 1
        img = channel.astype(np.float32)
        if o.blur_fraction > 0:
            import cv2

            img = cv2.GaussianBlur(img, (0, 0), o.blur_fraction * radii.min())
        img = img.astype(np.float64)
        mask = cell_mask(channel.shape, experiment, lens)
        if mask is not None:
            img = np.where(mask, img, 0.0)
        f = tp.locate(img, diam, separation=o.separation_factor * 2 * radii.min(),
                      preprocess=o.preprocess, characterize=True, engine="numba")
        if len(f) and o.minmass_fraction > 0:
            f = f[f["mass"] >= o.minmass_fraction * f["mass"].median()]
        r = f["size"].to_numpy(float) * np.sqrt(2.0)
        cls, _ = classify(r, radii, o.class_tolerance)
        return {"x_px": f["x"].to_numpy(float), "y_px": f["y"].to_numpy(float),
                "radius_px": r, "size_class": cls, "score": f["mass"].to_numpy(float)}

    def process_frame(self, frame: FrameData, ctx: StageContext) -> pd.DataFrame:
        d = self.detect_arrays(frame.channel(ctx.experiment.optics.particle_channel),
                               ctx.experiment, frame.lens)
        return particles_table(frame.frame, d["x_px"], d["y_px"], d["radius_px"],
                               d["size_class"], d["score"], ctx.experiment, "detection",
                               self.name)

    def conclude(self, table: pd.DataFrame, ctx: StageContext) -> pd.DataFrame:
        return fit_centre_conclude(table, ctx.experiment)
