"""Running one per-frame stage with cached chunks, and reading provided tables.

:func:`run_per_frame` splits the frames into chunks, reuses every chunk already
stored under ``RUN_DIR/cache/chunks/<key>/`` (a run killed mid-stage resumes there),
compiles the stage's numba kernels in this process if they have no cached code yet
(:func:`granlab.core.engine.jit.precompile`, announced on the progress stream), sends the
missing chunks to the executor, stores each finished chunk atomically as
it arrives, then merges the chunks in frame order and calls ``conclude``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from granlab.core.engine.announce import track
from granlab.core.engine.chunks import ChunkResult, ChunkTask, first_frame, portable_registry
from granlab.core.engine.executors import Executor
from granlab.core.engine.jit import precompile
from granlab.core.engine.progress import Progress
from granlab.core.engine.runstore import RunStore, read_table
from granlab.core.errors import ConfigError, DataError, GranlabError, StageError
from granlab.core.imaging.frames import open_frames
from granlab.core.schemas import SCHEMAS, validate_table
from granlab.core.stages import PerFrameStage, StageContext


@dataclass
class PerFrameOutcome:
    table: pd.DataFrame
    bad_frames: list[dict] = field(default_factory=list)
    chunks_total: int = 0
    chunks_reused: int = 0


def wait_hint(stage: PerFrameStage, frames_per_chunk: int) -> str:
    """What the heartbeat says while no chunk has finished: a worker reports a chunk
    when all its frames are done; a stage that declares no kernels may be compiling
    some in the workers (one that declares them compiled them here first)."""
    text = (f"nothing finished yet: a worker reports when all {frames_per_chunk} "
            "frames of its chunk are done")
    if not stage.jit_kernels():
        text += "; a fresh environment may first compile numba kernels in each worker"
    return text


def make_chunks(frames: Sequence[int], chunk_size: int) -> list[list[int]]:
    """``frames`` cut into the fewest chunks of at most ``chunk_size`` frames, of equal
    length to one frame (10 frames at 8: 5 + 5, not 8 + 2, so that two workers finish
    together), in order."""
    frames = [int(f) for f in frames]
    if not frames:
        return []
    n_chunks = -(-len(frames) // max(chunk_size, 1))
    base, extra = divmod(len(frames), n_chunks)
    out, start = [], 0
    for k in range(n_chunks):
        stop = start + base + (k < extra)
        out.append(frames[start:stop])
        start = stop
    return out


@dataclass
class FrameJob:
    """What one per-frame step computes: ``table`` of ``step`` over ``frames``, from the
    upstream ``tables``, stored (and its chunks reused) under the cache ``key``."""

    step: str
    table: str
    frames: Sequence[int]
    tables: dict[str, pd.DataFrame]
    key: str


@dataclass
class FrameRunner:
    """Where and how per-frame work runs: the run store (chunks), the executor, the
    registry workers rebuild, chunking, bad-frame policy and the progress bar."""

    store: RunStore
    executor: Executor
    registry: Any
    chunk_size: int = 8
    skip_bad_frames: bool = False
    progress: bool = False
    label: str = ""


def run_per_frame(stage: PerFrameStage, ctx: StageContext, job: FrameJob,
                  runner: FrameRunner) -> PerFrameOutcome:
    """Run ``stage`` over ``job.frames``; returns the concluded, validated table."""
    step, table, frames, tables, key = job.step, job.table, job.frames, job.tables, job.key
    store, executor, registry = runner.store, runner.executor, runner.registry
    chunk_size, skip_bad_frames = runner.chunk_size, runner.skip_bad_frames
    progress, label = runner.progress, runner.label
    stage.prepare(ctx)
    chunks = make_chunks(frames, chunk_size)
    done: dict[int, ChunkResult] = {}
    for chunk in chunks:
        hit = store.load_chunk(key, chunk[0], chunk[-1] + 1)
        if hit is not None:
            df, meta = hit
            done[chunk[0]] = ChunkResult(chunk[0], chunk[-1] + 1, df, meta.get("bad_frames", []))
    reused = len(done)
    bar = Progress(len(frames), label or f"{step}", enabled=progress)
    bar.update(sum(len(c) for c in chunks if c[0] in done))
    portable = portable_registry(registry) if stage.needs_image else None
    tasks = [
        ChunkTask(stage, ctx, chunk, _slice_tables(tables, chunk), portable, skip_bad_frames, step,
                  getattr(executor, "threads", 1))
        for chunk in chunks if chunk[0] not in done
    ]

    if tasks:  # kernels compile here once, not in every worker at the same time
        precompile(stage, ctx, lambda: first_frame(tasks[0]), bar.note if progress else None,
                   label or step)

    def on_result(task: ChunkTask, res: ChunkResult) -> None:
        store.save_chunk(key, res.start, res.stop, res.table, res.bad_frames)
        done[res.start] = res
        bar.update(len(task.frames))

    try:
        with track(label or step, lambda: (bar.done, bar.total),  # for the heartbeat
                   wait_hint=wait_hint(stage, max((len(t.frames) for t in tasks), default=0))):
            executor.run(tasks, on_result)
    finally:
        bar.close()
    ordered = [done[c[0]] for c in chunks]
    merged = stage.merge([r.table for r in ordered])
    try:
        out = stage.conclude(merged, ctx)
    except GranlabError:
        raise
    except Exception as exc:
        raise StageError(f"{stage.name}.conclude failed: {exc!r}", stage=step,
                         plugin=stage.name) from exc
    if table in SCHEMAS:
        out = validate_table(out, table, stage=step, plugin=stage.name)
    bad = [b for r in ordered for b in r.bad_frames]
    return PerFrameOutcome(out, bad, len(chunks), reused)


def _slice_tables(tables: dict[str, pd.DataFrame], frames: list[int]) -> dict[str, pd.DataFrame]:
    lo, hi = frames[0], frames[-1]
    out = {}
    for name, df in tables.items():
        sel = df[(df["frame"] >= lo) & (df["frame"] <= hi)]
        out[name] = sel[sel["frame"].isin(frames)].reset_index(drop=True)
    return out


def _can_read(cls: Any, path: Path) -> bool:
    """``cls.can_read(path)``; a reader whose probe fails on this file does not read it."""
    try:
        return bool(cls.can_read(path))
    except Exception:  # noqa: BLE001 - a probe that chokes on a file means "not mine"
        return False


def frames_of(tables: dict[str, pd.DataFrame]) -> list[int]:
    """Sorted union of the frame indices of ``tables``."""
    frames: set[int] = set()
    for df in tables.values():
        if "frame" in df.columns:
            frames.update(int(f) for f in pd.unique(df["frame"]))
    return sorted(frames)


def count_frames(experiment: Any, registry: Any) -> int:

    src = open_frames(experiment, registry)
    try:
        return len(src)
    finally:
        src.close()


def has_frames(experiment: Any) -> bool:
    if experiment.frames is None:
        return False
    try:
        p = experiment.resolve(experiment.frames.path, "frames.path")
    except ConfigError:
        return False
    return p.exists()


def read_provided_table(registry: Any, experiment: Any, table: str) -> tuple[pd.DataFrame, str]:
    """Read an input table listed under ``tables:`` of experiment.yaml with a table reader.

    Returns the validated table and the name of the reader used. Native Parquet
    files in granlab's schema are read directly when no reader claims them. Every
    error names the file and the ``tables.<name>`` field.
    """
    spec = experiment.tables[table]
    try:
        return _read_provided(registry, experiment, table, spec)
    except GranlabError as exc:
        fields = dict(exc.fields)
        fields.setdefault("path", str(experiment.resolve(spec.path, f"tables.{table}.path")))
        fields.setdefault("field", f"tables.{table}")
        raise type(exc)(exc.message, **fields) from exc


def _read_provided(registry: Any, experiment: Any, table: str,
                   spec: Any) -> tuple[pd.DataFrame, str]:
    path = experiment.resolve(spec.path, f"tables.{table}.path")
    where = f"tables.{table}"
    if not path.exists():
        raise ConfigError(f"{where}.path: no such file {path}", path=str(experiment.yaml_path),
                          field=f"{where}.path")
    readers = [c for c in registry.readers("table") if getattr(c, "produces", "") == table]
    if spec.format == "parquet":  # granlab's own schema, read as it is
        df = read_table(path)
        return validate_table(df, table, stage="inputs", plugin="parquet"), "parquet"
    if spec.format != "auto":
        match = [c for c in readers if c.name == spec.format]
        if not match:
            known = ", ".join(sorted(c.name for c in readers)) or "none"
            raise ConfigError(f"{where}.format: no table reader {spec.format!r} for {table} "
                              f"(readers: {known})", path=str(experiment.yaml_path),
                              field=f"{where}.format")
        cls = match[0]
    else:
        match = [c for c in readers if _can_read(c, path)]
        if not match and path.suffix.lower() == ".parquet":
            df = read_table(path)
            return validate_table(df, table, stage="inputs", plugin="parquet"), "parquet"
        if not match:
            known = ", ".join(sorted(c.name for c in readers)) or "none"
            raise ConfigError(f"{where}: no table reader can read {path.name} as {table} "
                              f"(readers for {table}: {known})", path=str(experiment.yaml_path),
                              field=where)
        cls = match[0]
    reader = cls()
    try:
        df = reader.read_table(Path(path), experiment)
    except GranlabError:
        raise
    except Exception as exc:
        raise DataError(f"reader {cls.name} cannot read {path}: {exc!r}", path=str(path),
                        plugin=cls.name, table=table) from exc
    return validate_table(df, table, stage="inputs", plugin=cls.name), cls.name
