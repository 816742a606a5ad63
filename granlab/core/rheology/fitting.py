"""The shared fitter: one parameter set per model across several experiments.

Residuals (docs/stages/rheology.md):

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
RMSE of ln v (natural log, unweighted). Confidence intervals: a sandwich covariance
robust to residuals correlated along r (default, :mod:`granlab.core.rheology.fit_sandwich`),
profile likelihood, residual bootstrap, or Wald; for the last three the Δχ² threshold is
inflated by χ²_red when χ²_red > 1 (``scale_ci_by_chi2``). ``fit.json`` names the method
and its details (bandwidth, degrees of freedom) in ``extra.ci``.

Modules: this one holds the result and the driver; the options, observations,
parameter space and residuals are in :mod:`granlab.core.rheology.fit_problem`, the optimiser
and the intervals in :mod:`granlab.core.rheology.fit_optimise`.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from granlab.core.engine.announce import phase
from granlab.core.errors import DataError
from granlab.core.rheology.fit_optimise import intervals, multistart, wald_covariance
from granlab.core.rheology.fit_problem import (
    NUMERIC_FAILURES,
    FitOptions,
    FitProblem,
    aligned_prediction,
)
from granlab.core.rheology.fit_sandwich import (
    effective_dof,
    hac_bandwidth,
    input_covariance,
    input_sensitivity,
    sandwich_covariance,
    sandwich_intervals,
)
from granlab.core.stages import ExperimentProfiles, RheologyModel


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
    full.update(model.fixed_parameters())
    full.update({k: float(v) for k, v in params.items()})
    frames = []
    for d in items:
        # a copy: an aligned prediction may be the model's own table, which it may keep
        pred = aligned_prediction(model.predict(full, d), d).copy()
        pred.insert(0, "experiment", d.name)
        frames.append(pred)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _stats(prob: FitProblem, params: Mapping[str, float], k: int) -> dict[str, Any]:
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


def _stack_predictions(prob: FitProblem, preds: list[pd.DataFrame]) -> pd.DataFrame:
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
    prob = FitProblem(model, data, o)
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
        sol = multistart(prob, x0)
        x, success, message = sol.x, bool(sol.success), str(sol.message)
    params = sp.params(x)
    params = {p.name: params[p.name] for p in model.parameters}  # declaration order
    st = _stats(prob, params, k)
    scale = max(st["chi2_red"], 1.0) if o.scale_ci_by_chi2 else 1.0
    if k:
        jac = least_squares(prob.residuals, x, bounds=(sp.lo, sp.hi), method="trf",
                            diff_step=1e-6, max_nfev=1).jac
        cov = wald_covariance(jac, scale)
    ci_details: dict[str, Any] = {"method": o.ci_method}
    if k and o.ci_method == "sandwich":
        cov, ci_x, at_bound, ci_details = sandwich_fit_intervals(prob, x, jac, o.ci_level)
    else:
        ci_x, at_bound = intervals(prob, x, st["chi2"], cov, scale)
    dnat = sp.jac_to_natural(x)
    names = [p.name for p in sp.free]
    stderr = {n: float(math.sqrt(max(cov[j, j], 0.0)) * dnat[j]) for j, n in enumerate(names)}
    ci = {n: tuple(sorted(sp.params(np.where(np.arange(k) == j, c, x))[n] for c in ci_x[j]))
          for j, n in enumerate(names)}
    sd = np.sqrt(np.maximum(np.diag(cov), 1e-300)) if k else np.zeros(0)
    corr = {a: {b: float(cov[i, j] / (sd[i] * sd[j])) for j, b in enumerate(names)}
            for i, a in enumerate(names)}
    extra: dict[str, Any] = {"ci": ci_details}
    extra.update(model.diagnostics(params, prob.data) or {})
    extra["slip_anchor"] = sorted({model.slip_anchor(d).kind for d in prob.data})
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


def sandwich_fit_intervals(prob: FitProblem, x: np.ndarray, jac: np.ndarray, level: float):
    """(cov, intervals, at-bound flags, details) of the HAC sandwich at the optimum ``x``
    (optimiser coordinates); intervals are clipped to the parameter bounds (flagged)."""
    resid = prob.residuals(x)
    groups = prob.groups()
    bandwidth, rho = hac_bandwidth(resid, groups)
    norms = np.linalg.norm(jac, axis=0)
    ident = norms > 1e-10 * max(float(norms.max()), 1e-300)  # the data move the residuals
    k = len(x)
    cov_resid, cov_in = np.zeros((k, k)), np.zeros((k, k))
    cov_resid[np.ix_(ident, ident)] = sandwich_covariance(jac[:, ident], resid, groups,
                                                          bandwidth)
    sens = input_sensitivity(prob, prob.space.params(x)) if prob.o.ci_inputs else None
    if sens is not None:
        cov_in[np.ix_(ident, ident)] = input_covariance(jac[:, ident], sens)
    cov = cov_resid + cov_in
    cov[~ident, ~ident] = np.inf  # not determined by the data: the whole bounds
    dof = effective_dof(rho, bandwidth, len(resid), len(x))
    raw = sandwich_intervals(x, cov, level, dof)
    lo, hi = prob.space.lo, prob.space.hi
    ci = [(max(a, lo[j]), min(b, hi[j])) for j, (a, b) in enumerate(raw)]
    at_bound = [(a <= lo[j], b >= hi[j]) for j, (a, b) in enumerate(raw)]
    details = {"method": "sandwich", "estimator": "HAC, Bartlett weights, within each "
               "measured profile", "bandwidth_bins": bandwidth, "dof": dof,
               "residual_autocorrelation": [float(v) for v in rho],
               "inputs": "none" if sens is None else
               f"{sens.shape[1]} input values (mu, P, gamma_dot) at their stated sem",
               "input_variance_fraction": [
                   float(cov_in[j, j] / cov[j, j]) if 0 < cov[j, j] < np.inf else 0.0
                   for j in range(len(x))]}
    return cov, ci, at_bound, details


Mapper = Callable[[Callable[[Any], Any], Sequence[Any]], list]


def fit_models(models: Sequence[RheologyModel], data: Sequence[ExperimentProfiles],
               options: FitOptions | None = None, mapper: Mapper | None = None
               ) -> dict[str, FitResult]:
    """Fit each model (one shared parameter set across ``data``); results by model name.

    A model whose predictions fail numerically is still returned, with
    ``success=False`` and the error in ``message``; bad input raises DataError.
    ``mapper`` (e.g. an executor's :meth:`~granlab.core.engine.executors.Executor.map`)
    fits the models side by side, one per worker; the results are the same.
    """
    if not data:
        raise DataError("no experiments to fit", stage="fit")
    if mapper is not None and len(models) > 1:
        names = ", ".join(m.name for m in models)
        with phase(f"fitting {len(models)} models side by side ({names})",
                   detail=f"to {len(data)} experiments"):
            fits = mapper(_fit_one, [(m, list(data), options) for m in models])
        return {m.name: res for m, res in zip(models, fits)}
    out: dict[str, FitResult] = {}
    for i, model in enumerate(models, 1):
        try:
            with phase(f"fitting {model.name} ({i}/{len(models)})",
                       detail=f"to {', '.join(model.targets)} of {len(data)} experiments"):
                out[model.name] = fit_model(model, data, options)
        except NUMERIC_FAILURES as exc:
            out[model.name] = _failed(model, data, options or FitOptions(), exc)
    return out


def _fit_one(job: tuple[RheologyModel, list[ExperimentProfiles], FitOptions | None]
             ) -> FitResult:
    """One model's :func:`fit_models` result (a picklable unit of work for a mapper)."""
    model, data, options = job
    return fit_models([model], data, options)[model.name]


def _failed(model, data, o, exc) -> FitResult:
    nan = float("nan")
    return FitResult(
        model=model.name, version=model.version, targets=tuple(model.targets),
        params={p.name: nan for p in model.parameters}, stderr={}, ci={}, ci_at_bound={},
        fixed={}, ci_method=o.ci_method, ci_level=o.ci_level, N=0, k=0, chi2=nan,
        chi2_red=nan, rmse_log_v=nan, rmse_mu=nan, aic=nan, bic=nan, per_experiment={},
        success=False, message=f"{type(exc).__name__}: {exc}", nfev=0, elapsed_s=0.0,
        predictions=pd.DataFrame({"experiment": [], "dr": [], "r": []}))
