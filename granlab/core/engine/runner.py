"""The engine of ``analyze``: steps in order, cached, resumable, recorded in the manifest.

:class:`Engine` runs the steps of a step table (:data:`granlab.core.engine.steps.STEP_TABLE`,
handed in by :func:`granlab.core.engine.pipeline.analyze`) over a locked run directory. A
step whose outputs an experiment provides under ``tables:`` is skipped for that
experiment (the tables are read by a table reader and stored in the run). Every result
is keyed by :func:`granlab.core.engine.runstore.stage_key` (step, plugin name, version and
options, keys of the inputs) and reused when the key matches.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from granlab import __version__
from granlab.core.engine.announce import note, step_notes, step_phase
from granlab.core.engine.config import PLUGIN_BLOCKS, STEPS, PipelineConfig
from granlab.core.engine.executors import Executor
from granlab.core.engine.jit import compile_ahead
from granlab.core.engine.runstore import (
    HashCache,
    RunStore,
    atomic_write_json,
    atomic_write_text,
    hash_experiment,
    hash_obj,
    read_table_meta,
)
from granlab.core.engine.stagerun import (
    FrameJob,
    FrameRunner,
    count_frames,
    has_frames,
    read_provided_table,
    run_per_frame,
)
from granlab.core.engine.stale import prune_run
from granlab.core.errors import DataError, GranlabError
from granlab.core.experiment import Experiment, load_experiment
from granlab.core.kinematics.profile import apply_geometry_fit
from granlab.core.options import validate_options
from granlab.core.stages import StageContext

DEPENDENCIES = ("numpy", "scipy", "pandas", "pyarrow", "pydantic", "pluggy",
                "opencv-python-headless", "trackpy", "numba", "matplotlib", "click", "pyyaml",
                "dask", "distributed", "pillow")

StepFunction = Callable[["Engine", dict], None]
"""A step: ``fn(engine, rec)`` fills ``rec``, the step's manifest entry."""


@dataclass
class ExpState:
    """What the engine knows about one experiment during a run."""

    name: str
    experiment: Experiment
    key: str
    files: dict[str, str]
    keys: dict[str, str] = field(default_factory=dict)  # table -> key of the stored table
    provided: set[str] = field(default_factory=set)
    frames: bool = False

    def ctx(self, store: RunStore, step: str) -> StageContext:
        return StageContext(self.experiment, store.dir, extra={"step": step,
                                                               "experiment_name": self.name})


def compile_solver_ahead(cfg: PipelineConfig, registry: Any, experiment: Experiment) -> bool:
    """Start compiling the force solver of ``cfg`` for ``experiment`` in a background
    process (:func:`granlab.core.engine.jit.compile_ahead`), so that the compile overlaps
    other work; returns whether it started. Nothing starts on a one-core machine, for a
    solver plugin that is not installed or does not load, reads no image or cannot warm
    up without a frame, or once its kernels are cached (the run then reports a plugin
    that does not load)."""
    choice = cfg.stages.get("force_solver")
    if choice is None or not choice.available or (os.cpu_count() or 1) < 2:
        return False
    try:
        stage = registry.create(PLUGIN_BLOCKS["force_solver"][0], choice.plugin,
                                choice.options_dict(), where="stages.force_solver.options")
    except GranlabError:
        return False
    return bool(stage.needs_image) and compile_ahead(stage, experiment)


class Engine:
    """One ``analyze`` run over a locked run directory."""

    def __init__(self, cfg: PipelineConfig, registry: Any, store: RunStore, executor: Executor,
                 progress: bool, until: str, verify: bool = False,
                 steps: Mapping[str, StepFunction] | None = None) -> None:
        self.cfg, self.registry, self.store = cfg, registry, store
        self.steps: Mapping[str, StepFunction] = dict(steps or {})  # step name -> function
        self.executor, self.progress, self.until = executor, progress, until
        self.exps: dict[str, ExpState] = {}
        self.manifest: dict[str, Any] = {}
        self._tables: dict[tuple[str, str], pd.DataFrame] = {}
        self.previous = _read_json(store.path("manifest.json"))
        self.fitted: tuple[dict, dict] = ({}, {})  # models fitted in this run, their results
        self.reference: Path | None = None  # run directory the report compares with
        self.manifest_extra: dict[str, Any] = {}
        self.verify = verify  # re-hash every input file (ignore cache/hashes.json)
        self.current: dict[str, str] = {}  # outputs this run wrote or confirmed -> key

    def mark(self, output: str, key: str) -> None:
        """``output`` (see :mod:`.stale`) holds this run's result under ``key``."""
        self.current[output] = key

    # -- bookkeeping -----------------------------------------------------------
    def write_manifest(self) -> None:
        self.manifest["updated"] = _now()
        atomic_write_json(self.store.path("manifest.json"), self.manifest)

    def init_manifest(self) -> None:
        self.manifest = {
            "granlab_version": _granlab_version(), "python": sys.version.split()[0],
            "platform": platform.platform(), "dependencies": _dep_versions(),
            "created": _now(), "status": "running", "until": self.until,
            "executor": self.executor.describe(), "config": "config.yaml",
            "plugins": [r.as_dict() for r in self.registry.registrations()],
            "stages": {k: {"plugin": c.plugin, "options": c.options_dict()}
                       for k, c in self.cfg.stages.items()},
            "models": [m.name for m in self.cfg.models],
            "inputs": {}, "steps": {}, "bad_frames": {}, **self.manifest_extra,
        }
        for key in ("reference", "demo"):  # a re-run keeps what the directory was made for
            if key in self.previous and key not in self.manifest:
                self.manifest[key] = self.previous[key]
        if self.reference is None and self.manifest.get("reference"):
            ref = Path(self.manifest["reference"])
            self.reference = ref if (ref / "report" / "report.json").is_file() else None
        if self.previous.get("status") == "running":  # its process died holding the lock
            self.manifest["previous_run"] = "interrupted"
        if self.reference is not None:
            self.manifest["reference"] = str(self.reference)
        for k, c in self.cfg.stages.items():
            fam = PLUGIN_BLOCKS.get(k, (None,))[0]
            if fam and c.plugin in self.registry.names(fam):
                self.manifest["stages"][k]["version"] = self.registry.get(fam, c.plugin).version

    def table(self, exp: str, name: str) -> pd.DataFrame | None:
        if (exp, name) in self._tables:
            return self._tables[(exp, name)]
        st = self.exps[exp]
        if name not in st.keys:
            return None
        df = self.store.cached_table(exp, name, st.keys[name])
        if df is not None:
            self._tables[(exp, name)] = df
        return df

    def save(self, exp: str, name: str, df: pd.DataFrame, key: str, step: str,
             token: dict[str, Any] | None) -> None:
        st = self.exps[exp]
        meta = {"stage": step, **(token or {}),
                "geometry": st.experiment.geometry.model_dump(mode="json")}
        self.store.save_table(exp, name, df, key, meta)
        self.mark(f"experiments/{exp}/{name}.parquet", key)
        st.keys[name] = key
        self._tables[(exp, name)] = df
        self.absorb_geometry(st, df, None)

    def absorb_geometry(self, st: ExpState, df: pd.DataFrame, meta: dict | None) -> None:
        """Apply a geometry fit a stage reported (``df.attrs["geometry_fit"]``) or stored
        (table metadata) to the experiment, so later steps see the fitted centre."""
        fit = df.attrs.get("geometry_fit") if hasattr(df, "attrs") else None
        if fit and isinstance(fit, dict) and fit.get("centre_px") is not None:
            st.experiment = apply_geometry_fit(st.experiment, fit)
        elif meta and st.experiment.geometry.centre_px == "fit":
            centre = (meta.get("geometry") or {}).get("centre_px")
            if isinstance(centre, list):
                st.experiment = st.experiment.with_centre(tuple(centre))

    def cached(self, exp: str, name: str, key: str) -> bool:
        """True (and the table remembered) if the stored ``name`` has ``key``."""
        df = self.store.cached_table(exp, name, key)
        if df is None:
            return False
        st = self.exps[exp]
        self.absorb_geometry(st, df, read_table_meta(self.store.table_path(exp, name)) or {})
        self.mark(f"experiments/{exp}/{name}.parquet", key)
        st.keys[name] = key
        self._tables[(exp, name)] = df
        return True

    def create(self, block: str) -> Any:
        family, _ = PLUGIN_BLOCKS[block]
        choice = self.cfg.stages[block]
        return self.registry.create(family, choice.plugin, choice.options_dict(),
                                    where=f"stages.{block}.options")

    def core_options(self, block: str, model: type) -> Any:
        """The options of core block ``block`` (validated at config time) as ``model``."""
        opts = self.cfg.stages[block].options
        if isinstance(opts, model):
            return opts
        return validate_options(model, self.cfg.stages[block].options_dict(),
                                f"stages.{block}.options")

    # -- setup -----------------------------------------------------------------
    def setup(self) -> None:
        hashes = HashCache(self.store, verify=self.verify)
        for ref in self.cfg.experiments:
            exp = load_experiment(ref.path)
            files = hash_experiment(exp, hashes, exp.yaml_path)
            key = hash_obj({"experiment": exp.model_dump(mode="json"), "files": files})
            st = ExpState(ref.name, exp, key, files, frames=has_frames(exp))
            self.exps[ref.name] = st
            self.manifest["inputs"][ref.name] = {"path": str(ref.path), "key": key,
                                                 "files": files}
            for table in exp.tables:
                tkey = hash_obj({"provided": table, "experiment": key})
                if not self.cached(ref.name, table, tkey):
                    df, reader = read_provided_table(self.registry, exp, table)
                    self.save(ref.name, table, df, tkey, "inputs", {"plugin": reader})
                st.provided.add(table)
        hashes.save()

    # -- running -----------------------------------------------------------------
    def run(self) -> None:
        self.init_manifest()
        self.write_manifest()
        try:
            self.setup()
            self.compile_forces_ahead()
            for step in STEPS[: STEPS.index(self.until) + 1]:
                if step in ("slip", "report"):  # they read the run: only current results
                    prune_run(self, STEPS[: STEPS.index(step)])
                self.run_step(step)
            for step in STEPS[STEPS.index(self.until) + 1:]:
                self.manifest["steps"][step] = self.later_step(step)
            self.manifest["status"] = "done"
            if self.until == STEPS[-1]:  # every stage merged its chunks: the rest is stale
                self.store.drop_all_chunks()
        except BaseException as exc:
            self.manifest["status"] = "failed"
            self.manifest["error"] = str(exc) if isinstance(exc, GranlabError) else repr(exc)
            raise
        finally:  # a later step kept from the previous run (later_step) is not stale
            kept = {s for s, r in self.manifest["steps"].items() if r.get("kept")}
            prune_run(self, [s for s in STEPS if s not in kept], figures=True)
            for st in self.exps.values():
                self.save_experiment(st)
            self.write_manifest()

    def compile_forces_ahead(self) -> bool:
        """Start the force solver's background compile (:func:`compile_solver_ahead`)
        for the first experiment whose forces this run solves from frames, when the run
        reaches the forces step; the forces step then waits for it instead of compiling.
        Returns whether a compile started; says so on the progress stream."""
        if STEPS.index(self.until) < STEPS.index("forces"):
            return False
        exp = next((st.experiment for st in self.exps.values() if st.frames
                    and not st.provided & {"contacts", "stress_profile"}), None)
        started = exp is not None and compile_solver_ahead(self.cfg, self.registry, exp)
        if started:
            note(f"forces [{self.cfg.stages['force_solver'].plugin}]: its numba kernels "
                 "have no compiled copy in this environment yet; compiling them in a "
                 "background process while the earlier steps run (once, then cached on "
                 "disk)", self.progress)
        return started

    def later_step(self, step: str) -> dict[str, Any]:
        """The record of a step after ``until``: a finished result of the previous run in
        this directory is kept (a partial re-run never discards it) when the stages and
        models are unchanged; it is re-checked by its cache key on the next full run."""
        prev = (self.previous.get("steps") or {}).get(step) or {}
        same = all(self.previous.get(k) == self.manifest.get(k) for k in ("stages", "models"))
        if same and str(prev.get("status", "")).startswith(("done", "cached")):
            return {**prev, "kept": f"from the previous run (this run stopped at {self.until})"}
        return {"status": "not run (until)"}

    def run_step(self, step: str) -> None:
        rec: dict[str, Any] = {"status": "running", "experiments": {}}
        self.manifest["steps"][step] = rec
        self.write_manifest()
        t0 = time.perf_counter()
        try:
            with step_phase(step, STEPS, self.progress, rec):  # announced, with a heartbeat
                self.steps[step](self, rec)
        except BaseException:
            rec["status"] = "failed"
            rec["seconds"] = round(time.perf_counter() - t0, 3)
            raise
        rec["seconds"] = round(time.perf_counter() - t0, 3)
        statuses = [e.get("status", "") for e in rec["experiments"].values()]
        statuses += list(rec.get("models", {}).values())
        if rec["status"] == "running":
            rec["status"] = _summary(statuses)
        notes = step_notes(rec)  # why a step was skipped for an experiment: shown to users
        if notes:
            rec["notes"] = notes
        self.write_manifest()

    def per_frame(self, st: ExpState, step: str, stage: Any, table: str, frames: list[int],
                  tables: dict[str, pd.DataFrame], key: str) -> pd.DataFrame:
        ctx = st.ctx(self.store, step)
        runner = FrameRunner(
            self.store, self.executor, self.registry,
            chunk_size=self.chunk_size(len(frames), stage),
            skip_bad_frames=self.cfg.skip_bad_frames, progress=self.progress,
            label=f"{step} [{stage.name}] {st.name}",
        )
        out = run_per_frame(stage, ctx, FrameJob(step, table, frames, tables, key), runner)
        st.experiment = ctx.experiment  # a stage may resolve e.g. the centre in prepare()
        if out.bad_frames:
            self.manifest["bad_frames"].setdefault(st.name, {})[step] = out.bad_frames
        self.save(st.name, table, out.table, key, step, stage.cache_token())
        self.store.drop_chunks(key)
        return out.table

    def fit_mapper(self) -> Callable[..., list] | None:
        """The executor's ``map`` when it has several workers (model fits side by side),
        else None (fits in this process, each announced)."""
        workers = max(int(getattr(self.executor, "workers", 1) or 1), 1)
        return None if workers == 1 else self.executor.map

    def chunk_size(self, n_frames: int, stage: Any = None) -> int:
        """``run.chunk_size``, smaller when that would leave workers idle: with W workers
        a stage of n frames is cut into at least W chunks (never below one frame).
        A stage that warm-starts from the previous frame (``wants_previous``) always gets
        ``run.chunk_size``: its results depend on the chunk boundaries, which must not
        depend on the executor. Either way :func:`~.stagerun.make_chunks` cuts the frames
        into the fewest chunks of at most that many frames, equal to within one frame."""
        workers = max(int(getattr(self.executor, "workers", 1) or 1), 1)
        if workers == 1 or (stage is not None and stage.wants_previous):
            return self.cfg.chunk_size
        return max(1, min(self.cfg.chunk_size, -(-n_frames // workers)))

    def frame_count(self, st: ExpState) -> int:
        n = count_frames(st.experiment, self.registry)
        if n <= 0:
            raise DataError("the experiment has no frames", path=str(st.experiment.yaml_path))
        return n

    def save_experiment(self, st: ExpState) -> None:
        data = st.experiment.model_dump(mode="json", exclude_none=True)
        atomic_write_text(self.store.path("experiments", st.name, "experiment.yaml"),
                          yaml.safe_dump(data, sort_keys=False))


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _summary(statuses: list[str]) -> str:
    if not statuses:
        return "done"
    if all(s.startswith("skipped") for s in statuses):
        return "skipped"
    if all(s == "cached" or s.startswith("skipped") for s in statuses):
        return "cached"
    return "done"


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _granlab_version() -> str:

    return __version__


def _dep_versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {}
    for name in DEPENDENCIES:
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            continue
    return out


