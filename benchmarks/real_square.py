"""Solve the real square-compression frames (../shared/data/real/square-compression).

No true forces exist. Two parts:

* through the CLI as a user runs it (``granlab analyze config.yaml --until forces`` on
  the experiment directory of docs/real-data.md, built in a scratch directory), once
  with the solver's defaults, then with the angle test on (``angle_level: 0.01``), the
  force test on (``force_level: 0.01``), both, and without the optics blur modelled
  (``blur_px: 0``; the default measures it) (``--variants`` picks among these):
  converged fraction, median |f_t| / f_n, fraction of contacts above mu_p (0.5) and at
  the alpha bound, median per-disk balance |ΣF| / Σ|F| of the reconciled forces;
* ``--direct``: ``solve_frame`` on the leak-corrected green channel at the recorded
  resolution: also the third-law mismatch before reconciliation, the correlation of the
  re-rendered fringes with the measured ones, the fraction of one-sided angles the
  angle test set to 0, and the frame's intensity model.

Forces are in units of f_sigma * pixel (the lab's f_sigma is unknown). Writes
benchmarks/results/real_square.json.

    python benchmarks/real_square.py [--frames 11 12 13] [--direct] [--npz out.npz]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from granlab.core.imaging.photoelastic import DiskOptics, disk_model
from granlab.plugins.force_solver.contacts import box_from_disks
from granlab.plugins.force_solver.frame import crop_disk, solve_frame
from granlab.plugins.force_solver.reconcile import side_vectors

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests" / "plugins"))

from _real_data import SQUARE as DATA  # noqa: E402
from _real_data import square_experiment  # noqa: E402
from _results import table, target, write_result  # noqa: E402
from real_cli import analyze, balance  # noqa: E402

ALPHA_MAX = 1.2  # the solver's default bound on |alpha| (rad)
MU_P = 0.5  # the solver's default interparticle friction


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
                            res["f_side"][sides], 1.0,
                            DiskOptics("dark", x[i] - ix, y[i] - iy, res["scale"][i],
                                       res["offset"][i], rim_frac=0.1))
        h = (img.shape[0] - 1) // 2
        sl = (slice(iy - h, iy + h + 1), slice(ix - h, ix + h + 1))
        out[sl] = np.where(m, img, out[sl])
        mask[sl] |= m
    return out, mask


def direct(frames, npz: str | None) -> list[list]:
    """solve_frame on the leak-corrected green channel, recorded resolution."""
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
                      round(summ["at_alpha_bound"], 3), round(summ["alpha_zeroed"], 3),
                      int((res["disk_method"] == "unloaded").sum()),
                      int((res["disk_method"] == "g2").sum()),
                      round(float(res["intensity"][0]), 3), round(dt, 1)])
        print(f"direct frame {n}: leak {k:.3f}, {stats[-1]}, {summ}", flush=True)
        if n == frames[0] and npz:
            np.savez(npz, green=green, model=model, mask=mask)
    return stats


def cli_rows(work: Path, frames, options: dict) -> tuple[list[list], float]:
    """``granlab analyze --until forces`` on the frames; per-frame rows and CPU s."""
    cfg = square_experiment(work, tuple(frames), solver_options=options)
    res = analyze(cfg, work / "run")
    import pandas as pd

    c = pd.read_parquet(work / "run" / "experiments" / "square-compression" /
                        "contacts.parquet")
    rows = []
    for f, cf in c.groupby("frame"):
        fn, ft = cf["f_n"].to_numpy(), np.abs(cf["f_t"].to_numpy())
        on = cf["f"].to_numpy() > 0
        a = np.abs(cf["alpha"].to_numpy()[on])
        rows.append([frames[int(f)], int(cf["i"].nunique()), len(cf),
                     round(float(cf.groupby("i")["converged"].first().mean()), 3),
                     round(float(np.median(ft[on] / fn[on])), 3),
                     round(float(np.mean(ft[on] > MU_P * fn[on])), 3),
                     round(float(np.mean(a >= 0.99 * ALPHA_MAX)), 3),
                     round(float(np.median(balance(cf))), 4)])
        print(f"cli {options}: {rows[-1]}", flush=True)
    return rows, res["cpu_s"]


def blur_note(work: Path) -> str:
    """The blur the default run measured per frame (the contacts table's attrs)."""
    from granlab.core.engine.runstore import read_table

    path = work / "run" / "experiments" / "square-compression" / "contacts.parquet"
    blur = read_table(path).attrs.get("blur_px", {})
    return "measured " + " / ".join(f"{v:.2f}" for v in blur.values()) + " px"


CLI_COLUMNS = ["frame", "disks", "sides", "converged", "median |f_t|/f_n",
               "|f_t| > 0.5 f_n", "at alpha bound", "median |ΣF|/Σ|F|"]
DIRECT_COLUMNS = ["frame", "disks", "sides", "median |ΣF|/Σ|F| (one-sided)",
                  "median third-law mismatch", "fringe correlation", "converged",
                  "median |f_t|/f_n", "|f_t| > 0.5 f_n", "at alpha bound",
                  "angles set to 0", "unloaded disks", "disks by G2", "frame scale",
                  "wall s"]


VARIANTS = {
    "angles": ("the same with the angle test on (angle_level: 0.01)", {"angle_level": 0.01}),
    "force": ("the same with the force test on (force_level: 0.01)", {"force_level": 0.01}),
    "both": ("the same with both tests on (angle_level, force_level: 0.01)",
             {"angle_level": 0.01, "force_level": 0.01}),
    "noblur": ("the same without the optics blur modelled (blur_px: 0)", {"blur_px": 0.0}),
}
"""Runs with other solver options than the defaults: name -> (title, options)."""


def targets(rows: list[list]) -> list[dict]:
    def worst(col, fn):
        return fn(r[col] for r in rows)

    conv, ratio = worst(3, min), worst(4, max)
    bound, bal = worst(6, max), worst(7, max)
    per = " / ".join
    return [target("converged disks (frames " + per(str(r[0]) for r in rows) + ")",
                   ">= 0.90", per(f"{r[3]:.3f}" for r in rows), conv >= 0.9),
            target("median |f_t|/f_n", "<= 0.3", per(f"{r[4]:.3f}" for r in rows),
                   ratio <= 0.3),
            target("fraction of contacts with |f_t| > mu_p f_n (mu_p = 0.5)", "reported",
                   per(f"{r[5]:.3f}" for r in rows), True),
            target("angles at the bound", "<= 0.02", per(f"{r[6]:.3f}" for r in rows),
                   bound <= 0.02),
            target("median per-disk balance", "<= 0.05", per(f"{r[7]:.4f}" for r in rows),
                   bal <= 0.05)]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, nargs="+", default=[11, 12, 13])
    p.add_argument("--direct", action="store_true", help="also solve_frame at full size")
    p.add_argument("--npz", default=None, help="write the first frame's re-rendering")
    p.add_argument("--no-reference", action="store_true",
                   help="skip the runs with other options than the defaults")
    p.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS),
                   help="runs with other options than the defaults")
    a = p.parse_args(argv)
    tables = []
    with tempfile.TemporaryDirectory() as tmp:
        rows, cpu = cli_rows(Path(tmp) / "default", a.frames, {})
        tables.append(table("granlab analyze --until forces, solver defaults", CLI_COLUMNS,
                            rows, f"that lab's centres, box walls fitted, angle test "
                            f"off (the default); ratios over the force-carrying sides "
                            f"of the contacts table (reconciled), at bound: "
                            f"|alpha| >= 0.99 x 1.2 rad; "
                            f"balance of the reconciled forces; CPU {cpu:.0f} s for the "
                            f"run on a shared 2-core machine"))
        for name in ([] if a.no_reference else a.variants):
            title, options = VARIANTS[name]
            ref, cpu0 = cli_rows(Path(tmp) / name, a.frames, options)
            note = f"CPU {cpu0:.0f} s"
            if name == "noblur":
                note = (f"the default measures it per frame (blur_px: auto; "
                        f"{blur_note(Path(tmp) / 'default')}); " + note)
            tables.append(table(title, CLI_COLUMNS, ref, note))
    if a.direct:
        tables.append(table("solve_frame defaults at the recorded resolution",
                            DIRECT_COLUMNS, direct(a.frames, a.npz),
                            "balance: per disk |ΣF|/Σ|F| of the one-sided fits; angles set "
                            "to 0: one-sided angles the angle test zeroed; wall time on a "
                            "shared 2-core machine"))
    write_result("real_square", "Forces on the real square-compression frames", None,
                 tables, data="real: square-compression (another lab's camera frames)",
                 targets=targets(rows))


if __name__ == "__main__":
    main()
