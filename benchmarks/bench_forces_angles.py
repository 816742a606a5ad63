"""Cost of the force stage's angle test (``angle_level``) on the twin's demo frames.

For each wall (experiment of a twin demo set) the frames are solved in order with warm
start, as the pipeline solves a chunk (the first cold, each later one from the previous
solution), by the ``photoelastic`` stage three ways in one process: the angle test off,
on (``angle_level: 0.01``, the screened test of ``force_solver.angle_screen``) and on
with the screen off (every hypothesis refitted). CPU seconds (``time.process_time``)
per frame, and how far the screened test's decisions agree with the full one's: a
one-sided angle (``alpha_side``) of exactly 0 is one the test set to 0.

    python benchmarks/bench_forces_angles.py DEMO_DIR [--walls SI] [--frames 0 4 8]
"""

from __future__ import annotations

import time

import numpy as np
from _demo_frames import demo_args, frame_inputs
from _results import table, write_result

import granlab.plugins.force_solver.angles as angles
from granlab.core.engine.registry import Registry, make_plugin_manager
from granlab.core.experiment import load_experiment
from granlab.core.stages import FrameData, StageContext

RUNS = (("off", 0.0, angles.SCREEN_FACTOR), ("on", 0.01, angles.SCREEN_FACTOR),
        ("on, full test", 0.01, 0.0))


def chain(cls, exp, frames: list, level: float) -> tuple[list, list]:
    """CPU s per frame and the contacts tables of ``frames`` solved in order (warm start)."""
    stage = cls({"figure_frame": -1, "angle_level": level, "warm_max_travel_d": 0.0})
    ctx = StageContext(experiment=exp)
    stage.prepare(ctx)
    prev, cpu, tables = None, [], []
    for f in frames:
        if prev is not None:
            f = FrameData(f.frame, f.image, {**f.tables, "contacts_previous": prev})
        t0 = time.process_time()
        prev = stage.process_frame(f, ctx)
        cpu.append(time.process_time() - t0)
        tables.append(prev)
    return cpu, tables


def main() -> None:
    a = demo_args(__doc__, [0, 4, 8])
    reg = Registry(make_plugin_manager())
    cls = reg.get("force_solver", "photoelastic")
    rows, agree_rows = [], []
    for wall in a.walls:
        exp = load_experiment(a.demo_dir / wall)
        frames = [frame_inputs(exp, reg, fr)[0] for fr in a.frames]
        chain(cls, exp, frames[:1], 0.0)  # numba cache loads outside the timings
        res = {}
        for name, level, screen in RUNS:
            angles.SCREEN_FACTOR = screen
            res[name] = chain(cls, exp, frames, level)
        angles.SCREEN_FACTOR = RUNS[0][2]
        off = np.array(res["off"][0])
        for name, _, _ in RUNS:
            cpu = np.array(res[name][0])
            rows.append([wall, name, *np.round(cpu, 1).tolist(), round(cpu.sum(), 1),
                         round(100.0 * (cpu.sum() / off.sum() - 1.0), 1)])
        for fr, cheap, full in zip(a.frames, res["on"][1], res["on, full test"][1]):
            z1 = cheap["alpha_side"].to_numpy() == 0.0
            z0 = full["alpha_side"].to_numpy() == 0.0
            agree_rows.append([wall, fr, int(z0.size), int(z0.sum()), int(z1.sum()),
                               round(float((z0 == z1).mean()), 4)])
        print(rows[-3:], agree_rows[-len(a.frames):], flush=True)
    cols = ["wall", "run"] + [f"frame {f} CPU (s)" for f in a.frames] + ["total (s)",
                                                                         "vs off (%)"]
    write_result(
        "forces_angles", "Cost of the angle test on the twin's demo frames", None,
        [table("Force stage CPU per frame, warm-start chain", cols, rows,
               "time.process_time of process_frame, one process, one thread per run; the "
               "demo's ~400-disk frames of 36-44 px disks; on: angle_level 0.01 (screened "
               "test); full test: every hypothesis refitted"),
         table("Screened vs full angle test: sides whose angle is set to 0",
               ["wall", "frame", "sides", "zeroed, full", "zeroed, screened", "agreement"],
               agree_rows, "a side counts as zeroed where its one-sided angle is exactly 0; "
               "agreement: fraction of sides with the same outcome")],
        data="twin (granlab-generated), the quick demo set")


if __name__ == "__main__":
    main()
