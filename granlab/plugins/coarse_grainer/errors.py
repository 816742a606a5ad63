"""Standard errors of the time-averaged stress profile.

Two parts, added in quadrature:

- **frames** (the standard error): the per-frame stresses of one bin are correlated in
  time (the same contacts persist), so the standard error of their time mean comes
  from the per-frame series with its own integrated autocorrelation time, summed up
  to an automatic window that includes negative lobes (Γ-method,
  :mod:`granlab.core.kinematics.autocorr`), separately for σ_rθ, P and μ and per bin.
  The measured per-frame stresses carry the force errors of their frames, so force
  errors that change from frame to frame, and those that persist over a few frames,
  are already in this scatter, with their own correlation;
- **forces** (reported, not added): the contact forces carry their own standard errors
  (``f_n_sem``, ``f_t_sem`` of the contacts table, when the force solver gives them).
  Each frame is coarse-grained again with forces drawn from those errors
  (``force_error_draws`` draws); the variance of the draws is that frame's force-error
  variance, and ``*_sem_forces`` is the error of the time mean they give if independent
  between frames. Adding it to the frame part would count that noise twice; it is kept
  as a column to compare (the share of force errors in the scatter). A contact whose
  error is not finite (a force the fit does not determine) is left unperturbed and
  counted (``n_force_sem_missing``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd

from granlab.core.kinematics import autocorr as AC

FORCE_VAR_COLUMNS = ("tau_force_var", "pressure_force_var")


def perturbed_contacts(contacts: pd.DataFrame, rng: np.random.Generator) -> pd.DataFrame:
    """Contacts with f_n, f_t drawn from N(value, sem²) and f, alpha recomputed."""
    fn, ft = contacts["f_n"].to_numpy(float), contacts["f_t"].to_numpy(float)
    sn = np.nan_to_num(contacts["f_n_sem"].to_numpy(float), nan=0.0, posinf=0.0)
    st = np.nan_to_num(contacts["f_t_sem"].to_numpy(float), nan=0.0, posinf=0.0)
    fn = fn + sn * rng.standard_normal(fn.size)
    ft = ft + st * rng.standard_normal(ft.size)
    return contacts.assign(f_n=fn, f_t=ft, f=np.hypot(fn, ft), alpha=np.arctan2(ft, fn))


def with_force_variance(rows: pd.DataFrame, contacts: pd.DataFrame | None,
                        frames_fn: Callable[[pd.DataFrame], pd.DataFrame], draws: int,
                        seed: int) -> pd.DataFrame:
    """``rows`` plus ``tau_force_var``, ``pressure_force_var`` (N²/m²) per row: the
    variance of σ_rθ and P over ``draws`` re-coarse-grainings with perturbed forces
    (NaN without force errors in the contacts)."""
    rows = rows.copy()
    need = {"f_n", "f_t", "f_n_sem", "f_t_sem"}
    if draws < 2 or contacts is None or not len(contacts) or not need <= set(contacts):
        for col in FORCE_VAR_COLUMNS:
            rows[col] = np.nan
        return rows
    rng = np.random.default_rng(seed)
    reps = [frames_fn(perturbed_contacts(contacts, rng)) for _ in range(draws)]
    for col, src in zip(FORCE_VAR_COLUMNS, ("sigma_rt", "pressure")):
        vals = np.array([r[src].to_numpy(float) for r in reps])
        rows[col] = vals.var(axis=0, ddof=1) if vals.shape[1] == len(rows) else np.nan
    bad = ~np.isfinite(contacts["f_n_sem"].to_numpy(float)) | ~np.isfinite(
        contacts["f_t_sem"].to_numpy(float))
    rows["n_force_sem_missing"] = int(bad.sum())
    return rows


def _pivot(rows: pd.DataFrame, col: str) -> np.ndarray:
    return rows.pivot_table(index="frame", columns="r", values=col, aggfunc="mean",
                            sort=True).to_numpy(float)


def block_sems(rows: pd.DataFrame, min_frames: int = 3) -> tuple[dict[str, np.ndarray],
                                                                  dict[str, Any]]:
    """Standard errors of |<σ_rθ>|, <P> and their ratio μ per bin (sorted by r) from
    the per-frame series (:mod:`granlab.core.kinematics.autocorr`): delete-one-frame
    replicates, each profile and bin with its own integrated autocorrelation time
    (automatic window). μ's error comes from the ratio of each replicate: σ_rθ and P
    of a bin fluctuate together (correlation 0.3-0.8 between frames in the twin's DEM),
    so the error propagated as if they were independent would be up to 2x too large.
    Returns the errors and the details (median τ and window over bins, per profile)."""
    s_rt, p = _pivot(rows, "sigma_rt"), _pivot(rows, "pressure")
    n_frames = s_rt.shape[0]
    info: dict[str, Any] = {"sem_method": "gamma (flat-top window)",
                            "sem_frames": int(n_frames)}
    if n_frames < min_frames:
        info["sem_method"] = f"none (fewer than {min_frames} frames)"
        nan = np.full(s_rt.shape[1], np.nan)
        return {name: nan.copy() for name in ("tau", "pressure", "mu", "tau_tau",
                                               "pressure_tau", "mu_tau")}, info
    with np.errstate(invalid="ignore", divide="ignore"):
        reps_t = np.abs(_leave_one_out(s_rt))
        reps_p = _leave_one_out(p)
        reps_mu = reps_t / reps_p  # τ and P of a bin move together: μ from the ratio
    out = {}
    for name, reps in (("tau", reps_t), ("pressure", reps_p), ("mu", reps_mu)):
        sem, tau, win = AC.replicate_sem(reps)
        out[name] = sem
        out[f"{name}_tau"] = tau
        suffix = "" if name == "tau" else f"_{name}"
        info[f"autocorrelation_time_frames{suffix}"] = _median(tau)
        info[f"sem_window_frames{suffix}"] = _median(win)
    return out, info


def _leave_one_out(x: np.ndarray) -> np.ndarray:
    """(T, B) means over frames with each frame left out in turn (NaN-aware)."""
    ok = np.isfinite(x)
    total = np.where(ok, x, 0.0).sum(axis=0)
    count = ok.sum(axis=0)
    return (total - np.where(ok, x, 0.0)) / (count - ok)


def _median(a: np.ndarray) -> float:
    a = np.asarray(a, float)
    return float(np.nanmedian(a)) if np.isfinite(a).any() else float("nan")


def force_sems(rows: pd.DataFrame) -> dict[str, np.ndarray]:
    """Standard error of the time means from the per-frame force-error variances:
    √(Σ_frames var) / n_frames per bin (NaN without force errors)."""
    out = {}
    for name, col in zip(("tau", "pressure"), FORCE_VAR_COLUMNS):
        if col not in rows.columns:
            out[name] = None
            continue
        g = rows.groupby("r", sort=True)[col]
        n = g.size().to_numpy(float)
        total = g.sum(min_count=1).to_numpy(float)
        out[name] = np.sqrt(total) / n
    return out
