"""The shared fitter: one parameter set per model across several experiments.

Residuals (DESIGN.md §5, issue 7):

- speed targets (``"v_theta"``): (ln v_pred − ln v_meas)/σ_ln v with
  σ_ln v = √((v_sem/v)² + f²), ``f = log_v_floor``; bins with v ≤ 0 are left out (the
  log is undefined) for every model alike, so N is the same for all speed models;
  with ``min_v_over_sem`` noise-dominated bins are left out too; a predicted v ≤ 0
  is floored at ``v_pred_floor_fraction`` × the smallest positive v_meas;
- μ targets (``"mu"``): (μ_pred − μ_meas)/√(μ_sem² + mu_floor²).

Each experiment keeps its own boundary data (slip, wall values) inside the model's
prediction. Optimiser: scipy ``least_squares`` (trust-region reflective, bounds,
log-scaled parameters where declared). Goodness of fit: χ² = Σ residual²,
χ²_red = χ²/(N − k), AIC = χ² + 2k, BIC = χ² + k ln N (Gaussian likelihood with the
given errors, constants dropped: compare models on the same rows and targets only),
RMSE of ln v (natural log, unweighted). Confidence intervals: profile likelihood
(default), residual bootstrap, or Wald; the Δχ² threshold is inflated by χ²_red when
χ²_red > 1 (``scale_ci_by_chi2``), i.e. errors are rescaled to the observed scatter.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
from scipy.optimize import brentq, least_squares
from scipy.stats import chi2 as chi2_dist

from .errors import ConfigError, DataError
from .options import StageOptions, option
from .stages import ExperimentProfiles, Parameter, RheologyModel

_NUMERIC_FAILURES = (ArithmeticError, RuntimeError, ValueError, np.linalg.LinAlgError)
_PENALTY = 1e3


class FitOptions(StageOptions):
    """Options of the shared fitter (``stages.fit.options``)."""

    ci_method: Literal["profile", "bootstrap", "wald", "none"] = option(
        "profile", "confidence intervals: profile likelihood, residual bootstrap, or Wald")
    ci_level: float = option(0.95, "confidence level of the intervals", "", gt=0, lt=1)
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
        fixed = dict(getattr(model, "fixed_parameters", dict)())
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
class _Problem:
    def __init__(self, model: RheologyModel, data: Sequence[ExperimentProfiles],
                 o: FitOptions) -> None:
        self.model, self.data, self.o = model, list(data), o
        self.obs = [_observations(d, model.targets, o) for d in self.data]
        self.space = _Space(model, o)
        self.n = sum(ob.n for ob in self.obs)
        self.nfev = 0

    def predictions(self, params: Mapping[str, float]) -> list[pd.DataFrame]:
        return [_aligned(self.model.predict(params, d), d) for d in self.data]

    def blocks(self, params: Mapping[str, float], y: list[tuple] | None = None,
               preds: list[pd.DataFrame] | None = None):
        """Per experiment (v residuals, μ residuals) for ``params``; ``y`` overrides the
        observed (ln v, μ) of each experiment (bootstrap)."""
        out = []
        preds = self.predictions(params) if preds is None else preds
        for k, (ob, pred) in enumerate(zip(self.obs, preds)):
            log_v, mu = (ob.log_v, ob.mu) if y is None else y[k]
            rv = np.zeros(0)
            if len(ob.v_idx):
                vp = pred["v_theta"].to_numpy(float)[ob.v_idx]
                vp = np.where(np.isfinite(vp) & (vp > ob.v_floor), vp, ob.v_floor)
                rv = (np.log(vp) - log_v) / ob.sig_log_v
            rm = np.zeros(0)
            if len(ob.mu_idx):
                mp = pred["mu"].to_numpy(float)[ob.mu_idx]
                rm = np.where(np.isfinite(mp), (mp - mu) / ob.sig_mu, _PENALTY)
            out.append((rv, rm))
        return out

    def residuals(self, x: np.ndarray, y: list[tuple] | None = None) -> np.ndarray:
        self.nfev += 1
        try:
            with np.errstate(all="ignore"):
                blocks = self.blocks(self.space.params(x), y)
        except _NUMERIC_FAILURES:
            return np.full(self.n, _PENALTY)
        res = np.concatenate([np.concatenate(b) for b in blocks])
        return np.where(np.isfinite(res), res, _PENALTY)


def _aligned(pred: pd.DataFrame, data: ExperimentProfiles) -> pd.DataFrame:
    """Predictions on the measured bins (interpolated by r if a model used other radii)."""
    r = data.measured["r"].to_numpy(float)
    if len(pred) == len(r) and ("r" not in pred or np.allclose(pred["r"].to_numpy(float), r)):
        return pred.reset_index(drop=True)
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


# -- results --------------------------------------------------------------------------
def _clean(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [_clean(v) for v in value]
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer | int):
        return int(value)
    if isinstance(value, np.floating | float):
        return float(value) if math.isfinite(value) else None
    return value


@dataclass
class FitResult:
    """One model fitted across experiments: parameters, intervals, statistics, profiles."""

    model: str
    version: str
    targets: tuple[str, ...]
    params: dict[str, float]
    stderr: dict[str, float]
    ci: dict[str, tuple[float, float]]
    ci_at_bound: dict[str, tuple[bool, bool]]
    fixed: dict[str, float]
    ci_method: str
    ci_level: float
    N: int
    k: int
    chi2: float
    chi2_red: float
    rmse_log_v: float
    rmse_mu: float
    aic: float
    bic: float
    per_experiment: dict[str, dict[str, float]]
    success: bool
    message: str
    nfev: int
    elapsed_s: float
    units: dict[str, str] = field(default_factory=dict)
    correlation: dict[str, dict[str, float]] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)
    predictions: pd.DataFrame = field(default_factory=pd.DataFrame, repr=False)

    def to_json(self) -> dict[str, Any]:
        params = {
            name: {"value": v, "stderr": self.stderr.get(name), "fixed": name in self.fixed,
                   "ci_low": self.ci.get(name, (None, None))[0],
                   "ci_high": self.ci.get(name, (None, None))[1],
                   "ci_at_bound": list(self.ci_at_bound.get(name, (False, False))),
                   "unit": self.units.get(name, "")}
            for name, v in self.params.items()
        }
        out = {"model": self.model, "version": self.version, "targets": list(self.targets),
               "success": self.success, "message": self.message, "params": params,
               "ci_method": self.ci_method, "ci_level": self.ci_level, "N": self.N,
               "k": self.k, "chi2": self.chi2, "chi2_red": self.chi2_red,
               "rmse_log_v": self.rmse_log_v, "rmse_mu": self.rmse_mu, "aic": self.aic,
               "bic": self.bic, "per_experiment": self.per_experiment,
               "correlation": self.correlation, "nfev": self.nfev,
               "elapsed_s": self.elapsed_s, "extra": self.extra, "options": self.options}
        return _clean(out)

    def save(self, directory: str | Path) -> Path:
        """Write ``fit.json`` and ``predictions.parquet`` into ``directory``."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        tmp = d / "fit.json.tmp"
        tmp.write_text(json.dumps(self.to_json(), indent=2))
        tmp.replace(d / "fit.json")
        self.predictions.to_parquet(d / "predictions.parquet", index=False)
        return d


def predict_with(model: RheologyModel, params: Mapping[str, float],
                 data: ExperimentProfiles | Sequence[ExperimentProfiles]) -> pd.DataFrame:
    """Predictions of ``model`` with ``params`` (missing ones: fixed, then defaults) for
    one or several experiments, stacked with an ``experiment`` column first."""
    items = [data] if isinstance(data, ExperimentProfiles) else list(data)
    full = {p.name: p.default for p in model.parameters}
    full.update(getattr(model, "fixed_parameters", dict)())
    full.update({k: float(v) for k, v in params.items()})
    frames = []
    for d in items:
        pred = _aligned(model.predict(full, d), d)
        pred.insert(0, "experiment", d.name)
        frames.append(pred)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


# -- the fit --------------------------------------------------------------------------
def _minimise(prob: _Problem, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, fun,
              max_nfev: int, tight: bool = True):
    tol = 1e-10 if tight else 1e-7
    return least_squares(fun, x0, bounds=(lo, hi), method="trf", x_scale="jac",
                         loss=prob.o.loss, diff_step=1e-6, ftol=tol, xtol=tol, gtol=tol,
                         max_nfev=max_nfev)


def _multistart(prob: _Problem, x0: np.ndarray):
    """Screened multistart: the default start plus Latin-hypercube points (8 per
    parameter, at least 16) are evaluated once; local fits start from the default and
    the ``n_starts - 1`` best screened points; the best fit is polished."""
    o, sp = prob.o, prob.space
    if o.n_starts == 1:
        return _minimise(prob, x0, sp.lo, sp.hi, prob.residuals, o.max_nfev)
    rng = np.random.default_rng(o.seed)
    k = len(x0)
    m = max(16, 8 * k, o.n_starts)
    u = (np.argsort(rng.random((m, k)), axis=0) + rng.random((m, k))) / m
    points = sp.lo + u * (sp.hi - sp.lo)
    cost = np.array([np.sum(prob.residuals(x) ** 2) for x in points])
    starts = [x0] + [points[i] for i in np.argsort(cost)[: o.n_starts - 1]]
    best = None
    for xs in starts:
        sol = _minimise(prob, xs, sp.lo, sp.hi, prob.residuals, max(o.max_nfev // 4, 20),
                        tight=False)
        if best is None or sol.cost < best.cost:
            best = sol
    return _minimise(prob, best.x, sp.lo, sp.hi, prob.residuals, o.max_nfev)


def _wald(jac: np.ndarray, scale: float) -> np.ndarray:
    """Covariance (optimiser coordinates) from the Jacobian of the weighted residuals."""
    jtj = jac.T @ jac
    try:
        return np.linalg.inv(jtj) * scale
    except np.linalg.LinAlgError:
        return np.linalg.pinv(jtj) * scale


def _profile_bound(prob: _Problem, x_best: np.ndarray, chi2_min: float, j: int, sign: float,
                   delta: float, step0: float) -> tuple[float, bool]:
    """Where χ²_profile(x_j) − χ²_min = delta on one side (optimiser coordinates)."""
    sp = prob.space
    others = [i for i in range(len(x_best)) if i != j]
    warm = {"x": x_best[others].copy()}
    limit = sp.hi[j] if sign > 0 else sp.lo[j]

    def excess(t: float) -> float:
        def fun(xo):
            x = x_best.copy()
            x[j] = t
            x[others] = xo
            return prob.residuals(x)

        if others:
            sol = _minimise(prob, np.clip(warm["x"], sp.lo[others], sp.hi[others]),
                            sp.lo[others], sp.hi[others], fun, 200, tight=False)
            warm["x"] = sol.x
            res = sol.fun
        else:
            res = fun(np.zeros(0))
        return float(np.sum(res**2) - chi2_min - delta)

    inside, step, t = x_best[j], step0, x_best[j]
    for _ in range(14):
        t = x_best[j] + sign * step
        at_limit = (t - limit) * sign >= 0
        t = limit if at_limit else t
        if excess(t) > 0:
            break
        if at_limit:
            return float(limit), True
        inside, step = t, step * 2
    else:  # never rose by delta: the data do not bound the parameter on this side
        return float(limit), True
    warm["x"] = x_best[others].copy()
    lo_t, hi_t = sorted((inside, t))
    try:
        return float(brentq(excess, lo_t, hi_t, xtol=1e-4 * step0 + 1e-12, rtol=1e-6,
                            maxiter=40)), False
    except ValueError:  # the re-optimised profile is not monotone here: bisect on the sign
        a_in, b_out = inside, t
        for _ in range(30):
            mid = 0.5 * (a_in + b_out)
            if excess(mid) > 0:
                b_out = mid
            else:
                a_in = mid
            if abs(b_out - a_in) < 1e-4 * step0 + 1e-12:
                break
        return float(b_out), False


def _profile_ci(prob, x_best, chi2_min, cov, delta):
    ci, at_bound = [], []
    for j in range(len(x_best)):
        se = math.sqrt(max(cov[j, j], 0.0))
        width = prob.space.hi[j] - prob.space.lo[j]
        step0 = min(max(se * math.sqrt(delta), 1e-4 * width), 0.25 * width)
        lo, lo_b = _profile_bound(prob, x_best, chi2_min, j, -1.0, delta, step0)
        hi, hi_b = _profile_bound(prob, x_best, chi2_min, j, +1.0, delta, step0)
        ci.append((lo, hi))
        at_bound.append((lo_b, hi_b))
    return ci, at_bound


def _bootstrap_ci(prob, x_best, level):
    rng = np.random.default_rng(prob.o.seed)
    best = prob.blocks(prob.space.params(x_best))
    fitted = []
    for ob, (rv, rm) in zip(prob.obs, best):
        fitted.append((ob.log_v + rv * ob.sig_log_v, ob.mu + rm * ob.sig_mu, rv, rm))
    samples = []
    for _ in range(prob.o.n_bootstrap):
        y = []
        for ob, (lv_hat, mu_hat, rv, rm) in zip(prob.obs, fitted):
            ev = rng.choice(rv, len(rv)) if len(rv) else rv
            em = rng.choice(rm, len(rm)) if len(rm) else rm
            y.append((lv_hat - ev * ob.sig_log_v, mu_hat - em * ob.sig_mu))
        sol = _minimise(prob, x_best, prob.space.lo, prob.space.hi,
                        lambda x, y=y: prob.residuals(x, y), 200, tight=False)
        samples.append(sol.x)
    s = np.asarray(samples)
    q = [(1 - level) / 2 * 100, (1 + level) / 2 * 100]
    ci = [tuple(np.percentile(s[:, j], q)) for j in range(s.shape[1])]
    return ci, [(False, False)] * len(ci)


def _stats(prob: _Problem, params: Mapping[str, float], k: int) -> dict[str, Any]:
    preds = prob.predictions(params)
    blocks = prob.blocks(params, preds=preds)
    per, all_lv, all_mu = {}, [], []
    chi2_tot = 0.0
    for ob, (rv, rm) in zip(prob.obs, blocks):
        n_e = len(rv) + len(rm)
        c2 = float(np.sum(rv**2) + np.sum(rm**2))
        chi2_tot += c2
        dlv = rv * ob.sig_log_v
        dmu = rm * ob.sig_mu
        all_lv.append(dlv)
        all_mu.append(dmu)
        dof_e = max(n_e - k * n_e / max(prob.n, 1), 1.0)
        per[ob.name] = {
            "N": n_e, "chi2": c2, "chi2_red": c2 / dof_e,
            "rmse_log_v": float(np.sqrt(np.mean(dlv**2))) if len(dlv) else float("nan"),
            "rmse_mu": float(np.sqrt(np.mean(dmu**2))) if len(dmu) else float("nan"),
            "aic": c2 + 2 * k, "bic": c2 + k * math.log(max(n_e, 1)),
        }
    lv, mu = np.concatenate(all_lv), np.concatenate(all_mu)
    n = prob.n
    return {
        "N": n, "k": k, "chi2": chi2_tot, "chi2_red": chi2_tot / max(n - k, 1),
        "rmse_log_v": float(np.sqrt(np.mean(lv**2))) if len(lv) else float("nan"),
        "rmse_mu": float(np.sqrt(np.mean(mu**2))) if len(mu) else float("nan"),
        "aic": chi2_tot + 2 * k, "bic": chi2_tot + k * math.log(max(n, 1)),
        "per_experiment": per, "predictions": preds,
    }


def _stack_predictions(prob: _Problem, preds: list[pd.DataFrame]) -> pd.DataFrame:
    frames = []
    for d, p in zip(prob.data, preds):
        p = p.copy()
        p.insert(0, "experiment", d.name)
        frames.append(p)
    return pd.concat(frames, ignore_index=True)


def fit_model(model: RheologyModel, data: Sequence[ExperimentProfiles],
              options: FitOptions | None = None) -> FitResult:
    """Fit one model's shared parameters to all experiments in ``data``."""
    o = options or FitOptions()
    t0 = time.perf_counter()
    prob = _Problem(model, data, o)
    sp = prob.space
    if prob.n == 0:
        raise DataError(f"model {model.name!r}: no data rows for targets {model.targets}",
                        stage="fit", plugin=model.name)
    k = len(sp.free)
    if prob.n <= k:
        raise DataError(f"model {model.name!r}: {prob.n} data rows for {k} free parameters",
                        stage="fit", plugin=model.name)
    x0 = sp.x0
    with np.errstate(all="ignore"):
        start = prob.blocks(sp.params(x0))  # a model that fails here raises, unmasked
    if not all(np.all(np.isfinite(np.concatenate(b))) for b in start):
        warnings.warn(f"{model.name}: the starting point gives non-finite predictions",
                      RuntimeWarning, stacklevel=2)
    success, message, x, cov = True, "no free parameters", x0, np.zeros((0, 0))
    if k:
        sol = _multistart(prob, x0)
        x, success, message = sol.x, bool(sol.success), str(sol.message)
    params = sp.params(x)
    params = {p.name: params[p.name] for p in model.parameters}  # declaration order
    st = _stats(prob, params, k)
    scale = max(st["chi2_red"], 1.0) if o.scale_ci_by_chi2 else 1.0
    if k:
        jac = least_squares(prob.residuals, x, bounds=(sp.lo, sp.hi), method="trf",
                            diff_step=1e-6, max_nfev=1).jac
        cov = _wald(jac, scale)
    ci_x, at_bound = _intervals(prob, x, st["chi2"], cov, scale)
    dnat = sp.jac_to_natural(x)
    names = [p.name for p in sp.free]
    stderr = {n: float(math.sqrt(max(cov[j, j], 0.0)) * dnat[j]) for j, n in enumerate(names)}
    ci = {n: tuple(sorted(sp.params(np.where(np.arange(k) == j, c, x))[n] for c in ci_x[j]))
          for j, n in enumerate(names)}
    sd = np.sqrt(np.maximum(np.diag(cov), 1e-300)) if k else np.zeros(0)
    corr = {a: {b: float(cov[i, j] / (sd[i] * sd[j])) for j, b in enumerate(names)}
            for i, a in enumerate(names)}
    extra = {}
    if hasattr(model, "diagnostics"):
        extra = dict(model.diagnostics(params, prob.data))
    return FitResult(
        model=model.name, version=model.version, targets=tuple(model.targets), params=params,
        stderr=stderr, ci=ci, ci_at_bound=dict(zip(names, at_bound)), fixed=dict(sp.fixed),
        ci_method=o.ci_method, ci_level=o.ci_level, N=st["N"], k=k, chi2=st["chi2"],
        chi2_red=st["chi2_red"], rmse_log_v=st["rmse_log_v"], rmse_mu=st["rmse_mu"],
        aic=st["aic"], bic=st["bic"], per_experiment=st["per_experiment"], success=success,
        message=message, nfev=prob.nfev, elapsed_s=time.perf_counter() - t0,
        units={p.name: p.unit for p in model.parameters}, correlation=corr, extra=extra,
        options={"fit": o.model_dump(mode="json"), "model": model.cache_token()},
        predictions=_stack_predictions(prob, st["predictions"]))


def _intervals(prob, x, chi2_min, cov, scale):
    k = len(x)
    o = prob.o
    if k == 0 or o.ci_method == "none":
        return [(float("nan"), float("nan"))] * k, [(False, False)] * k
    if o.ci_method == "bootstrap":
        return _bootstrap_ci(prob, x, o.ci_level)
    if o.ci_method == "wald":
        z = math.sqrt(chi2_dist.ppf(o.ci_level, 1))
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
        return [(x[j] - z * se[j], x[j] + z * se[j]) for j in range(k)], [(False, False)] * k
    delta = chi2_dist.ppf(o.ci_level, 1) * scale
    return _profile_ci(prob, x, chi2_min, cov, delta)


def fit_models(models: Sequence[RheologyModel], data: Sequence[ExperimentProfiles],
               options: FitOptions | None = None) -> dict[str, FitResult]:
    """Fit each model (one shared parameter set across ``data``); results by model name.

    A model whose predictions fail numerically is still returned, with
    ``success=False`` and the error in ``message``; bad input raises DataError.
    """
    if not data:
        raise DataError("no experiments to fit", stage="fit")
    out: dict[str, FitResult] = {}
    for model in models:
        try:
            out[model.name] = fit_model(model, data, options)
        except _NUMERIC_FAILURES as exc:
            out[model.name] = _failed(model, data, options or FitOptions(), exc)
    return out


def _failed(model, data, o, exc) -> FitResult:
    nan = float("nan")
    return FitResult(
        model=model.name, version=model.version, targets=tuple(model.targets),
        params={p.name: nan for p in model.parameters}, stderr={}, ci={}, ci_at_bound={},
        fixed={}, ci_method=o.ci_method, ci_level=o.ci_level, N=0, k=0, chi2=nan,
        chi2_red=nan, rmse_log_v=nan, rmse_mu=nan, aic=nan, bic=nan, per_experiment={},
        success=False, message=f"{type(exc).__name__}: {exc}", nfev=0, elapsed_s=0.0,
        predictions=pd.DataFrame({"experiment": [], "dr": [], "r": []}))
