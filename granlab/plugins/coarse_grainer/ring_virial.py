"""The ``ring-virial`` coarse-grainer: per-disk virial stress binned in rings."""

from __future__ import annotations

from typing import Literal

import numpy as np
import pandas as pd

from granlab.core.options import StageOptions, option
from granlab.core.stages import CoarseGrainer, FrameData, StageContext

from . import kernels as K
from .common import annulus_bins, contact_vectors, frame_rows, time_average
from .errors import with_force_variance


class RingVirialOptions(StageOptions):
    ring_width_d: float = option(
        0.65, "ring width of the stress profile (the kinematics' rings)",
        unit="d", gt=0)
    renamed = {"bin_width_d": "ring_width_d"}
    average: Literal["area", "disk"] = option(
        "area", "area: sum of disk virials / ring area (continuum stress, comparable with "
        "weinhart); disk: mean of per-disk stresses sum(l⊗f)/A_disk (larger by ~1/phi)")
    converged_only: bool = option(False, "use only contacts whose disk fit converged")
    force_error_draws: int = option(
        8, "draws of the contact forces from their standard errors (f_n_sem, f_t_sem) "
        "per frame, for tau_sem_forces and pressure_sem_forces (reported beside the "
        "errors, which the per-frame scatter gives); 0: off", ge=0)


def _disks_per_ring(cv, particles, frames, pos, ring, edges) -> np.ndarray:
    """Number of disks per (frame, ring): from the particle table when given (disks
    without contacts count, with zero stress), else from the contact rows."""
    nr = len(edges) - 1
    if particles is not None and len(particles) and {"x", "y"} <= set(particles):
        p = particles[np.isin(particles["frame"].to_numpy(np.int64), frames)]
        pr = np.searchsorted(edges, np.hypot(p["x"], p["y"]), side="right") - 1
        ok = (pr >= 0) & (pr < nr)
        key = np.searchsorted(frames, p["frame"].to_numpy(np.int64))[ok] * nr + pr[ok]
    else:
        first = ~pd.MultiIndex.from_arrays([cv["frame"], cv["i"]]).duplicated()
        ok = first & (ring >= 0)
        key = pos[ok] * nr + ring[ok]
    return np.maximum(np.bincount(key, minlength=len(frames) * nr), 1).astype(float)


def ring_virial_frames(contacts: pd.DataFrame, particles: pd.DataFrame | None, experiment,
                       options: RingVirialOptions | None = None) -> pd.DataFrame:
    """Per-frame ring rows (same columns as the weinhart per-frame rows, no kinetic part).

    Each contact row is assigned to the ring of its disk's centre and rotated to polar
    components at the centre's angle.
    """
    opt = options or RingVirialOptions()
    edges, r_c = annulus_bins(experiment, opt.ring_width_d)
    cv = contact_vectors(contacts, particles, experiment, opt.converged_only)
    frames = np.unique(cv["frame"])
    pos = np.searchsorted(frames, cv["frame"])
    _, _, dxx, dxy, dyx, dyy = K.contact_dyads(cv["cx"], cv["cy"], cv["xc"], cv["yc"],
                                               cv["fx"], cv["fy"])
    r = np.hypot(cv["cx"], cv["cy"])
    ring = np.searchsorted(edges, r, side="right") - 1
    ring[(ring < 0) | (ring >= len(r_c))] = -1
    nr = len(r_c)
    if opt.average == "area":
        area = np.tile(np.pi * (edges[1:] ** 2 - edges[:-1] ** 2), len(frames))
        scale = np.ones(len(r))
    else:  # mean over disks of sum(l⊗f)/A_i: count disks per (frame, ring)
        area = _disks_per_ring(cv, particles, frames, pos, ring, edges)
        scale = 1.0 / (np.pi * cv["radius"] ** 2)
    key = np.where(ring >= 0, pos * nr + ring, -1)
    comps = K.ring_virial(key, len(frames) * nr, np.arctan2(cv["cy"], cv["cx"]),
                          dxx * scale, dxy * scale, dyx * scale, dyy * scale, area)
    comps = {k: v.reshape(len(frames), nr) for k, v in comps.items()}
    comps["sigma_asym"] = np.zeros((len(frames), nr))
    return frame_rows(frames, r_c, experiment.geometry.inner_radius_m, comps)


class RingVirialCoarseGrainer(CoarseGrainer):
    """Classic per-disk virial stress Σ l⊗f / area, binned in rings (for comparison)."""

    name = "ring-virial"
    version = "2"
    description = "per-disk virial stress binned in concentric rings"
    Options = RingVirialOptions

    def process_frame(self, frame: FrameData, ctx: StageContext) -> pd.DataFrame:
        contacts = frame.tables.get("contacts")
        traj = frame.tables.get("trajectories")
        rows = ring_virial_frames(contacts, traj, ctx.experiment, self.options)
        if len(rows):
            rows = with_force_variance(
                rows, contacts, lambda c: ring_virial_frames(c, traj, ctx.experiment,
                                                             self.options),
                self.options.force_error_draws, frame.frame)
        if not len(rows):
            _, r_c = annulus_bins(ctx.experiment, self.options.ring_width_d)
            zero = {k: np.zeros((1, len(r_c))) for k in
                    ("sigma_rr", "sigma_tt", "sigma_rt", "sigma_asym")}
            rows = frame_rows(np.array([frame.frame]), r_c,
                              ctx.experiment.geometry.inner_radius_m, zero)
        rows["frame"] = frame.frame
        return rows

    def conclude(self, table: pd.DataFrame, ctx: StageContext) -> pd.DataFrame:
        return time_average(table, ctx.experiment,
                            self.options.ring_width_d * ctx.experiment.mean_diameter_m,
                            plugin=self.name)
