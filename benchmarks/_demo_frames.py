"""Shared inputs of the force benchmarks on the twin's demo frames (not a benchmark).

Imported by ``bench_forces_neighbours.py`` and ``bench_forces_walls.py`` (run as scripts
from any directory: Python puts the script's folder on ``sys.path``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd

from granlab.core.engine.registry import Registry, make_plugin_manager
from granlab.core.experiment import load_experiment
from granlab.core.imaging.frames import open_frames, prepare_image
from granlab.core.imaging.geometry import cell_to_px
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


def demo_args(doc: str, frames: list[int], **extra) -> argparse.Namespace:
    """The benchmarks' command line: DEMO_DIR, --walls, --frames, --json, and ``extra``
    (name -> argparse keywords, e.g. ``restarts={"nargs": "+", "type": int}``)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("demo_dir", type=Path)
    ap.add_argument("--walls", nargs="+", default=["SI", "smooth"])
    ap.add_argument("--frames", nargs="+", type=int, default=frames)
    for name, kw in extra.items():
        ap.add_argument(f"--{name}", **kw)
    ap.add_argument("--json", type=Path, default=None)
    return ap.parse_args()


def demo_frames(a: argparse.Namespace) -> Iterator[tuple]:
    """(stage class, wall, frame number, experiment, FrameData, true contacts) of every
    wall x frame of ``a`` (:func:`demo_args`); numba is warmed up before the first."""
    reg = Registry(make_plugin_manager())
    cls = reg.get("force_solver", "photoelastic")
    first = True
    for wall in a.walls:
        exp = load_experiment(a.demo_dir / wall)
        for fr in a.frames:
            frame, truth = frame_inputs(exp, reg, fr)
            if first:  # numba cache load / compile outside the timings
                warm_up(cls({"figure_frame": -1}), exp, frame)
                first = False
            yield cls, wall, fr, exp, frame, truth


def new_record() -> dict:
    return {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "load_before": os.getloadavg(), "runs": []}


def finish_record(out: dict, path: Path | None) -> None:
    out["load_after"] = os.getloadavg()
    if path:
        path.write_text(json.dumps(out, indent=1))


def detected_contacts(stage, exp, frame: FrameData) -> tuple:
    """The stage's contact detection on ``frame``: (disks, fringe channel, force unit per
    disk (N per reduced force), contact list of
    :func:`granlab.plugins.force_solver.contacts.detect_contacts`)."""
    from granlab.plugins.force_solver import _geometry, disk_calibration
    from granlab.plugins.force_solver.contacts import detect_contacts

    d = frame.tables["trajectories"]
    o = stage.options
    fringe = frame.channel(exp.optics.fringe_channel).astype(float)
    fs, _ = disk_calibration(exp, d, o.fringe_constant_n_per_m)
    x, y, r = (d[c].to_numpy() for c in ("x_px", "y_px", "radius_px"))
    cl = detect_contacts(x, y, r, fringe, _geometry(exp, d, o.wall_outline, o.wall_tolerance),
                         o.contact_tolerance, o.spot_fraction, o.g2_threshold)
    return d, fringe, fs * exp.optics.pixel_size_m, cl


def residual_from_sides(stage, exp, d, fringe, unit, cl, f_side_n, alpha_side) -> np.ndarray:
    """Relative residual per disk of the stage's fit started at the given force (N, floored
    at 1e-3 reduced) and angle of every detected side, restarts 0."""
    from dataclasses import replace

    from granlab.plugins.force_solver.frame import crop_disk
    from granlab.plugins.force_solver.solver import pack_batch, solve_batch

    x, y, r = (d[c].to_numpy() for c in ("x_px", "y_px", "radius_px"))
    crops, fracs, betas, f0, a0 = [], [], [], [], []
    for k in range(len(d)):
        c, fr = crop_disk(fringe, x[k], y[k], r[k])
        sides = cl.of(k)
        crops.append(c)
        fracs.append(fr)
        betas.append(cl.beta[sides])
        f0.append(np.maximum(f_side_n[sides] / unit[k], 1e-3))
        a0.append(alpha_side[sides])
    batch = pack_batch(crops, r, np.asarray(fracs, float).reshape(-1, 2), betas,
                       stage.options.rim_fraction, f0, a0, np.ones(len(d), bool))
    return solve_batch(batch, replace(stage.settings(exp), n_restarts=0))["residual"]


def result_header(path: Path, title: str, script: str, a: argparse.Namespace,
                  options: bool) -> dict:
    """The benchmark JSON's fields before its tables, for a script run on a demo set with
    ``--walls``, ``--frames`` (and ``--options`` when ``options``)."""
    return {
        "benchmark": path.stem,
        "title": title,
        "command": f"python benchmarks/{script} DEMO_DIR --walls " + " ".join(a.walls)
                   + " --frames " + " ".join(map(str, a.frames))
                   + (f" --options '{a.options}'" if options else ""),
        "date": time.strftime("%Y-%m-%d", time.gmtime()),
        "machine": f"{os.cpu_count()}-core {platform.machine()} VM, {platform.system()}, "
                   f"Python {platform.python_version()}, load {os.getloadavg()[0]:.1f}",
        "data": f"twin (granlab-generated): demo set {a.demo_dir.name}, truth positions",
    }
