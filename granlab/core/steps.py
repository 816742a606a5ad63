"""The eight pipeline steps, one function each (called by :class:`pipeline.Engine`; the
stress step is in :mod:`.stepstress`, what each step needs in :mod:`.stepneeds`).

Each step records, per experiment, a status (``done``, ``cached``, ``skipped: ...``),
its cache key, row count and seconds in ``rec`` (the step's manifest entry). The
science lives elsewhere: stage plugins from the registry, and the core modules
``kinematics``, ``fluctuations``, ``rheology``, ``fitting``, ``slip``, ``report``,
imported when their step runs (:func:`pipeline.need`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import pandas as pd

from .camerastep import run_camera
from .errors import GranlabError, StageError
from .runstore import atomic_write_json, read_table_meta, stage_key, write_table
from .schemas import validate_table
from .stagerun import frames_of
from .stepfigures import experiment_figures, model_figures
from .stepneeds import kinematics_skip, stage_tables, tracking_skip
from .stepstress import step_stress  # noqa: F401 - the stress step lives there

if TYPE_CHECKING:
    from .pipeline import Engine


@contextmanager
def _record(rec: dict, name: str) -> Iterator[dict]:
    r: dict[str, Any] = {}
    rec["experiments"][name] = r
    t0 = time.perf_counter()
    try:
        yield r
    except BaseException:
        r["status"] = "failed"
        raise
    finally:
        r["seconds"] = round(time.perf_counter() - t0, 3)
        r.setdefault("status", "done")


def _call(step: str, plugin: str, fn: Any, *args: Any) -> Any:
    """Call plugin code; a non-granlab exception becomes a StageError naming the step."""
    try:
        return fn(*args)
    except GranlabError:
        raise
    except Exception as exc:
        raise StageError(f"{plugin} failed: {exc!r}", stage=step, plugin=plugin) from exc


def _done(r: dict, key: str, df: pd.DataFrame | None, cached: bool) -> None:
    r["status"] = "cached" if cached else "done"
    r["key"] = key[:16]
    if df is not None:
        r["rows"] = int(len(df))


# -- results.json with keys ---------------------------------------------------------
def _result_cached(eng: Engine, exp: str, section: str, key: str) -> bool:
    res = eng.store.results(exp)
    hit = section in res and res.get("_keys", {}).get(section) == key
    if hit:
        eng.mark(f"experiments/{exp}/results.json#{section}", key)
    return hit


def _save_result(eng: Engine, exp: str, section: str, value: Any, key: str) -> None:
    res = eng.store.results(exp)
    res[section] = value
    res.setdefault("_keys", {})[section] = key
    atomic_write_json(eng.store.results_path(exp), res)
    eng.mark(f"experiments/{exp}/results.json#{section}", key)


# -- steps -----------------------------------------------------------------------------
def step_detection(eng: Engine, rec: dict) -> None:
    for st in eng.exps.values():
        with _record(rec, st.name) as r:
            if st.provided & {"particles", "trajectories"}:
                r["status"] = "skipped: provided"
                continue
            if not st.frames:
                r["status"] = "skipped: no frames"
                continue
            r["camera"] = run_camera(eng, st)  # lens calibration, before any detection
            det = eng.create("detector")
            key = stage_key("detection", det.cache_token(), [st.key])
            cached = eng.cached(st.name, "particles", key)
            if not cached:
                frames = list(range(eng.frame_count(st)))
                eng.per_frame(st, "detection", det, "particles", frames, {}, key)
            _done(r, key, eng.table(st.name, "particles"), cached)


def step_tracking(eng: Engine, rec: dict) -> None:
    for st in eng.exps.values():
        with _record(rec, st.name) as r:
            if "trajectories" in st.provided:
                r["status"] = "skipped: provided"
                continue
            parts = eng.table(st.name, "particles")
            note = tracking_skip(parts)
            if note:
                r["status"] = note
                continue
            tracker = eng.create("tracker")
            key = stage_key("tracking", tracker.cache_token(), [st.keys["particles"]])
            cached = eng.cached(st.name, "trajectories", key)
            if not cached:
                traj = _call("tracking", tracker.name, tracker.track, parts,
                             st.ctx(eng.store, "tracking"))
                traj = validate_table(traj, "trajectories", stage="tracking",
                                      plugin=tracker.name)
                eng.save(st.name, "trajectories", traj, key, "tracking", tracker.cache_token())
            _done(r, key, eng.table(st.name, "trajectories"), cached)


def outer_slip(vel: pd.DataFrame) -> dict[str, float]:
    """v_slip as the mean of the 3 bins nearest the outer wall (docs/stages/kinematics.md)."""
    v = vel.sort_values("r")["v_theta"].dropna().to_numpy()[-3:]
    if not len(v):
        return {"v_slip_m_s": float("nan"), "v_slip_sem_m_s": float("nan")}
    sem = float(v.std(ddof=1) / len(v) ** 0.5) if len(v) > 1 else float("nan")
    return {"v_slip_m_s": float(v.mean()), "v_slip_sem_m_s": sem}


def step_kinematics(eng: Engine, rec: dict) -> None:
    opts = None
    for st in eng.exps.values():
        with _record(rec, st.name) as r:
            if "velocity_profile" in st.provided:
                vel = eng.table(st.name, "velocity_profile")
                key = st.keys["velocity_profile"]
                if not _result_cached(eng, st.name, "kinematics", key):
                    _save_result(eng, st.name, "kinematics", outer_slip(vel), key)
                r["status"] = "skipped: provided"
                continue
            traj = eng.table(st.name, "trajectories")
            if opts is None:
                opts = eng.core_options("kinematics", "granlab.core.kinematics",
                                        "KinematicsOptions", "kinematics")
            note = kinematics_skip(st, traj, opts.frame_step)
            if note:
                r["status"] = note
                continue
            token = {"plugin": "kinematics", "options": opts.model_dump(mode="json")}
            key = stage_key("kinematics", token, [st.keys["trajectories"]])
            cached = (eng.cached(st.name, "velocity_profile", key)
                      and _result_cached(eng, st.name, "kinematics", key))
            if not cached:
                from .pipeline import need

                fn = need("granlab.core.kinematics", "velocity_profile", "kinematics")
                vel, info = _call("kinematics", "kinematics", fn, traj, st.experiment, opts)
                vel = validate_table(vel, "velocity_profile", stage="kinematics")
                eng.save(st.name, "velocity_profile", vel, key, "kinematics", token)
                _save_result(eng, st.name, "kinematics", dict(info), key)
            _done(r, key, eng.table(st.name, "velocity_profile"), cached)
            experiment_figures(eng, st, r, "kinematics")


def step_forces(eng: Engine, rec: dict) -> None:
    for st in eng.exps.values():
        with _record(rec, st.name) as r:
            if st.provided & {"contacts", "stress_profile"}:
                r["status"] = "skipped: provided"
                continue
            solver = eng.create("force_solver")
            if solver.needs_image and not st.frames:
                r["status"] = "skipped: no frames"
                continue
            found = stage_tables(eng, st, solver.input_tables,
                                 bool(getattr(solver, "wants_previous", "")))
            if isinstance(found, str):
                r["status"] = found
                continue
            tables, inputs, origin = found
            if origin:
                r["disks"] = origin  # tracked, or untracked particles with per-frame ids
            step = eng.cfg.stage("force_solver").frame_step
            token = {**solver.cache_token(), "frame_step": step}
            if getattr(solver, "wants_previous", ""):  # warm start: chunks shape results
                token["chunk_size"] = eng.cfg.chunk_size
            key = stage_key("forces", token, [st.key, *inputs])
            cached = eng.cached(st.name, "contacts", key)
            if not cached:
                frames = frames_of(tables)[::step]
                eng.per_frame(st, "forces", solver, "contacts", frames, tables, key)
            _done(r, key, eng.table(st.name, "contacts"), cached)
            experiment_figures(eng, st, r, "forces", solver)


def step_rheology(eng: Engine, rec: dict) -> None:
    from .pipeline import need

    data, keys = [], []
    for st in eng.exps.values():
        with _record(rec, st.name) as r:
            vel = eng.table(st.name, "velocity_profile")
            if vel is None:
                r["status"] = "skipped: no velocity_profile"
                continue
            opts = eng.core_options("rheology", "granlab.core.rheology", "RheologyOptions",
                                    "rheology")
            stress = eng.table(st.name, "stress_profile")
            token = {"plugin": "rheology", "options": opts.model_dump(mode="json")}
            inputs = [st.keys["velocity_profile"], st.keys.get("stress_profile", "none")]
            key = stage_key("rheology", token, inputs)
            cached = eng.cached(st.name, "rheology_measured", key)
            if not cached:
                measure = need("granlab.core.rheology", "measure_rheology", "rheology")
                measured = _call("rheology", "measure_rheology", measure, vel, stress,
                                 st.experiment, opts)
                measured = validate_table(measured, "rheology_measured", stage="rheology")
                eng.save(st.name, "rheology_measured", measured, key, "rheology", token)
            measured = eng.table(st.name, "rheology_measured")
            _done(r, key, measured, cached)
            profiles = need("granlab.core.rheology", "experiment_profiles", "rheology")
            v_slip = eng.store.results(st.name).get("kinematics", {}).get("v_slip_m_s")
            if v_slip is None:
                v_slip = outer_slip(vel)["v_slip_m_s"]
            data.append(_call("rheology", "experiment_profiles", profiles, st.name,
                              st.experiment, vel, stress, measured, float(v_slip)))
            keys.append(key)
    rec["models"], rec["model_keys"] = (_fit_models(eng, data, keys) if data and eng.cfg.models
                                        else ({}, {}))
    if data:
        model_figures(eng, rec, *eng.fitted, data)


def _fit_models(eng: Engine, data: list, keys: list[str]) -> tuple[dict, dict]:
    from .pipeline import need

    fopts = eng.core_options("fit", "granlab.core.fitting", "FitOptions", "rheology")
    status: dict[str, str] = {}
    todo, mkeys = [], {}
    for choice in eng.cfg.models:
        model = eng.registry.create("rheology_model", choice.name, choice.options_dict(),
                                    where="models")
        token = {**model.cache_token(), "fit": fopts.model_dump(mode="json")}
        mkeys[choice.name] = stage_key("fit", token, keys)
        pred = eng.store.path("models", choice.name, "predictions.parquet")
        fit = eng.store.path("models", choice.name, "fit.json")
        eng.store.restore_model(choice.name, mkeys[choice.name])  # set aside earlier
        meta = read_table_meta(pred) if pred.is_file() else None
        if fit.is_file() and meta and meta.get("key") == mkeys[choice.name]:
            status[choice.name] = "cached"
            eng.mark(f"models/{choice.name}", mkeys[choice.name])
        else:
            todo.append(model)
    if todo:
        fit_models = need("granlab.core.fitting", "fit_models", "rheology")
        results = _call("rheology", "fit_models", fit_models, todo, data, fopts)
        eng.fitted = ({m.name: m for m in todo}, results)
        for model in todo:
            res = results[model.name]
            d = eng.store.model_dir(model.name)
            atomic_write_json(d / "fit.json", res.to_json())
            write_table(d / "predictions.parquet", res.predictions,
                        {"stage": "rheology", **model.cache_token(), "key": mkeys[model.name]})
            status[model.name] = "done"
            eng.mark(f"models/{model.name}", mkeys[model.name])
    return status, mkeys


def step_slip(eng: Engine, rec: dict) -> None:
    from .pipeline import need
    from .results import Run

    ready = [n for n in eng.exps
             if {"fluctuations", "kinematics"} <= set(eng.store.results(n))]
    if len(ready) < 2:
        rec["status"] = "skipped: needs >= 2 experiments with fluctuations and kinematics"
        return
    choice = eng.cfg.stages["slip_predictor"]
    predictor = eng.create("slip_predictor")  # the plugin must exist and accept its options
    options = {"plugin": choice.plugin, "options": choice.options_dict(),
               "models": [m.name for m in eng.cfg.models]}
    token = {**options, "version": predictor.version}  # a new predictor version: re-run
    inputs = sorted(json.dumps(eng.store.results(n).get("_keys", {}), sort_keys=True)
                    for n in ready)
    model_keys = eng.manifest["steps"].get("rheology", {}).get("model_keys", {})
    inputs += [f"{m}={k}" for m, k in sorted(model_keys.items())]
    key = stage_key("slip", token, inputs)
    prev = eng.previous.get("steps", {}).get("slip", {})
    out = eng.store.path("slip", "slip.json")
    if prev.get("key") == key and out.is_file():
        rec.update(status="cached", key=key)
        eng.mark("slip", key)
        return
    run_slip = need("granlab.core.slip", "run_slip", "slip")
    result = _call("slip", choice.plugin or "slip", run_slip, Run(eng.store.dir),
                   eng.registry, options)
    if result is not None:
        atomic_write_json(out, result)
    rec.update(status="done", key=key)
    eng.mark("slip", key)


def step_report(eng: Engine, rec: dict) -> None:
    from .pipeline import need

    build = need("granlab.core.report", "build_report", "report")
    args = (eng.store.dir, eng.registry)
    if eng.reference is not None:
        args += (eng.reference,)
    path = _call("report", "build_report", build, *args)
    rec["status"] = "done"
    eng.mark("report", "built")
    if path is not None:
        rec["path"] = str(path)
