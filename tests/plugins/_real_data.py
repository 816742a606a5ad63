"""Experiment directories for the real data of ``../shared/data/real/`` (never copied).

Each builder writes an ``experiment.yaml`` (relative paths only) and a ``config.yaml``
into a fresh directory, and links the lab's files into it (``frames/<image>`` and the
centres file), exactly as docs/real-data.md tells a user to. ``subset`` variants write
a crop of the image (PNG) and the centres inside it instead of links, to keep the tests
short. Used by tests/plugins/test_real_cli.py and benchmarks/real_cli.py.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import yaml

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"
PEGS2 = REAL / "annulus-pegs2-synth"
SQUARE = REAL / "square-compression"

PEGS2_PIXEL_M = 1.59744408945687e-5  # their metersperpixel
PEGS2_F_SIGMA = 141.0  # N/m, their fsigma
PEGS2_FMIN_N = 1e-6  # their fmin: a side below it carries no force
SQUARE_LEAK = 0.47  # red into green: 5th percentile of green/red over the disks
SQUARE_PIXEL_M = 1e-4  # not given by the lab: forces come out in units of f_sigma * px


def _link(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.is_symlink() or dst.exists():
        dst.unlink()
    os.symlink(src, dst)


def _write(dest: Path, experiment: dict, solver_options: dict | None = None) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "experiment.yaml").write_text(yaml.safe_dump(experiment, sort_keys=False))
    cfg = {"experiments": [{"name": experiment["name"], "path": "."}],
           "stages": {"force_solver": {"plugin": "photoelastic",
                                       "options": dict(solver_options or {})}},
           "models": []}
    (dest / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    return dest / "config.yaml"


def pegs2_experiment(dest: Path, frame: int = 6, geometry: dict | None = None,
                     window: tuple[int, int, int] | None = None,
                     solver_options: dict | None = None) -> Path:
    """PeGS2 re-rendered frame ``frame`` (6 or 7): their centres as the particles, the
    cell centre fitted from the wall rows. ``window`` (x0, y0, size) px: a square crop
    of the image and the disks wholly inside it, with ``geometry`` (the fitted annulus
    of the full frame, centre in full-image pixels) moved into the crop. Returns the
    config file."""
    image = PEGS2 / f"Img000{frame}_Synthupdate.jpg"
    centres = PEGS2 / f"Img000{frame}_centers.txt"
    d = PEGS2_PIXEL_M
    geo = {"kind": "annulus", "inner_radius_m": 1400 * d, "outer_radius_m": 2900 * d,
           "centre_px": "fit"}
    if window is None:
        _link(image, dest / "frames" / image.name)
        _link(centres, dest / centres.name)
    else:
        geo = crop_pegs2(dest, image, centres, window, geometry)
    exp = {"name": f"pegs2-frame{frame}", "geometry": geo,
           "particles": {"diameters_m": [88 * d, 110 * d], "fractions": [0.5, 0.5]},
           "optics": {"pixel_size_m": d, "particle_channel": "gray",
                      "fringe_channel": "gray", "fringe_constant_n_per_m": PEGS2_F_SIGMA,
                      "field": "dark"},
           "timing": {"frame_interval_s": 1.0},
           "frames": {"path": "frames"},
           "tables": {"particles": {"path": centres.name, "format": "pegs2-centers"}}}
    return _write(dest, exp, solver_options)


def crop_pegs2(dest: Path, image: Path, centres: Path, window: tuple[int, int, int],
               geometry: dict | None) -> dict:
    """Write the crop ``window`` of ``image`` (PNG) and the centres wholly inside it
    (same 1-based columns, shifted); returns the annulus geometry moved into the crop."""
    import cv2

    if not geometry:
        raise ValueError("a crop needs the fitted annulus of the full frame")
    x0, y0, size = window
    img = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE)[y0:y0 + size, x0:x0 + size]
    (dest / "frames").mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(dest / "frames" / (image.stem + ".png")), img)
    c = np.loadtxt(centres, delimiter=",")
    x, y, r = c[:, 0] - 1 - x0, c[:, 1] - 1 - y0, c[:, 2]
    inside = (x - r >= 0) & (y - r >= 0) & (x + r < size) & (y + r < size)
    sub = c[inside].copy()
    sub[:, 0] -= x0
    sub[:, 1] -= y0
    np.savetxt(dest / centres.name, sub, delimiter=",", fmt="%.6f")
    cx, cy = geometry["centre_px"]
    return {**geometry, "centre_px": [float(cx) - x0, float(cy) - y0]}


def square_experiment(dest: Path, frames: tuple[int, ...] = (11,),
                      solver_options: dict | None = None) -> Path:
    """square-compression frames (Step06-00NN): red disks, green fringes with a red
    leak, their centres, a rectangular cell with walls fitted from the disks."""
    for n in frames:
        _link(SQUARE / f"Step06-00{n}.jpg", dest / "frames" / f"Step06-00{n}.jpg")
        _link(SQUARE / f"Step06-00{n}_centers.txt", dest / "centers" / f"Step06-00{n}_centers.txt")
    s = SQUARE_PIXEL_M
    exp = {"name": "square-compression",
           "geometry": {"kind": "box", "box_walls": "fit"},
           "particles": {"diameters_m": [102 * s, 146 * s], "fractions": [0.5, 0.5]},
           "optics": {"pixel_size_m": s, "particle_channel": "red", "fringe_channel": "green",
                      "leak_red_into_green": SQUARE_LEAK,
                      "fringe_constant_n_per_m": 1.0 / s, "field": "dark"},
           "timing": {"frame_interval_s": 1.0},
           "frames": {"path": "frames"},
           "tables": {"particles": {"path": "centers", "format": "pegs2-centers"}}}
    return _write(dest, exp, solver_options)
