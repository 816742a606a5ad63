"""The ``weinhart`` coarse-grainer: Goldhirsch/Weinhart contact stress, radial profiles
of an annulus (``stress_profile``), a Cartesian map and the cell tensor of a box or
``none`` cell (``stress_map``, :mod:`.cartesian`).

See docs/stages/coarse_grainer.md and :mod:`granlab.plugins.coarse_grainer.kernels` for the
conventions (compression positive, width = kernel standard deviation).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import pandas as pd

from granlab.core.experiment import Experiment
from granlab.core.imaging.geometry import polar_components
from granlab.core.options import StageOptions, option
from granlab.core.stages import CoarseGrainer, FrameData, StageContext

from . import cartesian as C
from . import kernels as K
from .common import annulus_bins, contact_vectors, frame_rows, time_average
from .errors import with_force_variance


class WeinhartOptions(StageOptions):
    kernel: Literal["gaussian", "lucy"] = option(
        "gaussian", "coarse-graining function: Gaussian (cut and renormalised) or Lucy")
    width_d: float = option(
        1.3, "kernel width w = its standard deviation per axis (the paper's w = 1.3 d)",
        unit="d", gt=0)
    cutoff_w: float = option(3.0, "Gaussian cutoff radius in units of w", unit="w", gt=0)
    ring_width_d: float = option(
        0.65, "ring width of the stress profile: spacing of its points (the kinematics' "
        "rings)", unit="d", gt=0)
    renamed = {"bin_width_d": "ring_width_d"}
    branch_points: int = option(
        3, "Gauss-Legendre points along each half-branch", ge=1, le=16)
    boundary_correction: bool = option(
        True, "divide by the part of the kernel inside the cell (exact for a uniform "
        "field; without it the stress dips within ~3 w of each wall)")
    kinetic: bool = option(
        True, "add sum m v'v' phi when trajectories carry velocities vx, vy (m/s)")
    converged_only: bool = option(
        False, "use only contacts whose disk fit converged (default: all contacts)")
    force_error_draws: int = option(
        8, "draws of the contact forces from their standard errors (f_n_sem, f_t_sem) "
        "per frame, for tau_sem_forces and pressure_sem_forces (reported beside the "
        "errors, which the per-frame scatter gives); 0: off", ge=0)
    grid_spacing_d: float = option(
        0.5, "box and none cells: spacing of the Cartesian stress map", unit="d", gt=0)


def _kinetic_deposits(traj: pd.DataFrame, experiment: Experiment, edges: np.ndarray,
                      frame_pos: np.ndarray) -> tuple[np.ndarray, ...] | None:
    """Point deposits m v'⊗v' at disk centres; v' relative to the ring-mean flow."""
    if traj is None or not len(traj) or not {"vx", "vy"} <= set(traj.columns):
        return None
    t = traj[np.isfinite(traj["vx"].to_numpy(float)) & np.isfinite(traj["vy"].to_numpy(float))]
    if not len(t):
        return None
    x, y = t["x"].to_numpy(float), t["y"].to_numpy(float)
    vr, vt = polar_components(x, y, t["vx"].to_numpy(float), t["vy"].to_numpy(float))
    rad = t["radius"].to_numpy(float) if "radius" in t else np.full(len(t), 0.5 *
                                                                     experiment.mean_diameter_m)
    mass = experiment.particles.areal_density_kg_m2 * np.pi * rad**2
    ring = np.clip(np.searchsorted(edges, np.hypot(x, y)) - 1, 0, len(edges) - 2)
    fi = frame_pos[t["frame"].to_numpy(np.int64)]
    key = fi * (len(edges) - 1) + ring
    n = np.bincount(key)
    mvr = np.bincount(key, weights=vr) / np.maximum(n, 1)
    mvt = np.bincount(key, weights=vt) / np.maximum(n, 1)
    dvr, dvt = vr - mvr[key], vt - mvt[key]
    th = np.arctan2(y, x)
    ux = dvr * np.cos(th) - dvt * np.sin(th)
    uy = dvr * np.sin(th) + dvt * np.cos(th)
    return fi, x, y, np.ones(len(t)), mass * ux * ux, mass * ux * uy, mass * uy * ux, \
        mass * uy * uy


def coarse_grain_frames(
    contacts: pd.DataFrame, trajectories: pd.DataFrame | None, experiment: Experiment,
    options: WeinhartOptions | None = None, table: K.RadialTable | None = None,
) -> pd.DataFrame:
    """Per-frame radial stress rows for all frames of ``contacts`` at once.

    Columns: frame, dr, r (m), sigma_rr, sigma_tt, sigma_rt, sigma_asym (contact part +
    kinetic part, N/m), sigma_rr_kin, sigma_tt_kin, sigma_rt_kin (kinetic part alone),
    pressure, tau (per frame).
    """
    opt = options or WeinhartOptions()
    edges, r_c = annulus_bins(experiment, opt.ring_width_d)
    w = opt.width_d * experiment.mean_diameter_m
    if table is None:
        table = K.radial_table(r_c, w, opt.kernel, opt.cutoff_w)
    cv = contact_vectors(contacts, trajectories, experiment, opt.converged_only)
    frames = np.unique(cv["frame"])
    if trajectories is not None and len(trajectories):
        frames = np.unique(np.concatenate([frames, trajectories["frame"].to_numpy(np.int64)]))
    frames = frames.astype(np.int64)
    frame_pos = np.full(int(frames.max()) + 1 if len(frames) else 1, -1, np.int64)
    frame_pos[frames] = np.arange(len(frames))
    comps = K.branch_profiles(table, frame_pos[cv["frame"]], len(frames), cv["cx"], cv["cy"],
                              cv["xc"] - cv["cx"], cv["yc"] - cv["cy"], cv["fx"], cv["fy"],
                              opt.branch_points)
    kin = _kinetic_deposits(trajectories, experiment, edges, frame_pos) if opt.kinetic \
        else None
    zero = np.zeros((len(frames), len(r_c)))
    kin_comps = {"sigma_rr": zero, "sigma_tt": zero, "sigma_rt": zero}
    if kin is not None:
        kin_comps = K.radial_profiles(table, kin[0], len(frames), *kin[1:])
    for key in ("sigma_rr", "sigma_tt", "sigma_rt"):
        comps[key] = comps[key] + kin_comps[key]
        comps[key + "_kin"] = kin_comps[key]
    if opt.boundary_correction:
        geo = experiment.geometry
        frac = K.inside_fraction(table, geo.inner_radius_m, geo.outer_radius_m)
        comps = {k: v / frac[None, :] for k, v in comps.items()}
    return frame_rows(frames, r_c, experiment.geometry.inner_radius_m, comps)


class WeinhartCoarseGrainer(CoarseGrainer):
    """Goldhirsch/Weinhart coarse-graining of contact (and kinetic) stress, θ-averaged."""

    name = "weinhart"
    version = "2"
    geometries = ("annulus", "box", "none")
    description = ("contact stress f⊗l spread along branches (Gaussian/Lucy, w = 1.3 d), "
                   "polar components averaged over θ")
    Options = WeinhartOptions

    def _table(self, experiment: Experiment) -> K.RadialTable:
        _, r_c = annulus_bins(experiment, self.options.ring_width_d)
        key = (tuple(np.round(r_c, 12)), experiment.mean_diameter_m)
        cache = self.__dict__.setdefault("_tables", {})
        if key not in cache:
            w = self.options.width_d * experiment.mean_diameter_m
            cache[key] = K.radial_table(r_c, w, self.options.kernel, self.options.cutoff_w)
        return cache[key]

    def prepare(self, ctx: StageContext) -> None:
        if ctx.experiment.geometry.kind == "annulus":
            self._table(ctx.experiment)

    def map_settings(self, experiment: Experiment) -> C.MapSettings:
        o, d = self.options, experiment.mean_diameter_m
        return C.MapSettings(width_m=o.width_d * d, spacing_m=o.grid_spacing_d * d,
                             kind=o.kernel, cutoff_w=o.cutoff_w, branch_points=o.branch_points,
                             boundary_correction=o.boundary_correction)

    def process_frame(self, frame: FrameData, ctx: StageContext) -> pd.DataFrame:
        contacts = frame.tables.get("contacts")
        traj = frame.tables.get("trajectories")
        if contacts is not None and not len(contacts):
            contacts = contacts.assign(frame=pd.Series([], dtype=np.int64))
        if ctx.experiment.geometry.kind != "annulus":
            cv = contact_vectors(contacts, traj, ctx.experiment, self.options.converged_only)
            rows = C.frame_map(cv, C.cell_rectangle(ctx.experiment, traj),
                               self.map_settings(ctx.experiment))
            return rows.assign(frame=frame.frame)
        table = self._table(ctx.experiment)
        rows = coarse_grain_frames(contacts, traj, ctx.experiment, self.options, table)
        if len(rows):
            rows = with_force_variance(
                rows, contacts, lambda c: coarse_grain_frames(c, traj, ctx.experiment,
                                                              self.options, table),
                self.options.force_error_draws, frame.frame)
        if not len(rows):  # a frame without any contact: zero contact stress
            _, r_c = annulus_bins(ctx.experiment, self.options.ring_width_d)
            zero = {k: np.zeros((1, len(r_c))) for k in (
                "sigma_rr", "sigma_tt", "sigma_rt", "sigma_asym", "sigma_rr_kin",
                "sigma_tt_kin", "sigma_rt_kin")}
            rows = frame_rows(np.array([frame.frame]), r_c,
                              ctx.experiment.geometry.inner_radius_m, zero)
        rows["frame"] = frame.frame
        return rows

    def conclude(self, table: pd.DataFrame, ctx: StageContext) -> pd.DataFrame:
        if ctx.experiment.geometry.kind != "annulus":
            out, cell = C.average_map(table)
            out.attrs["cell_stress"] = cell
            return out
        w = self.options.width_d * ctx.experiment.mean_diameter_m
        return time_average(table, ctx.experiment, w, plugin=self.name)

    def figures(self, table: pd.DataFrame, ctx: StageContext) -> dict:
        """The map of a box/none cell (pressure, shear, σ_xy); none for an annulus."""
        if "sigma_xx" not in table.columns:
            return {}
        from .figures import stress_map_figure

        return {"map": stress_map_figure(table, ctx.experiment.mean_diameter_m,
                                         ctx.extra.get("experiment_name", ""))}
