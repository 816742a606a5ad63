"""Which predictor and which fluctuation observable predict a wall best, never seeing it.

Used by :func:`granlab.core.slip.predict.run_slip` (option ``compare``). For every observable of
``observables`` (:mod:`granlab.core.slip.observables`) and every slip predictor of
``predictors``, the leave-one-wall-out validation of the slip step is run again with that
observable in place of the MAE: the predictor is fitted on the other walls, the model
(parameters refitted without the wall, shared by all combinations) is run blind with the
predicted slip and wall fluidities, and the RMSE of ln v against the measured profile
is taken per wall. A combination's score is the mean over walls, with a percentile
bootstrap interval over walls; the ranking sorts by it. Per observable: Spearman's ρ
with the walls' slip, with a bootstrap interval. The scan (option ``scan``) repeats the
observables on a small grid of fit windows and records, per window, the slope of the
primary predictor's relation, its leave-one-out RMSE of ln v_slip and (option
``scan_profiles``, with a fitted model) of ln v.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from granlab.core.errors import GranlabError
from granlab.core.slip.loo import loo_profiles, profile_errors
from granlab.core.slip.observables import (
    as_slip_table,
    fit_regions_d,
    observable_table,
    run_windows,
    with_windows,
)
from granlab.core.slip.ranks import _loo_slip, cluster_resamples, rank_correlation, repeated

LEVEL = 0.95


def mean_interval(values: np.ndarray, n_boot: int, seed: int = 0,
                  level: float = LEVEL, groups: Any = None
                  ) -> tuple[float, list[float] | None]:
    """Mean of the finite ``values`` and its percentile bootstrap interval (values
    resampled with replacement; with ``groups``, the wall of each value, that has
    repeats: whole walls with all their values); no interval below 3 values."""
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    g = None if groups is None else np.asarray(groups)[ok]
    v = v[ok]
    if not v.size:
        return float("nan"), None
    if v.size < 3:
        return float(v.mean()), None
    rng = np.random.default_rng(seed)
    if repeated(g):
        means = np.array([v[i].mean() for i in cluster_resamples(g, n_boot, rng)[0]])
    else:
        means = v[rng.integers(0, v.size, (n_boot, v.size))].mean(axis=1)
    q = 100 * np.array([(1 - level) / 2, (1 + level) / 2])
    return float(v.mean()), [float(x) for x in np.percentile(means, q)]


def _predictor(registry: Any, opts: Any, name: str) -> Any:
    options = opts.options if name == opts.plugin else {}
    return registry.create("slip_predictor", name, options,
                           where="stages.slip_predictor.options.predictors")


def given_text(predictor: Any, opts: Any, observable: str) -> str:
    """What a leave-one-wall-out prediction of ``predictor`` was given, in words."""
    params = ("model parameters refitted on the other walls" if opts.refit_model
              else "model parameters fitted on all walls, this one included")
    if opts.blind:
        bc = getattr(predictor, "blind_given", None) or (
            "v_slip: the predictor fitted on the other walls; outer-wall g: its relation "
            "fitted to the other walls' outer-wall g; inner-wall g: the other walls' mean")
        kin = "none of this wall's kinematics"
    else:
        bc = "v_slip: the predictor fitted on the other walls; this wall's measured γ̇/μ"
        kin = "this wall's shear rate at both walls"
    return (f"this wall's `{observable}`, μ(r), P(r); {bc}; {params}; {kin}")


def _slip_errors(per_wall: pd.DataFrame) -> np.ndarray:
    v, p = per_wall["v_slip"].to_numpy(float), per_wall["v_slip_loo"].to_numpy(float)
    ok = (v > 0) & (p > 0)
    out = np.full(v.size, np.nan)
    out[ok] = np.log(p[ok]) - np.log(v[ok])
    return out


def _combination(ctx: dict[str, Any], table: pd.DataFrame, observable: str,
                 name: str) -> dict[str, Any]:
    """One ranking row: predictor ``name`` with ``observable`` in ``table``."""

    run, registry, opts = ctx["run"], ctx["registry"], ctx["opts"]
    row: dict[str, Any] = {"predictor": name, "observable": observable,
                           "n_walls": int(len(table))}
    try:
        pred = _predictor(registry, opts, name)
        row["given"] = given_text(pred, opts, observable)
        per_wall = table.merge(_loo_slip(pred, table), on="experiment", how="left")
        err = _slip_errors(per_wall)
        row["rmse_log_v_slip_loo"] = float(np.sqrt(np.nanmean(err**2))) if np.isfinite(
            err).any() else None
        row["n_loo_identified"] = int(per_wall["loo_identified"].astype("boolean")
                                      .fillna(False).sum())
        part = loo_profiles(run, registry, per_wall, opts, pred, ctx["cache"])
    except GranlabError as exc:
        row.update(error=str(exc))
        return row
    row["walls"] = {str(e): {"v_slip_loo": float(v)} for e, v in
                    zip(per_wall["experiment"], per_wall["v_slip_loo"])}
    if part is None:
        row["note"] = "no fitted model: ranked by the LOO RMSE of ln v_slip"
        return row
    model, profiles, notes = part
    row["model"] = model
    row["skipped_walls"] = notes["skipped_walls"]
    if len(profiles):
        errs = profile_errors(profiles, opts.outer_bins, opts.v_floor_fraction)
        for e, r in zip(errs["experiment"], errs["rmse_log_v_loo"]):
            row["walls"].setdefault(str(e), {})["rmse_log_v_loo"] = float(r)
        walls = dict(zip(per_wall["experiment"], per_wall["wall"])) if "wall" in per_wall \
            else {}
        mean, ci = mean_interval(errs["rmse_log_v_loo"].to_numpy(float), opts.n_boot,
                                 groups=[walls.get(e, e) for e in errs["experiment"]])
        row.update(rmse_log_v_loo=mean, rmse_log_v_loo_ci=ci,
                   rmse_log_v_ref=float(np.nanmean(errs["rmse_log_v_ref"])))
    for e, g in notes["given"].items():
        if "g_outer_1_s" in g:
            row["walls"].setdefault(str(e), {})["g_outer_1_s"] = g["g_outer_1_s"]
    return row


def _score(row: dict[str, Any]) -> tuple[int, float]:
    for key in ("rmse_log_v_loo", "rmse_log_v_slip_loo"):
        v = row.get(key)
        if v is not None and np.isfinite(v):
            return (0 if key == "rmse_log_v_loo" else 1, float(v))
    return (2, float("inf"))


def rank(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows sorted by the mean LOO RMSE of ln v (rows without it after, by the LOO RMSE
    of ln v_slip, failures last), with ``rank`` 1, 2, ..."""
    out = sorted(rows, key=_score)
    for i, r in enumerate(out):
        r["rank"] = i + 1
    return out


def compare(run: Any, registry: Any, opts: Any, table: pd.DataFrame,
            cache: dict[str, Any] | None = None) -> dict[str, Any]:
    """The comparison block of ``slip.json``: ``status`` ("ok", or "failed" with the
    ``reason``: an unknown plugin name, windows that hold no ring), ``ranking``,
    ``spearman``, ``observables`` (value and standard error per wall), ``skipped``,
    ``scan``. A failure here is recorded; the slip step's own results stand."""
    try:
        return _compare(run, registry, opts, table, cache)
    except GranlabError as exc:
        return {"status": "failed", "reason": str(exc)}


def _compare(run: Any, registry: Any, opts: Any, table: pd.DataFrame,
             cache: dict[str, Any] | None) -> dict[str, Any]:

    windows = run_windows(getattr(run, "config", None))
    names = list(dict.fromkeys(opts.observables))
    obs, skipped = observable_table(run, registry, names, windows, opts.observable_options)
    ctx = {"run": run, "registry": registry, "opts": opts,
           "cache": {} if cache is None else cache}
    rows, spearman = [], {}
    for name in names:
        t = as_slip_table(table, obs, name)
        spearman[name] = rank_correlation(t["mae"], t["v_slip"], opts.n_boot,
                                          groups=t["wall"] if "wall" in t else None)
        if len(t) < 3:
            continue
        rows += [_combination(ctx, t, name, p) for p in dict.fromkeys(opts.predictors)]
    out: dict[str, Any] = {
        "status": "ok", "ranking": rank(rows), "spearman": spearman, "level": LEVEL,
        "interval": "percentile bootstrap over walls (mean of the per-wall RMSE)",
        "observables": obs.to_dict(orient="records"), "skipped": skipped,
        "windows": windows.model_dump(mode="json")}
    if opts.scan:
        out["scan"] = scan_windows(ctx, table, names, windows)
    return out


def _grid(run: Any, opts: Any, windows: Any) -> list[dict[str, float]]:
    exp = run.experiment(run.experiments[0])
    inner, outer = fit_regions_d(exp, windows)
    width = outer[1] - outer[0] + windows.excess_stop_from_outer_d
    pts = []
    for ds in opts.scan_fit_start_d:
        for de in opts.scan_excess_d:
            start, exc = windows.fit_start_d + ds, width + de
            if start >= 0 and exc > 0:
                pts.append({"fit_start_d": float(start), "excess_from_outer_d": float(exc)})
    return pts


def _scan_point(ctx: dict[str, Any], table: pd.DataFrame, obs: pd.DataFrame,
                name: str) -> dict[str, Any]:

    t = as_slip_table(table, obs, name)
    row: dict[str, Any] = {"observable": name, "n_walls": int(len(t))}
    if len(t) < 3:
        return {**row, "error": f"{len(t)} walls with a value"}
    opts = ctx["opts"]
    try:
        pred = _predictor(ctx["registry"], opts, opts.plugin)
        fitted = pred.fit(t)
        line = (fitted.get("forms") or {}).get(fitted.get("form")) or {}
        per_wall = t.merge(_loo_slip(pred, t), on="experiment", how="left")
        err = _slip_errors(per_wall)
        row.update(form=fitted.get("form"), slope=line.get("c"), slope_se=line.get("c_se"),
                   rho=rank_correlation(t["mae"], t["v_slip"], 0)["rho"],
                   rmse_log_v_slip_loo=float(np.sqrt(np.nanmean(err**2))))
        part = None
        if opts.scan_profiles:
            part = loo_profiles(ctx["run"], ctx["registry"], per_wall, opts, pred,
                                ctx["cache"])
    except GranlabError as exc:
        return {**row, "error": str(exc)}
    if part is not None and len(part[1]):
        errs = profile_errors(part[1], opts.outer_bins, opts.v_floor_fraction)
        row["rmse_log_v_loo"] = float(np.nanmean(errs["rmse_log_v_loo"]))
    return row


def scan_windows(ctx: dict[str, Any], table: pd.DataFrame, names: list[str],
                 windows: Any) -> dict[str, Any]:
    """Per grid point of fit windows and per observable: the primary predictor's form,
    slope c (its own coordinates) ± se, Spearman ρ, LOO RMSE of ln v_slip and (option
    ``scan_profiles``) of ln v."""
    run, opts = ctx["run"], ctx["opts"]
    rows = []
    for point in _grid(run, opts, windows):
        win = with_windows(windows, **point)
        obs, _ = observable_table(run, ctx["registry"], names, win, opts.observable_options)
        for name in names:
            rows.append({**point, **_scan_point(ctx, table, obs, name)})
    return {"predictor": opts.plugin, "rows": rows,
            "base": {"fit_start_d": windows.fit_start_d,
                     "excess_from_outer_d": windows.excess_from_outer_d}}
