"""Benchmark results as JSON: one file per benchmark under ``benchmarks/results/``.

Every benchmark script records its current numbers with :func:`write_result`;
``python benchmarks/make_results.py`` turns all of them into ``benchmarks/RESULTS.md``.
A results file is a JSON object with the keys

``benchmark``  short id, equal to the file stem (``forces`` for ``results/forces.json``);
``title``      the section heading on the results page;
``command``    the command line that produced the numbers, repo-relative;
``date``       UTC date of the run, ``YYYY-MM-DD``;
``machine``    the hardware and its state (cores, CPU, load), no host names or paths;
``data``       where the inputs come from (``twin (granlab-generated)``, ``real: ...``);
``tables``     a list of ``{"title", "columns", "rows", "notes"}``; a table may carry its
               own ``command``, ``date``, ``machine`` or ``data`` when they differ from
               the file's;

and optionally ``summary`` (a paragraph above the tables), ``figures`` (repo-relative
image paths) and ``targets`` (a list of ``{"what", "target", "measured", "met"}``).
``title`` and ``data`` are expected (the page falls back to the id and leaves the data
line out); other keys (a script's raw output, say) are kept in the file and not shown.
Cells are strings or numbers; numbers are printed with 4 significant digits.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import re
import shlex
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS_DIR = ROOT / "benchmarks" / "results"

REQUIRED = ("benchmark", "command", "date", "machine", "tables")
TABLE_REQUIRED = ("title", "columns", "rows")
TABLE_OVERRIDES = ("command", "date", "machine", "data")
_DATE = re.compile(r"^\d{4}-\d{2}-\d{2}")


class ResultsError(ValueError):
    """A results file that does not follow the format; the message names file and key."""


def table(title: str, columns: Sequence[str], rows: Sequence[Sequence[Any]],
          notes: str = "", **overrides: str) -> dict[str, Any]:
    """One results table; ``overrides`` may set ``command``, ``date``, ``machine``, ``data``."""
    bad = set(overrides) - set(TABLE_OVERRIDES)
    if bad:
        raise ResultsError(f"table {title!r}: unknown keys {sorted(bad)}")
    return {"title": title, "columns": list(columns), "rows": [list(r) for r in rows],
            "notes": notes, **overrides}


def target(what: str, goal: str, measured: str, met: bool) -> dict[str, Any]:
    """One target line: what is measured, the goal, the measured value, met or not."""
    return {"what": what, "target": goal, "measured": measured, "met": bool(met)}


def machine(load: bool = True) -> str:
    """This machine in words: cores, CPU model, architecture, OS, Python and (``load``)
    the 1-minute load average now; no host name."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = " ".join(line.split(":", 1)[1].split())
                break
    except OSError:
        model = platform.processor()
    cpu = f"{os.cpu_count()}-core {model or platform.processor() or 'CPU'}"
    py = ".".join(platform.python_version_tuple()[:2])
    text = f"{cpu} ({platform.machine()}), {platform.system()}, Python {py}"
    if load and hasattr(os, "getloadavg"):
        text += f", load {os.getloadavg()[0]:.1f}"
    return text


def portable_arg(arg: str) -> str:
    """A command-line argument without machine paths: a path inside the repository
    becomes repo-relative, any other absolute path ``DIR/<its last part>``."""
    if not arg.startswith("/") and "=/" not in arg:
        return arg
    head, sep, path = arg.rpartition("=") if "=/" in arg else ("", "", arg)
    p = Path(path)
    try:
        rel = p.resolve().relative_to(ROOT).as_posix()
    except ValueError:
        rel = f"DIR/{p.name}" if p.name else "DIR"
    return f"{head}{sep}{rel}"


def command_line(argv: Sequence[str] | None = None) -> str:
    """The running script's command line, ``python benchmarks/<script> ARGS``, portable."""
    argv = list(sys.argv if argv is None else argv)
    script = portable_arg(str(Path(argv[0]).resolve())) if argv else "?"
    return shlex.join(["python", script, *(portable_arg(a) for a in argv[1:])])


def today() -> str:
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d")


def validate(doc: Mapping[str, Any], where: str = "results") -> None:
    """Raise :class:`ResultsError` naming ``where`` and the key when ``doc`` breaks the
    format (a missing key, an empty string, rows of the wrong length, a malformed date)."""
    if not isinstance(doc, Mapping):
        raise ResultsError(f"{where}: not a JSON object")
    missing = [k for k in REQUIRED if k not in doc]
    if missing:
        raise ResultsError(f"{where}: missing keys {missing}")
    for key in ("benchmark", "title", "command", "date", "machine", "data", "summary"):
        if key not in doc and key not in REQUIRED:
            continue
        if not isinstance(doc[key], str) or not doc[key].strip():
            raise ResultsError(f"{where}: {key!r} must be a non-empty string")
    if not _DATE.match(doc["date"]):
        raise ResultsError(f"{where}: 'date' must start with YYYY-MM-DD, got {doc['date']!r}")
    if not isinstance(doc["tables"], list) or not doc["tables"]:
        raise ResultsError(f"{where}: 'tables' must be a non-empty list")
    for k, tab in enumerate(doc["tables"]):
        _validate_table(tab, f"{where}: tables[{k}]")
    for k, t in enumerate(doc.get("targets") or []):
        if not isinstance(t, Mapping) or not {"what", "target", "measured", "met"} <= set(t):
            raise ResultsError(f"{where}: targets[{k}] needs what, target, measured, met")
    for f in doc.get("figures") or []:
        if Path(f).is_absolute():
            raise ResultsError(f"{where}: figure path {f!r} must be repo-relative")


def _validate_table(tab: Any, where: str) -> None:
    if not isinstance(tab, Mapping):
        raise ResultsError(f"{where}: not an object")
    missing = [k for k in TABLE_REQUIRED if k not in tab]
    if missing:
        raise ResultsError(f"{where}: missing keys {missing}")
    if tab.get("date") and not _DATE.match(tab["date"]):
        raise ResultsError(f"{where}: 'date' must start with YYYY-MM-DD, got {tab['date']!r}")
    if not isinstance(tab["columns"], list) or not isinstance(tab["rows"], list):
        raise ResultsError(f"{where}: 'columns' and 'rows' must be lists")
    n = len(tab["columns"])
    for r, row in enumerate(tab["rows"]):
        if not isinstance(row, list) or len(row) != n:
            raise ResultsError(f"{where}: rows[{r}] is not a list of {n} cells")


def write_result(name: str, title: str, command: str | None,
                 tables: Sequence[Mapping[str, Any]], *, data: str,
                 summary: str = "", figures: Sequence[str] = (),
                 targets: Sequence[Mapping[str, Any]] = (), date: str | None = None,
                 machine_text: str | None = None, path: Path | str | None = None) -> Path:
    """Write ``benchmarks/results/<name>.json`` (or ``path``) and return its path.

    ``command`` None records the running script's own command line; ``date`` and
    ``machine_text`` default to today (UTC) and :func:`machine`. The document is
    validated before it is written, so a malformed result never reaches the page.
    """
    doc: dict[str, Any] = {
        "benchmark": name, "title": title, "command": command or command_line(),
        "date": date or today(), "machine": machine_text or machine(), "data": data,
    }
    if summary:
        doc["summary"] = summary
    doc["tables"] = [dict(t) for t in tables]
    if figures:
        doc["figures"] = list(figures)
    if targets:
        doc["targets"] = [dict(t) for t in targets]
    out = Path(path) if path else RESULTS_DIR / f"{name}.json"
    validate(doc, str(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(dumps(doc) + "\n")
    print(f"wrote {out}; regenerate the page with python benchmarks/make_results.py")
    return out


def dumps(obj: Any, indent: str = "") -> str:
    """JSON text with one line per list of plain values (a table row), readable in diffs."""
    step = indent + " "
    if isinstance(obj, Mapping):
        items = [f"{step}{json.dumps(str(k))}: {dumps(v, step)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + f"\n{indent}}}" if items else "{}"
    if isinstance(obj, list | tuple) and any(isinstance(v, Mapping | list | tuple) for v in obj):
        items = [step + dumps(v, step) for v in obj]
        return "[\n" + ",\n".join(items) + f"\n{indent}]"
    return json.dumps(obj, ensure_ascii=False, default=_plain)


def _plain(obj: Any) -> Any:
    """numpy scalars and arrays as plain JSON values."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
