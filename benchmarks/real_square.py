"""Solve the real square-compression frames (../shared/data/real/square-compression).

No true forces exist: reports the per-disk force-balance residual |ΣF| / Σ|F|, the
third-law mismatch before reconciliation, and the correlation of the re-rendered
fringes with the measured (leak-corrected) green channel. Forces are in units of
f_sigma * pixel (the lab's f_sigma is unknown).
"""

from __future__ import annotations

import sys
import time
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
        stats.append((n, len(x), len(res["disk"]), np.median(bal), np.median(mm), corr,
                      float(res["disk_converged"].mean()), dt))
        print(f"frame {n}: {len(x)} disks, {len(res['disk'])} sides, leak {k:.3f}, median "
              f"|ΣF|/Σ|F| {np.median(bal):.3f}, median third-law mismatch {np.median(mm):.3f}, "
              f"corr {corr:.3f}, converged {res['disk_converged'].mean():.2f}, {dt:.2f} s")
        if n == frames[0] and len(sys.argv) > 1:
            np.savez(sys.argv[1], green=green, model=model, mask=mask)
    return stats


if __name__ == "__main__":
    main()
