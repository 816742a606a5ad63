"""Executors for per-frame work: serial, a local process pool, dask.distributed.

Per-frame work travels in chunks of frames (:class:`ChunkTask`). A task carries the
stage object, its context, the frame indices and this chunk's rows of the upstream
tables — never images: the worker opens the frame source itself
(:func:`granlab.core.imaging.frames.open_frames`) with a reader-only copy of the registry.
Each chunk is computed by :func:`run_chunk` the same way on every executor, with BLAS
on one thread (:mod:`.threads`), and the parent merges chunks in frame order, so every
executor gives bit-identical tables. A stage
that declares ``wants_previous`` gets, within a chunk, its own output for the previous
processed frame (frames of a chunk run in order; the first frame of a chunk gets none).

On a failure an executor stops handing out new chunks, lets the chunks under way
finish (their results are kept) and then raises the first error. On SIGTERM or Ctrl-C
the process pool kills its workers at once (the chunks they were running are lost;
the finished ones are stored already). A worker process that
dies (``os._exit``, a segfault, the OOM killer) takes the chunks it and its siblings
were running with it: the process pool runs those chunks again, each alone in a fresh
one-worker pool, keeps every one that finishes and raises a :class:`StageError` naming
the stage, plugin, experiment and frames of the chunk that kills its worker again
(dask does the same with the chunks a ``KilledWorker`` fails). Pool workers exit when the
parent dies (``PR_SET_PDEATHSIG`` on Linux, and a watchdog on the parent's pid).
"""

from __future__ import annotations

import abc
import concurrent.futures as cf
import multiprocessing
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from granlab.core.engine.chunks import (
    ChunkResult,
    ChunkTask,
    run_chunk,
)
from granlab.core.engine.threads import one_blas_thread
from granlab.core.engine.workers import exit_status, run_marked, worker_died, worker_init
from granlab.core.errors import ConfigError, StageError

EXECUTORS = ("serial", "processes", "dask")


OnResult = Callable[[ChunkTask, ChunkResult], None]


class Executor(abc.ABC):
    """Runs chunk tasks; ``on_result`` is called in the parent as each chunk finishes."""

    name = "base"
    workers = 1
    threads = 1  # OpenCV threads per worker (ChunkTask.threads)

    @abc.abstractmethod
    def run(self, tasks: Sequence[ChunkTask], on_result: OnResult) -> None:
        """Run every task; call ``on_result(task, result)`` as each finishes."""

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any], what: str = "") -> list[Any]:
        """``[fn(item) for item in items]``, each call on one BLAS thread (as a chunk),
        spread over the workers where there are several: work that is not per frame
        (the model fits of the rheology and slip steps). ``fn`` and the items must be
        picklable (module-level functions). The first error, in item order, is raised;
        ``what`` names the work in the error of a worker that dies."""
        return [call_one_thread(fn, item) for item in items]

    def close(self) -> None:  # noqa: B027 - optional hook, nothing to release by default
        pass

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def describe(self) -> dict[str, Any]:
        return {"executor": self.name, "workers": self.workers}


def call_one_thread(fn: Callable[[Any], Any], item: Any) -> Any:
    """``fn(item)`` with every loaded BLAS on one thread (:meth:`Executor.map`)."""
    with one_blas_thread():
        return fn(item)


class SerialExecutor(Executor):
    name = "serial"

    def run(self, tasks: Sequence[ChunkTask], on_result: OnResult) -> None:
        for task in tasks:
            on_result(task, run_chunk(task))


class ProcessExecutor(Executor):
    """A local pool of worker processes (``spawn``: no state inherited by fork)."""

    name = "processes"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or os.cpu_count() or 1
        self._pool: cf.ProcessPoolExecutor | None = None

    def _new_pool(self, workers: int) -> cf.ProcessPoolExecutor:
        ctx = multiprocessing.get_context("spawn")
        return cf.ProcessPoolExecutor(workers, mp_context=ctx, initializer=worker_init,
                                      initargs=(os.getpid(),))

    def _get_pool(self) -> cf.ProcessPoolExecutor:
        if self._pool is None:
            self._pool = self._new_pool(self.workers)
        return self._pool

    def run(self, tasks: Sequence[ChunkTask], on_result: OnResult) -> None:
        try:
            self._run(tasks, on_result)
        except (KeyboardInterrupt, SystemExit):  # SIGTERM, Ctrl-C: no chunk is awaited
            self._kill_pool()
            raise

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any], what: str = "") -> list[Any]:
        if self.workers == 1 or len(items) < 2:
            return super().map(fn, items, what)
        try:
            pool = self._get_pool()
            futures = [pool.submit(call_one_thread, fn, item) for item in items]
            procs = list(getattr(pool, "_processes", {}).values())
            try:
                return [f.result() for f in futures]
            except BrokenProcessPool:
                why = exit_status(procs)
                self._drop_pool()
                raise StageError(f"a worker process died ({why}) while "
                                 f"{what or 'running'}") from None
        except (KeyboardInterrupt, SystemExit):
            self._kill_pool()
            raise

    def _run(self, tasks: Sequence[ChunkTask], on_result: OnResult) -> None:
        pending = list(tasks)
        while pending:
            in_flight, rest = self._run_batch(pending, on_result)
            if not in_flight and not rest:
                return
            if not in_flight:  # the pool broke before any chunk started
                raise worker_died(rest[0], "worker processes die before they start a chunk")
            self._drop_pool()  # broken: every chunk it ran or held is to be run again
            for task in in_flight:  # alone: a chunk that kills its worker again is named
                on_result(task, self._run_alone(task))
            pending = rest

    def _run_batch(self, tasks: list[ChunkTask], on_result: OnResult
                   ) -> tuple[list[ChunkTask], list[ChunkTask]]:
        """Run ``tasks``; after a dead worker: (chunks under way, chunks not started)."""
        pool = self._get_pool()
        markers = tempfile.mkdtemp(prefix="granlab-chunks-")
        try:
            futures = {pool.submit(run_marked, t, os.path.join(markers, str(k))): (k, t)
                       for k, t in enumerate(tasks)}
            error: BaseException | None = None
            broken: list[tuple[int, ChunkTask]] = []
            for fut in cf.as_completed(futures):
                if fut.cancelled():
                    continue
                exc = fut.exception()
                if isinstance(exc, BrokenProcessPool):
                    broken.append(futures[fut])
                elif exc is not None:
                    if error is None:
                        error = exc
                        for other in futures:
                            other.cancel()
                else:
                    on_result(futures[fut][1], fut.result())
            if error is not None:
                raise error
            running = set(os.listdir(markers))
            in_flight = [t for k, t in sorted(broken, key=lambda b: b[0]) if str(k) in running]
            rest = [t for k, t in sorted(broken, key=lambda b: b[0]) if str(k) not in running]
            return in_flight, rest
        finally:
            shutil.rmtree(markers, ignore_errors=True)

    def _run_alone(self, task: ChunkTask) -> ChunkResult:
        pool = self._new_pool(1)
        try:
            fut = pool.submit(run_chunk, task)
            procs = list(getattr(pool, "_processes", {}).values())
            try:
                return fut.result()
            except BrokenProcessPool:
                raise worker_died(task, exit_status(procs)) from None
            except (KeyboardInterrupt, SystemExit):
                for proc in procs:
                    proc.kill()
                raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def _kill_pool(self) -> None:
        """Stop the workers now (their running chunks are lost; finished ones are kept)."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        for proc in list(getattr(pool, "_processes", {}).values()):
            if proc.is_alive():
                proc.kill()
        pool.shutdown(wait=True, cancel_futures=True)

    def _drop_pool(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def close(self) -> None:
        self._drop_pool()


class DaskExecutor(Executor):
    """dask.distributed: a ``LocalCluster`` of ``workers`` processes, or an existing
    scheduler at ``scheduler`` (``tcp://host:8786``). Workers must see the same files."""

    name = "dask"

    def __init__(self, workers: int | None = None, scheduler: str | None = None,
                 processes: bool = True) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise ConfigError("the dask executor needs dask.distributed: pip install "
                              "'granlab[distributed]'", field="executor") from exc
        self.scheduler = scheduler
        self.workers = workers or os.cpu_count() or 1
        self._cluster = None
        if scheduler:
            self.client = Client(scheduler)
            self.workers = len(self.client.scheduler_info().get("workers", {})) or self.workers
        else:
            self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                         processes=processes, dashboard_address=None)
            self.client = Client(self._cluster)

    def run(self, tasks: Sequence[ChunkTask], on_result: OnResult) -> None:
        from distributed import as_completed

        if not tasks:
            return
        futures = [self.client.submit(run_chunk, t, pure=False) for t in tasks]
        by_key = {f.key: t for f, t in zip(futures, tasks)}
        error: BaseException | None = None
        killed: list[ChunkTask] = []  # a dead worker fails every chunk it held
        for fut in as_completed(futures):
            if fut.status == "cancelled":
                continue
            if fut.status == "error":
                exc = fut.exception()
                if type(exc).__name__ == "KilledWorker":
                    killed.append(by_key[fut.key])
                elif error is None:
                    error = exc
                    self.client.cancel([f for f in futures if not f.done()])
                continue
            on_result(by_key[fut.key], fut.result())
        if error is not None:
            raise error
        for task in sorted(killed, key=lambda t: min(t.frames)):
            on_result(task, self._run_alone(task))  # the chunk that kills again is named

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any], what: str = "") -> list[Any]:
        if len(items) < 2:
            return super().map(fn, items, what)
        futures = [self.client.submit(call_one_thread, fn, item, pure=False) for item in items]
        return [f.result() for f in futures]

    def _run_alone(self, task: ChunkTask) -> ChunkResult:
        fut = self.client.submit(run_chunk, task, pure=False)
        try:
            return fut.result()
        except Exception as exc:
            if type(exc).__name__ == "KilledWorker":
                raise worker_died(task, f"dask: {exc}") from None
            raise

    def close(self) -> None:
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()

    def describe(self) -> dict[str, Any]:
        return {"executor": self.name, "workers": self.workers, "scheduler": self.scheduler}


def make_executor(kind: str = "serial", workers: int | None = None,
                  scheduler: str | None = None, **kw: Any) -> Executor:
    """An executor by name: ``serial``, ``processes`` or ``dask`` (``scheduler`` implies
    dask)."""
    if scheduler and kind == "serial":
        kind = "dask"
    if kind == "serial":
        return SerialExecutor()
    if kind == "processes":
        return ProcessExecutor(workers)
    if kind == "dask":
        return DaskExecutor(workers, scheduler, **kw)
    raise ConfigError(f"unknown executor {kind!r}; choose one of {', '.join(EXECUTORS)}",
                      field="executor")
