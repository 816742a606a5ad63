"""Compiling a stage's numba kernels once per environment, before the workers start.

numba compiles a kernel the first time it is called and keeps the machine code in its
on-disk cache (``__pycache__`` beside the source, or ``NUMBA_CACHE_DIR``). Left alone,
every worker of a process pool compiles the same kernels at the same time on a fresh
environment. :func:`precompile` runs a stage's small warm-up (its ``precompile(frame,
ctx)`` method, e.g. the force solver on a few disks of the first frame) in the parent
process when any of the stage's kernels (its ``jit_kernels()``) has no cached code yet,
and says so on the progress stream; the workers then load the cache.

:func:`compile_ahead` starts that compile earlier, in a background process, for a stage
that can warm up without a frame (its ``precompile_ahead(experiment)``), while other work
runs; :func:`precompile` then waits for it instead of compiling again. ``analyze``
starts the force solver's this way when a run begins (it compiles while detection and
tracking run), and the demo already during its truth-table run, whose steps leave a
core idle.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from granlab.core.stages import PerFrameStage


@dataclass
class CompileReport:
    """What :func:`precompile` did: the kernels it found uncached, CPU and wall seconds."""

    stage: str
    uncached: list[str]
    cpu_s: float = 0.0
    wall_s: float = 0.0
    error: str = ""


def uncached(kernels: Iterable[Any]) -> list[str]:
    """Names of the numba dispatchers in ``kernels`` with no cached machine code for
    their current source (an empty or stale on-disk index). A dispatcher without a disk
    cache counts as uncached, one already compiled in this process as cached, and a plain
    function (numba's JIT disabled) is left out."""
    out = []
    for k in kernels:
        name = f"{getattr(k, '__module__', '?')}.{getattr(k, '__name__', '?')}"
        if getattr(k, "signatures", None):
            continue
        cache = getattr(k, "_cache", None)
        if cache is None:  # not a numba dispatcher (e.g. NUMBA_DISABLE_JIT): none compiles
            continue
        try:
            index = cache._cache_file._load_index()  # {} when absent or stale
        except Exception:  # noqa: BLE001 - no cache / another numba layout: compile
            index = {}
        if not index:
            out.append(name)
    return out


def precompile(stage: Any, ctx: Any, frame: Callable[[], Any],
               say: Callable[[str], None] | None = None, label: str = ""
               ) -> CompileReport | None:
    """Warm ``stage``'s numba kernels up in this process if any has no cached code.

    ``frame`` is a callable returning the :class:`~granlab.core.stages.FrameData` to warm
    up on (called only when something must compile); ``say`` writes a line of progress
    (e.g. :meth:`granlab.core.engine.progress.Progress.note`). Returns None when the stage has no
    kernels or all are cached; else a :class:`CompileReport`. A warm-up that fails is
    reported, not raised: the stage's own run then meets (and reports) the problem.
    """
    say = say or (lambda text: None)
    wait_ahead(stage.name, say, label)
    cold = uncached(stage.jit_kernels())
    if not cold:
        return None
    rep = CompileReport(stage.name, cold)
    say(f"{label or rep.stage}: compiling numba kernels ({len(cold)} with no compiled "
        "copy in this environment yet; once, then cached on disk for later runs and "
        "for the workers) ...")
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        stage.precompile(frame(), ctx)
    except Exception as exc:  # noqa: BLE001 - see the docstring
        rep.error = repr(exc)
    rep.cpu_s, rep.wall_s = time.process_time() - c0, time.perf_counter() - t0
    say(f"{label or rep.stage}: kernels compiled in {rep.wall_s:.0f} s "
        f"({rep.cpu_s:.0f} s CPU)" + (f"; warm-up failed: {rep.error}" if rep.error else ""))
    return rep


# stage name -> (the process compiling its kernels ahead, its start on perf_counter)
_AHEAD: dict[str, tuple[Any, float]] = {}


def _warm_up_ahead(stage: Any, experiment: Any) -> None:
    stage.precompile_ahead(experiment)


def compile_ahead(stage: Any, experiment: Any) -> bool:
    """Start compiling ``stage``'s numba kernels in a background process, if any has no
    cached code and the stage can warm up without a frame (it overrides
    ``precompile_ahead(experiment)``); returns whether a process was started.

    The process (spawned: a fresh interpreter) fills the on-disk cache; a later
    :func:`precompile` of a stage of the same name waits for it and then loads the
    cache. One process per stage name at a time; it is a daemon, so it ends with this
    process."""
    own = getattr(type(stage), "precompile_ahead", PerFrameStage.precompile_ahead)
    if stage.name in _AHEAD or own is PerFrameStage.precompile_ahead:
        return False
    if multiprocessing.current_process().daemon:  # a daemon may not start children
        return False
    if not uncached(stage.jit_kernels()):
        return False
    ctx = multiprocessing.get_context("spawn")
    proc = ctx.Process(target=_warm_up_ahead, args=(stage, experiment), daemon=True,
                       name=f"granlab-compile-{stage.name}")
    proc.start()
    _AHEAD[stage.name] = (proc, time.perf_counter())
    return True


def wait_ahead(name: str, say: Callable[[str], None], label: str = "") -> None:
    """Wait for the background compile of stage ``name`` (:func:`compile_ahead`), if one
    was started, saying so while it still runs."""
    entry = _AHEAD.pop(name, None)
    if entry is None:
        return
    proc, t0 = entry
    if proc.is_alive():
        say(f"{label or name}: waiting for its numba kernels, compiling in the background "
            f"for {time.perf_counter() - t0:.0f} s ...")
    proc.join()
    if proc.exitcode:
        say(f"{label or name}: the background compile failed (exit code {proc.exitcode}); "
            "compiling here instead")
