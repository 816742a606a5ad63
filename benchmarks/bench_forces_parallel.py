"""The force step on digital-twin frames: warm start on/off, one core vs two (issue 5).

Runs ``granlab analyze --until forces`` (the ``photoelastic`` solver) on the frames of one
experiment of a twin demo set, with the truth positions as the ``trajectories`` table (so
only the force step runs and every contact can be scored against ``truth/contacts.parquet``):

1. warm start on vs off (serial), with the solver on every frame and on every
   ``--step``-th frame (the demo's spacing): force-step wall and CPU time, ms per disk,
   converged fraction, median relative force error and median |Δα| vs truth, and the
   fraction of disks that started warm;
2. serial vs the process pool with ``--workers`` workers on the same frames, same chunks,
   in the same run: CPU and wall, speed-up; a check that both give identical tables;
3. a paper-scale estimate: 6 walls x 2000 frames x 1700 disks from the serial run's CPU
   seconds per disk, CPU hours and wall on N single-core workers at the measured CPU
   efficiency (serial CPU / pool CPU, start-up included: load-independent, unlike the
   wall speed-up on a shared machine);
4. with ``--calibration FILE`` (``granlab calibrate`` output): ``gsquared`` and
   ``photoelastic`` with the file's per-size constants vs its global ones.

    python benchmarks/bench_forces_parallel.py DEMO_DIR [--experiment SI] [--frames 12]
        [--step 4] [--workers 2] [--calibration calibration.json] [--json out.json]

DEMO_DIR is a twin demo set, e.g. ``GRANLAB_DEMO_DIR=demo-data granlab analyze --demo
--quick --out demo-quick`` writes ``demo-data/twin-demo-quick``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

import granlab


def _cpu_s() -> float:
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def calibration_part(exp: Path, cal_file: Path, truth: pd.DataFrame, step: int) -> dict:
    """``gsquared`` and ``photoelastic`` with the calibration file's per-size constants vs
    the same file with its global values only (``optics.calibration``; the experiment's
    own f_sigma stays, so only ``g2_per_load`` differs)."""
    cal = json.loads(cal_file.read_text())
    glob = {k: v for k, v in cal.items() if k != "size_classes"}
    out = {"g2_per_load": {"global": cal.get("g2_per_load"), "per_size": {
        k: v.get("g2_per_load") for k, v in (cal.get("size_classes") or {}).items()}}}
    meta = yaml.safe_load((exp / "experiment.yaml").read_text())
    for label, content in (("per_size", cal), ("global", glob)):
        (exp / f"cal_{label}.json").write_text(json.dumps(content))
        meta["optics"]["calibration"] = f"cal_{label}.json"
        (exp / "experiment.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
        for plugin in ("gsquared", "photoelastic"):
            cfg = config(exp, step, 8)
            cfg["stages"]["force_solver"] = {"plugin": plugin, "frame_step": step,
                                             **({"options": {"figure_frame": -1}}
                                                if plugin == "photoelastic" else {})}
            c, t = run_forces(cfg, exp.parent / f"cal_{label}_{plugin}")
            sc = score(c, truth)
            sc.update(t)
            out[f"{plugin}_{label}"] = sc
            print(f"calibration {label} {plugin}: {json.dumps(sc)}", flush=True)
    meta["optics"].pop("calibration")
    (exp / "experiment.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return out


def make_experiment(demo: Path, name: str, n_frames: int, work: Path) -> Path:
    """A copy of the demo experiment's first ``n_frames`` frames whose trajectories are the
    truth positions."""
    src = demo / name
    meta = yaml.safe_load((src / "experiment.yaml").read_text())
    d = work / name
    (d / "truth").mkdir(parents=True)
    tp = pd.read_parquet(src / "truth" / "particles.parquet")
    tp[tp["frame"] < n_frames].to_parquet(d / "truth" / "particles.parquet")
    frames = sorted((src / (meta.get("frames") or {}).get("path", "frames")).iterdir())
    (d / "frames").mkdir()
    for f in frames[:n_frames]:  # frame k stays frame k (sorted names)
        shutil.copy(f, d / "frames" / f.name)
    meta["frames"] = {"path": "frames"}
    meta["tables"] = {"trajectories": {"path": "truth/particles.parquet",
                                       "format": "granlab-truth"}}
    (d / "experiment.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return d


def config(exp: Path, step: int, chunk: int, **options) -> dict:
    return {"experiments": [{"name": exp.name, "path": str(exp)}],
            "stages": {"force_solver": {"plugin": "photoelastic", "frame_step": step,
                                        "options": {"figure_frame": -1, **options}}},
            "models": [], "run": {"chunk_size": chunk, "figures": False}}


def run_forces(cfg: dict, out: Path, **kw) -> tuple[pd.DataFrame, dict]:
    shutil.rmtree(out, ignore_errors=True)
    c0, t0 = _cpu_s(), time.perf_counter()
    run = granlab.analyze(cfg, out, until="forces", progress=False, **kw)
    wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
    name = cfg["experiments"][0]["name"]
    step_s = run.manifest["steps"]["forces"]["experiments"][name]["seconds"]
    return run.table(name, "contacts"), {"wall_s": wall, "cpu_s": cpu, "forces_step_s": step_s}


def warm_fraction(c: pd.DataFrame, chunk: int) -> float:
    """Disks (after the first frame of a chunk) whose contacts all existed in the
    previous solved frame: those started warm."""
    frames = sorted(c["frame"].unique())
    sides = {f: set(zip(g["i"], g["j"])) for f, g in c.groupby("frame")}
    warm = total = 0
    for k, f in enumerate(frames):
        if k % chunk == 0:
            continue
        prev = sides[frames[k - 1]]
        for i, g in c[c["frame"] == f].groupby("i"):
            total += 1
            warm += all((int(i), int(j)) in prev for j in g["j"])
    return warm / total if total else float("nan")


def score(c: pd.DataFrame, truth: pd.DataFrame) -> dict:
    t = truth[truth["frame"].isin(c["frame"].unique())]
    m = t.merge(c, on=["frame", "i", "j"], suffixes=("_true", ""))
    m = m[m["f_true"] > 1e-3 * m["f_true"].median()]
    err = np.abs(m["f"] - m["f_true"]) / m["f_true"]
    per_disk = c.groupby(["frame", "i"])["converged"].first()
    tot = c.groupby(["frame", "i"])["f"].sum().rename("sum_f").to_frame().join(
        t.groupby(["frame", "i"])["f"].sum().rename("sum_true"), how="inner")
    tot = tot[tot["sum_true"] > 0]
    tot_err = (tot["sum_f"] - tot["sum_true"]).abs() / tot["sum_true"]
    return {"disks": int(len(per_disk)), "sides_matched": int(len(m)),
            "median_rel_disk_sum_f_error": float(tot_err.median()),
            "true_sides": int(len(t)), "converged": float(per_disk.mean()),
            "median_rel_force_error": float(err.median()),
            "median_abs_dalpha_rad": float(np.abs(m["alpha"] - m["alpha_true"]).median())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("demo_dir", type=Path)
    ap.add_argument("--experiment", default="SI")
    ap.add_argument("--frames", type=int, default=12, help="first N frames of the experiment")
    ap.add_argument("--step", type=int, default=4, help="the demo's force frame step")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--skip-warm", action="store_true", help="only the 1-vs-N-cores part")
    ap.add_argument("--parallel-warm", action="store_true",
                    help="warm start on in the 1-vs-N-cores part")
    ap.add_argument("--calibration", type=Path, default=None,
                    help="a granlab calibrate file: also compare per-size vs global constants")
    ap.add_argument("--skip-parallel", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_forces_parallel_"))
    exp = make_experiment(a.demo_dir, a.experiment, a.frames, work)
    truth = pd.read_parquet(a.demo_dir / a.experiment / "truth" / "contacts.parquet")
    out: dict = {"experiment": a.experiment, "frames": a.frames, "load_before":
                 os.getloadavg(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    # one throw-away run so numba's cache and the imports are warm for every timing
    run_forces(config(exp, a.frames, a.frames), work / "warmup")
    if not a.skip_warm:
        out["warm_start"] = {}
        for step in (1, a.step):
            chunk = len(range(0, a.frames, step))  # all solved frames in one chunk
            for warm in (True, False):
                c, t = run_forces(config(exp, step, chunk, warm_start=warm),
                                  work / f"ws{int(warm)}_{step}")
                s = score(c, truth)
                s.update(t, ms_per_disk=1e3 * t["forces_step_s"] / s["disks"],
                         warm_fraction=warm_fraction(c, chunk) if warm else 0.0)
                out["warm_start"][f"step{step}_{'warm' if warm else 'cold'}"] = s
                print(f"step {step} warm={warm}: {json.dumps(s)}", flush=True)
    if a.calibration is not None:
        out["calibration"] = calibration_part(exp, a.calibration, truth, a.step)
    if a.skip_parallel:
        if a.json:
            a.json.write_text(json.dumps(out, indent=1))
        return
    # 1 vs N cores: same frames, same chunks (chunks of frames / workers), warm start as
    # --parallel-warm says (default: the solver's default)
    chunk = -(-a.frames // a.workers)
    cfg = config(exp, 1, chunk, **({"warm_start": True} if a.parallel_warm else {}))
    c1, t1 = run_forces(cfg, work / "serial")
    cn, tn = run_forces(cfg, work / "procs", executor="processes", workers=a.workers)
    c1, cn = c1.reset_index(drop=True), cn.reset_index(drop=True)
    same = c1.equals(cn)
    n_diff = (int((c1["f"].to_numpy() != cn["f"].to_numpy()).sum())
              if len(c1) == len(cn) else -1)
    disks = int(c1.groupby(["frame", "i"]).ngroups)
    par = {"chunk_size": chunk, "disks": disks, "serial": t1, "processes": tn,
           "identical_tables": bool(same), "rows_with_other_f": n_diff,
           "speedup_wall": t1["forces_step_s"] / tn["forces_step_s"],
           "cpu_ratio": tn["cpu_s"] / t1["cpu_s"]}
    par["efficiency"] = par["speedup_wall"] / a.workers
    # CPU efficiency: the serial run's CPU over the pool's (parent + workers: start-up,
    # imports, cache loads, pickling included); on idle cores the speed-up is at most
    # workers x this, whatever the machine's load was during the measurement
    par["cpu_efficiency"] = t1["cpu_s"] / tn["cpu_s"]
    par["speedup_idle_bound"] = a.workers * par["cpu_efficiency"]
    cpu_disk = t1["cpu_s"] / disks  # CPU seconds (one clock), not the step's wall time
    cpu_h = 6 * 1700 * 2000 * cpu_disk / 3600
    par["paper_scale"] = {"cpu_s_per_disk": cpu_disk, "cpu_hours": cpu_h,
                          "wall_h_on_workers": {str(n): cpu_h / (n * par["cpu_efficiency"])
                                                for n in (16, 64)}}
    out["parallel"] = par
    out["load_after"] = os.getloadavg()
    print(json.dumps(par, indent=1), flush=True)
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    write_result(out, a)
    shutil.rmtree(work, ignore_errors=True)


def write_result(out: dict, a: argparse.Namespace) -> None:
    """benchmarks/results/bench_forces_parallel.json (the results-page format)."""
    import platform

    p = out["parallel"]
    rows = [["serial", 1, p["disks"], round(p["serial"]["cpu_s"], 1),
             round(p["serial"]["wall_s"], 1), "", ""],
            ["processes", a.workers, p["disks"], round(p["processes"]["cpu_s"], 1),
             round(p["processes"]["wall_s"], 1), round(p["speedup_wall"], 2),
             round(p["cpu_efficiency"], 3)]]
    ps = p["paper_scale"]
    res = {"benchmark": "bench_forces_parallel",
           "title": "Force step: serial vs the process pool (DEM twin frames)",
           "command": f"python benchmarks/bench_forces_parallel.py DEMO_DIR --experiment "
                      f"{a.experiment} --frames {a.frames} --workers {a.workers} --skip-warm",
           "date": time.strftime("%Y-%m-%d", time.gmtime()),
           "machine": f"{os.cpu_count()}-core {platform.machine()} shared build VM, "
                      f"{platform.system()}, Python {platform.python_version()}",
           "data": f"twin (granlab-generated): {a.experiment}, truth positions",
           "tables": [{"title": "granlab analyze --until forces, same frames and chunks",
                       "columns": ["executor", "workers", "disks", "CPU s (all processes)",
                                   "wall s", "wall speed-up", "CPU efficiency"],
                       "rows": rows,
                       "notes": f"identical tables: {p['identical_tables']}. CPU efficiency = "
                       "serial CPU / pool CPU (start-up, imports, cache loads included); "
                       f"idle-core speed-up bound {p['speedup_idle_bound']:.2f}x. Load "
                       f"average {out['load_before'][0]:.1f} -> {out['load_after'][0]:.1f} "
                       "on 2 cores: the wall speed-up is load-bound."},
                      {"title": "Paper's force data (6 walls x 2000 frames x 1700 disks)",
                       "columns": ["CPU ms/disk (realistic frames)", "CPU hours",
                                   "wall h, 16 workers", "wall h, 64 workers"],
                       "rows": [[round(1e3 * ps["cpu_s_per_disk"], 1), round(ps["cpu_hours"]),
                                 round(ps["wall_h_on_workers"]["16"], 1),
                                 round(ps["wall_h_on_workers"]["64"], 2)]],
                       "notes": "per-disk CPU of the serial run (every disk of the frames); "
                                "workers at the measured CPU efficiency"}]}
    path = Path(__file__).resolve().parent / "results" / "bench_forces_parallel.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
