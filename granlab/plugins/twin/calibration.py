"""Calibration images: single disks of each size under known diametric loads.

``granlab synth --calibration OUT`` writes an experiment (geometry ``none``) whose
frame k shows one disk under a diametric pair of forces of known magnitude, rendered
exactly like the shear frames (same look, leaks, blur and noise), and the truth
``truth/loads.parquet`` (frame, size_class, diameter_m, radius_px, x_px, y_px,
force_n, beta_rad) plus the ``truth/contacts.parquet`` rows of the loads.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from granlab.core.experiment import (
    Experiment,
    Frames,
    Geometry,
    Optics,
    Particles,
    Timing,
    save_experiment,
)
from granlab.core.slip.walls import PAPER_DIAMETERS_M, PAPER_FRACTIONS

from .cell import DENSITY_KG_M3, THICKNESS_M
from .render import RenderOptions, render_frame
from .synth import F_SIGMA_N_PER_M
from .writer import write_parquet


def calibration_loads(n_forces: int = 12, f_min: float = 0.05, f_max: float = 2.0) -> np.ndarray:
    """Log-spaced diametric loads (N) of the calibration set."""
    return np.geomspace(f_min, f_max, n_forces)


def synth_calibration(out_dir: str | Path, px_per_d: float = 50.0, seed: int = 0,
                      n_forces: int = 12, f_min: float = 0.05, f_max: float = 2.0,
                      render: RenderOptions | None = None) -> Path:
    """Write the calibration experiment; returns its directory."""
    out = Path(out_dir)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    (out / "truth").mkdir(parents=True, exist_ok=True)
    opts = render or RenderOptions(f_sigma_n_per_m=F_SIGMA_N_PER_M)
    d_mean = float(np.mean(PAPER_DIAMETERS_M))
    pix = d_mean / px_per_d
    side = int(np.ceil(1.5 * max(PAPER_DIAMETERS_M) / pix))
    side += side % 2
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 3]))
    loads = calibration_loads(n_forces, f_min, f_max)
    rows, crows = [], []
    k = 0
    for sc, dia in enumerate(PAPER_DIAMETERS_M):
        for f in loads:
            beta = float(rng.uniform(0, np.pi))
            cx = 0.5 * (side - 1) + float(rng.uniform(-0.5, 0.5))
            cy = 0.5 * (side - 1) + float(rng.uniform(-0.5, 0.5))
            rad_px = 0.5 * dia / pix
            b = np.array([beta, beta + np.pi])
            per = [(b, np.zeros(2), np.full(2, f))]
            img = render_frame((side, side), np.array([cx]), np.array([cy]),
                               np.array([rad_px]), pix, per, opts, rng)
            cv2.imwrite(str(out / "frames" / f"frame_{k:05d}.png"), img[:, :, ::-1])
            rows.append({"frame": k, "size_class": sc, "diameter_m": dia, "radius_px": rad_px,
                         "x_px": cx, "y_px": cy, "force_n": float(f), "beta_rad": beta})
            xc, yc = (cx - 0.5 * (side - 1)) * pix, -(cy - 0.5 * (side - 1)) * pix
            for bb in b:
                crows.append({"frame": k, "i": 0, "j": -3, "beta": float(np.arctan2(
                    np.sin(bb), np.cos(bb))), "alpha": 0.0, "f": float(f), "f_n": float(f),
                    "f_t": 0.0, "x_c": xc + 0.5 * dia * np.cos(bb),
                    "y_c": yc + 0.5 * dia * np.sin(bb), "residual": 0.0, "converged": True})
            k += 1
    exp = Experiment(
        name="twin-calibration",
        geometry=Geometry(kind="none", centre_px=(0.5 * (side - 1), 0.5 * (side - 1))),
        particles=Particles(diameters_m=list(PAPER_DIAMETERS_M), fractions=list(PAPER_FRACTIONS),
                            density_kg_m3=DENSITY_KG_M3, thickness_m=THICKNESS_M, count=1),
        optics=Optics(pixel_size_m=pix, leak_red_into_green=opts.leak_red_into_green,
                      leak_green_into_red=opts.leak_green_into_red,
                      fringe_constant_n_per_m=opts.f_sigma_n_per_m, field=opts.field,
                      blur_px=float(opts.blur_sigma_px)),
        timing=Timing(frame_interval_s=1.0), frames=Frames(path="frames"),
        notes="digital-twin calibration set: one disk per frame under a known diametric "
              "load (truth/loads.parquet); j = -3 marks the loading platens",
    )
    save_experiment(exp, out)
    meta = {"stage": "twin", "plugin": "twin-calibration",
            "options": {"px_per_d": px_per_d, "seed": seed, "n_forces": n_forces}}
    write_parquet(pd.DataFrame(rows), out / "truth" / "loads.parquet", meta)
    write_parquet(pd.DataFrame(crows), out / "truth" / "contacts.parquet", meta)
    (out / "truth" / "truth.json").write_text(json.dumps({
        "generator": {"kind": "calibration", "px_per_d": px_per_d, "seed": seed,
                      "loads_n": loads.tolist(), "render": dataclasses.asdict(opts)},
        "f_sigma_n_per_m": opts.f_sigma_n_per_m}, indent=1, sort_keys=True))
    return out
