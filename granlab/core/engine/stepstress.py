"""The ``stress`` step: coarse-grained contact stress and the fluctuation profile.

An annulus gets the radial ``stress_profile``; a box or ``none`` cell the Cartesian
``stress_map`` and the cell tensor (``results.json`` section ``stress_cell``) from a
coarse-grainer that lists the geometry in its ``geometries`` (``weinhart`` does;
a coarse-grainer without that attribute handles annuli only). The fluctuation profile
is radial: it runs for annuli and is skipped, with a note, for other cells.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from granlab.core.engine.runstore import stage_key
from granlab.core.engine.stagerun import frames_of
from granlab.core.engine.stepfigures import experiment_figures
from granlab.core.engine.stepneeds import fluctuations_skip, stage_tables
from granlab.core.engine.steprecord import call, record, result_cached, save_result
from granlab.core.fluctuations.profile import (
    FIT_VERSION,
    FluctuationOptions,
    FluctuationStage,
    fluctuation_fit,
)

if TYPE_CHECKING:
    from granlab.core.engine.runner import Engine, ExpState


def step_stress(eng: Engine, rec: dict) -> None:
    fopts = None
    for st in eng.exps.values():
        with record(rec, st.name) as r:
            r["stress"] = _coarse_grain(eng, st)
            note = fluctuations_skip(st)
            if note:
                r["fluctuations"] = note
            else:
                if fopts is None:
                    fopts = eng.core_options("fluctuations", FluctuationOptions)
                r["fluctuations"] = _fluctuations(eng, st, fopts)
            r["status"] = _combine([r["stress"], r["fluctuations"]])
            experiment_figures(eng, st, r, "stress", _stress_stage(eng, st))


def stress_table(st: ExpState) -> str:
    """``stress_profile`` for an annulus, ``stress_map`` for a box or ``none`` cell."""
    return "stress_profile" if st.experiment.geometry.kind == "annulus" else "stress_map"


def _combine(parts: list[str]) -> str:
    if all(p.startswith("skipped") for p in parts):
        return "skipped"
    return "done" if "done" in parts else "cached"


def _stress_stage(eng: Engine, st: ExpState) -> Any:
    """The coarse-grainer whose figures hook runs, or None when it did not run."""
    table = stress_table(st)
    if table in st.provided or eng.table(st.name, table) is None:
        return None
    return eng.create("coarse_grainer")


def _coarse_grain(eng: Engine, st: ExpState) -> str:
    table = stress_table(st)
    if "stress_profile" in st.provided:
        return "skipped: provided"
    if eng.table(st.name, "contacts") is None:
        return "skipped: no contacts"
    cg = eng.create("coarse_grainer")
    kind = st.experiment.geometry.kind
    if kind not in cg.geometries:
        return (f"skipped: coarse-grainer {cg.name!r} handles "
                f"{', '.join(cg.geometries)} cells, not {kind}")
    found = stage_tables(eng, st, tuple(cg.input_tables))
    if isinstance(found, str):
        return found
    tables, inputs, _ = found
    token = cg.cache_token() if table == "stress_profile" else {**cg.cache_token(),
                                                                 "table": table}
    key = stage_key("stress", token, [st.key, *inputs])
    if eng.cached(st.name, table, key) and (
            table == "stress_profile" or result_cached(eng, st.name, "stress_cell", key)):
        return "cached"
    # frames with solved contacts only (trajectories cover every frame, and a frame
    # without contacts is not a stress-free frame but one that was not solved)
    frames = frames_of({"contacts": tables["contacts"]}) if "contacts" in tables else (
        frames_of(tables))
    out = eng.per_frame(st, "stress", cg, table, frames, tables, key)
    if table == "stress_map":
        save_result(eng, st.name, "stress_cell", dict(out.attrs.get("cell_stress") or {}),
                     key)
    return "done"


def _fluctuations(eng: Engine, st: ExpState, fopts: Any) -> str:
    status = "skipped: provided"
    if "fluctuation_profile" not in st.provided:
        stage = FluctuationStage(fopts)
        found = stage_tables(eng, st, tuple(stage.input_tables))
        if isinstance(found, str):
            return found
        tables, inputs, _ = found
        step = eng.cfg.stage("fluctuations").frame_step
        token = {**stage.cache_token(), "frame_step": step}
        key = stage_key("fluctuations", token, [st.key, *inputs])
        status = "cached" if eng.cached(st.name, "fluctuation_profile", key) else "done"
        if status == "done":
            frames = frames_of(tables) if tables else list(range(eng.frame_count(st)))
            frames = frames[::step]
            eng.per_frame(st, "stress", stage, "fluctuation_profile", frames, tables, key)
    key = st.keys["fluctuation_profile"]
    fkey = stage_key("fluctuation_fit", {"options": fopts.model_dump(mode="json"),
                                         "version": FIT_VERSION}, [key])
    if not result_cached(eng, st.name, "fluctuations", fkey):
        profile = eng.table(st.name, "fluctuation_profile")
        info = call("stress", "fluctuation_fit", fluctuation_fit, profile, st.experiment, fopts)
        save_result(eng, st.name, "fluctuations", dict(info), fkey)
    return status
