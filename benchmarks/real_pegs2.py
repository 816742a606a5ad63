"""Solve PeGS2's re-rendered annulus frames (../shared/data/real/annulus-pegs2-synth).

PeGS2 rendered these fringe images from its own one-sided force fits (f_sigma 141 N/m,
1.597e-5 m/px, 8-bit JPEG, dark field, disks without force black). Solved here as the
CLI solves them (``granlab analyze`` with the recipe of docs/real-data.md, checked by
benchmarks/real_cli.py): that lab's centres (MATLAB 1-based), the annulus fitted to
their wall rows, the wall rows' labels for the wall contacts, large disks fitted at
64 px per diameter. Compared with their adjacency lists by force statistics (their ids
do not index the centres file), see benchmarks/pegs2_compare.py: median and total
normal force of the force-carrying disk-disk sides, one-sided and reconciled, the disks
that show no fringe, tangential-force fractions, CPU time.

    python benchmarks/real_pegs2.py [--frames 6,7] [--disks N] [--json PATH] [--npz DIR]
        [--g2-threshold G2] [--angle-level LEVEL]

``--disks N``: only the N disks nearest (2600, 5000) px, a loaded part of the band (a
quick look: PeGS2's statistics are of the whole frame, so only medians are indicative
and totals are not compared). ``--npz DIR``: keep the per-side arrays.
``--g2-threshold``, ``--angle-level``: those solver options (contacts kept only where
both spots' G^2 exceed it; the angle test), for the measurements of docs/real-data.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import table, target, write_result  # noqa: E402
from pegs2_compare import compare as compare_sides  # noqa: E402

from granlab.plugins.force_solver.frame import solve_frame  # noqa: E402
from granlab.plugins.force_solver.options import RESAMPLE_DEFAULT_PX  # noqa: E402
from granlab.plugins.reader.annulus_fit import fit_annulus  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "annulus-pegs2-synth"
METERS_PER_PIXEL = 1.59744408945687e-05
F_SIGMA = 141.0
WINDOW_CENTRE_PX = (2600.0, 5000.0)


def load_frame(n: int, data: Path = DATA):
    """Fringe image in [0, 1], centres (0-based px), radii, PeGS2's adjacency rows
    (frame, i, j, f_t, f_n) and the wall-row labels (edge) of frame ``n``."""
    im = cv2.imread(str(data / f"Img{n:04d}_Synthupdate.jpg"), cv2.IMREAD_UNCHANGED)
    if im is None:
        raise FileNotFoundError(data / f"Img{n:04d}_Synthupdate.jpg")
    c = np.loadtxt(data / f"Img{n:04d}_centers.txt", delimiter=",")
    adj = np.loadtxt(data / f"Img{n:04d}_solved_update-Adjacency.txt", delimiter=",")
    return im.astype(float) / 255.0, c[:, 0] - 1.0, c[:, 1] - 1.0, c[:, 2], adj, \
        c[:, 3].astype(int)


def annulus_geometry(x, y, r, edge) -> dict:
    """The plain-circle annulus fitted to the wall rows, with their labels (as the
    ``photoelastic`` stage builds it for a PeGS2 centres table)."""
    f = fit_annulus(x, y, r, edge)
    return {"kind": "annulus", "centre_px": f["centre_px"],
            "inner_radius_px": f["inner_radius_px"], "outer_radius_px": f["outer_radius_px"],
            "inner_wall": None, "outer_wall": None, "wall_rows": np.asarray(edge)}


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
    """(n,) bool: all disks, or the ``n`` nearest WINDOW_CENTRE_PX."""
    if not n:
        return np.ones(len(x), bool)
    sel = np.zeros(len(x), bool)
    sel[np.argsort(np.hypot(x - WINDOW_CENTRE_PX[0], y - WINDOW_CENTRE_PX[1]))[:n]] = True
    return sel


def solve(n: int, disks: int | None = None, geometry: str = "annulus", **options):
    """Solve frame ``n`` (or its window of ``disks`` disks): (result, PeGS2 rows,
    dark-disk flags, CPU s)."""
    img, x, y, r, adj, edge = load_frame(n)
    geo = annulus_geometry(x, y, r, edge) if geometry == "annulus" else {"kind": "none"}
    sel = subset(x, y, disks)
    if "wall_rows" in geo:
        geo["wall_rows"] = geo["wall_rows"][sel]
    x, y, r = x[sel], y[sel], r[sel]
    options.setdefault("resample_diameter_px", RESAMPLE_DEFAULT_PX)
    t = time.process_time()
    res = solve_frame(img, x, y, r, geo, F_SIGMA * METERS_PER_PIXEL, **options)
    return res, adj, dark_disks(img, x, y, r), time.process_time() - t


def frame_stats(n: int, disks: int | None = None, geometry: str = "annulus",
                npz: Path | None = None, **options) -> dict:
    res, adj, dark, cpu = solve(n, disks, geometry, **options)
    forced = np.zeros(dark.size, bool)
    on = res["f"] > 0
    forced[res["disk"][on]] = True
    forced[res["other"][on & (res["other"] >= 0)]] = True
    side_on = res["f_side"] > 0
    forced[res["disk"][side_on]] = True
    if npz is not None:
        npz.mkdir(parents=True, exist_ok=True)
        np.savez(npz / f"frame{n}-{disks or 'all'}.npz",
                 **{k: v for k, v in res.items() if isinstance(v, np.ndarray)})
    return {"frame": n, "disks": int(dark.size), "cpu_s": cpu, **compare_sides(res, adj),
            "dark_disks": int(dark.sum()), "dark_disks_with_force": int((dark & forced).sum()),
            "converged": float(res["disk_converged"].mean()),
            "g2_disks": int((res["disk_method"] == "g2").sum()), "passes": {
                k: v for k, v in res["passes"].items() if not isinstance(v, dict)}}


COLUMNS = ["frame", "disks", "PeGS2 sides", "sides with force", "median f_n (mN)",
           "PeGS2 median f_n (mN)", "median ratio", "total ratio", "reconciled median ratio",
           "reconciled total ratio", "wall sides with force", "|f_t| > mu_p f_n",
           "angles at bound", "dark disks with force", "converged", "CPU s"]


def row(s: dict) -> list:
    return [s["frame"], s["disks"], s["pegs2_sides"], s["side_sides"],
            round(1e3 * s["side_median_fn_N"], 4), round(1e3 * s["pegs2_median_fn_N"], 4),
            round(s["side_median_ratio"], 3), round(s["side_total_ratio"], 3),
            round(s["rec_median_ratio"], 3), round(s["rec_total_ratio"], 3),
            s["side_wall_sides_with_force"], round(s["side_above_mu_p"], 3),
            round(s["side_at_bound"], 3), f"{s['dark_disks_with_force']} / {s['dark_disks']}",
            round(s["converged"], 3), round(s["cpu_s"], 1)]


def targets(stats: list[dict], window: bool) -> list:
    """One target line per measure, the frames side by side."""
    fr = " / ".join(str(s["frame"]) for s in stats)
    where = f"frames {fr}" + (" window (vs PeGS2's whole frame)" if window else "")
    med = [s["side_median_ratio"] for s in stats]
    dark = [s["dark_disks_with_force"] for s in stats]
    out = [target(f"{where}: median f_n of the force-carrying sides / PeGS2's", "0.9-1.1",
                  " / ".join(f"{m:.3f}" for m in med), all(abs(m - 1) <= 0.1 for m in med))]
    if not window:
        tot = [s["side_total_ratio"] for s in stats]
        out.append(target(f"{where}: total f_n / PeGS2's", "0.9-1.1",
                          " / ".join(f"{t:.3f}" for t in tot),
                          all(abs(t - 1) <= 0.1 for t in tot)))
    out.append(target(f"{where}: disks without fringe given a force", "0",
                      " / ".join(str(d) for d in dark), not any(dark)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", default="6,7")
    ap.add_argument("--disks", type=int, default=None)
    ap.add_argument("--geometry", choices=("annulus", "none"), default="annulus")
    ap.add_argument("--json", default=None)
    ap.add_argument("--npz", type=Path, default=None)
    ap.add_argument("--g2-threshold", type=float, default=None, help="solver option "
                    "g2_threshold (contacts confirmed by their spot G^2; default: the "
                    "solver's)")
    ap.add_argument("--angle-level", type=float, default=None, help="solver option "
                    "angle_level (default: the solver's)")
    ap.add_argument("--force-level", type=float, default=None, help="solver option "
                    "force_level (default: the solver's)")
    a = ap.parse_args()
    options = {k: v for k, v in (("g2_threshold", a.g2_threshold),
                                 ("angle_level", a.angle_level),
                                 ("force_level", a.force_level)) if v is not None}
    stats = []
    for n in (int(v) for v in a.frames.split(",")):
        stats.append(frame_stats(n, a.disks, a.geometry, a.npz, **options))
        print(json.dumps(stats[-1], default=str), flush=True)
    what = f"{a.disks} disks nearest (2600, 5000) px" if a.disks else "whole frames"
    what += "".join(f", {k} {v:g}" for k, v in options.items())
    notes = ("Force-carrying sides: disk-disk contact sides whose one-sided normal force "
             "(the disk's own fit) exceeds PeGS2's fmin 1e-6 N; PeGS2: its adjacency rows "
             "(one per side with force, its own fits; no wall contacts). Reconciled: one "
             "force per contact (third law and balance) against PeGS2's pairs averaged "
             "over their listed sides. Fractions |f_t| > 0.5 f_n and |alpha| at the "
             "1.2 rad bound: one-sided. Dark disk: no pixel above 2/255 inside 0.9 R. "
             "CPU: the solve, one process.")
    if a.disks:
        notes += (" A window against PeGS2's whole-frame statistics: medians only "
                  "roughly comparable, totals not.")
    write_result("real_pegs2", "Forces on PeGS2's re-rendered annulus frames", None,
                 [table(f"granlab vs PeGS2, their centres, annulus from their wall rows "
                        f"({what})", COLUMNS, [row(s) for s in stats], notes)],
                 data="real: annulus-pegs2-synth (PeGS2 renders of its own solutions)",
                 targets=targets(stats, bool(a.disks)),
                 path=a.json)


if __name__ == "__main__":
    main()
