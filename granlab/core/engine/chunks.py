"""Chunks of per-frame work: what a chunk carries (:class:`ChunkTask`), what it returns
(:class:`ChunkResult`) and :func:`run_chunk`, which computes it the same way on every
executor (:mod:`.executors`), in the parent or in a worker process (:mod:`.workers`).

A task carries the stage object, its context, the frame indices and this chunk's rows
of the upstream tables — never images: the worker opens the frame source itself
(:func:`granlab.core.imaging.frames.open_frames`) with a reader-only copy of the registry,
and runs with BLAS on one thread (:mod:`.threads`). A stage that declares
``wants_previous`` gets, within a chunk, its own output for the previous processed
frame (frames of a chunk run in order; the first frame of a chunk gets none).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from granlab.core.engine.registry import Registry
from granlab.core.engine.threads import one_blas_thread
from granlab.core.errors import DataError, GranlabError, StageError
from granlab.core.imaging.frames import check_frame, open_frames, prepare_image
from granlab.core.imaging.pointmode import output_from_raw, points_lens, tables_to_raw
from granlab.core.stages import FAMILIES, FrameData, PerFrameStage, StageContext


@dataclass
class ChunkTask:
    """One chunk of frames of one per-frame stage."""

    stage: PerFrameStage
    ctx: StageContext
    frames: list[int]
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    registry: Any = None  # reader-only Registry (see portable_registry)
    skip_bad_frames: bool = False
    step: str = ""
    threads: int = 1  # OpenCV threads while the chunk runs (see opencv_threads)

    @property
    def start(self) -> int:
        return self.frames[0]

    @property
    def stop(self) -> int:
        return self.frames[-1] + 1


@dataclass
class ChunkResult:
    start: int
    stop: int
    table: pd.DataFrame
    bad_frames: list[dict]


def portable_registry(registry: Any) -> Any:
    """A picklable copy of ``registry`` holding only its readers (no plugin manager)."""
    if registry is None:
        return None

    copy = object.__new__(Registry)
    copy.pm = None
    copy._by_family = {f: {} for f in FAMILIES}
    copy._by_family["reader"] = dict(registry._by_family["reader"])
    return copy


def _frame_error(exc: DataError, frame: int, label: str) -> DataError:
    fields = dict(exc.fields)
    fields.setdefault("frame", frame)
    fields.setdefault("path", label)
    return type(exc)(exc.message, **fields)


@contextlib.contextmanager
def opencv_threads(n: int) -> Iterator[None]:
    """OpenCV's thread count set to ``n`` (>= 1) inside the block, restored after.

    Every executor runs its chunks with the threads of :attr:`Executor.threads` (one by
    default): a worker per core then uses its core only, and ``serial`` means one core.
    """
    try:
        import cv2
    except ImportError:  # no OpenCV: nothing to set
        yield
        return
    before = cv2.getNumThreads()
    cv2.setNumThreads(max(int(n), 1))
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def open_source(task: ChunkTask) -> Any:
    """The frame source of ``task``'s experiment, or None for a stage without images."""
    if not task.stage.needs_image:
        return None

    return open_frames(task.ctx.experiment, task.registry)


def frame_data(task: ChunkTask, source: Any, i: int) -> FrameData:
    """Frame ``i`` of ``task`` as the stage sees it: the prepared image (``source`` not
    None) and the frame's rows of the chunk's tables (in ``camera.apply: points`` the
    raw frame, and the tables' pixel columns on it: :mod:`granlab.core.imaging.pointmode`)."""
    image, lens = None, None
    if source is not None:  # decoded completely, same shape and dtype as the first frame

        raw = check_frame(source.read(i), source.reference(), i, source.label(i))
        if task.stage.lens_aware:  # else undistorted frames in either camera.apply mode
            lens = points_lens(task.ctx.experiment)
        image = prepare_image(raw, task.ctx.experiment, undistort=lens is None)
    tables = {name: df[df["frame"] == i].reset_index(drop=True)
              for name, df in task.tables.items()}
    if lens is not None:
        tables = tables_to_raw(tables, lens)
    return FrameData(i, image, tables, source.label(i) if source is not None else f"frame {i}",
                     lens)


def first_frame(task: ChunkTask) -> FrameData:
    """The first frame of ``task`` (:func:`frame_data`), e.g. to warm kernels up on."""
    source = open_source(task)
    try:
        return frame_data(task, source, task.frames[0])
    finally:
        if source is not None:
            source.close()


def run_chunk(task: ChunkTask) -> ChunkResult:
    """Process the frames of one chunk (runs in a worker, or in the parent for serial),
    with one OpenCV thread per worker (``task.threads``) and BLAS on one thread."""

    with opencv_threads(task.threads), one_blas_thread():
        return _run_chunk(task)


def _run_chunk(task: ChunkTask) -> ChunkResult:
    stage, ctx = task.stage, task.ctx
    source = open_source(task)
    parts: list[pd.DataFrame] = []
    bad: list[dict] = []
    wants = stage.wants_previous or ""  # see PerFrameStage.wants_previous
    previous: pd.DataFrame | None = None  # the stage's output for the last processed frame
    try:
        for i in task.frames:
            label = source.label(i) if source is not None else f"frame {i}"
            try:
                data = frame_data(task, source, i)
                if wants and previous is not None:
                    data.tables[f"{wants}_previous"] = previous
                part = raw_part = stage.process_frame(data, ctx)
                if data.lens is not None and isinstance(part, pd.DataFrame):
                    part = output_from_raw(raw_part, data.tables, data.lens, ctx.experiment)
            except DataError as exc:
                err = _frame_error(exc, i, label)
                if not task.skip_bad_frames:
                    raise err from exc
                bad.append({"frame": i, "source": label, "error": str(err)})
                continue
            except GranlabError:
                raise
            except Exception as exc:
                raise StageError(
                    f"{stage.name} failed on frame {i}: {exc!r}", stage=task.step or stage.family,
                    plugin=stage.name, frame=i, path=label,
                ) from exc
            if not isinstance(part, pd.DataFrame):
                raise StageError(f"{stage.name}.process_frame returned "
                                 f"{type(part).__name__}, not a DataFrame", plugin=stage.name,
                                 stage=task.step or stage.family, frame=i)
            parts.append(part)
            if wants:
                previous = raw_part  # a warm start in the stage's own (raw) pixels
    finally:
        if source is not None:
            source.close()
    return ChunkResult(task.start, task.stop, stage.merge(parts), bad)
