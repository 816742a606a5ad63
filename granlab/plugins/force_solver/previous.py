"""Warm starts from the previous frame's solution of the same tracked disks.

A disk whose contacts all existed in the previous frame (same neighbour ids, same
walls) starts the solver from its previous one-sided solution (``f_side``,
``alpha_side``) instead of the G² guess and scans; see ``DiskBatch.warm``. The
per-frame stage stays stateless: it uses ``FrameData.tables["contacts_previous"]``
(a ``contacts`` table of the previous frame) when a caller provides it. The pipeline
does (the ``photoelastic`` stage declares ``wants_previous = "contacts"`` while its
option ``warm_start`` is on): within a chunk of frames, each frame gets the previous
solved frame's output; the first frame of a chunk starts cold. :func:`solve_frames`
does the same for a sequence of frames outside the pipeline.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from .contacts import ContactList

if TYPE_CHECKING:
    from granlab.core.experiment import Experiment


def previous_guess(ids: np.ndarray, cl: ContactList, previous: pd.DataFrame,
                   force_unit_n: float) -> tuple[list, list, np.ndarray]:
    """Per-disk initial (reduced force, alpha) lists and the ``warm`` mask.

    Parameters
    ----------
    ids : (n,) particle ids of this frame's disks (row order of the solve).
    cl : this frame's contact sides.
    previous : ``contacts`` table of the previous frame (columns ``i``, ``j`` and
        ``f_side``/``alpha_side`` or ``f``/``alpha``; forces in N). Sides of disks
        flagged ``converged = false`` there are not used (a failed fit is no start).
    force_unit_n : N per reduced force unit (f_sigma * pixel size): a float, or (n,)
        one per disk (per-size calibration).
    """
    n = len(ids)
    unit = np.broadcast_to(np.asarray(force_unit_n, float), (n,))
    f_col = "f_side" if "f_side" in previous else "f"
    a_col = "alpha_side" if "alpha_side" in previous else "alpha"
    if "converged" in previous:
        previous = previous[previous["converged"].to_numpy(bool)]
    table = {(int(i), int(j)): (float(f), float(a)) for i, j, f, a in zip(
        previous["i"], previous["j"], previous[f_col], previous[a_col])
        if np.isfinite(f) and np.isfinite(a)}
    ft0: list = [None] * n
    al0: list = [None] * n
    warm = np.zeros(n, bool)
    for d, sides in enumerate(cl.groups(n)):
        if sides.size == 0:
            continue
        keys = [(int(ids[d]), int(ids[o]) if o >= 0 else int(o)) for o in cl.other[sides]]
        if all(k in table for k in keys):
            # floored like the G^2 guess: a start at exactly zero force has no gradient
            ft0[d] = np.maximum(np.array([table[k][0] for k in keys]) / unit[d], 1e-3)
            al0[d] = np.array([table[k][1] for k in keys])
            warm[d] = True
    return ft0, al0, warm


def travel_since(previous: pd.DataFrame, frame: int, experiment) -> float | None:
    """Inner-wall travel (mean disk diameters) from the frame of ``previous`` (a
    ``contacts`` table) to ``frame``: frame gap x frame interval x drive speed / mean
    diameter. None without a drive (speed 0) or without frames in ``previous``."""
    speed = float(experiment.drive.inner_wall_speed_m_s)
    if speed <= 0 or "frame" not in previous or previous.empty:
        return None
    gap = abs(int(frame) - int(previous["frame"].iloc[0]))
    return gap * experiment.timing.frame_interval_s * speed / \
        experiment.particles.mean_diameter_m


def usable_previous(previous: pd.DataFrame | None, frame: int, experiment,
                    max_travel_d: float) -> pd.DataFrame | None:
    """``previous`` if it may warm-start ``frame``: the inner wall has travelled at most
    ``max_travel_d`` diameters since (:func:`travel_since`; ``max_travel_d`` <= 0 or no
    drive: any distance), else None. Measured on the demo's DEM twin frames: warm start
    saves a quarter of the CPU at 0.2 d, is neutral at 0.4 d and costs 10-30 % more
    from 0.8 d on (docs/photoelastic.md)."""
    if previous is None or max_travel_d <= 0:
        return previous
    travel = travel_since(previous, frame, experiment)
    return previous if travel is None or travel <= max_travel_d else None


def solve_frames(fringes: Mapping[int, np.ndarray], trajectories: pd.DataFrame,
                 geometry: dict, force_unit_n: float, use_previous: bool = True,
                 experiment: Experiment | None = None, max_travel_d: float = 0.4,
                 **kwargs) -> dict[int, dict]:
    """Solve a sequence of frames, each warm-started from the previous one.

    ``fringes`` maps frame index -> fringe channel (H, W); ``trajectories`` holds
    ``frame``, ``particle``, ``x_px``, ``y_px``, ``radius_px``; further keyword
    arguments go to :func:`granlab.plugins.force_solver.frame.solve_frame`. With
    ``experiment`` (its drive speed, frame interval and mean diameter) a frame is
    warm-started only from a previous one at most ``max_travel_d`` diameters of
    inner-wall travel back, as in the pipeline (:func:`usable_previous`, the stage's
    ``warm_max_travel_d``; 0: any distance); without it, always. Returns frame -> the
    result dict of ``solve_frame`` (with ``ids``, the particle ids of its rows, and
    ``warm_from``, the frame it was warm-started from or None).
    """
    from .frame import solve_frame

    out: dict[int, dict] = {}
    prev = None
    for fr in sorted(fringes):
        disks = trajectories[trajectories["frame"] == fr].reset_index(drop=True)
        ids = disks["particle"].to_numpy()
        start = prev if use_previous else None
        if start is not None and experiment is not None:
            start = usable_previous(start, fr, experiment, max_travel_d)
        res = solve_frame(fringes[fr], disks["x_px"].to_numpy(), disks["y_px"].to_numpy(),
                          disks["radius_px"].to_numpy(), geometry, force_unit_n,
                          previous=start, ids=ids, **kwargs)
        res["ids"] = ids
        res["warm_from"] = None if start is None else int(start["frame"].iloc[0])
        other = res["other"]
        prev = pd.DataFrame({"frame": fr, "i": ids[res["disk"]],
                             "j": np.where(other >= 0, ids[np.maximum(other, 0)], other),
                             "f_side": res["f_side"], "alpha_side": res["alpha_side"]})
        out[fr] = res
    return out
