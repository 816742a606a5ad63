"""Warm start along the tracks on DEM twin frame sequences: CPU per disk and accuracy.

For each wall of a twin demo set and each frame of ``--frames`` (a sequence, e.g. the
demo's force frames 0 4 8): the truth positions and ids as the trajectories, the
``photoelastic`` stage's ``process_frame`` cold (``warm_start`` off) and warm (the previous
frame of the sequence solved warm passed as ``contacts_previous``, as the pipeline does
within a chunk), run back to back on the same frame so both see the same machine load.
The first frame of a sequence has no previous frame and is solved cold only: it gives the
cost per disk of a realistic frame (blur, walls, unloaded disks) without warm start. The
warm solve starts from the previous frame however far back it is (``warm_max_travel_d``
0, unless ``--options`` sets it): this measures what the stage's travel limit decides.
Scores against ``truth/contacts.parquet`` as ``bench_forces_neighbours.py``. Each solve
runs ``--repeats`` times (cold and warm alternating) and its CPU is the least of them:
on a shared VM one solve's CPU time varies by up to a fifth between runs, the least is
the cost the code itself sets (``timeit``'s rule). The kernels are loaded (or compiled)
by a solve of the first frame before anything is timed.

    python benchmarks/bench_forces_warm.py DEMO_DIR [--walls SI smooth] [--frames 0 4 8]
        [--repeats 3] [--options '{"restart_model_factor": 2}']
Writes benchmarks/results/bench_forces_warm.json (``--json``: another path under
benchmarks/results/, whose stem names the benchmark, e.g. bench_forces_warm_step1.json).
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

from _demo_frames import demo_args, demo_frames, result_header, timed_solve
from bench_forces_neighbours import score

from granlab.core.stages import FrameData

ROOT = Path(__file__).resolve().parents[1]
COLUMNS = ["wall", "frame", "start", "disks", "converged", "median rel. force error",
           "median |dalpha| rad", "converged but wrong", "CPU ms/disk"]


def _row(wall, fr, label, s, cpu):
    return [wall, fr, label, s["disks"], round(s["converged"], 3),
            round(s["median_rel_force_error"], 4), round(s["median_abs_dalpha_rad"], 4),
            round(s["converged_but_wrong"], 3), round(1e3 * cpu / max(s["disks"], 1), 1)]


def main() -> None:
    a = demo_args(__doc__, [0, 4, 8], options={
        "default": "{}", "help": "photoelastic stage options (JSON) for every solve"},
        repeats={"type": int, "default": 3, "help": "solves per frame and start; CPU: "
                 "the least"})
    opts = json.loads(a.options)
    rows, prev, first = [], {}, {}
    warmed = False
    for cls, wall, fr, exp, frame, truth in demo_frames(a):
        cold = cls({"figure_frame": -1, **opts, "warm_start": False})
        warm = cls({"figure_frame": -1, "warm_max_travel_d": 0.0, **opts, "warm_start": True})
        if not warmed:  # kernels loaded or compiled before anything is timed
            timed_solve(cold, exp, frame)
            warmed = True
        starts = [(cold, frame)]
        if wall in prev:  # the first frame of a sequence has no previous one: cold only
            tables = dict(frame.tables, contacts_previous=prev[wall])
            starts.append((warm, FrameData(fr, frame.image, tables)))
        best = [(None, float("inf"))] * len(starts)
        for _ in range(max(a.repeats, 1)):
            for m, (stage, data) in enumerate(starts):
                c, cpu = timed_solve(stage, exp, data)
                best[m] = (c, min(best[m][1], cpu))
        for (c, cpu), label in zip(best, ("cold", "warm")):
            rows.append(_row(wall, fr, label, score(c, truth), cpu))
            print(rows[-1], flush=True)
        if wall not in prev:
            first[wall] = rows[-1]
        prev[wall] = best[-1][0]

    def mean(label, col):
        v = [r[col] for r in rows if r[2] == label and r not in first.values()]
        return round(statistics.mean(v), 4) if v else float("nan")

    summary = [[label, mean(label, 8), mean(label, 4), mean(label, 5), mean(label, 6),
                mean(label, 7)] for label in ("cold", "warm")]
    realistic = [r[8] for r in rows if r[2] == "cold"]
    step = a.frames[1] - a.frames[0] if len(a.frames) > 1 else 0
    path = a.json or ROOT / "benchmarks" / "results" / "bench_forces_warm.json"
    out = {
        **result_header(path, f"Warm start along the tracks, frames {step} apart (DEM twin)",
                        "bench_forces_warm.py", a, bool(opts)),
        "tables": [
            {"title": "Per frame, cold and warm start back to back", "columns": COLUMNS,
             "rows": rows, "notes": "CPU = process time of process_frame, the least of "
             f"{max(a.repeats, 1)} solves (cold and warm alternating); the first frame of "
             "each wall has no previous frame (cold only)."},
            {"title": f"Mean over the frames after the first (frame step {step})",
             "columns": ["start", "CPU ms/disk", "converged", "median rel. force error",
                         "median |dalpha| rad", "converged but wrong"],
             "rows": summary, "notes": "the same frames for both rows"},
            {"title": "Realistic-frame cost per disk (cold, every frame)",
             "columns": ["frames", "mean CPU ms/disk", "min", "max"],
             "rows": [[len(realistic), round(statistics.mean(realistic), 1),
                       min(realistic), max(realistic)]],
             "notes": "DEM twin frames with optics blur, walls and unloaded disks; every "
                      "disk of the frame counts"}],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    print(json.dumps(out["tables"][1:], indent=1))


if __name__ == "__main__":
    main()
