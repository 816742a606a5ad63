"""The Herschel-Bulkley-like local law: kernel functions and the model class."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from granlab.core.options import StageOptions, option
from granlab.core.stages import ExperimentProfiles, Parameter, RheologyModel


def hb_inertial_number(mu: np.ndarray, mu_s: float, b: float, n: float) -> np.ndarray:
    """I = ((mu - mu_s)/b)^(1/n) where mu > mu_s, else 0. Shape of ``mu``; dimensionless."""
    excess = np.clip((np.asarray(mu, float) - mu_s) / b, 0.0, None)
    return np.where(np.isfinite(excess), excess, 0.0) ** (1.0 / n)


def speed_from_shear_rate(r_m: np.ndarray, gamma_dot_1_s: np.ndarray, outer_radius_m: float,
                          v_slip_m_s: float) -> np.ndarray:
    """Integrate d(v/r)/dr = -2 gamma_dot / r inward from v(R_o) = v_slip.

    Parameters
    ----------
    r_m : (N,) increasing radii, m, all <= ``outer_radius_m``
    gamma_dot_1_s : (N,) shear rate at ``r_m`` (tensorial, 1/2 (dv/dr - v/r)), 1/s;
        held constant between the last radius and the wall
    outer_radius_m : R_o, m
    v_slip_m_s : speed at the outer wall, m/s

    Returns
    -------
    (N,) azimuthal speed, m/s
    """
    r = np.append(np.asarray(r_m, float), outer_radius_m)
    g = np.append(np.asarray(gamma_dot_1_s, float), gamma_dot_1_s[-1])
    # gamma_dot linear in r on each segment, so int 2 gamma_dot / r dr is exact there:
    # int_r1^r2 2 (a + c r) / r dr = 2 a ln(r2/r1) + 2 c (r2 - r1)
    dr = np.diff(r)
    c = np.divide(np.diff(g), dr, out=np.zeros_like(dr), where=dr > 0)
    a = g[:-1] - c * r[:-1]
    seg = 2.0 * a * np.log(r[1:] / r[:-1]) + 2.0 * c * dr
    w_wall = v_slip_m_s / outer_radius_m
    w = w_wall + np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
    return (w * r)[:-1]


def _pressure(data: ExperimentProfiles, r: np.ndarray) -> np.ndarray:
    m = data.measured
    if "pressure" in m.columns and np.isfinite(m["pressure"].to_numpy(float)).all():
        return m["pressure"].to_numpy(float)
    if data.stress is None:
        raise ValueError(f"{data.name}: herschel-bulkley needs the pressure profile")
    s = data.stress.sort_values("r")
    return np.interp(r, s["r"].to_numpy(float), s["pressure"].to_numpy(float))


class HerschelBulkley(RheologyModel):
    """Local law I = ((mu - mu_s)/b)^(1/n); speed integrated inward from the slip."""

    name = "herschel-bulkley"
    version = "1"
    description = "Herschel-Bulkley-like local law I = ((mu - mu_s)/b)^(1/n) (example plugin)"
    targets = ("v_theta",)
    parameters = (
        Parameter("mu_s", 0.3, 0.01, 1.5, "", "yield friction coefficient"),
        Parameter("b", 0.9, 0.01, 20.0, "", "friction rise per unit I^n", log_scale=True),
        Parameter("n", 1.0, 0.2, 5.0, "", "flow index (1: local mu(I))"),
    )

    class Options(StageOptions):
        min_pressure_n_per_m: float = option(
            1e-9, "pressure floor when computing sqrt(P/rho_A)", unit="N/m", gt=0)

    def predict(self, params: Mapping[str, float], data: ExperimentProfiles) -> pd.DataFrame:
        m = data.measured.sort_values("r")
        r = m["r"].to_numpy(float)
        mu = m["mu"].to_numpy(float)
        p = np.maximum(_pressure(data, r), self.options.min_pressure_n_per_m)
        inertial = hb_inertial_number(mu, float(params["mu_s"]), float(params["b"]),
                                      float(params["n"]))
        gamma_dot = inertial * np.sqrt(p / data.areal_density_kg_m2) / data.diameter_m
        v = speed_from_shear_rate(r, gamma_dot, data.outer_radius_m, data.v_slip_m_s)
        return pd.DataFrame({"dr": m["dr"].to_numpy(float), "r": r, "v_theta": v,
                             "gamma_dot": gamma_dot, "mu": mu, "I": inertial})
