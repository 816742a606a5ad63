"""Shared pieces of the coarse-grainers: contact vectors, bins, time averages."""

from __future__ import annotations

import numpy as np
import pandas as pd

from granlab.core.errors import ConfigError, DataError
from granlab.core.experiment import Experiment
from granlab.core.imaging.geometry import ring_edges
from granlab.core.schemas import validate_table

from .errors import block_sems, force_sems

COMPONENTS = ("sigma_rr", "sigma_tt", "sigma_rt")


def annulus_bins(experiment: Experiment, ring_width_d: float) -> tuple[np.ndarray, np.ndarray]:
    """Ring edges and centres (m) from R_i outward, ``ring_width_d`` mean diameters wide."""
    geo = experiment.geometry
    if geo.kind != "annulus":
        raise ConfigError("radial stress profiles need an annulus geometry",
                          field="geometry.kind", path=str(experiment.yaml_path))
    edges = ring_edges(geo.inner_radius_m, geo.outer_radius_m,
                       ring_width_d * experiment.mean_diameter_m)
    return edges, 0.5 * (edges[:-1] + edges[1:])


def _check_contacts(contacts: pd.DataFrame | None) -> pd.DataFrame:
    if contacts is None:
        raise DataError("the coarse-grainer needs the contacts table", table="contacts")
    need = ("frame", "i", "beta", "alpha", "f", "x_c", "y_c")
    for col in need:
        if col not in contacts.columns:
            raise DataError(f"contacts table is missing column {col!r}", table="contacts",
                            column=col)
    return contacts


def contact_vectors(
    contacts: pd.DataFrame, particles: pd.DataFrame | None, experiment: Experiment,
    converged_only: bool = False,
) -> dict[str, np.ndarray]:
    """Per contact row: frame, disk centre (m), contact point (m), force on disk i (N).

    The disk centre comes from the frame's ``trajectories`` (or ``particles``) row with
    ``particle == i``; rows whose disk is not found use ``c - R n(beta)`` with R the
    disk's radius if known, else half the mean diameter. The force on disk i points
    along the inward normal at ``beta`` rotated by ``alpha``: angle ``beta + pi + alpha``.
    """
    c = _check_contacts(contacts)
    if converged_only and "converged" in c.columns:
        c = c[c["converged"].to_numpy(bool)]
    frame = c["frame"].to_numpy(np.int64)
    beta = c["beta"].to_numpy(float)
    ang = beta + np.pi + c["alpha"].to_numpy(float)
    f = c["f"].to_numpy(float)
    xc, yc = c["x_c"].to_numpy(float), c["y_c"].to_numpy(float)
    radius = np.full(len(c), 0.5 * experiment.mean_diameter_m)
    cx, cy = np.full(len(c), np.nan), np.full(len(c), np.nan)
    if particles is not None and len(particles) and {"particle", "x", "y"} <= set(particles):
        p = particles.drop_duplicates(["frame", "particle"])
        key = pd.MultiIndex.from_arrays([p["frame"].to_numpy(np.int64),
                                         p["particle"].to_numpy(np.int64)])
        pos = key.get_indexer(pd.MultiIndex.from_arrays([frame, c["i"].to_numpy(np.int64)]))
        hit = pos >= 0
        cx[hit] = p["x"].to_numpy(float)[pos[hit]]
        cy[hit] = p["y"].to_numpy(float)[pos[hit]]
        if "radius" in p.columns:
            radius[hit] = p["radius"].to_numpy(float)[pos[hit]]
    miss = ~np.isfinite(cx)
    cx[miss] = xc[miss] - radius[miss] * np.cos(beta[miss])
    cy[miss] = yc[miss] - radius[miss] * np.sin(beta[miss])
    return {"frame": frame, "cx": cx, "cy": cy, "xc": xc, "yc": yc,
            "fx": f * np.cos(ang), "fy": f * np.sin(ang), "n_unmatched": int(miss.sum()),
            "i": c["i"].to_numpy(np.int64), "radius": radius}


def frame_rows(frames: np.ndarray, r_centres: np.ndarray, inner_radius_m: float,
               comps: dict[str, np.ndarray]) -> pd.DataFrame:
    """Long table (one row per frame and bin) from (n_frames, n_r) component arrays."""
    nf, nr = len(frames), len(r_centres)
    out = {"frame": np.repeat(frames, nr), "r": np.tile(r_centres, nf),
           "dr": np.tile(r_centres - inner_radius_m, nf)}
    for k, v in comps.items():
        out[k] = np.asarray(v, float).reshape(nf * nr)
    df = pd.DataFrame(out)
    df["pressure"] = 0.5 * (df["sigma_rr"] + df["sigma_tt"])
    df["tau"] = df["sigma_rt"].abs()
    return df


def time_average(rows: pd.DataFrame, experiment: Experiment, near_wall_m: float,
                 stage: str = "coarse_grainer", plugin: str = "") -> pd.DataFrame:
    """``stress_profile`` from per-frame rows: mean and std (ddof=1) over frames per bin.

    ``tau = |<sigma_rt>|`` (the sign-preserving mean, then its magnitude), ``tau_std`` the
    std of sigma_rt over frames; ``pressure`` the mean of (σ_rr + σ_θθ)/2. Extra columns:
    the mean polar components, their stds, ``near_wall`` (bins within ``near_wall_m`` of
    a wall) and the standard errors ``tau_sem``, ``pressure_sem`` (from the per-frame
    series and their own autocorrelation times ``*_autocorr_frames`` per bin; the measured
    frames carry the force errors, so the force-error part ``*_sem_forces`` is kept
    beside, not added; ``*_sem_frames`` equals ``*_sem``; medians over bins in the
    constant columns ``autocorrelation_time_frames``, ``sem_window_frames`` ..., see
    :mod:`.errors`) and ``mu_sem``, the error of tau/pressure (from the ratio of each
    replicate). One frame gives std 0.
    """
    if rows is None or not len(rows):
        raise DataError("no per-frame stress rows to average", stage=stage, plugin=plugin)
    cols = [c for c in rows.columns if c.startswith("sigma_") or c == "pressure"]
    g = rows.groupby("r", sort=True)
    mean = g[cols].mean()
    std = g[cols].std(ddof=1).fillna(0.0)
    n = g.size()
    out = pd.DataFrame({"dr": g["dr"].first(), "r": mean.index.to_numpy()})
    out["tau"] = mean["sigma_rt"].abs()
    out["pressure"] = mean["pressure"]
    out["tau_std"] = std["sigma_rt"]
    out["pressure_std"] = std["pressure"]
    out["n_frames"] = n.astype(np.int64)
    sems, info = block_sems(rows)
    forces = force_sems(rows)
    for name in ("tau", "pressure"):
        out[f"{name}_sem_frames"] = sems[name]
        f = forces[name]
        out[f"{name}_sem_forces"] = np.nan if f is None else f
        out[f"{name}_sem"] = sems[name]  # the frames' scatter holds the force errors
        out[f"{name}_autocorr_frames"] = sems[f"{name}_tau"]
    out["mu_sem"] = sems["mu"]
    for c in cols:
        if c != "pressure":
            out[c] = mean[c]
            out[c + "_std"] = std[c]
    geo = experiment.geometry
    r = out["r"].to_numpy()
    out["near_wall"] = (r - geo.inner_radius_m < near_wall_m) | (
        geo.outer_radius_m - r < near_wall_m)
    for key, value in info.items():  # constant columns: they survive the parquet file
        out[key] = value
    return validate_table(out.reset_index(drop=True), "stress_profile", stage=stage,
                          plugin=plugin)
