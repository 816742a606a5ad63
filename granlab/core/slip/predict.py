"""The slip step: fit a slip predictor across walls, validate it leave-one-wall-out.

For every experiment of a run the table ``experiment, mae, mae_sem, v_slip, v_slip_sem``
is built from ``results.json`` (``fluctuations.mae``/``mae_sem``,
``kinematics.v_slip_m_s``/``v_slip_sem_m_s``). The predictor is
fitted on all walls; then, for each wall, it is fitted on the others and predicts that
wall's slip (leave-one-out, LOO). The chosen rheology model (default ``nonlocal-kk``,
refitted on the other walls) is run with the predicted slip, wall fluidities taken from
the other walls and the wall's own stress fields, none of its kinematics
(:mod:`granlab.core.slip.loo`), and the predicted v(Δr) is compared with the measured
one; the same parameters with the measured slip and wall fluidity are the reference.
Results: ``RUN_DIR/slip/slip.json`` and ``slip/slip.parquet`` (one row per wall),
``slip/loo_profiles.parquet`` (the profiles).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
from pydantic import BaseModel

from granlab.core.engine.runmemo import MemoRun
from granlab.core.engine.runstore import atomic_write_bytes, write_table
from granlab.core.errors import DataError, GranlabError
from granlab.core.options import StageOptions, option, validate_options
from granlab.core.slip.compare import compare
from granlab.core.slip.loo import loo_profiles, profile_errors
from granlab.core.slip.observables import as_slip_table, observable_table
from granlab.core.slip.ranks import _loo_slip, rank_correlation  # noqa: F401 (API)

SLIP_FACTOR = 1.5  # target: LOO slip within this factor of the measured one
RMSE_FACTOR = 2.0  # target: LOO RMSE(log v) within this factor of the measured-slip one


class SlipValidationOptions(StageOptions):
    """How the slip step validates a predictor (leave-one-wall-out).

    A predictor plugin whose ``Options`` inherit these fields lets a config set them in
    ``stages.slip_predictor.options`` (e.g. ``refit_model: true``);
    :func:`coerce_options` lifts them from there into :class:`SlipOptions`.
    """

    model: str = option("nonlocal-kk", "rheology model run with the predicted slip "
                        "(falls back to the first fitted model if the run lacks it)")
    loo: bool = option(True, "leave-one-wall-out validation")
    leave_out: Literal["wall", "experiment"] = option(
        "wall", "what one LOO pass leaves out: wall = every experiment with the left-out "
        "one's outer wall (geometry.outer_wall; an experiment without one is its own "
        "wall), so the packings of one wall are left out together; experiment = one "
        "experiment at a time")
    refit_model: bool = option(
        True, "in LOO, refit the model parameters without the left-out wall (one fit "
        "per wall); false: the parameters fitted on all walls, the left-out one included")
    blind: bool = option(
        True, "in LOO, give the model none of the left-out wall's kinematics: its wall "
        "fluidities come from the other walls (outer: the predictor's relation to the "
        "fluctuation observable; inner: their mean); false: its measured gamma_dot/mu")
    outer_bins: int = option(3, "bins nearest the outer wall averaged for the outer-wall "
                             "speed error (the v_slip definition)", ge=1)
    v_floor_fraction: float = option(
        1e-3, "predicted speeds below this fraction of the wall's largest measured speed "
        "count as that floor in the RMSE of ln v", gt=0, lt=1)
    curve_points: int = option(64, "points of the fitted relation stored for the report",
                               ge=2)
    observable: str = option(
        "mae", "fluctuation observable the predictor relates to the slip (a registered "
        "fluctuation_observable; mae: the fluctuation step's MAE)")
    compare: bool = option(
        True, "rank every predictor x observable of `predictors` and `observables` by "
        "their leave-one-wall-out RMSE of ln v (slip.json `comparison`)")
    predictors: tuple[str, ...] = option(
        ("fluctuation-log", "fluidity-fluctuation"), "slip predictors compared")
    observables: tuple[str, ...] = option(
        ("mae", "mae-debiased", "excess-signed", "ring-cv", "disk-g2-tracks"),
        "observables compared")
    observable_options: dict[str, dict[str, Any]] = option(
        {}, "options of the observable plugins, by name (e.g. disk-g2-tracks: "
        "{min_samples: 3})")
    scan: bool = option(
        True, "with compare: scan the fit windows of the observables (inner-region start "
        "and near-wall region width) and record the slope and the LOO RMSE per window")
    scan_fit_start_d: tuple[float, ...] = option(
        (-0.5, 0.0, 0.5), "scan: offsets added to fluctuations.options.fit_start_d",
        unit="d")
    scan_excess_d: tuple[float, ...] = option(
        (-0.5, 0.0, 0.5), "scan: offsets added to the near-wall region width "
        "(fluctuations.options.excess_from_outer_d)", unit="d")
    scan_profiles: bool = option(
        False, "scan: also run the model leave-one-wall-out at every window (RMSE of ln "
        "v; one model run per wall, window and observable); false: the slope and the "
        "LOO RMSE of ln v_slip only")
    n_boot: int = option(2000, "bootstrap draws of the intervals over walls", ge=100)


class SlipOptions(SlipValidationOptions):
    """Options of the slip step (``stages.slip_predictor`` of the pipeline config)."""

    plugin: str = option("fluctuation-log", "slip predictor plugin")
    options: dict[str, Any] = option({}, "options of the slip predictor plugin")


_VALIDATION_FIELDS = tuple(SlipValidationOptions.model_fields)


def _lift_validation(data: dict[str, Any]) -> dict[str, Any]:
    """Validation fields set to a non-default value in the plugin options become
    SlipOptions fields, unless the caller gives them at the top level."""
    inner = data.get("options")
    if not isinstance(inner, Mapping):
        return data
    for name in _VALIDATION_FIELDS:
        if name in inner and name not in data:
            default = SlipValidationOptions.model_fields[name].default
            if inner[name] != default:
                data[name] = inner[name]
    return data


def _config_models(config: Mapping[str, Any] | None) -> list[str]:
    out = []
    for m in (config or {}).get("models") or []:
        out.append(m["name"] if isinstance(m, Mapping) else str(m))
    return out


def coerce_options(options: Any, config: Mapping[str, Any] | None = None) -> SlipOptions:
    """SlipOptions from what the pipeline hands over.

    Accepted: a :class:`SlipOptions`; the predictor plugin's own validated options
    (``stages.slip_predictor.options``); an object or mapping with ``plugin`` and
    ``options`` (the stage block); a flat mapping of SlipOptions fields; or None (the
    run config's ``stages.slip_predictor`` block). The model defaults to
    ``nonlocal-kk`` when the config lists it (or lists no model), else the first listed.
    """
    if isinstance(options, SlipOptions):
        return options
    block = dict(((config or {}).get("stages") or {}).get("slip_predictor") or {})
    data: dict[str, Any] = {}
    if options is None:
        data = block
    elif isinstance(options, BaseModel):  # the predictor plugin's options
        data = {"plugin": block.get("plugin", "fluctuation-log"),
                "options": options.model_dump(mode="json")}
    elif hasattr(options, "plugin") and hasattr(options, "options"):  # a StageChoice
        opts = options.options
        data = {"plugin": options.plugin or "fluctuation-log",
                "options": opts.model_dump(mode="json") if isinstance(opts, BaseModel)
                else dict(opts or {})}
    else:
        data = dict(options)
    data = _lift_validation(data)
    models = _config_models(config)
    if "models" in data:  # the pipeline passes the configured model names along
        models = [str(m) for m in data.pop("models") or []] or models
    if "model" not in data and models and "nonlocal-kk" not in models:
        data["model"] = models[0]
    return validate_options(SlipOptions, data, "stages.slip_predictor")  # type: ignore


# -- the per-experiment table ---------------------------------------------------
SLIP_COLUMNS = ["experiment", "mae", "mae_sem", "v_slip", "v_slip_sem", "wall"]


def _num(value: Any) -> float:
    return float("nan") if value is None else float(value)


def slip_table(run: Any, leave_out: str = "wall") -> pd.DataFrame:
    """``experiment, mae, mae_sem, v_slip, v_slip_sem, wall`` for every experiment with
    both numbers (the standard errors NaN where the results do not give them). ``wall``
    is the group a leave-one-wall-out pass leaves out together (:func:`wall_key`)."""
    rows = []
    for exp in run.experiments:
        res = run.results(exp) or {}
        fl = res.get("fluctuations") or {}
        kin = res.get("kinematics") or {}
        mae, v = fl.get("mae"), kin.get("v_slip_m_s")
        if mae is None or v is None:
            continue
        rows.append({"experiment": str(exp), "mae": float(mae),
                     "mae_sem": _num(fl.get("mae_sem")), "v_slip": float(v),
                     "v_slip_sem": _num(kin.get("v_slip_sem_m_s")),
                     "wall": wall_key(run, str(exp), leave_out)})
    return pd.DataFrame(rows, columns=SLIP_COLUMNS)


def wall_key(run: Any, exp: str, leave_out: str = "wall") -> str:
    """The LOO group of experiment ``exp``: its outer wall's catalogue name
    (``geometry.outer_wall``) with ``leave_out="wall"``, else (or without one) the
    experiment's own name."""
    if leave_out == "wall":
        try:
            wall = run.experiment(exp).geometry.outer_wall
        except (AttributeError, KeyError, GranlabError):
            wall = None
        if wall:
            return f"wall:{wall}"
    return f"experiment:{exp}"


def _create_predictor(registry: Any, opts: SlipOptions):
    return registry.create("slip_predictor", opts.plugin, opts.options,
                           where="stages.slip_predictor.options")


def _curve(predictor, fitted, table: pd.DataFrame, n: int) -> dict[str, list] | None:
    lo, hi = float(table["mae"].min()), float(table["mae"].max())
    if not (lo > 0 and hi > lo):
        return None
    grid = np.geomspace(lo / 1.5, hi * 1.5, n)
    try:
        p = predictor.predict(fitted, pd.DataFrame({"experiment": ["curve"] * n, "mae": grid}))
    except (KeyError, DataError):  # a predictor that needs more than MAE
        return None
    return {"mae": grid.tolist(), "v_slip_pred": p["v_slip_pred"].tolist(),
            "v_slip_lo": p["v_slip_lo"].tolist(), "v_slip_hi": p["v_slip_hi"].tolist()}


def summarize(per_wall: pd.DataFrame) -> dict[str, Any]:
    """Summary numbers of the LOO validation (the targets of issue 8), and how well the
    fluctuation observable orders the walls' slip (Spearman ρ with a bootstrap
    interval, ``spearman_mae_v_slip``)."""
    out: dict[str, Any] = {"n_walls": int(len(per_wall)), "slip_factor_target": SLIP_FACTOR,
                           "rmse_factor_target": RMSE_FACTOR}
    if {"mae", "v_slip"} <= set(per_wall.columns):
        out["spearman_mae_v_slip"] = rank_correlation(
            per_wall["mae"], per_wall["v_slip"],
            groups=per_wall["wall"] if "wall" in per_wall else None)
    if "v_slip_loo" in per_wall:
        f = per_wall["slip_factor"].to_numpy(float)
        out.update(
            n_slip_within_factor=int(np.sum(f <= SLIP_FACTOR)),
            fraction_slip_within_factor=float(np.mean(f <= SLIP_FACTOR)),
            slip_factor_median=float(np.nanmedian(f)), slip_factor_max=float(np.nanmax(f)),
        )
    if "loo_identified" in per_wall:  # left-out fits whose slope differs from zero
        ident = per_wall["loo_identified"].astype("boolean").fillna(False).to_numpy(bool)
        out["n_loo_identified"] = int(ident.sum())
    if "rmse_log_v_loo" in per_wall:
        ratio = per_wall["rmse_ratio"].to_numpy(float)
        out.update(
            n_rmse_within_factor=int(np.sum(ratio <= RMSE_FACTOR)),
            fraction_rmse_within_factor=float(np.mean(ratio <= RMSE_FACTOR)),
            rmse_ratio_max=float(np.nanmax(ratio)),
            rmse_ratio_median=float(np.nanmedian(ratio)),
            rmse_log_v_loo_mean=float(np.nanmean(per_wall["rmse_log_v_loo"])),
            rmse_log_v_ref_mean=float(np.nanmean(per_wall["rmse_log_v_ref"])),
            rmse_ratio_of_means=float(np.nanmean(per_wall["rmse_log_v_loo"])
                                      / np.nanmean(per_wall["rmse_log_v_ref"])),
            v_outer_factor_loo_max=float(np.nanmax(per_wall["v_outer_factor_loo"])),
            v_outer_factor_ref_max=float(np.nanmax(per_wall["v_outer_factor_ref"])),
        )
    return out


def run_slip(run: Any, registry: Any, options: Any = None, mapper: Any = None
             ) -> dict[str, Any]:
    """Fit the slip predictor of a run, validate it, write ``RUN_DIR/slip/``.

    Parameters
    ----------
    run : granlab.core.engine.results.Run (or any object with its interface)
    registry : granlab.core.engine.registry.Registry
    options : SlipOptions, mapping or None (then the run config's block)
    mapper : callable or None
        An executor's ``map``: the refits without each wall then run side by side
        (same values).

    Returns
    -------
    dict
        What ``slip/slip.json`` holds: ``status`` ("ok" or "skipped" with ``reason``),
        ``predictor``, ``fit``, ``walls`` (one record per wall), ``summary``, ``curve``.
    """

    run = MemoRun(run)  # the LOO passes read every wall's tables many times
    opts = coerce_options(options, getattr(run, "config", None))
    predictor = _create_predictor(registry, opts)
    table = slip_table(run, opts.leave_out)
    observable_note = None
    if opts.observable != "mae":

        obs, skipped = observable_table(run, registry, [opts.observable],
                                        options=opts.observable_options)
        table = as_slip_table(table, obs, opts.observable)
        observable_note = {"name": opts.observable, "skipped": skipped[opts.observable]}
    result: dict[str, Any] = {
        "status": "ok", "options": opts.model_dump(mode="json"),
        "predictor": {"name": opts.plugin, "version": getattr(predictor, "version", "0"),
                      "options": predictor.options.model_dump(mode="json")},
        "observable": observable_note or {"name": "mae", "skipped": {}},
    }
    if len(table) < 3:
        result.update(status="skipped", reason=f"{len(table)} experiment(s) with MAE and "
                      "v_slip; a slip relation needs at least 3 walls")
        write_slip(run.dir, result, table, None)
        return result
    fitted = predictor.fit(table)
    cache: dict[str, Any] = {}  # parameters refitted without each wall, shared
    per_wall = table.merge(predictor.predict(fitted, table).drop(columns=["form"],
                                                                 errors="ignore"),
                           on="experiment", how="left")
    profiles = None
    if opts.loo:
        per_wall = per_wall.merge(_loo_slip(predictor, table), on="experiment", how="left")
        per_wall["slip_ratio"] = per_wall["v_slip_loo"] / per_wall["v_slip"]
        per_wall["slip_factor"] = np.exp(np.abs(np.log(per_wall["slip_ratio"])))
        model_part = loo_profiles(run, registry, per_wall, opts, predictor, cache, mapper)
        if model_part is not None:
            model_name, profiles, notes = model_part
            result["model"] = {"name": model_name, **notes}
            errs = profile_errors(profiles, opts.outer_bins, opts.v_floor_fraction)
            if len(errs):  # every wall may have been skipped (notes say why)
                per_wall = per_wall.merge(errs, on="experiment", how="left")
    if opts.compare:
        result["comparison"] = compare(run, registry, opts, table, cache)
    result.update(fit=fitted, curve=_curve(predictor, fitted, table, opts.curve_points),
                  walls=per_wall.to_dict(orient="records"), summary=summarize(per_wall))
    result = to_jsonable(result)
    write_slip(run.dir, result, per_wall, profiles)
    return result


# -- output -----------------------------------------------------------------------
def to_jsonable(obj: Any) -> Any:
    """Plain JSON types; NaN and infinities become None; numpy scalars unwrapped."""
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [to_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if obj is None or isinstance(obj, str):
        return obj
    if obj is pd.NA or obj is pd.NaT:
        return None
    return str(obj)


def write_slip(run_dir: Any, result: dict, per_wall: pd.DataFrame,
               profiles: pd.DataFrame | None) -> Path:
    """Write ``slip.json``, ``slip.parquet`` (and ``loo_profiles.parquet``) atomically."""
    out = Path(run_dir) / "slip"
    text = json.dumps(to_jsonable(result), indent=2, sort_keys=True, allow_nan=False)
    atomic_write_bytes(out / "slip.json", (text + "\n").encode())
    meta = {"stage": "slip", "plugin": (result.get("predictor") or {}).get("name")}
    write_table(out / "slip.parquet", per_wall, {**meta, "table": "slip"})
    if profiles is not None:
        write_table(out / "loo_profiles.parquet", profiles, {**meta, "table": "loo_profiles"})
    return out / "slip.json"
