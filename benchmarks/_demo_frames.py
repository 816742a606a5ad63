"""Shared inputs of the force benchmarks on the twin's demo frames (not a benchmark).

Imported by ``bench_forces_neighbours.py`` and ``bench_forces_walls.py`` (run as scripts
from any directory: Python puts the script's folder on ``sys.path``).
"""

from __future__ import annotations

import time

import pandas as pd

from granlab.core.frames import open_frames, prepare_image
from granlab.core.geometry import cell_to_px
from granlab.core.stages import FrameData, StageContext


def frame_inputs(exp, reg, frame: int) -> tuple[FrameData, pd.DataFrame]:
    """One demo frame with the twin's true disk positions as its trajectories, and the
    frame's true contacts (contacts schema)."""
    img = prepare_image(open_frames(exp, reg).read(frame), exp)
    tp = pd.read_parquet(exp.directory / "truth" / "particles.parquet")
    t = tp[tp["frame"] == frame].copy()
    t["x_px"], t["y_px"] = cell_to_px(t["x"], t["y"], exp.centre_px(), exp.optics.pixel_size_m)
    t["radius_px"] = t["radius"] / exp.optics.pixel_size_m
    truth = pd.read_parquet(exp.directory / "truth" / "contacts.parquet")
    return FrameData(frame, img, {"trajectories": t.reset_index(drop=True)}), \
        truth[truth["frame"] == frame].reset_index(drop=True)


def timed_solve(stage, exp, frame: FrameData) -> tuple[pd.DataFrame, float]:
    """The stage's contacts of ``frame`` and the CPU seconds of ``process_frame``."""
    ctx = StageContext(experiment=exp)
    stage.prepare(ctx)
    t0 = time.process_time()
    out = stage.process_frame(frame, ctx)
    return out, time.process_time() - t0


def warm_up(stage, exp, frame: FrameData) -> None:
    """Solve five disks of ``frame`` so numba's compile / cache load stays out of timings."""
    small = FrameData(frame.frame, frame.image,
                      {"trajectories": frame.tables["trajectories"].head(5)})
    timed_solve(stage, exp, small)
