"""Writing the figures of a step that ran or was reused (called by :mod:`.steps`).

Per experiment: ``RUN_DIR/experiments/<name>/figures/`` — ``velocity_profile.png``
(kinematics), ``force_network.png`` (forces: the first solved frame), ``stress.png``
(stress); then whatever the stage instance adds through its optional
``figures(table, ctx)`` method, as ``<step>-<name>.png``. Per run, after the fits:
``RUN_DIR/models/figures/`` — ``speed_profiles.png``, ``mu_of_i.png``,
``collapse.png`` and each model's optional ``figures(result, data)``.

A figure that fails to draw is a warning recorded in the manifest
(``figure_error``); it never fails the run.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import pandas as pd

from granlab.core.engine import figures as F
from granlab.core.engine.runstore import read_table
from granlab.core.engine.stepneeds import disks as frame_disks
from granlab.core.imaging.frames import open_frames, prepare_image

if TYPE_CHECKING:
    from granlab.core.engine.runner import Engine, ExpState


def _guarded(r: dict, what: str, draw: Callable[[], list[str]]) -> None:
    try:
        names = draw()
    except Exception as exc:  # noqa: BLE001 - a figure must not lose the run's results
        r["figure_error"] = f"{what}: {type(exc).__name__}: {exc}"
        warnings.warn(f"figure of {what} failed: {exc!r}", RuntimeWarning, stacklevel=2)
        return
    if names:
        r["figures"] = sorted(set(r.get("figures", [])) | set(names))


def _stage_figures(stage: Any, table: pd.DataFrame | None, ctx: Any, step: str) -> dict:
    if stage is None or table is None:
        return {}
    out = stage.figures(table, ctx) or {}
    return {f"{step}-{name}": fig for name, fig in out.items()}


def experiment_figures(eng: Engine, st: ExpState, r: dict, step: str,
                       stage: Any = None) -> None:
    """Draw ``step``'s figures of one experiment when ``r``'s status says it ran."""
    if not eng.cfg.figures or str(r.get("status", "")).startswith("skipped"):
        return
    draw = {"kinematics": _kinematics, "forces": _forces, "stress": _stress}[step]

    def go() -> list[str]:
        figs, table = draw(eng, st)
        figs.update(_stage_figures(stage, table, st.ctx(eng.store, step), step))
        return F.write_figures(eng.store.path("experiments", st.name, "figures"), figs)

    _guarded(r, f"{step} of {st.name}", go)


def _kinematics(eng: Engine, st: ExpState) -> tuple[dict, pd.DataFrame | None]:
    vel = eng.table(st.name, "velocity_profile")
    if vel is None:
        return {}, None
    return {"velocity_profile": F.velocity_figure(vel, st.experiment.mean_diameter_m,
                                                  st.name)}, vel


def _forces(eng: Engine, st: ExpState) -> tuple[dict, pd.DataFrame | None]:

    contacts = eng.table(st.name, "contacts")
    found = frame_disks(eng, st)  # the disks the forces were solved on (same ids)
    disks = None if found is None else found[0]
    if contacts is None or disks is None or not len(contacts):
        return {}, contacts
    frame = int(contacts["frame"].min())
    image = _frame_image(eng, st, frame)
    fig = F.force_network_figure(image, disks[disks["frame"] == frame],
                                 contacts[contacts["frame"] == frame],
                                 st.experiment.optics.fringe_channel,
                                 f"{st.name}, frame {frame}")
    return {"force_network": fig}, contacts


def _frame_image(eng: Engine, st: ExpState, frame: int) -> Any:
    """The prepared image of ``frame``, or None when the experiment has no frames."""
    if not st.frames:
        return None

    src = open_frames(st.experiment, eng.registry)
    try:
        if frame >= len(src):
            return None
        return prepare_image(src.read(frame), st.experiment, undistort=True)  # cell pixels
    finally:
        src.close()


def _stress(eng: Engine, st: ExpState) -> tuple[dict, pd.DataFrame | None]:
    stress = eng.table(st.name, "stress_profile")
    fluct = eng.table(st.name, "fluctuation_profile")
    if stress is None and fluct is None and eng.table(st.name, "stress_map") is not None:
        return {}, eng.table(st.name, "stress_map")  # the coarse-grainer draws the map
    if stress is None and fluct is None:
        return {}, None
    fit = eng.store.results(st.name).get("fluctuations")
    fig = F.stress_figure(stress, fluct, fit, st.experiment.mean_diameter_m, st.name)
    return {"stress": fig}, stress


def model_figures(eng: Engine, rec: dict, models: Mapping[str, Any] | None = None,
                  results: Mapping[str, Any] | None = None, data: list | None = None) -> None:
    """Run-level rheology figures into ``RUN_DIR/models/figures/`` from the stored tables;
    ``models``/``results``/``data``: model instances fitted now, for their own figures."""
    if not eng.cfg.figures:
        return

    def go() -> list[str]:
        velocity, measured, diam = {}, {}, {}
        for name, st in eng.exps.items():
            vel, meas = eng.table(name, "velocity_profile"), eng.table(name, "rheology_measured")
            if vel is None or meas is None:
                continue
            velocity[name], measured[name] = vel, meas
            diam[name] = st.experiment.mean_diameter_m
        if not velocity:
            return []
        preds = _stored_predictions(eng)
        figs = {"speed_profiles": F.speed_models_figure(velocity, preds, diam),
                "mu_of_i": F.mu_models_figure(measured, preds),
                "collapse": F.collapse_figure(measured, _exponent(eng))}
        for mname, model in (models or {}).items():
            if results and mname in results:
                for fname, fig in (model.figures(results[mname], data) or {}).items():
                    figs[f"{mname}-{fname}"] = fig
        return F.write_figures(eng.store.path("models", "figures"), figs)

    _guarded(rec, "rheology models", go)


def _stored_predictions(eng: Engine) -> dict[str, pd.DataFrame]:

    out = {}
    for choice in eng.cfg.models:
        p = eng.store.path("models", choice.name, "predictions.parquet")
        if p.is_file():
            out[choice.name] = read_table(p)
    return out


def _exponent(eng: Engine) -> float:
    """p of μθ^p: the fitted ``p`` of a model that has one (kim-kamrin), else 1/8."""

    for choice in eng.cfg.models:
        p = eng.store.path("models", choice.name, "fit.json")
        if not p.is_file():
            continue
        try:
            params = json.loads(p.read_text()).get("params", {})
        except ValueError:
            continue
        val = params.get("p")
        val = val.get("value") if isinstance(val, dict) else val
        if isinstance(val, (int, float)) and 0 < val < 1:
            return float(val)
    return F.P_DEFAULT
