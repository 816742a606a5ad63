"""Velocity profile v(Δr), δv²(Δr), γ̇(Δr) and the wall slip from trajectories.

Method (docs/stages/kinematics.md, the paper's "flow profile" paragraph):

1. per tracked disk, the azimuthal speed between frames t and t + ``frame_step`` by a
   finite difference of the polar angle, ``v = r̄ Δθ / (step Δt)`` (exact for circular
   motion), multiplied by ``experiment.drive_sign`` so the drive sense is positive;
2. samples binned by their mean radius in concentric rings of ``ring_width_d`` mean
   diameters from the inner wall: mean ``v_theta``, one-component variance ``dv2``;
3. γ̇ = ½(∂v/∂r − v/r) by the spectral derivative of
   :mod:`granlab.core.kinematics.kernels`;
4. ``v_slip``: mean of the ``slip_bins`` non-empty rings nearest the outer wall;
5. standard errors (``sem: blocks``, the default): samples of one frame pair and of
   neighbouring frames are correlated, so ``v_sem``, ``dv2_sem``, ``gamma_dot_sem`` and
   ``v_slip_sem`` come from delete-one-frame replicates (groups of frames beyond
   ``sem_max_groups`` frames) and each profile's own integrated autocorrelation time,
   per ring, summed up to an automatic window that includes negative lobes
   (:mod:`granlab.core.kinematics.autocorr`; medians over rings recorded as
   ``autocorrelation_time_frames``, ``sem_window_frames`` and, per profile,
   ``autocorrelation_time_frames_dv2`` ...); γ̇ and v_slip are recomputed on each
   replicate, so their errors include the correlation between rings. v_slip's
   correlation is measured on the slip rings' series together (initial monotone
   sequence rule), with its equivalent degrees of freedom ``v_slip_sem_dof``. ``sem: samples``
   gives the scatter of the particle speeds instead (the paper's error bars, far too
   small: docs/twin.md), with γ̇'s error propagated linearly and v_slip's from
   ``slip_sem_blocks`` blocks.

A table whose ``attrs["geometry_fit"]`` holds a fitted annulus (``centre_px: fit``,
written by the table readers and the detector) is analysed with that centre and wall
radii (:func:`apply_geometry_fit`).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import pandas as pd

from granlab.core.errors import ConfigError, DataError
from granlab.core.experiment import Experiment
from granlab.core.imaging.geometry import fit_circle, ring_edges
from granlab.core.kinematics import autocorr as AC
from granlab.core.kinematics.kernels import (
    azimuthal_velocities,
    ring_block_replicates,
    ring_profile,
    shear_rate,
)
from granlab.core.options import StageOptions, option
from granlab.core.schemas import validate_table

#: version of :func:`velocity_profile`'s results (part of the kinematics cache key)
KINEMATICS_VERSION = 2

__all__ = ["KINEMATICS_VERSION", "KinematicsOptions", "velocity_profile", "apply_geometry_fit",
           "plot_velocity_profile"]


class KinematicsOptions(StageOptions):
    """Options of the kinematics step (``stages.kinematics.options``)."""

    frame_step: int = option(1, "frames between the two positions of a velocity sample",
                             unit="frames", ge=1)
    ring_width_d: float = option(0.65, "width of the concentric rings", unit="d", gt=0)
    slip_bins: int = option(3, "rings nearest the outer wall averaged into v_slip", ge=1)
    gamma_smoothing_bins: float = option(
        0.5, "Gaussian low-pass of the spectral derivative (standard deviation)",
        unit="bins", ge=0)
    sem: Literal["blocks", "samples", "frames"] = option(
        "blocks", "standard errors of v, dv2, gamma_dot and v_slip: 'blocks' (delete-one-"
        "frame replicates and each profile's and ring's own integrated autocorrelation "
        "time, automatic flat-top window), 'samples' (scatter of all particle speeds of "
        "a ring, the paper's error bars; ignores correlation) or 'frames' (scatter of "
        "per-frame-pair ring means)")
    sem_max_groups: int = option(
        500, "sem 'blocks': frames are left out one at a time, or in groups of consecutive "
        "frames when there are more frames than this", ge=3)
    min_samples: int = option(2, "rings with fewer velocity samples are reported empty",
                              ge=1)
    slip_sem_blocks: int = option(
        8, "blocks of consecutive frames whose scatter gives the standard error of v_slip "
        "(1: the standard error of the particle speeds instead)", ge=1)


def apply_geometry_fit(experiment: Experiment, fit: dict[str, Any] | None) -> Experiment:
    """The experiment with a fitted annulus centre (px) and wall radii (m) applied."""
    if not fit:
        return experiment
    upd: dict[str, Any] = {"centre_px": (float(fit["centre_px"][0]), float(fit["centre_px"][1]))}
    for key in ("inner_radius_m", "outer_radius_m"):
        if fit.get(key) is not None:
            upd[key] = float(fit[key])
    geo = experiment.geometry.model_copy(update=upd)
    return experiment.model_copy(update={"geometry": geo})


def _resolve_geometry(traj: pd.DataFrame, experiment: Experiment
                      ) -> tuple[pd.DataFrame, Experiment, dict | None]:
    fit = traj.attrs.get("geometry_fit")
    if fit:
        return traj, apply_geometry_fit(experiment, fit), fit
    if experiment.geometry.centre_px == "fit":
        fit = _fit_from_table(traj, experiment)
        exp = apply_geometry_fit(experiment, fit)
        x, y, r, th = exp.cell_coordinates(traj["x_px"].to_numpy(), traj["y_px"].to_numpy())
        traj = traj.assign(x=x, y=y, r=r, theta=th)
        return traj, exp, fit
    return traj, experiment, None


def _fit_from_table(traj: pd.DataFrame, experiment: Experiment) -> dict:
    """Concentric fit of wall rows (edge ±1) or of the cloud, without plugin imports."""

    x, y = traj["x_px"].to_numpy(float), traj["y_px"].to_numpy(float)
    rad = traj["radius_px"].to_numpy(float)
    edge = traj["edge"].to_numpy() if "edge" in traj.columns else None
    if edge is None or (edge == -1).sum() < 3 or (edge == 1).sum() < 3:
        raise ConfigError("centre_px: fit needs the table reader's geometry_fit or wall rows "
                          "(edge -1/+1) in the table", field="geometry.centre_px")
    xi, yi, ri = fit_circle(x[edge == -1], y[edge == -1])
    xo, yo, ro = fit_circle(x[edge == 1], y[edge == 1])
    s = experiment.optics.pixel_size_m
    return {"centre_px": [0.5 * (xi + xo), 0.5 * (yi + yo)],
            "inner_radius_m": (ri - rad[edge == -1].mean()) * s,
            "outer_radius_m": (ro + rad[edge == 1].mean()) * s, "method": "wall-rows"}


def velocity_profile(trajectories: pd.DataFrame, experiment: Experiment,
                     options: KinematicsOptions | dict | None = None
                     ) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Ring-averaged azimuthal speed, variance and shear rate, and the wall slip.

    Parameters
    ----------
    trajectories
        ``trajectories`` table (particle ≥ 0), cell-frame ``r``, ``theta`` in m, rad.
    experiment
        Supplies R_i, R_o, the mean diameter d, the frame interval and drive sense.
    options
        :class:`KinematicsOptions` (or its dict).

    Returns
    -------
    profile, summary
        the ``velocity_profile`` table (one row per ring, plus ``r_mean``, the mean
        sample radius) and a dict with ``v_slip_m_s``, ``v_slip_sem_m_s``,
        ``n_samples``, ``ring_width_m``, ``inner_radius_m``, ``outer_radius_m``,
        ``centre_px`` and, when fitted, ``geometry_fit``.
    """
    opts = options if isinstance(options, KinematicsOptions) else \
        KinematicsOptions.model_validate(dict(options or {}))
    if experiment.geometry.kind != "annulus":
        raise ConfigError("velocity profiles need an annulus geometry",
                          field="geometry.kind", path=str(experiment.yaml_path))
    attrs = dict(trajectories.attrs)
    traj = validate_table(trajectories, "trajectories", stage="kinematics")
    traj.attrs.update(attrs)
    if (traj["particle"] < 0).any():
        raise DataError("kinematics needs tracked disks (particle >= 0)", stage="kinematics",
                        table="trajectories", column="particle")
    traj, exp, fit = _resolve_geometry(traj, experiment)
    geo = exp.geometry
    d = exp.mean_diameter_m
    width = opts.ring_width_d * d
    edges = ring_edges(geo.inner_radius_m, geo.outer_radius_m, width)
    r_mid, v, f0 = azimuthal_velocities(
        traj["particle"].to_numpy(), traj["frame"].to_numpy(), traj["r"].to_numpy(),
        traj["theta"].to_numpy(), opts.frame_step, exp.timing.frame_interval_s)
    v = v * exp.drive_sign
    if len(v) == 0:
        raise DataError(f"no disk is tracked over {opts.frame_step} frame(s)",
                        stage="kinematics", table="trajectories")
    st = ring_profile(r_mid, v, edges, groups=f0)
    sem = st["sem_groups"] if opts.sem == "frames" else st["sem"]
    empty = st["n"] < opts.min_samples
    mean = np.where(empty, np.nan, st["mean"])
    sem = np.where(empty, np.nan, sem)
    centres = 0.5 * (edges[:-1] + edges[1:])
    gd, gs = shear_rate(mean, centres, width, sem, opts.gamma_smoothing_bins)
    prof = pd.DataFrame({
        "dr": centres - geo.inner_radius_m, "r": centres, "v_theta": mean, "v_sem": sem,
        "dv2": np.where(empty, np.nan, st["var"]), "gamma_dot": gd, "gamma_dot_sem": gs,
        "n": st["n"], "r_mean": st["r_mean"],
    })
    block_info: dict[str, Any] = {}
    if opts.sem == "blocks":
        prof, block_info = _block_errors(r_mid, v, f0, edges, prof, opts)
    prof = validate_table(prof, "velocity_profile", stage="kinematics")
    summary = _summary(prof, opts, exp, width, len(v), fit)
    if block_info:
        summary.update(block_info)
    else:
        summary.update(_slip_sem_blocks(r_mid, v, f0, edges, prof, opts,
                                        summary["v_slip_sem_m_s"]))
    return prof, summary


def _block_errors(r_mid, v, f0, edges, prof: pd.DataFrame, opts: KinematicsOptions
                  ) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Standard errors of v, dv2, gamma_dot and v_slip from delete-one-group replicates
    and each profile's own autocorrelation (see :mod:`granlab.core.kinematics.autocorr`);
    the profile with them, and the details (median τ and window over rings)."""
    group, n_groups, length = AC.frame_groups(f0, opts.sem_max_groups)
    info: dict[str, Any] = {"sem_method": "gamma (flat-top window)", "sem_group_frames": length,
                            "sem_groups": n_groups, "v_slip_sem_samples_m_s": float("nan")}
    if n_groups < 3:
        info["sem_method"] = "samples (fewer than 3 frames)"
        return prof.assign(dv2_sem=np.nan), info
    rep = ring_block_replicates(r_mid, v, edges, group, n_groups)
    empty = ~np.isfinite(prof["v_theta"].to_numpy(float))
    mean = np.where(empty[None, :], np.nan, rep["mean"])
    centres, width = prof["r"].to_numpy(float), float(edges[1] - edges[0])
    gd = np.array([shear_rate(m, centres, width, None, opts.gamma_smoothing_bins)[0]
                   for m in mean])
    ok = np.flatnonzero(~empty)[-opts.slip_bins:]
    slips = np.nanmean(mean[:, ok], axis=1) if len(ok) else np.full(n_groups, np.nan)
    info["v_slip_sem_samples_m_s"] = float(np.sqrt(np.nansum(
        prof["v_sem"].to_numpy(float)[ok] ** 2)) / max(len(ok), 1))
    sems = {}
    for name, reps in (("v", mean), ("gamma_dot", gd), ("dv2", rep["var"])):
        sem, tau, win = AC.replicate_sem(reps)
        sems[name] = sem
        suffix = "" if name == "v" else f"_{name}"
        info[f"autocorrelation_time_frames{suffix}"] = _median(tau) * length
        info[f"sem_window_frames{suffix}"] = _median(win) * length
    info.update(_slip_sem(slips, mean[:, ok], length))
    info["v_slip_sem_blocks"] = n_groups
    out = prof.assign(v_sem=sems["v"], gamma_dot_sem=sems["gamma_dot"],
                      dv2_sem=np.where(empty, np.nan, sems["dv2"]))
    return out, info


def _slip_sem(slips: np.ndarray, rings: np.ndarray, length: int) -> dict[str, Any]:
    """v_slip's standard error from its replicates, with the autocorrelation pooled over
    the replicate series of the slip rings (initial monotone sequence rule; a single
    series of a weakly correlated quantity hides correlations that the rings together
    show); τ and the last lag summed in frames, and the equivalent degrees of freedom."""
    sem, at, dof = AC.pooled_replicate_sem(slips, rings)
    return {"v_slip_sem_m_s": float(sem), "autocorrelation_time_frames_v_slip": at.tau * length,
            "sem_window_frames_v_slip": float(at.window * length), "v_slip_sem_dof": dof,
            "v_slip_sem_method": "initial monotone sequence, pooled over the slip rings"}


def _median(a) -> float:
    a = np.asarray(a, float)
    return float(np.nanmedian(a)) if np.isfinite(a).any() else float("nan")


def _slip_sem_blocks(r_mid, v, f0, edges, prof: pd.DataFrame, opts: KinematicsOptions,
                     sem_samples: float) -> dict[str, Any]:
    """v_slip's standard error from ``slip_sem_blocks`` blocks of consecutive frames
    (unchanged, the particle-speed one, when fewer than 2 blocks have all slip rings)."""
    out: dict[str, Any] = {"v_slip_sem_samples_m_s": sem_samples, "v_slip_sem_blocks": 0}
    ok = np.flatnonzero(np.isfinite(prof["v_theta"].to_numpy()))[-opts.slip_bins:]
    if opts.slip_sem_blocks < 2 or not len(ok):
        return out
    frames = np.unique(f0)
    nb = min(opts.slip_sem_blocks, frames.size)
    if nb < 2:
        return out
    block = np.searchsorted(frames, f0) * nb // frames.size
    slips = []
    for b in range(nb):
        sel = block == b
        st = ring_profile(r_mid[sel], v[sel], edges)
        m = st["mean"][ok]
        if np.isfinite(m).all():
            slips.append(float(m.mean()))
    if len(slips) < 2:
        return out
    sem = float(np.std(slips, ddof=1) / np.sqrt(len(slips)))
    return {"v_slip_sem_samples_m_s": sem_samples, "v_slip_sem_m_s": sem,
            "v_slip_sem_blocks": len(slips), "v_slip_sem_dof": float(len(slips) - 1)}


def _summary(prof: pd.DataFrame, opts: KinematicsOptions, exp: Experiment, width: float,
             n_samples: int, fit: dict | None) -> dict[str, Any]:
    ok = prof[np.isfinite(prof["v_theta"])]
    last = ok.tail(opts.slip_bins)
    v_slip = float(last["v_theta"].mean()) if len(last) else float("nan")
    v_slip_sem = float(np.sqrt(np.nansum(last["v_sem"] ** 2)) / max(len(last), 1))
    out: dict[str, Any] = {
        "v_slip_m_s": v_slip, "v_slip_sem_m_s": v_slip_sem,
        "v_slip_dr_m": [float(x) for x in last["dr"]],
        "v_slip_wall_gap_d": float((exp.geometry.outer_radius_m - last["r"].max())
                                   / exp.mean_diameter_m) if len(last) else float("nan"),
        "n_samples": int(n_samples), "n_rings": int(len(prof)),
        "ring_width_m": float(width), "frame_step": opts.frame_step,
        "inner_radius_m": float(exp.geometry.inner_radius_m),
        "outer_radius_m": float(exp.geometry.outer_radius_m),
        "centre_px": list(exp.centre_px()), "diameter_m": float(exp.mean_diameter_m),
        "inner_wall_speed_m_s": float(exp.drive.inner_wall_speed_m_s),
    }
    if fit:
        out["geometry_fit"] = {k: (list(v) if isinstance(v, tuple) else v)
                               for k, v in fit.items()}
    return out


def plot_velocity_profile(profile: pd.DataFrame, diameter_m: float, ax=None, label=None,
                          **kw):
    """v(Δr) on a log axis, Δr in diameters, with standard-error bars. Returns the axes."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(5, 3.6))
    p = profile[np.isfinite(profile["v_theta"]) & (profile["v_theta"] > 0)]
    ax.errorbar(p["dr"] / diameter_m, p["v_theta"], yerr=p["v_sem"], fmt="o", ms=3,
                capsize=2, label=label, **kw)
    ax.set_yscale("log")
    ax.set_xlabel("Δr / d")
    ax.set_ylabel("v (m/s)")
    return ax
