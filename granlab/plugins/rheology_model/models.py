"""Built-in rheology models: nonlocal-kk, local, bouzid (speed profiles) and kim-kamrin (μ).

Each class declares its parameters and predicts, for one experiment, the profiles it
can on the measured bins; the shared fitter (:mod:`granlab.core.rheology.fitting`) estimates
one parameter set across experiments. Conventions: tensorial γ̇ = ½(∂v/∂r − v/r)
(so b is twice Kamrin's engineering-rate value, g half), areal density ρ_A.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
import pandas as pd

from granlab.core.options import option
from granlab.core.stages import (
    ExperimentProfiles,
    Parameter,
    RheologyModel,
    SlipAnchor,
    StageOptions,
)

from .bouzid_kernel import bouzid_speed_profile
from .grid import inverse_speed_integral, speed_from_integral, uniform_grid
from .inputs import ProfileModelOptions, measured_wall_g, profile_inputs, slip_anchor
from .nonlocal_kernel import inertial_time, nonlocal_speed_profile

MU_S = Parameter("mu_s", 0.38, 0.05, 1.2, "", "yield stress ratio mu_s")
B = Parameter("b", 1.9, 0.05, 50.0, "", "local slope b of mu - mu_s = b I (tensorial rate: "
              "twice Kamrin's engineering-rate b)", log_scale=True)


def _frame(inp, out: Mapping[str, np.ndarray]) -> pd.DataFrame:
    """The prediction table: bins (dr, r) and the predicted fields, one float block (a
    fit builds thousands: one 2-D array is half the cost of a table of columns)."""
    names = ["dr", "r"] + [k for k in ("v_theta", "gamma_dot", "g", "mu", "I") if k in out]
    cols = [inp.dr, inp.r] + [np.asarray(out[k], float) for k in names[2:]]
    return pd.DataFrame(np.column_stack(cols), columns=names)


class NonlocalKK(RheologyModel):
    """Cooperative nonlocal model (Kamrin & Koval 2012) on the measured μ(r), P(r)."""

    name = "nonlocal-kk"
    version = "1"
    description = "cooperative nonlocal fluidity model g'' + g'/r = (g - g_loc)/xi^2"
    parameters = (
        Parameter("A", 0.5, 0.01, 5.0, "", "nonlocal amplitude: xi = A d / sqrt|mu - mu_s|",
                  log_scale=True),
        B,
        MU_S,
    )
    targets = ("v_theta",)

    class Options(ProfileModelOptions):
        wall_bc: Literal["measured", "zero_flux"] = option(
            "measured", "fluidity at the walls: measured gamma_dot/mu of the wall bins (the "
            "paper), or zero flux g' = 0")

    def wall_fluidity(self, data: ExperimentProfiles) -> tuple[float, float] | None:
        """Measured fluidity γ̇/μ (1/s) at the (inner, outer) wall that the solve imposes;
        None with ``wall_bc: zero_flux`` (no wall value used)."""
        if self.options.wall_bc != "measured":
            return None
        return measured_wall_g(profile_inputs(data, self.options), self.options.wall_bins)

    def slip_anchor(self, data: ExperimentProfiles) -> SlipAnchor:
        return slip_anchor(data, self.options)

    def predict(self, params: Mapping[str, float], data: ExperimentProfiles) -> pd.DataFrame:
        o = self.options
        inp = profile_inputs(data, o)
        g_lo, g_hi = inp.wall_g(o.wall_bins)
        bc = "dirichlet" if o.wall_bc == "measured" else "zero_flux"
        out = nonlocal_speed_profile(
            inp.r, inp.r_lo, inp.r_hi, inp.mu_fn, inp.pressure_fn, float(params["A"]),
            float(params["b"]), float(params["mu_s"]), inp.d_m, inp.rho_a, g_lo, g_hi,
            inp.r_anchor, inp.v_anchor_m_s, bc, bc, o.n_nodes, o.richardson)
        return _frame(inp, out)


class LocalRheology(RheologyModel):
    """Local μ(I): I = (μ − μ_s)/b above μ_s, no flow below (rigid rotation with the slip)."""

    name = "local"
    version = "1"
    description = "local mu(I) rheology: I = (mu - mu_s)/b for mu > mu_s, else 0"
    parameters = (B, MU_S)
    targets = ("v_theta",)

    class Options(ProfileModelOptions):
        pass

    def slip_anchor(self, data: ExperimentProfiles) -> SlipAnchor:
        return slip_anchor(data, self.options)

    def predict(self, params: Mapping[str, float], data: ExperimentProfiles) -> pd.DataFrame:
        o = self.options
        inp = profile_inputs(data, o)
        b, mu_s = float(params["b"]), float(params["mu_s"])
        r = uniform_grid(inp.r_lo, inp.r_hi, o.n_nodes)
        mu = inp.mu_fn(r)
        gd = np.maximum(mu - mu_s, 0.0) / b / inertial_time(inp.pressure_fn(r), inp.d_m,
                                                            inp.rho_a)
        w = inverse_speed_integral(r, gd)
        v = speed_from_integral(inp.r, r, w, inp.r_anchor, inp.v_anchor_m_s)
        i_bins = np.maximum(inp.mu_bins - mu_s, 0.0) / b
        gd_bins = i_bins / inertial_time(inp.pressure_bins, inp.d_m, inp.rho_a)
        return _frame(inp, {"v_theta": v, "gamma_dot": gd_bins, "I": i_bins,
                            "mu": inp.mu_bins, "g": gd_bins / np.maximum(inp.mu_bins, 1e-300)})


class BouzidGradient(RheologyModel):
    """Gradient nonlocal model of Bouzid et al. (2013), solved for I(r) given μ(r)."""

    name = "bouzid"
    version = "1"
    description = "gradient nonlocal model mu = mu_loc(I) [1 - nu d^2 lap(I) / I]"
    parameters = (
        MU_S,
        B,
        Parameter("nu", 1.0, 1e-3, 100.0, "", "nonlocal amplitude nu", log_scale=True),
    )
    targets = ("v_theta",)

    class Options(ProfileModelOptions):
        n_nodes: int = option(1001, "nodes of the fine radial grid between the outermost bins "
                              "(each Newton step solves this grid and its halving)", "",
                              ge=11, le=200_001)

    def wall_fluidity(self, data: ExperimentProfiles) -> tuple[float, float]:
        """Measured fluidity γ̇/μ (1/s) at the (inner, outer) wall; the solve imposes
        I = g μ t_i there."""
        return measured_wall_g(profile_inputs(data, self.options), self.options.wall_bins)

    def slip_anchor(self, data: ExperimentProfiles) -> SlipAnchor:
        return slip_anchor(data, self.options)

    def predict(self, params: Mapping[str, float], data: ExperimentProfiles) -> pd.DataFrame:
        o = self.options
        inp = profile_inputs(data, o)
        t_bins = inertial_time(inp.pressure_bins, inp.d_m, inp.rho_a)
        if inp.wall_fluidity is None:
            i_lo, i_hi = inp.wall_values(inp.gamma_dot_bins * t_bins, o.wall_bins)
        else:  # given wall fluidity: I = g mu t_i with the wall bins' mu and t_i
            mt_lo, mt_hi = inp.wall_values(inp.mu_bins * t_bins, o.wall_bins)
            i_lo, i_hi = inp.wall_fluidity[0] * mt_lo, inp.wall_fluidity[1] * mt_hi
        floor = 1e-12
        out = bouzid_speed_profile(
            inp.r, inp.r_lo, inp.r_hi, inp.mu_fn, inp.pressure_fn, float(params["mu_s"]),
            float(params["b"]), float(params["nu"]), inp.d_m, inp.rho_a, max(i_lo, floor),
            max(i_hi, floor), inp.r_anchor, inp.v_anchor_m_s, o.n_nodes, o.richardson)
        return _frame(inp, out)


class KimKamrin(RheologyModel):
    """θ-rescaling of Kim & Kamrin (2020): μ θ^p = f(I), master curve f(I) = a I^n.

    Fitted to the measured μ at the measured (I, θ); p = 1/8 is the 2-D value
    (``Options.p`` fixes it). The speed is predicted too, by inverting the master curve
    for I on the bins (not fitted). ``diagnostics`` measures the collapse.
    """

    name = "kim-kamrin"
    version = "1"
    description = "granular-temperature rescaling mu theta^p = a I^n across walls"
    parameters = (
        Parameter("p", 0.125, 0.0, 1.0, "", "exponent of theta (2-D: 1/8)"),
        Parameter("a", 0.5, 1e-3, 100.0, "", "master-curve amplitude", log_scale=True),
        Parameter("n", 0.1, 1e-4, 2.0, "", "master-curve exponent of I"),
    )
    targets = ("mu",)

    class Options(StageOptions):
        p: float | None = option(None, "fix the exponent p (e.g. 0.125); None fits it", "",
                                 ge=0)

    def fixed_parameters(self) -> dict[str, float]:
        return {} if self.options.p is None else {"p": float(self.options.p)}

    def predict(self, params: Mapping[str, float], data: ExperimentProfiles) -> pd.DataFrame:
        p, a, n = (float(params[k]) for k in ("p", "a", "n"))
        m = data.measured
        i_num = m["I"].to_numpy(float)
        theta = m["theta_T"].to_numpy(float)
        mu_meas = m["mu"].to_numpy(float)
        ok = (i_num > 0) & (theta > 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mu = np.where(ok, a * np.abs(i_num) ** n / np.abs(theta) ** p, np.nan)
            i_inv = np.where((mu_meas > 0) & (theta > 0),
                             (np.abs(mu_meas) * np.abs(theta) ** p / a) ** (1.0 / n), np.nan)
        out = {"mu": mu, "I": i_num}
        out.update(self._speed(data, i_inv, self.slip_anchor(data)))
        return pd.DataFrame({"dr": m["dr"].to_numpy(float), "r": m["r"].to_numpy(float), **out})

    @staticmethod
    def _speed(data: ExperimentProfiles, i_inv: np.ndarray,
               anchor: SlipAnchor) -> dict[str, np.ndarray]:
        m = data.measured
        r = m["r"].to_numpy(float)
        if "pressure" not in m.columns or not np.isfinite(i_inv).all():
            return {}
        gd = i_inv / inertial_time(m["pressure"].to_numpy(float), data.diameter_m,
                                   data.areal_density_kg_m2)
        if not np.isfinite(gd).all():
            return {}
        w = inverse_speed_integral(r, gd)
        return {"v_theta": speed_from_integral(r, r, w, anchor.radii_m, anchor.v_m_s),
                "gamma_dot": gd}

    def diagnostics(self, params: Mapping[str, float],
                    data: Sequence[ExperimentProfiles]) -> dict[str, Any]:
        """Collapse measure: spread of log μθ^p about the master curve, before (p = 0,
        master curve refitted) and after rescaling, overall and between walls."""
        return collapse_measure(data, float(params["p"]), float(params["a"]),
                                float(params["n"]))


def _log_points(data: Sequence[ExperimentProfiles]):
    rows = []
    for k, d in enumerate(data):
        m = d.measured
        i_num, th, mu = (m[c].to_numpy(float) for c in ("I", "theta_T", "mu"))
        ok = (i_num > 0) & (th > 0) & (mu > 0) & np.isfinite(i_num + th + mu)
        rows.append(np.column_stack([np.full(ok.sum(), k), np.log(i_num[ok]), np.log(th[ok]),
                                     np.log(mu[ok])]))
    return np.vstack(rows) if rows else np.zeros((0, 4))


def collapse_measure(data: Sequence[ExperimentProfiles], p: float, a: float,
                     n: float) -> dict[str, Any]:
    """Spread of the walls about the master curve before and after the θ rescaling.

    ``rms_*``: RMS of ln(μθ^p) − ln f(I) over all points; ``between_walls_*``: RMS over
    walls of the mean residual of each wall (wall-to-wall offsets). "before" refits a
    power law ln μ = α + n ln I without θ; "after" uses the fitted (p, a, n).
    """
    pts = _log_points(data)
    if len(pts) < 3:
        return {"n_points": int(len(pts))}
    wall, li, lt, lm = pts.T
    x = np.column_stack([np.ones_like(li), li])
    coef, *_ = np.linalg.lstsq(x, lm, rcond=None)
    res_before = lm - x @ coef
    res_after = lm + p * lt - (np.log(a) + n * li)

    def between(res):
        means = [res[wall == k].mean() for k in np.unique(wall)]
        return float(np.sqrt(np.mean(np.square(means))))

    return {
        "n_points": int(len(pts)), "p": p,
        "rms_before": float(np.sqrt(np.mean(res_before**2))),
        "rms_after": float(np.sqrt(np.mean(res_after**2))),
        "between_walls_before": between(res_before),
        "between_walls_after": between(res_after),
        "master_before": {"a": float(np.exp(coef[0])), "n": float(coef[1])},
    }


BUILTIN_MODELS = (NonlocalKK, LocalRheology, KimKamrin, BouzidGradient)
