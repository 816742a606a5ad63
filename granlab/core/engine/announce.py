"""Phase announcements and a heartbeat on stderr, so that a long run is never silent.

A *phase* (the demo's data generation, one pipeline step, one model fit) prints a line
when it starts and one when it ends, with its duration. While a phase runs, a
heartbeat thread prints ``... PHASE: 40 s elapsed, 3/10 frames, about 60 s left``
whenever nothing was announced for :data:`HEARTBEAT_S` seconds. Phases nest: the
heartbeat names the innermost one, and an inner phase inherits ``enabled`` from the
outer one, so code that is reached through a plugin hook (the twin's demo generation)
needs no flag of its own. Everything goes to stderr: ``--json`` output stays clean.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

HEARTBEAT_S = 8.0
#: after this long with nothing finished, a per-frame loop's heartbeat says why
WAIT_HINT_S = 20.0
#: why nothing has finished when the kernels may still compile in the workers
COMPILE_HINT = ("nothing finished yet: a fresh environment compiles the numba kernels "
                "first (about 100 s, cached on disk afterwards)")


@dataclass
class Phase:
    """One announced piece of work; ``done``/``total`` give the heartbeat its ETA."""

    title: str
    enabled: bool
    total: int = 0
    unit: str = ""
    expected_s: float | None = None
    t0: float = field(default_factory=time.monotonic)
    done: int = 0
    counter: Callable[[], tuple[int, int]] | None = None
    wait_hint: str = ""  # said once when nothing has finished after WAIT_HINT_S
    hinted: bool = False
    outcome: Callable[[], str] | None = None  # e.g. "cached", said in the closing line

    def advance(self, n: int = 1, what: str | None = None) -> None:
        """``n`` more units done; ``what`` (the next item) is announced when given."""
        self.done += n
        if what:
            _say(f"  {self.title}: {what} ({self.done}/{self.total} {self.unit})".rstrip(),
                 self.enabled)

    def counts(self) -> tuple[int, int]:
        return self.counter() if self.counter is not None else (self.done, self.total)

    def heartbeat(self) -> str:
        elapsed = time.monotonic() - self.t0
        done, total = self.counts()
        parts = [f"... {self.title}: {_dur(elapsed)} elapsed"]
        if total:
            parts.append(f"{done}/{total} {self.unit}".rstrip())
            if done:
                parts.append(f"about {_dur(elapsed / done * (total - done))} left")
            elif self.wait_hint and elapsed > WAIT_HINT_S and not self.hinted:
                self.hinted = True
                parts.append(self.wait_hint)
            elif self.wait_hint and self.hinted:
                parts.append("still on the first chunks")
        elif self.expected_s:
            left = self.expected_s - elapsed
            parts.append(f"typically about {_dur(left)} left" if left > 0
                         else f"typically {_dur(self.expected_s)}, taking longer")
        return ", ".join(parts)


_lock = threading.Lock()
_stack: list[Phase] = []
_last = [time.monotonic()]
_stream: list[TextIO | None] = [None]
_thread: list[threading.Thread | None] = [None]


def set_stream(stream: TextIO | None) -> None:
    """Where announcements go (``None``: the current ``sys.stderr``; tests)."""
    _stream[0] = stream


def _out() -> TextIO:
    return _stream[0] if _stream[0] is not None else sys.stderr


def _say(text: str, enabled: bool) -> None:
    if not enabled:
        return
    with _lock:
        _last[0] = time.monotonic()
        stream = _out()
        stream.write(text + "\n")
        stream.flush()


def note(text: str, enabled: bool) -> None:
    """Print ``text`` if ``enabled`` (a line of a run's progress outside any phase)."""
    _say(text, enabled)


def say(text: str) -> None:
    """Print ``text`` if the innermost phase is enabled (a note inside a phase)."""
    _say(text, bool(_stack) and _stack[-1].enabled)


def current() -> Phase | None:
    return _stack[-1] if _stack else None


def _beat() -> None:
    while True:
        time.sleep(1.0)
        with _lock:
            if not _stack:
                _thread[0] = None
                return
            ph = _stack[-1]
            quiet = time.monotonic() - _last[0]
        if ph.enabled and quiet >= HEARTBEAT_S:
            _say(ph.heartbeat(), True)


@contextmanager
def phase(title: str, *, enabled: bool | None = None, total: int = 0, unit: str = "",
          expected_s: float | None = None, detail: str = "",
          quiet: bool = False) -> Iterator[Phase]:
    """Announce ``title`` (and ``detail``), keep a heartbeat while it runs, then say how
    long it took (or that it failed). ``enabled=None`` inherits the outer phase's.
    ``quiet``: no start and end lines, only the heartbeat if it takes long (a short
    preparation that must not add lines in front of an error message)."""
    if enabled is None:
        enabled = bool(_stack) and _stack[-1].enabled
    ph = Phase(title, enabled, total, unit, expected_s)
    _say(f"==> {title}" + (f": {detail}" if detail else ""), enabled and not quiet)
    with _lock:
        _stack.append(ph)
        _last[0] = max(_last[0], ph.t0)  # a heartbeat counts from the phase's start
        if enabled and _thread[0] is None:
            t = threading.Thread(target=_beat, name="granlab-heartbeat", daemon=True)
            _thread[0] = t
            t.start()
    ok = False
    try:
        yield ph
        ok = True
    finally:
        with _lock:
            _stack.remove(ph)
        took = _dur(time.monotonic() - ph.t0)
        how = (ph.outcome() if ph.outcome is not None else "") or "done"
        _say(f"<== {title}: {how} in {took}" if ok else f"<== {title}: failed after {took}",
             enabled and not quiet)


@contextmanager
def track(label: str, counter: Callable[[], tuple[int, int]], unit: str = "frames",
          wait_hint: str = COMPILE_HINT) -> Iterator[None]:
    """Let the heartbeat report a per-frame loop's counts (``counter() -> (done, total)``)
    under ``label``, as a nested phase that is announced by the loop's own bar.
    ``wait_hint`` is said once if nothing has finished after :data:`WAIT_HINT_S`
    (default: the workers may be compiling kernels)."""
    outer = current()
    enabled = outer is not None and outer.enabled
    ph = Phase(label, enabled, unit=unit, counter=counter, wait_hint=wait_hint)
    with _lock:
        _stack.append(ph)
    try:
        yield
    finally:
        with _lock:
            _stack.remove(ph)


def _dur(seconds: float) -> str:
    s = max(seconds, 0.0)
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


def closing_block(run_dir: str | Path) -> str:
    """The last lines of ``granlab analyze``: where the report is, what it concluded."""

    run_dir = Path(run_dir)
    report = run_dir / "report"
    lines = ["", f"== finished: {run_dir}"]
    try:
        doc = json.loads((report / "report.json").read_text())
    except (OSError, ValueError):
        lines.append(f"   no report yet (the run stopped before it): "
                     f"`granlab report {run_dir}` writes one from the stored results")
        return "\n".join(lines)
    lines.append(f"   report: {report / 'report.html'} (open it in a browser; "
                 "report.md and report.json hold the same)")
    conclusions = doc.get("conclusions") or []
    if conclusions:
        lines.append("   conclusions:")
        lines += [f"   - {c}" for c in conclusions]
    return "\n".join(lines)


#: what each pipeline step does, in the words of its announcement
STEP_DETAILS: dict[str, str] = {
    "detection": "find the disks (centre, radius) in every frame",
    "tracking": "link the disks of consecutive frames into trajectories",
    "kinematics": "speed v(Δr), shear rate and wall slip per ring",
    "forces": "contact forces from the photoelastic fringes (the longest step)",
    "stress": "coarse-grained stress τ(Δr), P(Δr) and the force fluctuations",
    "rheology": "μ(I) from the profiles, then every model fitted to all walls",
    "slip": "slip predicted from the fluctuations, leave-one-wall-out",
    "report": "figures and report.{html,md,json}",
}


@contextmanager
def step_phase(step: str, steps: tuple[str, ...], enabled: bool,
               record: dict | None = None) -> Iterator[Phase]:
    """The phase of one pipeline step: ``step 3/8 kinematics: <what it does>``; its
    closing line says whether the step was computed, reused (cached) or skipped, from
    the step's manifest ``record``."""
    with phase(f"step {steps.index(step) + 1}/{len(steps)} {step}", enabled=enabled,
               detail=STEP_DETAILS.get(step, "")) as ph:
        if record is not None:
            ph.outcome = lambda: step_outcome(record)
        yield ph


def step_outcome(record: dict) -> str:
    """``done``, ``cached`` (every part reused) or ``skipped: why`` of a step record."""
    status = str(record.get("status", ""))
    if status and status != "running":
        return status
    parts = [str(e.get("status", "")) for e in (record.get("experiments") or {}).values()]
    parts += [str(v) for v in (record.get("models") or {}).values()]
    if parts and all(p.startswith("skipped") for p in parts):
        return parts[0] if len(set(parts)) == 1 else "skipped"
    if parts and all(p == "cached" or p.startswith("skipped") for p in parts):
        return "cached"
    return "done"


def step_notes(rec: dict[str, Any]) -> list[str]:
    """``"<experiment>: <why>"`` for each experiment a step record skipped."""
    out = []
    for name, r in (rec.get("experiments") or {}).items():
        s = str(r.get("status", ""))
        if s.startswith("skipped:") and s != "skipped: provided":
            out.append(f"{name}: {s[len('skipped:'):].strip()}")
        for part in ("stress", "fluctuations"):
            p = str(r.get(part, ""))
            if p.startswith("skipped:") and p != "skipped: provided":
                out.append(f"{name} ({part}): {p[len('skipped:'):].strip()}")
    return out
