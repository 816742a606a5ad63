"""Leave-one-wall-out speed profiles: run a rheology model on a wall it never saw.

Used by :func:`granlab.core.slip.predict.run_slip`. For each wall the model (by default
refitted without that wall; ``refit_model: false`` keeps the parameters fitted on all
walls) is run twice with the wall's own stress fields: blind (``v_loo``: the slip and
the wall fluidities from the other walls, none of this wall's kinematics, see
:mod:`granlab.core.slip.blind`; ``blind: false`` keeps its measured wall fluidity) and
with the measured slip and wall fluidity (``v_ref``, the reference, same parameters).
Errors: RMSE of ln v against the measured v(Δr) over
the bins with a positive measured speed (predictions below a floor count as the
floor), and the factor between predicted and measured speed at the outer wall (mean of
the ``outer_bins`` outermost bins, the v_slip definition).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from granlab.core.engine.announce import phase
from granlab.core.errors import DataError, GranlabError
from granlab.core.rheology.fitting import FitOptions, fit_models, predict_with
from granlab.core.rheology.measure import experiment_profiles
from granlab.core.slip.blind import blind_profiles, blind_wall_g
from granlab.core.stages import ExperimentProfiles

PROFILE_COLUMNS = ["experiment", "dr", "r", "v_measured", "v_sem", "v_loo", "v_ref"]


def fitted_params(fit: Mapping[str, Any]) -> dict[str, float]:
    """Best-fit parameter values from a model's ``fit.json`` dict.

    Accepts ``params`` as ``{name: value}``, ``{name: {"value": v, ...}}`` or a list of
    ``{"name": n, "value": v}`` records (keys ``value``, ``estimate`` or ``best``).
    """
    raw = fit.get("params", fit.get("parameters", {}))
    if isinstance(raw, list):
        raw = {d["name"]: d for d in raw}
    out = {}
    for name, val in raw.items():
        if isinstance(val, Mapping):
            for key in ("value", "estimate", "best"):
                if key in val:
                    val = val[key]
                    break
            else:
                continue
        out[str(name)] = float(val)
    return out


def experiment_data(run: Any, exp: str, v_slip_m_s: float) -> ExperimentProfiles | None:
    """The model input of one experiment with the given slip; None without profiles."""
    vel = run.table(exp, "velocity_profile")
    meas = run.table(exp, "rheology_measured")
    if vel is None or meas is None:
        return None
    stress = run.table(exp, "stress_profile")
    experiment = run.experiment(exp)
    return experiment_profiles(exp, experiment, vel, stress, meas, float(v_slip_m_s))


def predict_profile(model: Any, params: Mapping[str, float], data: ExperimentProfiles
                    ) -> pd.DataFrame:
    """The model's prediction for one experiment (:func:`.fitting.predict_with`)."""
    return predict_with(model, params, data)


def _on_radii(pred: pd.DataFrame, r: np.ndarray) -> np.ndarray:
    """Predicted v_theta interpolated linearly onto radii ``r`` (the model predicts on the
    measured radii, so this is mostly the identity); NaN outside its range."""
    p = pred.sort_values("r")
    pr, pv = p["r"].to_numpy(float), p["v_theta"].to_numpy(float)
    ok = np.isfinite(pv)
    if ok.sum() < 2:
        return np.full(r.shape, np.nan)
    out = np.interp(r, pr[ok], pv[ok])
    out[(r < pr[ok][0] - 1e-12) | (r > pr[ok][-1] + 1e-12)] = np.nan
    return out


def _choose_model(models: Mapping[str, Any], wanted: str) -> str | None:
    if wanted in models:
        return wanted
    return sorted(models)[0] if models else None


def _model_options(run: Any, name: str, fit: Mapping[str, Any]) -> dict[str, Any]:
    for m in (getattr(run, "config", None) or {}).get("models") or []:
        if isinstance(m, Mapping) and m.get("name") == name:
            return dict(m.get("options") or {})
    return dict(fit.get("options") or {})


def _refit(run: Any, model: Any, others: list[ExperimentProfiles]) -> dict[str, float]:
    """Best-fit parameters on ``others`` (the run's fit options, no intervals)."""
    return _refit_job((run.config, model, others))


def _refit_job(job: tuple[Mapping[str, Any] | None, Any, list[ExperimentProfiles]]
               ) -> dict[str, float]:
    """:func:`_refit` from (run config, model, others): a picklable unit of work."""
    config, model, others = job
    block = ((config or {}).get("stages") or {}).get("fit") or {}
    fo = FitOptions(**{**(block.get("options") or {}), "ci_method": "none"})
    res = fit_models([model], others, fo)
    return fitted_params(next(iter(res.values())).to_json())


def refit_side_by_side(ctx: dict[str, Any], mapper: Any) -> None:
    """Refit the parameters without each wall, the walls side by side through
    ``mapper`` (an executor's ``map``), into ``ctx["cache"]`` where
    :func:`_params_without` finds them; the same values as one refit at a time."""
    per_wall, cache = ctx["per_wall"], ctx["cache"].setdefault("params", {})
    meas_slip = dict(zip(per_wall["experiment"], per_wall["v_slip"]))
    group = wall_groups(per_wall)
    data = {e: _data(ctx, e, v) for e, v in meas_slip.items()}
    walls = list(dict.fromkeys(group[e] for e in per_wall["experiment"]
                               if data[e] is not None))
    walls = [w for w in walls if w not in cache]
    if len(walls) < 2:
        return
    jobs = [(ctx["run"].config, ctx["model"],
             [d for o, d in data.items() if group[o] != w and d is not None]) for w in walls]
    with phase(f"refitting {ctx['model'].name} without each wall ({len(walls)} fits side "
               "by side)"):
        cache.update(zip(walls, mapper(_refit_job, jobs)))


def wall_groups(per_wall: pd.DataFrame) -> dict[str, str]:
    """{experiment: the group a LOO pass leaves out with it}: its ``wall`` column (the
    slip table's, :func:`granlab.core.slip.predict.wall_key`) or the experiment."""
    walls = per_wall["wall"] if "wall" in per_wall else per_wall["experiment"]
    return {str(e): str(w) for e, w in zip(per_wall["experiment"], walls)}


GIVEN_PARAMS = {True: "refitted on the other walls", False: "fitted on all walls"}


def _params_without(ctx: dict[str, Any], exp: str, others: Mapping[str, Any]
                    ) -> dict[str, float]:
    """The parameters for left-out wall ``exp``: refitted on ``others`` (kept in
    ``ctx["cache"]``, shared by every predictor and observable of a comparison), or
    the all-wall fit without ``refit_model``."""
    if not ctx["opts"].refit_model:
        return ctx["params"]
    cache = ctx["cache"].setdefault("params", {})
    key = wall_groups(ctx["per_wall"]).get(exp, exp)  # one refit per left-out group
    if key not in cache:
        cache[key] = _refit(ctx["run"], ctx["model"], list(others.values()))
    return cache[key]


def _data(ctx: dict[str, Any], exp: str, v_slip_m_s: float) -> ExperimentProfiles | None:
    """:func:`experiment_data`, kept in ``ctx["cache"]`` (the models do not change it)."""
    cache = ctx["cache"].setdefault("data", {})
    key = (exp, float(v_slip_m_s))
    if key not in cache:
        cache[key] = experiment_data(ctx["run"], exp, v_slip_m_s)
    return cache[key]


def _wall_prediction(ctx: dict[str, Any], exp: str) -> tuple[pd.DataFrame, dict]:
    """(profile rows, what the prediction was given) for one left-out wall."""
    model, opts, per_wall = ctx["model"], ctx["opts"], ctx["per_wall"]
    meas_slip = dict(zip(per_wall["experiment"], per_wall["v_slip"]))
    loo_slip = dict(zip(per_wall["experiment"], per_wall["v_slip_loo"]))
    d_ref = _data(ctx, exp, meas_slip[exp])
    d_loo = _data(ctx, exp, loo_slip[exp])
    if d_loo is None or d_ref is None:
        raise DataError("no velocity_profile or rheology_measured table", stage="slip")
    group = wall_groups(per_wall)  # the other packings of this wall are left out too
    others = {e: _data(ctx, e, meas_slip[e]) for e in per_wall["experiment"]
              if group[e] != group[exp]}
    others = {e: d for e, d in others.items() if d is not None}
    given: dict[str, Any] = {"params": GIVEN_PARAMS[bool(opts.refit_model)],
                             "v_slip": "slip predictor fitted on the other walls, at this "
                             "wall's fluctuation observable", "stress": "this wall's"}
    together = sorted(e for e in per_wall["experiment"] if e != exp and group[e] == group[exp])
    if together:
        given["left_out_with"] = together
    p = _params_without(ctx, exp, others)
    if opts.blind:
        if ctx["predictor"] is None:
            raise DataError("a blind prediction needs the slip predictor", stage="slip")
        wall_g, note = blind_wall_g(model, ctx["predictor"], others, per_wall, exp,
                                    blind_profiles(d_loo, None))
        d_loo = blind_profiles(d_loo, wall_g)
        given.update(note, kinematics="none of this wall")
    else:
        given.update(wall_g="this wall's measured gamma_dot/mu",
                     kinematics="this wall's shear rate (wall fluidity) and speed bins")
    given["loo_params"] = p
    vel = d_ref.velocity.sort_values("r")
    r = vel["r"].to_numpy(float)
    v_loo = _on_radii(_speed_prediction(model, p, d_loo, "from this wall's stresses and "
                                        "the other walls' boundary values"), r)
    v_ref = _on_radii(_speed_prediction(model, p, d_ref, "with the measured boundary "
                                        "values"), r)
    rows = pd.DataFrame({
        "experiment": exp, "dr": vel["dr"].to_numpy(float), "r": r,
        "v_measured": vel["v_theta"].to_numpy(float),
        "v_sem": vel["v_sem"].to_numpy(float) if "v_sem" in vel else np.nan,
        "v_loo": v_loo, "v_ref": v_ref,
    })
    return rows, given


def _speed_prediction(model: Any, params: Mapping[str, float], data: ExperimentProfiles,
                      what: str) -> pd.DataFrame:
    pred = predict_profile(model, params, data)
    if "v_theta" not in pred.columns:
        name = getattr(model, "name", None)
        raise DataError(f"model {name!r} predicts no speed {what}", stage="slip",
                        plugin=name)
    return pred


def loo_profiles(run: Any, registry: Any, per_wall: pd.DataFrame, opts: Any,
                 predictor: Any = None, cache: dict[str, Any] | None = None,
                 mapper: Any = None) -> tuple[str, pd.DataFrame, dict[str, Any]] | None:
    """(model name, profiles table, notes) or None when the run has no fitted model.

    ``per_wall`` holds the slip table and the LOO slips (``v_slip_loo``); ``predictor``
    (the slip predictor plugin) also gives the blind outer-wall fluidity. The notes'
    ``given`` says, per wall, what its prediction was given. ``cache`` (a dict) keeps
    the parameters refitted without each wall between calls on the same run; with
    ``mapper`` (an executor's ``map``) those refits run side by side."""
    models = run.models() or {}
    name = _choose_model(models, opts.model)
    if name is None:
        return None
    fit = models[name].get("fit") or {}
    params = fitted_params(fit)
    model = registry.create("rheology_model", name, _model_options(run, name, fit),
                            where=f"models.{name}.options")
    notes: dict[str, Any] = {"params": params, "refit": bool(opts.refit_model),
                             "blind": bool(opts.blind), "requested": opts.model,
                             "skipped_walls": {}, "loo_params": {}, "given": {}}
    ctx = {"run": run, "model": model, "opts": opts, "per_wall": per_wall,
           "params": params, "predictor": predictor,
           "cache": {} if cache is None else cache}
    if mapper is not None and opts.refit_model:
        refit_side_by_side(ctx, mapper)
    rows = []
    for exp in per_wall["experiment"]:
        try:  # one wall's failure is a result, not the step's
            part, given = _wall_prediction(ctx, exp)
        except GranlabError as exc:
            notes["skipped_walls"][exp] = f"prediction without this wall failed: {exc}"
            continue
        if opts.refit_model:
            notes["loo_params"][exp] = given["loo_params"]
        notes["given"][exp] = {k: v for k, v in given.items() if k != "loo_params"}
        rows.append(part)
    table = pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(
        columns=PROFILE_COLUMNS)
    return name, table, notes


def _rmse_ln(pred: np.ndarray, meas: np.ndarray, floor: float) -> tuple[float, int]:
    """RMSE of ln v over the bins with a positive measured speed; predicted speeds below
    ``floor`` (m/s) count as ``floor``. Also the number of floored bins."""
    ok = np.isfinite(pred) & np.isfinite(meas) & (meas > 0)
    if not ok.any():
        return float("nan"), 0
    p = np.maximum(pred[ok], floor)
    return (float(np.sqrt(np.mean((np.log(p) - np.log(meas[ok])) ** 2))),
            int(np.sum(pred[ok] < floor)))


def profile_errors(profiles: pd.DataFrame, outer_bins: int = 3,
                   v_floor_fraction: float = 1e-3) -> pd.DataFrame:
    """Per experiment: RMSE of ln v (LOO and reference), their ratio, outer-wall factors.

    Predicted speeds below ``v_floor_fraction`` × the wall's largest measured speed (a
    model that stops the flow, or reverses it) count as that floor, so a prediction
    that fails in the creeping region is penalised, not dropped."""
    rows = []
    for exp, g in profiles.groupby("experiment", sort=False):
        g = g.sort_values("r")
        meas = g["v_measured"].to_numpy(float)
        floor = v_floor_fraction * float(np.nanmax(np.abs(meas))) if len(meas) else 0.0
        row: dict[str, Any] = {"experiment": exp, "n_bins": int(np.isfinite(meas).sum())}
        for kind in ("loo", "ref"):
            pred = g[f"v_{kind}"].to_numpy(float)
            row[f"rmse_log_v_{kind}"], row[f"n_floored_{kind}"] = _rmse_ln(pred, meas, floor)
            tail = slice(max(0, len(g) - outer_bins), len(g))
            vm, vp = np.nanmean(meas[tail]), max(float(np.nanmean(pred[tail])), floor)
            ratio = vp / vm if vm > 0 and vp > 0 else float("nan")
            row[f"v_outer_pred_{kind}"] = float(vp)
            row[f"v_outer_factor_{kind}"] = float(np.exp(abs(np.log(ratio))))
            row[f"v_outer_rel_err_{kind}"] = float(ratio - 1.0)
        row["v_outer_measured"] = float(np.nanmean(meas[tail]))
        ref = row["rmse_log_v_ref"]
        row["rmse_ratio"] = row["rmse_log_v_loo"] / ref if ref > 0 else float("nan")
        rows.append(row)
    return pd.DataFrame(rows)
