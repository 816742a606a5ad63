"""The eight pipeline steps, one function each, and :data:`STEP_TABLE`, the table the
engine (:class:`granlab.core.engine.runner.Engine`) runs them from.

The stress step is in :mod:`.stepstress`, what each step needs in :mod:`.stepneeds`,
what they share (manifest records, keyed ``results.json`` sections) in
:mod:`.steprecord`. The science lives elsewhere: stage plugins from the registry, and
the core modules ``kinematics``, ``fluctuations``, ``rheology``, ``fitting``, ``slip``
and ``report``, called here as plain functions.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

import pandas as pd

from granlab.core.engine.camerastep import run_camera
from granlab.core.engine.report import build_report
from granlab.core.engine.results import Run
from granlab.core.engine.runstore import atomic_write_json, read_table_meta, stage_key, write_table
from granlab.core.engine.stagerun import frames_of
from granlab.core.engine.stepfigures import experiment_figures, model_figures
from granlab.core.engine.stepneeds import kinematics_skip, stage_tables, tracking_skip
from granlab.core.engine.steprecord import call, done, record, result_cached, save_result
from granlab.core.engine.stepstress import step_stress
from granlab.core.kinematics.profile import (
    KINEMATICS_VERSION,
    KinematicsOptions,
    velocity_profile,
)
from granlab.core.rheology.fitting import FitOptions, fit_models
from granlab.core.rheology.measure import RheologyOptions, experiment_profiles, measure_rheology
from granlab.core.schemas import validate_table
from granlab.core.slip.predict import run_slip

if TYPE_CHECKING:
    from granlab.core.engine.runner import Engine, StepFunction


# -- steps -----------------------------------------------------------------------------
def step_detection(eng: Engine, rec: dict) -> None:
    for st in eng.exps.values():
        with record(rec, st.name) as r:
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
            done(r, key, eng.table(st.name, "particles"), cached)


def step_tracking(eng: Engine, rec: dict) -> None:
    for st in eng.exps.values():
        with record(rec, st.name) as r:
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
                traj = call("tracking", tracker.name, tracker.track, parts,
                             st.ctx(eng.store, "tracking"))
                traj = validate_table(traj, "trajectories", stage="tracking",
                                      plugin=tracker.name)
                eng.save(st.name, "trajectories", traj, key, "tracking", tracker.cache_token())
            done(r, key, eng.table(st.name, "trajectories"), cached)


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
        with record(rec, st.name) as r:
            if "velocity_profile" in st.provided:
                vel = eng.table(st.name, "velocity_profile")
                key = st.keys["velocity_profile"]
                if not result_cached(eng, st.name, "kinematics", key):
                    save_result(eng, st.name, "kinematics", outer_slip(vel), key)
                r["status"] = "skipped: provided"
                continue
            traj = eng.table(st.name, "trajectories")
            if opts is None:
                opts = eng.core_options("kinematics", KinematicsOptions)
            note = kinematics_skip(st, traj, opts.frame_step)
            if note:
                r["status"] = note
                continue
            token = {"plugin": "kinematics", "version": KINEMATICS_VERSION,
                     "options": opts.model_dump(mode="json")}
            key = stage_key("kinematics", token, [st.keys["trajectories"]])
            cached = (eng.cached(st.name, "velocity_profile", key)
                      and result_cached(eng, st.name, "kinematics", key))
            if not cached:
                vel, info = call("kinematics", "kinematics", velocity_profile, traj,
                                  st.experiment, opts)
                vel = validate_table(vel, "velocity_profile", stage="kinematics")
                eng.save(st.name, "velocity_profile", vel, key, "kinematics", token)
                save_result(eng, st.name, "kinematics", dict(info), key)
            done(r, key, eng.table(st.name, "velocity_profile"), cached)
            experiment_figures(eng, st, r, "kinematics")


def step_forces(eng: Engine, rec: dict) -> None:
    for st in eng.exps.values():
        with record(rec, st.name) as r:
            if st.provided & {"contacts", "stress_profile"}:
                r["status"] = "skipped: provided"
                continue
            solver = eng.create("force_solver")
            if solver.needs_image and not st.frames:
                r["status"] = "skipped: no frames"
                continue
            found = stage_tables(eng, st, solver.input_tables,
                                 bool(solver.wants_previous))
            if isinstance(found, str):
                r["status"] = found
                continue
            tables, inputs, origin = found
            if origin:
                r["disks"] = origin  # tracked, or untracked particles with per-frame ids
            step = eng.cfg.stage("force_solver").frame_step
            token = {**solver.cache_token(), "frame_step": step}
            if solver.wants_previous:  # warm start: chunks shape results
                token["chunk_size"] = eng.cfg.chunk_size
            key = stage_key("forces", token, [st.key, *inputs])
            cached = eng.cached(st.name, "contacts", key)
            if not cached:
                frames = frames_of(tables)[::step]
                eng.per_frame(st, "forces", solver, "contacts", frames, tables, key)
            done(r, key, eng.table(st.name, "contacts"), cached)
            experiment_figures(eng, st, r, "forces", solver)


def step_rheology(eng: Engine, rec: dict) -> None:
    data, keys = [], []
    for st in eng.exps.values():
        with record(rec, st.name) as r:
            vel = eng.table(st.name, "velocity_profile")
            if vel is None:
                r["status"] = "skipped: no velocity_profile"
                continue
            opts = eng.core_options("rheology", RheologyOptions)
            stress = eng.table(st.name, "stress_profile")
            token = {"plugin": "rheology", "options": opts.model_dump(mode="json")}
            inputs = [st.keys["velocity_profile"], st.keys.get("stress_profile", "none")]
            key = stage_key("rheology", token, inputs)
            cached = eng.cached(st.name, "rheology_measured", key)
            if not cached:
                measured = call("rheology", "measure_rheology", measure_rheology, vel, stress,
                                 st.experiment, opts)
                measured = validate_table(measured, "rheology_measured", stage="rheology")
                eng.save(st.name, "rheology_measured", measured, key, "rheology", token)
            measured = eng.table(st.name, "rheology_measured")
            done(r, key, measured, cached)
            v_slip = eng.store.results(st.name).get("kinematics", {}).get("v_slip_m_s")
            if v_slip is None:
                v_slip = outer_slip(vel)["v_slip_m_s"]
            data.append(call("rheology", "experiment_profiles", experiment_profiles, st.name,
                              st.experiment, vel, stress, measured, float(v_slip)))
            keys.append(key)
    rec["models"], rec["model_keys"] = (_fit_models(eng, data, keys) if data and eng.cfg.models
                                        else ({}, {}))
    if data:
        model_figures(eng, rec, *eng.fitted, data)


def _fit_models(eng: Engine, data: list, keys: list[str]) -> tuple[dict, dict]:
    fopts = eng.core_options("fit", FitOptions)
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
        results = call("rheology", "fit_models", fit_models, todo, data, fopts)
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
    result = call("slip", choice.plugin or "slip", run_slip, Run(eng.store.dir),
                   eng.registry, options)
    if result is not None:
        atomic_write_json(out, result)
    rec.update(status="done", key=key)
    eng.mark("slip", key)


def step_report(eng: Engine, rec: dict) -> None:
    args = (eng.store.dir, eng.registry)
    if eng.reference is not None:
        args += (eng.reference,)
    path = call("report", "build_report", build_report, *args)
    rec["status"] = "done"
    eng.mark("report", "built")
    if path is not None:
        rec["path"] = str(path)


STEP_TABLE: dict[str, StepFunction] = {
    "detection": step_detection,
    "tracking": step_tracking,
    "kinematics": step_kinematics,
    "forces": step_forces,
    "stress": step_stress,
    "rheology": step_rheology,
    "slip": step_slip,
    "report": step_report,
}
"""Step name -> the function that runs it (in the order of :data:`config.STEPS`)."""
