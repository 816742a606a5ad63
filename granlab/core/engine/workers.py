"""Helpers of the worker processes of the process pool (see :mod:`.executors`).

A worker runs each chunk under a marker file (so the parent knows which chunks were
under way when a worker died), pins BLAS to one thread and exits with its parent.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from typing import Any

from granlab.core.engine.chunks import ChunkResult, ChunkTask, run_chunk
from granlab.core.engine.threads import THREAD_ENV
from granlab.core.errors import StageError


def describe_chunk(task: ChunkTask) -> dict[str, Any]:
    """Stage, plugin, experiment and frame range of a chunk (for error messages)."""
    return {"stage": task.step or task.stage.family, "plugin": task.stage.name,
            "experiment": (task.ctx.extra or {}).get("experiment_name"),
            "frames": f"{task.frames[0]}-{task.frames[-1]}"}


def worker_died(task: ChunkTask, how: str) -> StageError:
    d = describe_chunk(task)
    return StageError(
        f"a worker process died ({how}) while {d['plugin']} ran frames {d['frames']} of "
        f"experiment {d['experiment']} in step {d['stage']}; the chunks that finished are "
        "kept", stage=d["stage"], plugin=d["plugin"], experiment=d["experiment"],
        frame=task.frames[0], frames=d["frames"],
        hint="a crash inside the plugin or a library it calls (segfault, os._exit, out of "
             "memory); run with --executor serial to see it in the foreground")


def worker_init(parent_pid: int) -> None:
    """Start of a pool worker: one BLAS thread from the start, and exit with the parent."""
    os.environ.update(THREAD_ENV)
    try:  # Linux: the kernel sends SIGKILL when the parent dies
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent_pid:
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="granlab-parent-watch", daemon=True).start()


def run_marked(task: ChunkTask, marker: str) -> ChunkResult:
    """run_chunk, leaving ``marker`` on disk while it runs (a dead worker leaves it)."""
    with open(marker, "w") as fh:
        fh.write(str(os.getpid()))
    try:
        return run_chunk(task)
    finally:
        os.unlink(marker)


def _exit_code(proc: Any, timeout_s: float) -> int | None:
    """The exit code of a pool process, waiting for it. The pool's own thread reaps its
    processes too: when it has reaped one but not yet stored the code, our wait finds no
    child and reads None for a moment, so read again until the code is there."""
    deadline = time.monotonic() + timeout_s
    proc.join(timeout_s)
    while proc.exitcode is None and time.monotonic() < deadline:
        time.sleep(0.02)
    return proc.exitcode


def exit_status(procs: list[Any], timeout_s: float = 30.0) -> str:
    """Why a pool's worker died, from the exit codes of its processes: a signal other
    than the SIGTERM the pool sends the survivors first, then a non-zero exit code.
    Waits up to ``timeout_s`` for each process (a loaded machine reaps slowly)."""
    codes = [_exit_code(p, timeout_s) for p in procs]

    def killed(code: int) -> str:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"

    for code in codes:
        if code is not None and code < 0 and -code != signal.SIGTERM:
            return killed(code)
    for code in codes:
        if code is not None and code > 0:
            return f"exit code {code}"
    for code in codes:
        if code is not None and code < 0:
            return killed(code)
    return "it ended abruptly"
