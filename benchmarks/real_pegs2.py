"""Solve PeGS2's re-rendered annulus frames (../shared/data/real/annulus-pegs2-synth).

PeGS2 rendered these fringe images from its own force solutions (f_sigma 141 N/m,
1.597e-5 m/px, 8-bit JPEG, dark field, disks without force black). Solved here with
that lab's centres (MATLAB 1-based) and no walls (their adjacency lists hold no wall
contact); compared with their adjacency lists by force statistics (their ids do not
index the centres file): median normal force of the force-carrying contact sides, total
normal force, the disks that show no fringe, and per-pass counts.

    python benchmarks/real_pegs2.py [--frames 6,7] [--disks N] [--json PATH]

``--disks N``: only the N disks nearest (2600, 5000) px, a loaded part of the band (quick
look; the statistics of PeGS2 are then of the whole frame and not comparable).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np

from granlab.plugins.forces.frame import solve_frame

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "annulus-pegs2-synth"
METERS_PER_PIXEL = 1.59744408945687e-05
F_SIGMA = 141.0
OUT = Path(__file__).resolve().parent / "results" / "real_pegs2.json"


def load_frame(n: int, data: Path = DATA):
    """Fringe image in [0, 1], centres (0-based px), radii and PeGS2's adjacency rows
    (frame, i, j, f_t, f_n) of frame ``n``."""
    im = cv2.imread(str(data / f"Img{n:04d}_Synthupdate.jpg"), cv2.IMREAD_UNCHANGED)
    if im is None:
        raise FileNotFoundError(data / f"Img{n:04d}_Synthupdate.jpg")
    c = np.loadtxt(data / f"Img{n:04d}_centers.txt", delimiter=",")
    adj = np.loadtxt(data / f"Img{n:04d}_solved_update-Adjacency.txt", delimiter=",")
    return im.astype(float) / 255.0, c[:, 0] - 1.0, c[:, 1] - 1.0, c[:, 2], adj


def dark_disks(img, x, y, r, level: float = 2.0 / 255.0, rim_frac: float = 0.1):
    """(n,) bool: disks with no pixel above ``level`` inside (1 - rim_frac) R."""
    out = np.zeros(len(x), bool)
    for i in range(len(x)):
        ix, iy, h = int(round(x[i])), int(round(y[i])), int(np.ceil(r[i]))
        crop = img[max(iy - h, 0):iy + h + 1, max(ix - h, 0):ix + h + 1]
        yy, xx = np.mgrid[max(iy - h, 0):iy + h + 1, max(ix - h, 0):ix + h + 1]
        m = (xx - x[i]) ** 2 + (yy - y[i]) ** 2 <= ((1 - rim_frac) * r[i]) ** 2
        out[i] = crop[m[:crop.shape[0], :crop.shape[1]]].max(initial=0.0) <= level
    return out


def subset(x, y, n: int | None):
    if not n:
        return np.ones(len(x), bool)
    sel = np.zeros(len(x), bool)
    sel[np.argsort(np.hypot(x - 2600.0, y - 5000.0))[:n]] = True
    return sel


def compare(n: int, disks: int | None = None) -> dict:
    img, x, y, r, adj = load_frame(n)
    sel = subset(x, y, disks)
    x, y, r = x[sel], y[sel], r[sel]
    t = time.process_time()
    res = solve_frame(img, x, y, r, {"kind": "none"}, F_SIGMA * METERS_PER_PIXEL)
    cpu = time.process_time() - t
    fn = res["f"] * np.cos(res["alpha"])
    on = fn > 0
    dark = dark_disks(img, x, y, r)
    forced = np.zeros(len(x), bool)
    forced[res["disk"][on]] = True
    forced[res["other"][on & (res["other"] >= 0)]] = True
    methods = {m: int((res["disk_method"] == m).sum()) for m in np.unique(res["disk_method"])}
    fs = res["f_side"] * np.cos(res["alpha_side"])  # PeGS2's sides are not reconciled
    fs_on = fs > 0
    pe_fn = adj[:, 4]
    return {
        "frame": n, "disks": int(len(x)), "cpu_s": cpu,
        "median_fn_mN": 1e3 * float(np.median(fn[on])) if on.any() else float("nan"),
        "pegs2_median_fn_mN": 1e3 * float(np.median(pe_fn[pe_fn > 0])),
        "total_fn_N": float(fn[on].sum()), "pegs2_total_fn_N": float(pe_fn.sum()),
        "median_fn_side_mN": 1e3 * float(np.median(fs[fs_on])) if fs_on.any() else np.nan,
        "total_fn_side_N": float(fs[fs_on].sum()), "sides_with_force_one_sided":
        int(fs_on.sum()),
        "sides_with_force": int(on.sum()), "pegs2_sides": int((pe_fn > 0).sum()),
        "dark_disks": int(dark.sum()), "dark_disks_with_force": int((dark & forced).sum()),
        "converged": float(res["disk_converged"].mean()), "methods": methods,
        "intensity": [float(v) for v in res["intensity"]], "passes": res["passes"],
        "summary": res["summary"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", default="6,7")
    ap.add_argument("--disks", type=int, default=None)
    ap.add_argument("--json", default=str(OUT))
    a = ap.parse_args()
    rows, targets = [], []
    for n in (int(v) for v in a.frames.split(",")):
        s = compare(n, a.disks)
        print(json.dumps(s, default=str))
        med = s["median_fn_mN"] / s["pegs2_median_fn_mN"]
        tot = s["total_fn_N"] / s["pegs2_total_fn_N"]
        med1 = s["median_fn_side_mN"] / s["pegs2_median_fn_mN"]
        tot1 = s["total_fn_side_N"] / s["pegs2_total_fn_N"]
        rows.append([n, s["disks"], round(s["median_fn_mN"], 4),
                     round(s["pegs2_median_fn_mN"], 4), round(med, 3), round(tot, 3),
                     round(med1, 3), round(tot1, 3),
                     s["sides_with_force"], s["pegs2_sides"], s["dark_disks"],
                     s["dark_disks_with_force"], round(s["converged"], 3),
                     s["methods"].get("g2", 0), round(s["cpu_s"], 1)])
        targets += [{"what": f"frame {n}: median f_n / PeGS2's", "target": "0.9-1.1",
                     "measured": f"{med:.3f}", "met": bool(abs(med - 1) <= 0.1)},
                    *([] if a.disks else [
                        {"what": f"frame {n}: total f_n / PeGS2's", "target": "0.9-1.1",
                         "measured": f"{tot:.3f}", "met": bool(abs(tot - 1) <= 0.1)}]),
                    {"what": f"frame {n}: dark disks given a force", "target": "0",
                     "measured": str(s["dark_disks_with_force"]),
                     "met": s["dark_disks_with_force"] == 0}]
    out = {"benchmark": "real_pegs2", "title": "Forces on PeGS2's re-rendered annulus frames",
           "command": "python benchmarks/real_pegs2.py" + (f" --disks {a.disks}" if a.disks
                                                          else ""),
           "date": datetime.now(UTC).strftime("%Y-%m-%d"),
           "machine": f"{platform.machine()} Linux, Python {platform.python_version()}",
           "data": "real: annulus-pegs2-synth (PeGS2 renders of its own solutions)",
           "tables": [{"title": "granlab vs PeGS2, their centres, no walls",
                       "columns": ["frame", "disks", "median f_n (mN)",
                                   "PeGS2 median f_n (mN)", "median ratio", "total ratio",
                                   "median ratio one-sided", "total ratio one-sided",
                                   "sides with force", "PeGS2 sides", "dark disks",
                                   "dark disks with force", "converged", "disks by G2",
                                   "CPU s"],
                       "rows": rows,
                       "notes": "force-carrying sides: f_n > 0 after reconciliation; "
                                "PeGS2: its adjacency rows (one per side with force). "
                                "Dark disk: no pixel above 2/255 inside 0.9 R." +
                                (f" A window of {a.disks} disks against PeGS2's whole-frame "
                                 "statistics: totals not comparable, medians only roughly."
                                 if a.disks else "")}],
           "targets": targets}
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
