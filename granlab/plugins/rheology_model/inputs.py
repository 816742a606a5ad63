"""From an :class:`ExperimentProfiles` to the arrays and callables the kernels need."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from granlab.core.errors import DataError
from granlab.core.options import StageOptions, option
from granlab.core.stages import ExperimentProfiles, SlipAnchor

from .grid import interpolate_profile, smooth_profile


class ProfileModelOptions(StageOptions):
    """Options shared by the models that predict v(Δr) from the measured μ(r), P(r)."""

    n_nodes: int = option(2001, "nodes of the fine radial grid between the outermost bins",
                          "", ge=11, le=200_001)
    richardson: bool = option(True, "Richardson extrapolation with the halved grid (4th order)")
    smooth_mu_d: float = option(
        0.0, "Gaussian smoothing (standard deviation) of the measured mu(r) before the solve; "
        "0 = none. Use it when noisy mu(r) crosses mu_s several times", "d", ge=0)
    mu_interp: Literal["linear", "pchip"] = option(
        "linear", "interpolation of mu(r), P(r) between bins (constant beyond the data)")
    wall_bins: int = option(1, "bins nearest each wall averaged for the wall boundary value",
                            "", ge=1)
    slip_anchor: Literal["slip_bins", "outer_wall"] = option(
        "slip_bins", "how v_slip is imposed: the mean predicted speed of the slip_bins outermost "
        "bins equals v_slip (its definition in kinematics), or v(R_o) = v_slip at the outer "
        "wall (rigid rotation between the last bin and R_o)")
    slip_bins: int = option(3, "bins that define v_slip (kinematics uses 3)", "", ge=1)


@dataclass(frozen=True)
class ProfileInputs:
    """One experiment's bins and interpolants, in SI units (read-only: shared by every
    evaluation of a model on the experiment)."""

    r: np.ndarray  # (n,) bin radii, m
    dr: np.ndarray  # (n,) m
    mu_bins: np.ndarray  # (n,) stress ratio used by the model (smoothed, gaps filled)
    pressure_bins: np.ndarray  # (n,) N/m
    gamma_dot_bins: np.ndarray  # (n,) 1/s, measured magnitude
    r_lo: float
    r_hi: float
    r_anchor: float | np.ndarray  # a radius, or the slip bins (their mean speed = v_slip)
    v_anchor_m_s: float
    d_m: float
    rho_a: float
    mu_interp: str
    wall_fluidity: tuple[float, float] | None = None  # (inner, outer) g given, 1/s

    def mu_fn(self, r: np.ndarray) -> np.ndarray:
        return interpolate_profile(self.r, self.mu_bins, r, self.mu_interp)

    def pressure_fn(self, r: np.ndarray) -> np.ndarray:
        return interpolate_profile(self.r, self.pressure_bins, r, self.mu_interp)

    def wall_values(self, field: np.ndarray, n_bins: int) -> tuple[float, float]:
        """Means of ``field`` over its ``n_bins`` first and last finite bins, clipped at 0
        (a noisy negative shear rate near a wall means "no measurable flow")."""
        f = np.asarray(field, float)
        f = f[np.isfinite(f)]
        if not len(f):
            return 0.0, 0.0
        return float(max(f[:n_bins].mean(), 0.0)), float(max(f[-n_bins:].mean(), 0.0))

    def wall_g(self, n_bins: int) -> tuple[float, float]:
        """Fluidity g = γ̇/μ (1/s) at the inner and outer wall: the given boundary values
        (``extra["wall_fluidity_1_s"]`` of the experiment, a prediction that does not
        use this wall's kinematics), else the measured γ̇/μ of the ``n_bins`` wall bins."""
        if self.wall_fluidity is not None:
            return self.wall_fluidity
        return measured_wall_g(self, n_bins)


def measured_wall_g(inp: ProfileInputs, n_bins: int) -> tuple[float, float]:
    """Measured fluidity γ̇/μ (1/s) averaged over the ``n_bins`` bins next to each wall."""
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(inp.mu_bins > 0, inp.gamma_dot_bins / inp.mu_bins, np.nan)
    return inp.wall_values(g, n_bins)


def _column(df, name):
    return df[name].to_numpy(dtype=float) if df is not None and name in df.columns else None


def pressure_on_bins(data: ExperimentProfiles, r: np.ndarray) -> np.ndarray:
    """P on the bins: the measured table's ``pressure``, else the stress profile, else
    ρ_A (γ̇ d / I)² from the measured I and γ̇."""
    p = _column(data.measured, "pressure")
    if p is not None and np.isfinite(p).sum() >= 2:
        return p
    if data.stress is not None and len(data.stress):
        st = data.stress.sort_values("r")
        return np.interp(r, st["r"].to_numpy(float), st["pressure"].to_numpy(float))
    gd, i_num = _column(data.measured, "gamma_dot"), _column(data.measured, "I")
    if gd is not None and i_num is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            p = data.areal_density_kg_m2 * (gd * data.diameter_m / i_num) ** 2
        p[~np.isfinite(p) | (p <= 0)] = np.nan
        if np.isfinite(p).sum() >= 2:
            return p
    raise DataError(f"experiment {data.name!r}: no pressure on the bins", stage="rheology",
                    table="rheology_measured", column="pressure")


def _speed_bins(data: ExperimentProfiles, r: np.ndarray) -> np.ndarray:
    """Bins with a measured speed (kinematics leaves empty rings NaN): the solve spans
    the first to the last of them, and the slip is the mean of the last ones. For a
    prediction blind to the wall's kinematics (``extra["blind"]``): the bins with a
    measured μ instead."""
    if data.extra.get("blind"):
        valid = np.isfinite(data.measured["mu"].to_numpy(dtype=float))
        if valid.sum() < 5:
            raise DataError(f"experiment {data.name!r}: fewer than 5 bins with a mu",
                            stage="rheology", table="rheology_measured", column="mu")
        return valid
    vel = data.velocity
    if vel is None or "v_theta" not in vel or len(vel) != len(r):
        return np.ones(len(r), bool)
    valid = np.isfinite(vel["v_theta"].to_numpy(dtype=float))
    if valid.sum() < 5:
        raise DataError(f"experiment {data.name!r}: fewer than 5 bins with a speed",
                        stage="rheology", table="velocity_profile", column="v_theta")
    return valid


def slip_anchor(data: ExperimentProfiles, opts: ProfileModelOptions) -> SlipAnchor:
    """The slip anchor of the profile models (their ``slip_anchor`` method): option
    ``slip_anchor`` ``slip_bins`` (mean speed of the ``slip_bins`` outermost bins with a
    measured speed equals v_slip) or ``outer_wall`` (v(R_o) = v_slip)."""
    v = float(data.v_slip_m_s)
    if opts.slip_anchor == "outer_wall":
        return SlipAnchor("outer_wall", float(data.outer_radius_m), v)
    r = data.measured["r"].to_numpy(dtype=float)
    return SlipAnchor("slip_bins", r[_speed_bins(data, r)][-opts.slip_bins:].copy(), v)


def profile_inputs(data: ExperimentProfiles, opts: ProfileModelOptions) -> ProfileInputs:
    """Bins, μ and P profiles, anchor of the slip for one experiment (computed once per
    ``data`` and ``opts``: :meth:`ExperimentProfiles.derived`)."""
    return data.derived(("profile_inputs", opts), lambda: _profile_inputs(data, opts))


def _profile_inputs(data: ExperimentProfiles, opts: ProfileModelOptions) -> ProfileInputs:
    meas = data.measured
    r = meas["r"].to_numpy(dtype=float)
    if len(r) < 5:
        raise DataError(f"experiment {data.name!r}: fewer than 5 bins", stage="rheology",
                        table="rheology_measured")
    mu = meas["mu"].to_numpy(dtype=float)
    if np.isfinite(mu).sum() < 2:
        raise DataError(f"experiment {data.name!r}: fewer than two finite mu values",
                        stage="rheology", table="rheology_measured", column="mu")
    mu = smooth_profile(r, mu, opts.smooth_mu_d * data.diameter_m)
    mu = interpolate_profile(r, mu, r, "linear")  # fill gaps (constant at the ends)
    p = interpolate_profile(r, pressure_on_bins(data, r), r, "linear")
    gd = _column(meas, "gamma_dot")
    if gd is None:
        gd = data.velocity["gamma_dot"].to_numpy(dtype=float)
        gd = -gd if np.nansum(gd) < 0 else gd
    valid = _speed_bins(data, r)
    r_lo, r_hi = float(r[valid][0]), float(r[valid][-1])
    anchor = slip_anchor(data, opts)
    gd = np.where(valid, gd, np.nan)
    given = data.extra.get("wall_fluidity_1_s")
    given = None if given is None else (float(given[0]), float(given[1]))
    return ProfileInputs(r=_frozen(r), dr=_frozen(meas["dr"].to_numpy(dtype=float)),
                         mu_bins=_frozen(mu), pressure_bins=_frozen(p),
                         gamma_dot_bins=_frozen(gd), r_lo=r_lo, r_hi=r_hi,
                         r_anchor=_frozen(anchor.radii_m), v_anchor_m_s=anchor.v_m_s,
                         d_m=float(data.diameter_m), rho_a=float(data.areal_density_kg_m2),
                         mu_interp=opts.mu_interp, wall_fluidity=given)


def _frozen(values):
    """A read-only copy of an array (a float unchanged)."""
    if not isinstance(values, np.ndarray):
        return values
    out = values.copy()
    out.flags.writeable = False
    return out
