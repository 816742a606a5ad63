"""Observables of the ring profile F(Δr): the MAE (raw and noise-debiased), a one-sided
excess, the ring CV.

All three read the ``fluctuation_profile`` of a wall (columns ``dr``, ``F``, ``F_norm``,
``mean_intensity`` and the jackknife replicates ``F_jk<g>`` / ``F_norm_jk<g>`` where the
fluctuation step wrote them) and use the fit windows of
:func:`granlab.core.slip.observables.fit_regions_d`. Standard errors: each replicate
gives the observable again, and the time-ordered series of those values gives its
error with its own autocorrelation (:func:`replicate_sem`), None without replicates.
For the local normalisation the replicates of F are divided by the ring's
mean intensity of all frames (its own replicates are not stored; the mean intensity of
a ring is determined much better than its standard deviation).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import pandas as pd

from granlab.core.errors import DataError
from granlab.core.fluctuations.profile import fluctuation_fit
from granlab.core.kinematics import autocorr as AC
from granlab.core.slip.observables import fit_regions_d, region_masks
from granlab.core.stages import FluctuationObservable


def _profile(tables: Mapping[str, pd.DataFrame], experiment: Any) -> tuple[pd.DataFrame,
                                                                         np.ndarray]:
    prof = tables["fluctuation_profile"].sort_values("dr").reset_index(drop=True)
    return prof, prof["dr"].to_numpy(float) / float(experiment.mean_diameter_m)


def _replicates(prof: pd.DataFrame, col: str) -> list[np.ndarray]:
    out, g = [], 0
    while f"{col}_jk{g}" in prof.columns:
        out.append(prof[f"{col}_jk{g}"].to_numpy(float))
        g += 1
    return out


def _local_mean(prof: pd.DataFrame, plugin: str) -> np.ndarray:
    if "mean_intensity" not in prof.columns:
        raise DataError(f"observable {plugin!r} needs the fluctuation_profile column "
                        "'mean_intensity' (the ring's mean fringe intensity)",
                        table="fluctuation_profile", column="mean_intensity", plugin=plugin)
    m = prof["mean_intensity"].to_numpy(float)
    return np.where(m > 0, m, np.nan)


def jackknife_sem(fn: Callable[[np.ndarray], float], reps: list[np.ndarray]) -> float | None:
    """Jackknife standard error of ``fn`` over delete-one-group replicates of its input."""
    if len(reps) < 2:
        return None
    vals = np.array([fn(r) for r in reps], float)
    if not np.all(np.isfinite(vals)):
        return None
    g = vals.size
    return float(np.sqrt((g - 1) / g * np.sum((vals - vals.mean()) ** 2)))


def replicate_sem(fn: Callable[[np.ndarray], float], reps: list[np.ndarray]) -> float | None:
    """Standard error of ``fn`` from the time-ordered delete-one-group replicates of its
    input (the fluctuation profile's ``F_jk<g>``): ``fn`` of each replicate, then the
    Γ-method of :func:`granlab.core.kinematics.autocorr.replicate_sem`."""
    if len(reps) < 3:
        return None
    vals = np.array([fn(r) for r in reps], float)
    if not np.all(np.isfinite(vals)):
        return None
    return float(AC.replicate_sem(vals)[0])


def one_sided_excess(x_d: np.ndarray, f: np.ndarray, local_mean: np.ndarray,
                     m_in: np.ndarray, m_out: np.ndarray) -> float:
    """⟨max(F − F′, 0) / Ī_ring⟩ over the near-wall rings.

    Parameters
    ----------
    x_d : (n,) ring centres, Δr/d.
    f : (n,) F per ring (intensity units).
    local_mean : (n,) mean fringe intensity of each ring (intensity units).
    m_in, m_out : (n,) bool, the inner (line fit) and near-wall rings.

    Returns
    -------
    float, dimensionless: only fluctuation above the bulk line counts, each ring
    normalised by its own mean intensity.
    """
    ok_in = m_in & np.isfinite(f)
    slope, icpt = np.polyfit(x_d[ok_in], f[ok_in], 1)
    sel = m_out & np.isfinite(f) & np.isfinite(local_mean)
    if not sel.any():
        return float("nan")
    excess = np.maximum(f[sel] - (icpt + slope * x_d[sel]), 0.0) / local_mean[sel]
    return float(np.mean(excess))


def cv_ratio(cv: np.ndarray, m_in: np.ndarray, m_out: np.ndarray) -> float:
    """⟨CV⟩ over the near-wall rings over ⟨CV⟩ over the inner rings (1: no wall effect);
    ``cv`` (n,) the per-ring coefficient of variation, dimensionless."""
    a = cv[m_out & np.isfinite(cv)]
    b = cv[m_in & np.isfinite(cv)]
    if not a.size or not b.size or not np.mean(b) > 0:
        return float("nan")
    return float(np.mean(a) / np.mean(b))


def _from_fit(fit: Mapping[str, Any], value: float, sem: float | None) -> dict[str, Any]:
    """An observable's result from a :func:`fluctuation_fit` and its value and error."""
    return {"value": value, "sem": sem, "inner_region_d": fit["inner_region_d"],
            "outer_region_d": fit["outer_region_d"]}


class MaeObservable(FluctuationObservable):
    """The MAE ⟨|F′ − F|⟩ of F/⟨I⟩ over the near-wall region (the paper's observable)."""

    name = "mae"
    version = "3"  # 3: the error's correlation time from the excess rings together
    description = "MAE of F/<I> about the inner linear fit, near-wall region (unsigned)"

    def compute(self, tables, experiment, windows) -> dict[str, Any]:
        fit = fluctuation_fit(_profile(tables, experiment)[0], experiment, windows)
        return _from_fit(fit, fit["mae"], fit.get("mae_sem"))


class MaeDebiasedObservable(FluctuationObservable):
    """The MAE with its noise floor removed ring by ring (the fluctuation step's
    ``mae_debiased``, :mod:`granlab.core.fluctuations.debias`)."""

    name = "mae-debiased"
    version = "1"
    description = ("MAE of F/<I> about the inner linear fit with each near-wall ring's "
                   "noise floor removed (folded-normal inversion)")

    def compute(self, tables, experiment, windows) -> dict[str, Any]:
        fit = fluctuation_fit(_profile(tables, experiment)[0], experiment, windows)
        value = fit.get("mae_debiased")
        if value is None:
            raise DataError(f"observable {self.name!r} needs the fluctuation profile's "
                            "replicates (columns F_norm_jk<g>, at least 3): the fluctuation "
                            "step writes them with its standard errors on",
                            table="fluctuation_profile", plugin=self.name)
        if not value > 0:
            raise DataError(f"observable {self.name!r}: no near-wall excess above the "
                            f"profile's noise (debiased MAE {value:g}; raw MAE "
                            f"{fit['mae']:.3g})", table="fluctuation_profile",
                            plugin=self.name)
        return _from_fit(fit, float(value), fit.get("mae_debiased_sem"))


class SignedExcessObservable(FluctuationObservable):
    """Only fluctuation above the bulk: ⟨max(F − F′, 0) / Ī_ring⟩ near the wall."""

    name = "excess-signed"
    version = "2"
    description = ("one-sided excess of F above the inner linear fit, each ring "
                   "normalised by its own mean intensity")

    def compute(self, tables, experiment, windows) -> dict[str, Any]:
        prof, x = _profile(tables, experiment)
        m_in, m_out = region_masks(x, experiment, windows, self.name)
        f, mean = prof["F"].to_numpy(float), _local_mean(prof, self.name)
        value = one_sided_excess(x, f, mean, m_in, m_out)
        sem = replicate_sem(lambda r: one_sided_excess(x, r, mean, m_in, m_out),
                            _replicates(prof, "F"))
        inner, outer = fit_regions_d(experiment, windows)
        return {"value": value, "sem": sem, "inner_region_d": list(inner),
                "outer_region_d": list(outer)}


class RingCvObservable(FluctuationObservable):
    """Per-ring coefficient of variation F/Ī_ring: near-wall mean over bulk mean."""

    name = "ring-cv"
    version = "2"
    description = ("per-ring coefficient of variation of the fringe intensity, near-wall "
                   "mean over inner-region mean")

    def compute(self, tables, experiment, windows) -> dict[str, Any]:
        prof, x = _profile(tables, experiment)
        m_in, m_out = region_masks(x, experiment, windows, self.name)
        mean = _local_mean(prof, self.name)
        cv = prof["F"].to_numpy(float) / mean
        value = cv_ratio(cv, m_in, m_out)
        sem = replicate_sem(lambda r: cv_ratio(r / mean, m_in, m_out), _replicates(prof, "F"))
        inner, outer = fit_regions_d(experiment, windows)
        return {"value": value, "sem": sem, "inner_region_d": list(inner),
                "outer_region_d": list(outer)}
