"""The camera calibration of one experiment, run at the start of detection.

The ``camera`` plugin (``stages.camera`` of the config, default ``none``) sees the raw
frames and the configured detector on them and returns a lens model or None. A lens
is stored with the experiment (``camera.lens`` of ``RUN_DIR/experiments/<name>/
experiment.yaml``, and the fit in ``results.json`` under ``camera``), applied to every
frame as an undistortion map from then on, and folded into the experiment's key, so
every later step's cache follows the calibration.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from granlab.core.engine.runstore import atomic_write_json, hash_obj, stage_key
from granlab.core.imaging.camera import CameraBlock, LensModel, edge_distortion
from granlab.core.imaging.frames import open_frames, prepare_image
from granlab.core.stages import CalibrationInputs, FrameData

if TYPE_CHECKING:
    from granlab.core.engine.runner import Engine, ExpState


def _raw_inputs(eng: Engine, st: ExpState) -> CalibrationInputs:
    """Raw frames, their prepared images and the configured detector on them (the flat
    field and registration of the experiment applied, no lens)."""

    exp = st.experiment
    if exp.camera is not None:
        exp = exp.model_copy(update={"camera": exp.camera.model_copy(update={"lens": None})})
    ctx = st.ctx(eng.store, "camera")
    ctx.experiment = exp
    source = open_frames(exp, eng.registry)
    last: dict[int, Any] = {}
    detector: list[Any] = []  # made on first use: a calibration may need none

    def image(index: int) -> Any:
        if index not in last:
            last.clear()
            last[index] = prepare_image(source.read(index), exp)
        return last[index]

    def detect(index: int) -> Any:
        if not detector:
            detector.append(eng.create("detector"))
            detector[0].prepare(ctx)
        frame = FrameData(index, image(index), {}, source.label(index))
        return detector[0].process_frame(frame, ctx)

    return CalibrationInputs(source, image, detect)


def run_camera(eng: Engine, st: ExpState) -> dict[str, Any]:
    """Calibrate (or reuse the stored calibration) and apply the lens to ``st``.

    Returns the manifest entry of the calibration (status, plugin, edge distortion).
    """
    if not eng.cfg.stages["camera"].available:  # default plugin not installed: no step
        return {"status": "skipped: no camera plugin"}
    cam = eng.create("camera")
    key = stage_key("camera", cam.cache_token(), [st.key])
    res = eng.store.results(st.name)
    if res.get("_keys", {}).get("camera") == key and "camera" in res:
        status, stored = "cached", res["camera"]
    else:
        inputs = _raw_inputs(eng, st)
        ctx = st.ctx(eng.store, "camera")
        try:
            lens = cam.calibrate(inputs, ctx)
        finally:
            inputs.source.close()
        if lens is not None and not isinstance(lens, LensModel):
            lens = LensModel.model_validate(lens)
        stored = {"plugin": cam.name,
                  "lens": None if lens is None else lens.model_dump(mode="json"),
                  "edge_distortion": None if lens is None else edge_distortion(lens),
                  "fit": ctx.extra.get("camera_fit")}
        if lens is not None:  # nothing to store for a camera left as it is
            res = eng.store.results(st.name)
            res["camera"] = stored
            res.setdefault("_keys", {})["camera"] = key
            atomic_write_json(eng.store.results_path(st.name), res)
        status = "done"
    if stored.get("lens") is not None:
        eng.mark(f"experiments/{st.name}/results.json#camera", key)  # not stale (core.stale)
        apply_lens(st, LensModel.model_validate(stored["lens"]))
    return {"status": status, "plugin": cam.name, "key": key[:16],
            "edge_distortion": stored.get("edge_distortion")}


def apply_lens(st: ExpState, lens: LensModel) -> None:
    """Put ``lens`` into the experiment's camera block and its key."""
    block = st.experiment.camera or CameraBlock()
    st.experiment = st.experiment.model_copy(
        update={"camera": block.model_copy(update={"lens": lens})})
    st.key = hash_obj({"experiment": st.key, "lens": lens.model_dump(mode="json"),
                       "apply": block.apply})  # a changed default re-runs
