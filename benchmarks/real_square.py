"""Solve the real square-compression frames (../shared/data/real/square-compression).

No true forces exist: reports the per-disk force-balance residual |ΣF| / Σ|F|, the
third-law mismatch before reconciliation, the correlation of the re-rendered fringes
with the measured (leak-corrected) green channel, the converged fraction, the median
|f_t| / f_n, the fraction of contacts above mu_p (0.5) and at the alpha bound, and the
frame's intensity model. Forces are in units of f_sigma * pixel (the lab's f_sigma is
unknown). Writes benchmarks/results/real_square.json.

    python benchmarks/real_square.py [out.npz]
"""

from __future__ import annotations

import json
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np

from granlab.core.kernels.photoelastic import disk_model
from granlab.plugins.forces.contacts import box_from_disks
from granlab.plugins.forces.frame import crop_disk, solve_frame
from granlab.plugins.forces.reconcile import side_vectors

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "square-compression"


def load_frame(n: int):
    im = cv2.imread(str(DATA / f"Step06-00{n}.jpg"))[:, :, ::-1].astype(float) / 255.0
    c = np.loadtxt(DATA / f"Step06-00{n}_centers.txt", delimiter=",")
    return im, c[:, 0] - 1.0, c[:, 1] - 1.0, c[:, 2]  # MATLAB 1-based -> 0-based


def leak_fraction(im, x, y, r) -> float:
    """Red-into-green leak: the smallest green/red ratio among disks (unloaded disks
    show only the leak)."""
    ratios = []
    for xi, yi, ri in zip(x, y, r):
        g, _ = crop_disk(im[:, :, 1], xi, yi, 0.8 * ri)
        rd, _ = crop_disk(im[:, :, 0], xi, yi, 0.8 * ri)
        ratios.append(np.nanmedian(g) / np.nanmedian(rd))
    return float(np.percentile(ratios, 5))


def rerender(res, x, y, r, shape):
    """Re-rendered fringe image from the one-sided fits (scale/offset per disk)."""
    out = np.zeros(shape)
    mask = np.zeros(shape, bool)
    for i in range(len(x)):
        sides = np.flatnonzero(res["disk"] == i)
        if sides.size == 0:
            continue
        ix, iy = int(round(x[i])), int(round(y[i]))
        img, m = disk_model(r[i], 1.0, res["beta"][sides], res["alpha_side"][sides],
                            res["f_side"][sides], 1.0, "dark", x[i] - ix, y[i] - iy,
                            res["scale"][i], res["offset"][i], rim_frac=0.1)
        h = (img.shape[0] - 1) // 2
        sl = (slice(iy - h, iy + h + 1), slice(ix - h, ix + h + 1))
        out[sl] = np.where(m, img, out[sl])
        mask[sl] |= m
    return out, mask


def main(frames=(11, 12, 13)):
    stats = []
    for n in frames:
        im, x, y, r = load_frame(n)
        k = leak_fraction(im, x, y, r)
        green = np.clip(im[:, :, 1] - k * im[:, :, 0], 0.0, None)
        t = time.perf_counter()
        res = solve_frame(green, x, y, r, box_from_disks(x, y, r), 1.0)
        dt = time.perf_counter() - t
        summ = res["summary"]
        bal = []
        for i in range(len(x)):
            s = np.flatnonzero(res["disk"] == i)
            fs = res["f_side"][s]
            if fs.sum() <= 0:
                continue
            v = side_vectors(res["beta"][s], res["alpha_side"][s], fs)
            bal.append(np.hypot(*v.sum(axis=0)) / fs.sum())
        model, mask = rerender(res, x, y, r, green.shape)
        corr = float(np.corrcoef(model[mask], green[mask])[0, 1])
        mm = res["third_law_mismatch"]
        stats.append([n, len(x), len(res["disk"]), round(float(np.median(bal)), 4),
                      round(float(np.median(mm)), 3), round(corr, 3),
                      round(float(res["disk_converged"].mean()), 3),
                      round(summ["median_ft_over_fn"], 3), round(summ["above_mu_p"], 3),
                      round(summ["at_alpha_bound"], 3),
                      int((res["disk_method"] == "unloaded").sum()),
                      int((res["disk_method"] == "g2").sum()),
                      round(float(res["intensity"][0]), 3), round(dt, 1)])
        print(f"frame {n}: {len(x)} disks, {len(res['disk'])} sides, leak {k:.3f}, median "
              f"|ΣF|/Σ|F| {np.median(bal):.3f}, median third-law mismatch {np.median(mm):.3f}, "
              f"corr {corr:.3f}, converged {res['disk_converged'].mean():.2f}, {summ}, "
              f"intensity {res['intensity']}, {dt:.2f} s")
        if n == frames[0] and len(sys.argv) > 1:
            np.savez(sys.argv[1], green=green, model=model, mask=mask)
    write_json(stats)
    return stats


COLUMNS = ["frame", "disks", "sides", "median |ΣF|/Σ|F|", "median third-law mismatch",
           "fringe correlation", "converged", "median |f_t|/f_n", "|f_t| > 0.5 f_n",
           "at alpha bound", "unloaded disks", "disks by G2", "frame scale", "wall s"]


def write_json(rows) -> None:
    conv = min(r[6] for r in rows)
    ratio = max(r[7] for r in rows)
    bound = max(r[9] for r in rows)
    bal = max(r[3] for r in rows)
    out = {"benchmark": "real_square", "title": "Forces on the real square-compression frames",
           "command": "python benchmarks/real_square.py",
           "date": datetime.now(UTC).strftime("%Y-%m-%d"),
           "machine": f"{platform.machine()} Linux, Python {platform.python_version()}",
           "data": "real: square-compression (another lab's camera frames)",
           "tables": [{"title": "solve_frame defaults, that lab's centres, box fitted",
                       "columns": COLUMNS, "rows": rows,
                       "notes": "balance: per disk |ΣF|/Σ|F| of the one-sided fits; ratios "
                                "over the force-carrying sides after reconciliation; "
                                "mu_p = 0.5; wall time on a shared 2-core machine."}],
           "targets": [
               {"what": "converged disks (worst frame)", "target": ">= 0.90",
                "measured": f"{conv:.3f}", "met": conv >= 0.9},
               {"what": "median |f_t|/f_n (worst frame)", "target": "<= 0.3",
                "measured": f"{ratio:.3f}", "met": ratio <= 0.3},
               {"what": "angles at the bound (worst frame)", "target": "<= 0.02",
                "measured": f"{bound:.3f}", "met": bound <= 0.02},
               {"what": "per-disk balance (worst frame median)", "target": "<= 0.05",
                "measured": f"{bal:.4f}", "met": bal <= 0.05}]}
    path = Path(__file__).resolve().parent / "results" / "real_square.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
