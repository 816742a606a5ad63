"""The fit problem: observations, parameter space and weighted residuals of one model
across several experiments (see :mod:`granlab.core.rheology.fitting` for the residual
definitions); the fitter's options (:class:`FitOptions`)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd

from granlab.core.errors import ConfigError, DataError
from granlab.core.options import StageOptions, option
from granlab.core.stages import ExperimentProfiles, Parameter, RheologyModel

NUMERIC_FAILURES = (ArithmeticError, RuntimeError, ValueError, np.linalg.LinAlgError)
_PENALTY = 1e3


class FitOptions(StageOptions):
    """Options of the shared fitter (``stages.fit.options``)."""

    ci_method: Literal["sandwich", "profile", "bootstrap", "wald", "none"] = option(
        "sandwich", "confidence intervals: sandwich (HAC covariance for residuals "
        "correlated along r, bandwidth from their autocorrelation, Student t), profile "
        "likelihood, residual bootstrap, or Wald (the last three assume independent bins)")
    ci_level: float = option(0.95, "confidence level of the intervals", "", gt=0, lt=1)
    ci_inputs: bool = option(
        True, "sandwich: add the parameter covariance from the stated errors of the model "
        "inputs (mu_sem, pressure_sem, gamma_dot_sem), propagated through the optimum")
    scale_ci_by_chi2: bool = option(
        True, "inflate the interval threshold (and Wald errors) by chi2_red when it exceeds 1")
    n_bootstrap: int = option(200, "bootstrap replicates (ci_method: bootstrap)", "", ge=10)
    seed: int = option(0, "random seed of the bootstrap")
    log_v_floor: float = option(0.02, "relative error added in quadrature to v_sem/v", "",
                                ge=0)
    mu_floor: float = option(0.005, "absolute error added in quadrature to mu_sem", "", ge=0)
    v_pred_floor_fraction: float = option(
        1e-3, "predicted speeds below this fraction of the smallest positive measured speed "
        "of the experiment (e.g. v <= 0) are floored there before taking the log", "", gt=0)
    exclude_wall_d: float = option(0.0, "leave out bins closer than this to either wall", "d",
                                   ge=0)
    min_v_over_sem: float = option(
        1.0, "leave out speed bins with v < min_v_over_sem * v_sem (noise-dominated bins: "
        "their log is meaningless and biased by keeping only positive values)", "", ge=0)
    fixed: dict[str, float] = option(
        {}, "fixed parameters: {'param': value} for every model that has it, or "
        "{'model.param': value} for one model")
    initial: dict[str, float] = option({}, "starting values, keyed like 'fixed'")
    loss: Literal["linear", "soft_l1", "huber"] = option(
        "linear", "least_squares loss (robust losses change the meaning of chi2)")
    max_nfev: int = option(400, "maximum residual evaluations of the main fit", "", ge=10)
    n_starts: int = option(
        4, "local fits of the main fit: from the defaults and from the n_starts - 1 best of "
        "max(16, 8 k) Latin-hypercube points screened within the bounds; the best is "
        "polished", "", ge=1)


# -- observations ---------------------------------------------------------------------
@dataclass
class _Obs:
    """The rows of one experiment that enter the fit, and their values and errors."""

    name: str
    v_idx: np.ndarray
    log_v: np.ndarray
    sig_log_v: np.ndarray
    v_floor: float
    mu_idx: np.ndarray
    mu: np.ndarray
    sig_mu: np.ndarray

    @property
    def n(self) -> int:
        return len(self.v_idx) + len(self.mu_idx)


def _measured_speed(data: ExperimentProfiles) -> tuple[np.ndarray, np.ndarray]:
    r = data.measured["r"].to_numpy(float)
    vel = data.velocity
    rv = vel["r"].to_numpy(float)
    v, sem = vel["v_theta"].to_numpy(float), vel["v_sem"].to_numpy(float)
    if len(rv) == len(r) and np.allclose(rv, r):
        return v, sem
    order = np.argsort(rv)
    return (np.interp(r, rv[order], v[order], left=np.nan, right=np.nan),
            np.interp(r, rv[order], sem[order], left=np.nan, right=np.nan))


def _observations(data: ExperimentProfiles, targets: Sequence[str], o: FitOptions) -> _Obs:
    m = data.measured
    r = m["r"].to_numpy(float)
    keep = np.ones(len(r), bool)
    if o.exclude_wall_d > 0:
        gap = o.exclude_wall_d * data.diameter_m
        keep &= (r - data.inner_radius_m >= gap) & (data.outer_radius_m - r >= gap)
    empty = np.zeros(0, int), np.zeros(0), np.zeros(0)
    v_idx, log_v, sig_v, v_floor = *empty, 0.0
    if "v_theta" in targets:
        v, sem = _measured_speed(data)
        ok = keep & np.isfinite(v) & (v > 0) & np.isfinite(sem)
        ok &= ~(v < o.min_v_over_sem * np.nan_to_num(sem))
        v_idx = np.flatnonzero(ok)
        log_v = np.log(v[ok])
        sig_v = np.sqrt((sem[ok] / v[ok]) ** 2 + o.log_v_floor**2)
        v_floor = o.v_pred_floor_fraction * (float(v[ok].min()) if ok.any() else 1.0)
    mu_idx, mu, sig_mu = empty
    if "mu" in targets:
        mu_all = m["mu"].to_numpy(float)
        sem = m["mu_sem"].to_numpy(float)
        ok = keep & np.isfinite(mu_all) & np.isfinite(m["I"].to_numpy(float)) & (
            m["I"].to_numpy(float) > 0)
        if "theta_T" in m.columns:
            ok &= np.isfinite(m["theta_T"].to_numpy(float)) & (m["theta_T"].to_numpy(float) > 0)
        mu_idx = np.flatnonzero(ok)
        mu = mu_all[ok]
        sig_mu = np.sqrt(np.nan_to_num(sem[ok]) ** 2 + o.mu_floor**2)
        if not np.all(sig_mu > 0):
            raise ConfigError("mu targets need mu_sem > 0 or mu_floor > 0",
                              field="stages.fit.options.mu_floor")
    return _Obs(data.name, v_idx, log_v, sig_v, v_floor, mu_idx, mu, sig_mu)


# -- parameter space -------------------------------------------------------------------
def _lookup(table: Mapping[str, float], model: str, param: str) -> float | None:
    if f"{model}.{param}" in table:
        return float(table[f"{model}.{param}"])
    if param in table:
        return float(table[param])
    return None


def _check_keys(table: Mapping[str, float], model: RheologyModel, what: str) -> None:
    names = {p.name for p in model.parameters}
    for key in table:
        if key.startswith(f"{model.name}.") and key.split(".", 1)[1] not in names:
            raise ConfigError(f"{what}: model {model.name!r} has no parameter "
                              f"{key.split('.', 1)[1]!r} (has {sorted(names)})",
                              field=f"stages.fit.options.{what}")


class _Space:
    """Free parameters in the optimiser's coordinates (log for ``log_scale``)."""

    def __init__(self, model: RheologyModel, o: FitOptions) -> None:
        _check_keys(o.fixed, model, "fixed")
        _check_keys(o.initial, model, "initial")
        fixed = dict(model.fixed_parameters())
        self.fixed: dict[str, float] = {}
        self.free: list[Parameter] = []
        for p in model.parameters:
            val = _lookup(o.fixed, model.name, p.name)
            val = fixed.get(p.name) if val is None else val
            if val is not None:
                self.fixed[p.name] = float(val)
            elif p.lower == p.upper:
                self.fixed[p.name] = float(p.lower)
            else:
                self.free.append(p)
        self.x0 = np.array([self.to_x(p, _lookup(o.initial, model.name, p.name) or p.default)
                            for p in self.free], float)
        self.lo = np.array([self.to_x(p, p.lower) for p in self.free], float)
        self.hi = np.array([self.to_x(p, p.upper) for p in self.free], float)
        self.x0 = np.clip(self.x0, self.lo + 1e-9 * (self.hi - self.lo),
                          self.hi - 1e-9 * (self.hi - self.lo))

    @staticmethod
    def _log(p: Parameter) -> bool:
        return p.log_scale and p.lower > 0

    def to_x(self, p: Parameter, value: float) -> float:
        return math.log(value) if self._log(p) else float(value)

    def params(self, x: np.ndarray) -> dict[str, float]:
        out = dict(self.fixed)
        for p, xi in zip(self.free, x):
            out[p.name] = math.exp(xi) if self._log(p) else float(xi)
        return out

    def jac_to_natural(self, x: np.ndarray) -> np.ndarray:
        """dθ/dx per free parameter."""
        return np.array([math.exp(xi) if self._log(p) else 1.0 for p, xi in zip(self.free, x)])


# -- the problem ----------------------------------------------------------------------
class FitProblem:
    def __init__(self, model: RheologyModel, data: Sequence[ExperimentProfiles],
                 o: FitOptions) -> None:
        self.model, self.data, self.o = model, list(data), o
        self.obs = [_observations(d, model.targets, o) for d in self.data]
        self.space = _Space(model, o)
        self.n = sum(ob.n for ob in self.obs)
        self.nfev = 0

    def predictions(self, params: Mapping[str, float]) -> list[pd.DataFrame]:
        return [aligned_prediction(self.model.predict(params, d), d) for d in self.data]

    def blocks(self, params: Mapping[str, float], y: list[tuple] | None = None,
               preds: list[pd.DataFrame] | None = None):
        """Per experiment (v residuals, μ residuals) for ``params``; ``y`` overrides the
        observed (ln v, μ) of each experiment (bootstrap)."""
        preds = self.predictions(params) if preds is None else preds
        return [_block(ob, pred, *((ob.log_v, ob.mu) if y is None else y[k]))
                for k, (ob, pred) in enumerate(zip(self.obs, preds))]

    def experiment_residuals(self, k: int, data: ExperimentProfiles,
                             params: Mapping[str, float]) -> np.ndarray:
        """Weighted residuals of experiment ``k``'s observations against the model run
        on ``data`` (its inputs perturbed, say), finite where the model fails."""
        ob = self.obs[k]
        try:
            with np.errstate(all="ignore"):
                pred = aligned_prediction(self.model.predict(params, data), data)
                res = np.concatenate(_block(ob, pred, ob.log_v, ob.mu))
        except NUMERIC_FAILURES:
            return np.full(ob.n, _PENALTY)
        return np.where(np.isfinite(res), res, _PENALTY)

    def groups(self) -> np.ndarray:
        """(n,) profile of each residual row: 2 e for the speed bins of experiment e,
        2 e + 1 for its μ bins (rows of a profile contiguous, in radial order)."""
        return np.concatenate([np.r_[np.full(len(ob.v_idx), 2 * e),
                                     np.full(len(ob.mu_idx), 2 * e + 1)]
                               for e, ob in enumerate(self.obs)]).astype(int)

    def residuals(self, x: np.ndarray, y: list[tuple] | None = None) -> np.ndarray:
        self.nfev += 1
        try:
            with np.errstate(all="ignore"):
                blocks = self.blocks(self.space.params(x), y)
        except NUMERIC_FAILURES:
            return np.full(self.n, _PENALTY)
        res = np.concatenate([np.concatenate(b) for b in blocks])
        return np.where(np.isfinite(res), res, _PENALTY)


def _block(ob: _Obs, pred: pd.DataFrame, log_v: np.ndarray, mu: np.ndarray):
    """(v residuals, μ residuals) of one experiment's observations."""
    rv = np.zeros(0)
    if len(ob.v_idx):
        vp = pred["v_theta"].to_numpy(float)[ob.v_idx]
        vp = np.where(np.isfinite(vp) & (vp > ob.v_floor), vp, ob.v_floor)
        rv = (np.log(vp) - log_v) / ob.sig_log_v
    rm = np.zeros(0)
    if len(ob.mu_idx):
        mp = pred["mu"].to_numpy(float)[ob.mu_idx]
        rm = np.where(np.isfinite(mp), (mp - mu) / ob.sig_mu, _PENALTY)
    return rv, rm


def _same_radii(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.array_equal(a, b) or np.allclose(a, b))


def _default_index(df: pd.DataFrame) -> bool:
    """Whether ``df``'s index is already 0, 1, ..., n - 1 (what ``reset_index`` makes)."""
    idx = df.index
    return isinstance(idx, pd.RangeIndex) and idx.start == 0 and idx.step == 1


def aligned_prediction(pred: pd.DataFrame, data: ExperimentProfiles) -> pd.DataFrame:
    """Predictions on the measured bins (interpolated by r if a model used other radii)."""
    r = data.measured["r"].to_numpy(float)
    if len(pred) == len(r) and ("r" not in pred or _same_radii(pred["r"].to_numpy(float), r)):
        return pred if _default_index(pred) else pred.reset_index(drop=True)
    if "r" not in pred:
        raise DataError(f"model predictions for {data.name!r} have {len(pred)} rows for "
                        f"{len(r)} bins and no r column", stage="fit")
    pr = pred["r"].to_numpy(float)
    order = np.argsort(pr)
    cols = {"dr": data.measured["dr"].to_numpy(float), "r": r}
    for c in pred.columns:
        if c not in ("dr", "r") and pd.api.types.is_numeric_dtype(pred[c]):
            cols[c] = np.interp(r, pr[order], pred[c].to_numpy(float)[order], np.nan, np.nan)
    return pd.DataFrame(cols)
