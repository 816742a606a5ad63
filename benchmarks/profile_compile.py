"""Where the force solver's cold numba compilation goes: seconds per kernel, fresh cache.

Runs the ``forces`` group of ``bench_compile.py`` (the stage's warm-up on a demo frame) in
a child process with an empty ``NUMBA_CACHE_DIR`` and numba's compile events recorded.
A kernel's *inclusive* time is the wall time of its compile, including the kernels it
calls that compile inside it; its *exclusive* time leaves those out, and also contains
the LLVM work on the callees' code, which numba links into every caller's module and
optimises and emits again there. Wall seconds (a loaded machine stretches them; the
shares are what to read); the child's CPU seconds are given beside them.

Run:  python benchmarks/profile_compile.py [--top 25] [--label TEXT]
Writes benchmarks/results/profile_compile.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _name(event) -> str:
    f = event.data["dispatcher"].py_func
    return f"{f.__module__.rsplit('.', 1)[-1]}.{f.__name__}"


def exclusive_times(buffer) -> dict[str, list[float]]:
    """{kernel: [inclusive s, exclusive s]} from numba's recorded ``numba:compile``
    events (nested START/END pairs)."""
    stack, out = [], {}
    for t, e in buffer:
        if e.is_start:
            stack.append([_name(e), t, 0.0])
            continue
        name, t0, child = stack.pop()
        row = out.setdefault(name, [0.0, 0.0])
        row[0] += t - t0
        row[1] += t - t0 - child
        if stack:
            stack[-1][2] += t - t0
    return out


def child() -> None:
    from numba.core import event

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_compile import _demo_dir, _forces

    demo = _demo_dir(None)
    c0 = time.process_time()
    with event.install_recorder("numba:compile") as rec:
        _forces(demo)
    print(json.dumps({"cpu_s": time.process_time() - c0,
                      "kernels": exclusive_times(rec.buffer)}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--top", type=int, default=25, help="kernels listed")
    ap.add_argument("--label", default="", help="a label for this code version")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", type=Path,
                    default=ROOT / "benchmarks" / "results" / "profile_compile.json")
    a = ap.parse_args()
    if a.child:
        child()
        return
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=str(ROOT))
        res = subprocess.run([sys.executable, __file__, "--child"], env=env,
                             capture_output=True, text=True, check=True)
    got = json.loads(res.stdout.strip().splitlines()[-1])
    kern = got["kernels"]
    total = sum(v[1] for v in kern.values())
    rows = sorted(([k, round(v[0], 1), round(v[1], 1), round(100 * v[1] / total, 1)]
                   for k, v in kern.items()), key=lambda r: -r[2])
    result = {
        "benchmark": "profile_compile", "title": "Cold compilation of the force solver, "
        "per kernel", "command": "python benchmarks/profile_compile.py "
        + " ".join(sys.argv[1:]), "date": time.strftime("%Y-%m-%d", time.gmtime()),
        "machine": (f"{os.cpu_count()}-core shared build VM, Python "
                    f"{sys.version.split()[0]}"),
        "data": "twin (granlab-generated): quick demo set, wall SI, frame 0",
        "label": a.label,
        "tables": [{"title": f"the {a.top} kernels with the most exclusive compile time",
                    "columns": ["kernel", "inclusive wall s", "exclusive wall s",
                                "share of all %"],
                    "rows": rows[:a.top],
                    "notes": f"{len(rows)} kernels (numba's own overloads included), "
                             f"{total:.0f} wall s in all, {got['cpu_s']:.0f} CPU s in the "
                             "child; exclusive = without the kernels compiled inside it"}],
    }
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(result, indent=1))
    print(json.dumps(result["tables"], indent=1))


if __name__ == "__main__":
    main()
