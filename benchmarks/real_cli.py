"""The real data of ../shared/data/real/ through ``granlab analyze`` as a user runs it.

Builds the experiment directories of docs/real-data.md (links to the lab's files, in a
scratch directory), runs ``granlab analyze config.yaml --until forces`` in a subprocess
and scores the ``contacts`` table:

* ``annulus-pegs2-synth`` frames 6 and 7 (PeGS2's re-rendered fringes of its own force
  solution, its centres, f_sigma 141 N/m): median normal force of the force-carrying
  sides (f_n above PeGS2's fmin, 1e-6 N) and their total, against PeGS2's adjacency
  list; disks without fringes (no pixel above 2/255 inside 0.9 R) that were given
  force. ``--window SIZE`` solves a SIZE-px crop instead of the whole frame: at
  the inner wall below the centre, where this frame's force chains are (the upper half
  of the cell carries almost no force); the comparison is then against PeGS2's
  whole-frame statistics (the median, and the total per disk);
* ``square-compression`` frames 11-13 (no true forces): fraction of disks converged,
  median |f_t|/f_n, fraction of sides with |f_t| > 0.5 f_n, fraction of angles at the
  solver's bound (|alpha| >= alpha_max), median per-disk balance |sum F| / sum |F|.

    python benchmarks/real_cli.py [--pegs2-frames 6 7] [--window 700]
        [--square-frames 11 12 13] [--work DIR] [--json benchmarks/results/real_cli.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "plugins"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _real_data import (  # noqa: E402
    PEGS2,
    PEGS2_FMIN_N,
    PEGS2_PIXEL_M,
    REAL,
    pegs2_experiment,
    square_experiment,
)
from pegs2_compare import compare as compare_sides  # noqa: E402

ALPHA_MAX = 1.2  # photoelastic default bound on |alpha| (rad)
DARK = 2 / 255  # a disk with no pixel above this inside 0.9 R shows no fringe


def analyze(cfg: Path, out: Path, until: str = "forces") -> dict:
    """``granlab analyze`` in a subprocess; wall and CPU seconds, the step summary."""
    code = "import sys; from granlab.cli import main; sys.exit(main())"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code, "analyze", str(cfg), "--out", str(out),
                           "--until", until, "--json"], capture_output=True, text=True,
                          cwd=cfg.parent)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode:
        raise RuntimeError(f"granlab analyze failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu, "summary": json.loads(proc.stdout)}


def _contacts(out: Path, name: str) -> pd.DataFrame:
    return pd.read_parquet(out / "experiments" / name / "contacts.parquet")


def dark_disks(image: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Disks (rows of x, y, r, edge; 1-based) with no pixel above DARK inside 0.9 R: no
    fringe, hence no measurable force (a disk whose only fringes are small contact spots
    has few bright pixels, so a percentile would call it dark)."""
    out = np.zeros(len(centres), bool)
    for k, (x, y, r, _) in enumerate(centres):
        x, y = x - 1, y - 1
        x0, x1 = int(max(x - r, 0)), int(min(x + r + 1, image.shape[1]))
        y0, y1 = int(max(y - r, 0)), int(min(y + r + 1, image.shape[0]))
        yy, xx = np.mgrid[y0:y1, x0:x1]
        m = (xx - x) ** 2 + (yy - y) ** 2 < (0.9 * r) ** 2
        out[k] = image[y0:y1, x0:x1][m].max(initial=0.0) <= DARK
    return out


def pegs2_frame(work: Path, frame: int, window: int | None, geometry: dict | None) -> dict:

    d = work / f"pegs2-{frame}"
    if window:
        cx, cy = geometry["centre_px"]
        r_i = geometry["inner_radius_m"] / PEGS2_PIXEL_M
        win = (int(cx) - window // 2, int(cy + r_i) - 60, window)  # below the centre
        cfg = pegs2_experiment(d, frame, geometry=geometry, window=win)
    else:
        cfg = pegs2_experiment(d, frame)
    return score_pegs2(d, frame, analyze(cfg, d / "run"))


def score_pegs2(d: Path, frame: int, res: dict) -> dict:
    """Scores of the solved PeGS2 experiment directory ``d`` (``res``: its timings)."""
    import cv2

    c = _contacts(d / "run", f"pegs2-frame{frame}")
    centres = np.loadtxt(next(d.glob("*_centers.txt")), delimiter=",")
    img = cv2.imread(str(next((d / "frames").iterdir())), cv2.IMREAD_GRAYSCALE) / 255.0
    adj = np.loadtxt(PEGS2 / f"Img000{frame}_solved_update-Adjacency.txt", delimiter=",")
    sides = compare_sides({"other": c["j"].to_numpy(), "f": c["f"].to_numpy(),
                           "alpha": c["alpha"].to_numpy(), "f_side": c["f_side"].to_numpy(),
                           "alpha_side": c["alpha_side"].to_numpy()}, adj)
    dark = dark_disks(img, centres)
    per_disk = pd.concat([c.groupby("i")["f"].max(), c.groupby("i")["f_side"].max()],
                         axis=1).max(axis=1).reindex(range(len(centres)), fill_value=0.0)
    forced_dark = dark & (per_disk.to_numpy() > PEGS2_FMIN_N)
    return {
        "frame": frame, "disks": len(centres), "sides": len(c), **sides,
        "dark_disks": int(dark.sum()), "dark_with_force": int(forced_dark.sum()),
        "max_force_on_dark_mN": 1e3 * float(per_disk[forced_dark].max())
        if forced_dark.any() else 0.0,
        "converged": float(c.groupby("i")["converged"].first().mean()),
        "wall_s": res["wall_s"], "cpu_s": res["cpu_s"],
    }


def balance(c: pd.DataFrame) -> np.ndarray:
    """Per disk |sum F| / sum |F| of the contacts table (reconciled forces)."""
    ang = c["beta"].to_numpy() + np.pi + c["alpha"].to_numpy()
    f = c["f"].to_numpy()
    df = pd.DataFrame({"i": c["i"].to_numpy(), "fx": f * np.cos(ang), "fy": f * np.sin(ang),
                       "f": f})
    g = df.groupby("i").sum()
    g = g[g["f"] > 0]
    return (np.hypot(g["fx"], g["fy"]) / g["f"]).to_numpy()


def square(work: Path, frames: tuple[int, ...]) -> dict:
    d = work / "square"
    cfg = square_experiment(d, frames)
    res = analyze(cfg, d / "run")
    c = _contacts(d / "run", "square-compression")
    rows = []
    for f, cf in c.groupby("frame"):
        fn, ft = cf["f_n"].to_numpy(), cf["f_t"].to_numpy()
        pos = fn > 0
        rows.append({
            "frame": frames[int(f)], "disks": int(cf["i"].nunique()),
            "converged": float(cf.groupby("i")["converged"].first().mean()),
            "median_ft_over_fn": float(np.median(np.abs(ft[pos]) / fn[pos])),
            "above_0.5": float(np.mean(np.abs(ft[pos]) > 0.5 * fn[pos])),
            "at_bound": float(np.mean(np.abs(cf["alpha"].to_numpy()) >= ALPHA_MAX - 1e-3)),
            "median_balance": float(np.median(balance(cf))),
        })
    return {"frames": rows, "wall_s": res["wall_s"], "cpu_s": res["cpu_s"]}


def fitted_geometry(work: Path, frame: int) -> dict:
    """The annulus fitted from frame ``frame``'s wall rows (a run up to tracking)."""
    d = work / f"pegs2-{frame}-fit"
    analyze(pegs2_experiment(d, frame), d / "run", until="tracking")
    exp = yaml.safe_load((d / "run" / "experiments" / f"pegs2-frame{frame}" /
                          "experiment.yaml").read_text())
    return exp["geometry"]


def tables(pegs: list[dict], sq: dict, window: int | None) -> list[dict]:
    what = f"{window}-px crop at the inner wall, below the centre" if window else "whole frame"
    cols = ["frame", "disks", "force-carrying sides", "PeGS2 sides", "median f_n (mN)",
            "PeGS2 median f_n (mN)", "median ratio", "total ratio", "reconciled median ratio",
            "reconciled total ratio", "wall sides with force", "|f_t| > 0.5 f_n",
            "angles at bound", "dark disks given force", "converged", "CPU (s)"]
    rows = [[p["frame"], p["disks"], p["side_sides"], p["pegs2_sides"],
             round(1e3 * p["side_median_fn_N"], 4), round(1e3 * p["pegs2_median_fn_N"], 4),
             round(p["side_median_ratio"], 3), round(p["side_total_ratio"], 3),
             round(p["rec_median_ratio"], 3), round(p["rec_total_ratio"], 3),
             p["side_wall_sides_with_force"], round(p["side_above_mu_p"], 3),
             round(p["side_at_bound"], 3), f"{p['dark_with_force']} / {p['dark_disks']}",
             round(p["converged"], 3), round(p["cpu_s"], 1)] for p in pegs]
    sq_cols = ["frame", "disks", "converged", "median |f_t|/f_n", "|f_t| > 0.5 f_n",
               "angles at bound", "median balance"]
    sq_rows = [[r["frame"], r["disks"], round(r["converged"], 3),
                round(r["median_ft_over_fn"], 3), round(r["above_0.5"], 3),
                round(r["at_bound"], 3), round(r["median_balance"], 4)] for r in sq["frames"]]
    return [
        {"title": f"annulus-pegs2-synth through the CLI ({what})", "columns": cols,
         "rows": rows, "notes": "Force-carrying sides: disk-disk contact sides whose "
         "one-sided normal force (f_side, alpha_side: the disk's own fit) exceeds 1e-6 N "
         "(PeGS2's fmin), as PeGS2's adjacency rows are its one-sided fits (no wall "
         "contacts). Reconciled: the contacts table's f_n against PeGS2's pairs averaged "
         "over their listed sides. PeGS2 columns: its whole frame (its ids do not index "
         "the centres, so a crop is compared with whole-frame statistics). Tangential "
         "fractions: one-sided. Dark disks: no pixel above 2/255 inside 0.9 R. CPU: "
         "the analyze subprocess."},
        {"title": "square-compression through the CLI (no true forces)", "columns": sq_cols,
         "rows": sq_rows, "notes": f"Three frames in one run, CPU {sq['cpu_s']:.0f} s. "
         "Angles at bound: |alpha| >= 1.2 rad. Balance: |sum F| / sum |F| per disk of the "
         "reconciled forces, median over disks with force."},
    ]


def targets(pegs: list[dict], sq: dict) -> list[dict]:
    out = []
    if pegs:
        fr = " / ".join(str(p["frame"]) for p in pegs)
        crop = " (crop vs PeGS2's whole frame)" if any(p.get("window") for p in pegs) else ""
        med = [p["side_median_ratio"] for p in pegs]
        out.append({"what": f"PeGS2 {fr}: median side f_n / PeGS2's{crop}", "target": "within 10 %",
                    "measured": " / ".join(f"x{r:.3f}" for r in med),
                    "met": all(abs(r - 1) <= 0.1 for r in med)})
        whole = [p for p in pegs if not p.get("window")]
        tot = [p["side_total_ratio"] for p in whole]
        out.append({"what": f"PeGS2 {fr}: total f_n / PeGS2's", "target": "within 10 %",
                    "measured": " / ".join(f"x{t:.3f}" for t in tot) if whole
                    else "not measured: a crop (needs the whole frame)",
                    "met": bool(whole) and all(abs(t - 1) <= 0.1 for t in tot)})
        out.append({"what": f"PeGS2 {fr}: fringe-free disks given force",
                    "target": "0", "measured": " / ".join(
                        f"{p['dark_with_force']} of {p['dark_disks']}" for p in pegs),
                    "met": all(p["dark_with_force"] == 0 for p in pegs)})
    f = sq["frames"]
    for what, key, target, ok in () if not f else (
            ("square: converged", "converged", ">= 0.90", lambda v: v >= 0.9),
            ("square: median |f_t|/f_n", "median_ft_over_fn", "<= 0.3", lambda v: v <= 0.3),
            ("square: at the angle bound", "at_bound", "<= 0.02", lambda v: v <= 0.02),
            ("square: median balance", "median_balance", "<= 0.05",
             lambda v: v <= 0.05)):
        vals = [r[key] for r in f]
        out.append({"what": what, "target": target,
                    "measured": ", ".join(f"{v:.3f}" for v in vals),
                    "met": all(ok(v) for v in vals)})
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pegs2-frames", type=int, nargs="*", default=[6, 7])
    ap.add_argument("--window", type=int, default=None, help="crop size (px); whole frame "
                    "when unset")
    ap.add_argument("--square-frames", type=int, nargs="*", default=[11, 12, 13])
    ap.add_argument("--work", type=Path, default=None, help="scratch directory; each part's "
                    "scores are kept there (part-*.json) and the result is assembled from "
                    "every part found, so parts may run as separate processes")
    ap.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" /
                    "real_cli.json")
    ap.add_argument("--rescore", action="store_true", help="score the runs already in "
                    "--work again (no solving) and assemble")
    a = ap.parse_args(argv)
    if a.rescore:
        for part in sorted(a.work.glob("part-pegs2-*.json")):
            old = json.loads(part.read_text())
            new = score_pegs2(a.work / f"pegs2-{old['frame']}", old["frame"], old)
            part.write_text(json.dumps({"window": old.get("window"), **new}))
        return assemble(a.work, a.json)
    if not REAL.is_dir():
        raise SystemExit(f"no real data at {REAL}")
    work = a.work or Path(tempfile.mkdtemp(prefix="granlab-real-"))
    work.mkdir(parents=True, exist_ok=True)
    for frame in a.pegs2_frames:
        geometry = fitted_geometry(work, frame) if a.window else None
        part = {"window": a.window, **pegs2_frame(work, frame, a.window, geometry)}
        (work / f"part-pegs2-{frame}.json").write_text(json.dumps(part))
        print(json.dumps(part), flush=True)
    if a.square_frames:
        sq = square(work, tuple(a.square_frames))
        (work / "part-square.json").write_text(json.dumps(sq))
        print(json.dumps(sq), flush=True)
    return assemble(work, a.json)


def assemble(work: Path, out: Path) -> dict:
    """The result JSON from the part files of ``work``."""
    pegs = [json.loads(p.read_text()) for p in sorted(work.glob("part-pegs2-*.json"))]
    sq_file = work / "part-square.json"
    sq = json.loads(sq_file.read_text()) if sq_file.is_file() else {"frames": [], "cpu_s": 0.0}
    windows = sorted({p.get("window") or 0 for p in pegs})
    window = windows[-1] or None
    cmd = "python benchmarks/real_cli.py" + (f" --window {window}" if window else "")
    result = {
        "benchmark": "real_cli", "title": "Real data through the CLI (forces)",
        "command": cmd, "date": datetime.now(UTC).date().isoformat(),
        "machine": f"{os.cpu_count()}-core {platform.machine()} VM, {platform.system()}, "
                   f"Python {platform.python_version()}",
        "data": "real: annulus-pegs2-synth, square-compression",
        "tables": tables(pegs, sq, window), "targets": targets(pegs, sq),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
