"""Where the CPU of a realistic frame goes: the force solver's passes, one frame at a time.

For each wall x frame of a twin demo set (truth positions as the trajectories, as
``bench_forces_warm.py``), the ``photoelastic`` stage's ``process_frame`` runs once with
every frame pass (:data:`granlab.plugins.force_solver.passes.PASSES`) and every batch
solve timed (CPU seconds of the process). Per pass: the disks it fits, its CPU seconds,
and the loaded disks converged after it (relative residual <= ``max_residual``). The
main fit (``pass_fringe``) is split into its strategies -- first start (scans and LM),
restarts with the multi-start design, and the blurred multi-start -- by timing the
first start alone in a second, untimed solve of the same batch. The split of the
frame's disks into converged / failed / unloaded, and the CPU each group used in the
main fit, closes each frame's table. numba is warmed up by a full frame solve first.

    python benchmarks/profile_forces_frame.py DEMO_DIR [--walls SI] [--frames 0 4 8]
        [--options '{"restarts": 20}']
Writes benchmarks/results/profile_forces_frame.json (``--json``: another path).
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from _demo_frames import demo_args, demo_frames, result_header, timed_solve

import granlab.plugins.force_solver as fs_pkg
from granlab.plugins.force_solver import frame as fs_frame
from granlab.plugins.force_solver import neighbours as fs_neighbours
from granlab.plugins.force_solver import passes as fs_passes
from granlab.plugins.force_solver import solver as fs_solver
from granlab.plugins.force_solver.batch_kernels import solve_packed
from granlab.plugins.force_solver.blur_rescue import rescue_batch

ROOT = Path(__file__).resolve().parents[1]
COLUMNS = ["wall", "frame", "pass", "disks in", "CPU s", "CPU ms/disk of frame",
           "loaded converged after"]


class Recorder:
    """Per-pass CPU and disk counts of one frame solve (module docstring)."""

    def __init__(self) -> None:
        self.rows: list[dict] = []
        self.current = ""
        self.skip = 0.0  # CPU of the profile's own extra solves, left out of the passes
        self.fringe: dict = {}
        self.result: dict | None = None
        self.state = None

    def wrap_pass(self, step):
        def timed(st, s):
            self.state = st
            self.current = step.__name__
            skip0, t0 = self.skip, time.process_time()
            out = step(st, s)
            cpu = time.process_time() - t0 - (self.skip - skip0)
            res = st.out["residual"]
            loaded = np.flatnonzero(~st.unloaded & np.array([b.size > 0 for b in st.betas]))
            ok = np.isfinite(res[loaded]) & (res[loaded] <= s.max_residual)
            self.rows.append({"pass": step.__name__, "cpu": cpu, "ok": int(ok.sum()),
                              "disks": self.batch_disks.pop(step.__name__, 0)})
            return out
        timed.__name__ = step.__name__
        return timed

    def wrap_solve(self, solve):
        def timed(batch, settings=None):
            settings = settings or fs_solver.SolverSettings()
            self.batch_disks[self.current] = self.batch_disks.get(self.current, 0) + batch.n
            t0 = time.process_time()
            if self.current != "pass_fringe":
                out = solve(batch, settings)
            else:
                out = self.split_fringe(batch, settings)
            warm = 0 if batch.warm is None else int(np.sum(batch.warm))
            self.calls.append([self.current.removeprefix("pass_"), batch.n, warm,
                               int(np.sum(out["residual"] <= 0.55)),
                               round(time.process_time() - t0, 3)])
            return out
        return timed

    def split_fringe(self, batch, settings) -> dict:
        """The main fit's solve, its strategies timed (first start in an extra solve)."""
        b = fs_solver.kernel_batch(batch, settings.blur_px)
        cfg = fs_solver.kernel_settings(settings)
        t0 = time.process_time()
        first = solve_packed(b, fs_solver.kernel_settings(replace(settings, n_restarts=0)))
        t_first = time.process_time() - t0
        self.skip += t_first
        t0 = time.process_time()
        out = solve_packed(b, cfg)
        t_main = time.process_time() - t0
        t0 = time.process_time()
        rescued = 0
        if fs_solver.rescue_on(settings):
            before = out[4].copy()
            rescue_batch(b, cfg, fs_solver.multistart_per_disk(b, cfg.blur_multistart), out)
            rescued = int(np.sum(out[4] < before))
        t_rescue = time.process_time() - t0
        part = {"n": batch.n, "t_first": t_first, "t_restarts": t_main - t_first,
                "t_rescue": t_rescue, "first_res": first[4], "res": out[4],
                "starts": out[7], "rescued": rescued}
        if self.fringe:  # the main fit's second batch (own, then frame intensity)
            part = {key: np.concatenate((self.fringe[key], v)) if isinstance(v, np.ndarray)
                    else self.fringe[key] + v for key, v in part.items()}
        self.fringe = part
        keys = ("ft", "alpha", "scale", "offset", "residual", "lm_converged", "iterations",
                "starts")
        return dict(zip(keys, out))

    batch_disks: dict = {}
    calls: list = []


def profile_frame(cls, exp, frame, opts: dict) -> tuple[list, dict, float]:
    """One frame solved with the passes timed: (pass rows, main-fit split, total CPU)."""
    rec = Recorder()
    rec.batch_disks = {}
    rec.calls = []
    passes = {p: rec.wrap_pass(p) for p in fs_passes.PASSES}
    orig = (fs_frame.PASSES, fs_frame.FIT_GRID_PASSES, fs_frame.pass_unloaded,
            fs_passes.solve_batch, fs_pkg.solve_frame, fs_neighbours.solve_batch)

    def capture(*a, **kw):
        rec.result = orig[4](*a, **kw)
        return rec.result

    fs_frame.PASSES = tuple(passes[p] for p in fs_passes.PASSES)
    fs_frame.FIT_GRID_PASSES = tuple(passes[p] for p in fs_passes.FIT_GRID_PASSES)
    fs_frame.pass_unloaded = passes[fs_passes.pass_unloaded]
    fs_passes.solve_batch = rec.wrap_solve(orig[3])
    fs_pkg.solve_frame = capture
    fs_neighbours.solve_batch = rec.wrap_solve(orig[5])
    try:
        _, cpu = timed_solve(cls({"figure_frame": -1, **opts}), exp, frame)
    finally:
        (fs_frame.PASSES, fs_frame.FIT_GRID_PASSES, fs_frame.pass_unloaded,
         fs_passes.solve_batch, fs_pkg.solve_frame, fs_neighbours.solve_batch) = orig
    return rec.rows, rec, cpu - rec.skip


def frame_split(rec: Recorder, max_res: float) -> list:
    """Rows: the frame's disks converged / failed / unloaded (fraction) after all passes."""
    r = rec.result
    n = len(r["disk_converged"])
    unl = np.asarray(r["disk_unloaded"], bool)
    conv = np.asarray(r["disk_converged"], bool) & ~unl
    fail = ~conv & ~unl
    return [int(conv.sum()), int(fail.sum()), int(unl.sum()), n]


def main() -> None:
    a = demo_args(__doc__, [0, 4, 8], options={
        "default": "{}", "help": "photoelastic stage options (JSON) for every solve"})
    opts = json.loads(a.options)
    rows, split_rows, strat_rows = [], [], []
    warmed = False
    for cls, wall, fr, exp, frame, _truth in demo_frames(a):
        if not warmed:  # every kernel a full frame calls, compiled or loaded
            timed_solve(cls({"figure_frame": -1, **opts}), exp, frame)
            warmed = True
        p_rows, rec, cpu = profile_frame(cls, exp, frame, opts)
        n = len(frame.tables["trajectories"])
        for p in p_rows:
            rows.append([wall, fr, p["pass"].removeprefix("pass_"), p["disks"],
                         round(p["cpu"], 3), round(1e3 * p["cpu"] / n, 2), p["ok"]])
        rest = cpu - sum(p["cpu"] for p in p_rows)
        rows.append([wall, fr, "contacts, crops, G2 guesses, assembly", n, round(rest, 3),
                     round(1e3 * rest / n, 2), ""])
        rows.append([wall, fr, "total", n, round(cpu, 3), round(1e3 * cpu / n, 2), ""])
        f = rec.fringe
        thr_ok = f["first_res"] <= 0.55
        strat_rows.append([wall, fr, f["n"], int(np.sum(thr_ok)), round(f["t_first"], 3),
                           round(f["t_restarts"], 3), int(np.sum(f["starts"] > 1)),
                           int(np.sum(f["res"] <= 0.55)), round(f["t_rescue"], 3),
                           f["rescued"]])
        split_rows.append([wall, fr, *frame_split(rec, 0.55), round(1e3 * cpu / n, 2)])
        for r in rows[-len(p_rows) - 2:]:
            print(r, flush=True)
        print(strat_rows[-1], split_rows[-1], flush=True)
        print("calls", rec.calls, rec.result["passes"], flush=True)
    path = a.json or ROOT / "benchmarks" / "results" / "profile_forces_frame.json"
    out = {
        **result_header(path, "Forces: CPU per pass, twin frames",
                        "profile_forces_frame.py", a, bool(opts)),
        "tables": [
            {"title": "CPU per pass", "columns": COLUMNS, "rows": rows,
             "notes": "disks in: disks fitted by the pass's batch solves (0: no fit); "
                      "CPU s: process time of the pass; loaded converged after: loaded "
                      "disks with relative residual <= max_residual after the pass"},
            {"title": "Main fit (pass fringe) by strategy",
             "columns": ["wall", "frame", "disks", "ok after first start",
                         "first start CPU s", "restarts + multi-start CPU s",
                         "disks with restarts polished", "ok after restarts",
                         "blurred multi-start CPU s", "improved by blurred multi-start"],
             "rows": strat_rows,
             "notes": "ok: relative residual <= 0.55 (max_residual); first start timed "
                      "in a separate solve of the same batch"},
            {"title": "Disks at the end of the frame",
             "columns": ["wall", "frame", "converged", "failed", "unloaded", "disks",
                         "CPU ms/disk"], "rows": split_rows,
             "notes": "converged: determined (residual and uncertainty); unloaded: no "
                      "fringe signal, zero force"}],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
