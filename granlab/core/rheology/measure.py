"""Measured rheology: μ, I and θ on the velocity bins, with propagated standard errors.

Conventions (docs/stages/rheology.md): μ = τ/P, I = γ̇ d / √(P/ρ_A), θ = ρ_A δv² / (D P), with
the tensorial shear rate γ̇ = ½(∂v/∂r − v/r) taken with the sign that makes it positive
for the flow driven by the inner wall, ρ_A = ρ h the areal grain density, 2-D stresses
in N/m and d the mean grain diameter.

The stress profile is linearly interpolated onto the velocity bins (NaN outside the
radii it covers). Tracking-only data (no stress profile) need the explicit option
``assume_stress``: τ(r) ∝ 1/r² (torque balance of a steady annular flow) with a given
torque or inner-wall stress ratio, and a uniform pressure. Errors are first-order
(linearised) propagation of independent standard errors: the stress SEM is
``std/√n_frames`` (frames are treated as independent), the SEM of the velocity
variance is ``δv² √(2/(n − 1))`` (Gaussian sampling of a variance).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import pandas as pd

from granlab.core.errors import ConfigError, DataError
from granlab.core.experiment import Experiment
from granlab.core.options import StageOptions, option
from granlab.core.schemas import validate_table
from granlab.core.stages import ExperimentProfiles


class RheologyOptions(StageOptions):
    """Options of the rheology measurement (``stages.rheology.options``)."""

    D: int = option(2, "number of space dimensions in theta = rho_A dv2 / (D P)", "", ge=1,
                    le=3)
    assume_stress: bool = option(
        False, "no measured stress: assume tau = M/(2 pi r^2) and a uniform pressure "
        "(tracking-only data; the report says so)")
    assumed_pressure_n_per_m: float | None = option(
        None, "uniform 2-D pressure used with assume_stress", "N/m", gt=0)
    assumed_torque_per_length: float | None = option(
        None, "torque on the inner wall per unit thickness M (tau = M/(2 pi r^2)), with "
        "assume_stress", "N m/m", gt=0)
    assumed_mu_inner: float | None = option(
        None, "alternative to the torque: stress ratio tau/P at the inner wall, with "
        "assume_stress", "", gt=0)
    stress_error: Literal["sem", "std"] = option(
        "sem", "error of tau, P and mu: the stress profile's standard errors tau_sem, "
        "pressure_sem, mu_sem (per-frame series and their autocorrelation; mu's from the "
        "ratio; std/sqrt(n_frames) and independent tau, P when absent) ('sem') or the std "
        "over frames")


def measure_rheology(
    velocity_profile: pd.DataFrame,
    stress_profile: pd.DataFrame | None,
    experiment: Experiment,
    options: RheologyOptions | None = None,
) -> pd.DataFrame:
    """The ``rheology_measured`` table of one experiment, on the velocity bins.

    Parameters
    ----------
    velocity_profile : DataFrame, ``velocity_profile`` schema
    stress_profile : DataFrame, ``stress_profile`` schema, or None (tracking only:
        needs ``options.assume_stress``)
    experiment : Experiment (geometry, mean diameter, areal density)
    options : RheologyOptions

    Returns
    -------
    DataFrame, ``rheology_measured`` schema plus ``tau``, ``pressure``, ``gamma_dot``
    and their errors; ``attrs["stress_source"]`` says whether stress was measured or
    assumed.
    """
    options = options or RheologyOptions()
    vel = validate_table(velocity_profile, "velocity_profile", stage="rheology")
    if len(vel) == 0:
        raise DataError("empty velocity profile", stage="rheology", table="velocity_profile",
                        path=experiment.name)
    r = vel["r"].to_numpy()
    if stress_profile is None:
        tau, tau_sem, p, p_sem, source = _assumed_stress(r, experiment, options)
        mu_sem_st = None
    else:
        if options.assume_stress:
            raise ConfigError("assume_stress is set but a stress profile exists; unset one",
                              field="stages.rheology.options.assume_stress")
        tau, tau_sem, p, p_sem, mu_sem_st = _stress_on_bins(stress_profile, r, options)
        source = "measured"
    gd, gd_sem = _shear_rate(vel)
    d = experiment.mean_diameter_m
    rho_a = experiment.particles.areal_density_kg_m2
    with np.errstate(divide="ignore", invalid="ignore"):
        mu = tau / p
        mu_sem = np.sqrt(tau_sem**2 + (mu * p_sem) ** 2) / p
        if mu_sem_st is not None:  # the coarse-grainer's error of the ratio itself
            mu_sem = np.where(np.isfinite(mu_sem_st), mu_sem_st, mu_sem)
        t_inert = d / np.sqrt(p / rho_a)
        i_num = gd * t_inert
        i_sem = t_inert * np.sqrt(gd_sem**2 + (0.5 * gd * p_sem / p) ** 2)
        dv2 = vel["dv2"].to_numpy()
        n = vel["n"].to_numpy().astype(float)
        dv2_sem = (vel["dv2_sem"].to_numpy(float) if "dv2_sem" in vel.columns else  # blocks
                   np.where(n > 1, np.abs(dv2) * np.sqrt(2.0 / np.maximum(n - 1, 1)), np.nan))
        theta = rho_a * dv2 / (options.D * p)
        theta_sem = np.sqrt((rho_a * dv2_sem / (options.D * p)) ** 2 + (theta * p_sem / p) ** 2)
    out = pd.DataFrame({
        "dr": vel["dr"].to_numpy(), "r": r, "mu": mu, "mu_sem": mu_sem, "I": i_num,
        "I_sem": i_sem, "theta_T": theta, "theta_T_sem": theta_sem, "tau": tau,
        "tau_sem": tau_sem, "pressure": p, "pressure_sem": p_sem, "gamma_dot": gd,
        "gamma_dot_sem": gd_sem,
    })
    out = validate_table(out, "rheology_measured", stage="rheology")
    out.attrs["stress_source"] = source
    return out


def _shear_rate(vel: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """γ̇ with the sign that is positive for the driven flow (the table stores the signed
    ½(∂v/∂r − v/r), negative when the inner wall drives a positive v)."""
    gd = vel["gamma_dot"].to_numpy(dtype=float)
    sem = np.abs(vel["gamma_dot_sem"].to_numpy(dtype=float))
    finite = np.isfinite(gd)
    if finite.any() and np.sum(gd[finite]) < 0:
        gd = -gd
    return gd, sem


def _stress_on_bins(stress: pd.DataFrame, r: np.ndarray, options: RheologyOptions):
    st = validate_table(stress, "stress_profile", stage="rheology")
    ok = np.isfinite(st["tau"].to_numpy()) & np.isfinite(st["pressure"].to_numpy())
    st = st[ok].sort_values("r")
    if len(st) < 2:
        raise DataError("the stress profile has fewer than two finite bins", stage="rheology",
                        table="stress_profile")
    rs = st["r"].to_numpy()
    div = np.sqrt(np.maximum(st["n_frames"].to_numpy(float), 1.0))
    if options.stress_error == "std":
        div = np.ones_like(div)
    inside = (r >= rs[0] - 1e-12) & (r <= rs[-1] + 1e-12)

    def on_bins(values):
        out = np.interp(r, rs, values)
        return np.where(inside, out, np.nan)

    def err(name):  # block-jackknife (+ force) errors of the coarse-grainer if given
        if options.stress_error == "sem" and f"{name}_sem" in st.columns and np.isfinite(
                st[f"{name}_sem"].to_numpy(float)).any():
            return on_bins(np.nan_to_num(st[f"{name}_sem"].to_numpy(float)))
        return on_bins(np.nan_to_num(st[f"{name}_std"].to_numpy()) / div)

    mu_sem = None  # τ and P fluctuate together: the ratio's own error when given
    if options.stress_error == "sem" and "mu_sem" in st.columns and np.isfinite(
            st["mu_sem"].to_numpy(float)).any():
        mu_sem = on_bins(st["mu_sem"].to_numpy(float))
    return (np.abs(on_bins(st["tau"].to_numpy())), err("tau"),
            on_bins(st["pressure"].to_numpy()), err("pressure"), mu_sem)


def _assumed_stress(r: np.ndarray, experiment: Experiment, options: RheologyOptions):
    where = "stages.rheology.options"
    if not options.assume_stress:
        raise ConfigError(
            f"experiment {experiment.name!r} has no stress profile", field=where,
            hint="measure stress (forces + coarse-graining) or set assume_stress: true with "
            "assumed_pressure_n_per_m and assumed_torque_per_length or assumed_mu_inner")
    p0 = options.assumed_pressure_n_per_m
    if p0 is None:
        raise ConfigError("assume_stress needs assumed_pressure_n_per_m",
                          field=f"{where}.assumed_pressure_n_per_m")
    m_torque, mu_in = options.assumed_torque_per_length, options.assumed_mu_inner
    if (m_torque is None) == (mu_in is None):
        raise ConfigError("assume_stress needs exactly one of assumed_torque_per_length and "
                          "assumed_mu_inner", field=f"{where}.assumed_torque_per_length")
    ri = float(experiment.geometry.inner_radius_m or np.min(r))
    if m_torque is None:
        m_torque = 2.0 * np.pi * ri**2 * mu_in * p0
    tau = m_torque / (2.0 * np.pi * r**2)
    zeros = np.zeros_like(r)
    source = (f"assumed: tau = M/(2 pi r^2), M = {m_torque:.6g} N m/m "
              f"(mu at R_i = {m_torque / (2 * np.pi * ri**2 * p0):.4g}), uniform P = {p0:.6g} N/m")
    return tau, zeros, np.full_like(r, p0), zeros, source


def experiment_profiles(
    name: str,
    experiment: Experiment,
    velocity_profile: pd.DataFrame,
    stress_profile: pd.DataFrame | None,
    measured: pd.DataFrame,
    v_slip_m_s: float,
) -> ExperimentProfiles:
    """What a rheology model sees of one experiment (measured fields + boundary data).

    ``v_slip_m_s`` is the measured slip (kinematics) or a slip predictor's value.
    ``extra`` carries ``stress_source`` (``"measured"`` or the assumed-stress recipe).
    """
    if not np.isfinite(v_slip_m_s):
        raise DataError(f"experiment {name!r}: the wall slip is not finite", stage="rheology",
                        field="v_slip_m_s")
    geo = experiment.geometry
    vel = validate_table(velocity_profile, "velocity_profile", stage="rheology")
    meas = validate_table(measured, "rheology_measured", stage="rheology")
    meas.attrs.update(measured.attrs)
    source = measured.attrs.get("stress_source",
                                "measured" if stress_profile is not None else "assumed")
    r_in = float(geo.inner_radius_m) if geo.inner_radius_m else float(vel["r"].min())
    r_out = float(geo.outer_radius_m) if geo.outer_radius_m else float(vel["r"].max())
    return ExperimentProfiles(
        name=name, velocity=vel, measured=meas, stress=stress_profile,
        inner_radius_m=r_in, outer_radius_m=r_out, diameter_m=experiment.mean_diameter_m,
        areal_density_kg_m2=experiment.particles.areal_density_kg_m2,
        v_slip_m_s=float(v_slip_m_s), inner_wall_speed_m_s=experiment.drive.inner_wall_speed_m_s,
        extra={"stress_source": source, "stress_assumed": source != "measured"},
    )
