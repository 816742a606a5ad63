"""PeGS2's rendering conventions against granlab's forward model and solver.

PeGS2 (the annulus variant that made ``../shared/data/real/annulus-pegs2-synth``) draws
each disk's fringes with the same physics as granlab -- superposed Flamant point loads,
``I = sin^2(pi (sigma1 - sigma2) / f_sigma)`` with the stress in N/m, the force in N and
the radius in metres, ``rm = round(r_px) * metres_per_pixel`` -- but on its own pixel
grid: a square of ``2 round(r) + 2`` pixels whose first and last pixel centres sit on
the rim, i.e. a disk of ``round(r) + 0.5`` px radius sampled every ``rm / (round(r) +
0.5)`` m, pasted with its centre at ``floor(x) + 0.5`` (MATLAB, 1-based). Before it
draws, it replaces a disk's forces by its balance step (:func:`pegs2_balance`), and the
frame is written as 8-bit JPEG (MATLAB's default quality 75).

This script renders one patch of frame 6's real centres (their contact geometry, forces
with PeGS2's statistics: log-normal about 1.5 mN, normal only, then its balance step)
in both conventions and solves every render with :func:`solve_frame` (the contacts
given, so that only the forward model and the fit differ), scoring each disk's own
(one-sided) normal force against the force drawn on it. Variants: PeGS2's grid, its
JPEG, centre offsets of 0.35 px rms (its tracked positions differ from its centres file
by about that), "repaired" disks (a tenth of the disks listed with their partners'
forces while the image shows those forces after the balance step, as PeGS2's repair
pass does), and the solver's balance rows off or its angle test on.

    python benchmarks/pegs2_forward.py [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import table, write_result  # noqa: E402

from granlab.core.imaging.photoelastic import render_disk_fringes  # noqa: E402
from granlab.plugins.force_solver import RESAMPLE_DEFAULT_PX  # noqa: E402
from granlab.plugins.force_solver.contacts import ContactList  # noqa: E402
from granlab.plugins.force_solver.frame import solve_frame  # noqa: E402
from granlab.plugins.force_solver.solver import SolverSettings  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "annulus-pegs2-synth"
PIXEL_M = 1.59744408945687e-05
F_SIGMA = 141.0
WINDOW = (2100, 4500, 1000)  # x0, y0, size (px): loaded disks at the inner wall
CONTACT_GAP_PX = 10.0  # their centres' radii are nominal: touching pairs sit 2-10 px apart


def pegs2_balance(f: np.ndarray, alpha: np.ndarray, beta_img: np.ndarray):
    """PeGS2's balance step of one disk's forces (magnitudes ``f``, angles ``alpha``,
    rim angles ``beta_img`` in image axes): with three or more contacts each magnitude
    becomes that of the resultant of the disk's other forces and each angle the one
    whose tangential part cancels the others' tangential parts (0 where undefined);
    with two, both take the first magnitude and the angles that make them collinear;
    one contact is left as it is. Returns (alpha, f)."""
    f, alpha, beta_img = (np.asarray(v, float) for v in (f, alpha, beta_img))
    z = f.size
    if z < 2:
        return alpha.copy(), f.copy()
    if z == 2:
        half = (beta_img[1] - beta_img[0]) / 2.0  # their angle convention: -beta + pi/2
        a0 = np.arccos(np.sin(half))
        if a0 > np.pi / 2:
            a0 = np.arccos(np.sin(-half))
        return np.array([a0, -a0]), np.array([f[0], f[0]])
    phi = np.pi / 2 - beta_img + alpha  # their direction angle of each force
    new_f = np.empty(z)
    for k in range(z):
        o = np.arange(z) != k
        rel = phi[o] - (np.pi / 2 - beta_img[k])
        new_f[k] = np.hypot((f[o] * np.sin(rel)).sum(), (f[o] * np.cos(rel)).sum())
    new_a = np.zeros(z)
    for k in range(z):
        t = -(new_f[np.arange(z) != k] * np.sin(alpha[np.arange(z) != k])).sum()
        v = t / new_f[k] if new_f[k] > 0 else np.nan
        new_a[k] = np.arcsin(v) if np.isfinite(v) and abs(v) <= 1 else 0.0
    return new_a, new_f


def scene(seed: int = 0) -> dict:
    """Frame 6's disks inside WINDOW (1-based centres shifted into it, radii rounded),
    their contact sides (pairs closer than the radii + CONTACT_GAP_PX) and one-sided
    forces: log-normal normal forces (median 1.5 mN, sigma 0.8 in log) put through
    :func:`pegs2_balance` per disk."""
    c = np.loadtxt(DATA / "Img0006_centers.txt", delimiter=",")
    x0, y0, size = WINDOW
    x, y, r = c[:, 0] - x0, c[:, 1] - y0, np.round(c[:, 2])
    keep = (x - r > 3) & (y - r > 3) & (x + r < size - 3) & (y + r < size - 3)
    x, y, r = x[keep], y[keep], r[keep]
    dist = np.hypot(x[:, None] - x[None], y[:, None] - y[None])
    disk, other = np.nonzero((dist < r[:, None] + r[None] + CONTACT_GAP_PX) & (dist > 0))
    beta_img = np.arctan2(y[other] - y[disk], x[other] - x[disk])
    rng = np.random.default_rng(seed)
    f0 = np.exp(np.log(1.5e-3) + 0.8 * rng.standard_normal(disk.size))
    f, a = np.zeros(disk.size), np.zeros(disk.size)
    for i in range(x.size):
        s = np.flatnonzero(disk == i)
        a[s], f[s] = pegs2_balance(f0[s], np.zeros(s.size), beta_img[s])
    return {"x1": x, "y1": y, "r": r, "disk": disk, "other": other, "beta_img": beta_img,
            "f": f, "alpha": a, "listed": f * np.cos(a), "size": size}


def repaired(sc: dict, fraction: float = 0.1, seed: int = 1) -> dict:
    """``sc`` with a ``fraction`` of its disks repaired as PeGS2 does: listed with their
    partners' forces at each contact, drawn with those after :func:`pegs2_balance`."""
    out = dict(sc, f=sc["f"].copy(), alpha=sc["alpha"].copy(), listed=sc["listed"].copy())
    side = {(d, o): k for k, (d, o) in enumerate(zip(sc["disk"], sc["other"]))}
    rng = np.random.default_rng(seed)
    for i in rng.choice(sc["x1"].size, int(fraction * sc["x1"].size), replace=False):
        s = np.flatnonzero(sc["disk"] == i)
        copied = np.array([sc["f"][side[(o, i)]] for o in sc["other"][s]])
        out["listed"][s] = copied
        out["alpha"][s], out["f"][s] = pegs2_balance(copied, np.zeros(s.size), sc["beta_img"][s])
    return out


def render(sc: dict, convention: str, jitter_px: float = 0.0, seed: int = 2) -> np.ndarray:
    """The frame of ``sc`` drawn with ``convention`` ``"pegs2"`` (its grid, see the module
    docstring) or ``"granlab"`` (radius r px at the centres file's positions, pixel
    PIXEL_M), centres offset by normal deviates of ``jitter_px``; float in [0, 1]."""
    big = np.zeros((sc["size"], sc["size"]))
    off = np.random.default_rng(seed).normal(0.0, jitter_px, (sc["x1"].size, 2))
    for i in range(sc["x1"].size):
        s = np.flatnonzero(sc["disk"] == i)
        r = sc["r"][i]
        xi, yi = sc["x1"][i] + off[i, 0], sc["y1"][i] + off[i, 1]
        if convention == "pegs2":
            rad, pix, cx, cy = r + 0.5, r * PIXEL_M / (r + 0.5), np.floor(xi) - 0.5, \
                np.floor(yi) - 0.5
        else:
            rad, pix, cx, cy = r, PIXEL_M, xi - 1.0, yi - 1.0
        ix, iy = int(round(cx)), int(round(cy))
        im, _ = render_disk_fringes(rad, pix, -sc["beta_img"][s], sc["alpha"][s], sc["f"][s],
                                    F_SIGMA, centre_frac=(cx - ix, cy - iy))
        h = im.shape[0] // 2
        big[iy - h:iy + h + 1, ix - h:ix + h + 1] += im
    return big


def to_8bit(img: np.ndarray, jpeg_quality: int | None = None) -> np.ndarray:
    """``img`` as the 8-bit file PeGS2 writes (JPEG at ``jpeg_quality``), back in [0, 1]."""
    u8 = np.round(np.clip(img, 0.0, 1.0) * 255.0).astype(np.uint8)
    if jpeg_quality:
        ok, buf = cv2.imencode(".jpg", u8, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        u8 = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return u8 / 255.0


def solve(sc: dict, img: np.ndarray, settings=None, **options) -> tuple[dict, float]:
    """:func:`solve_frame` on ``img`` with the scene's centres (0-based) and contacts."""
    cl = ContactList(sc["disk"].copy(), sc["other"].copy(), -sc["beta_img"],
                     np.ones(sc["disk"].size))
    options.setdefault("resample_diameter_px", RESAMPLE_DEFAULT_PX)
    t = time.process_time()
    res = solve_frame(img, sc["x1"] - 1.0, sc["y1"] - 1.0, sc["r"], {"kind": "none"},
                      F_SIGMA * PIXEL_M, settings, contacts=cl, **options)
    return res, time.process_time() - t


def score(sc: dict, res: dict) -> dict:
    """One-sided normal forces of ``res`` against the listed forces of ``sc``: median of
    the per-side ratio, ratio of the medians and of the totals, fraction of sides with
    |f_t| > 0.5 f_n."""
    side = {(d, o): k for k, (d, o) in enumerate(zip(sc["disk"], sc["other"]))}
    k = np.array([side[(d, o)] for d, o in zip(res["disk"], res["other"])])
    fn = res["f_side"] * np.cos(res["alpha_side"])
    ft = np.abs(res["f_side"] * np.sin(res["alpha_side"]))
    truth = sc["listed"][k]
    on = truth > 1e-6
    got = fn > 1e-6
    return {"sides": int(on.sum()), "median": float(np.median(fn[on] / truth[on])),
            "medians": float(np.median(fn[got]) / np.median(truth[on])),
            "total": float(fn[on].sum() / truth[on].sum()),
            "slip": float(np.mean(ft[got] > 0.5 * fn[got]))}


VARIANTS = (  # name, render convention, JPEG quality, centre jitter px, repaired, solver
    ("granlab grid (control)", "granlab", None, 0.0, False, "default"),
    ("PeGS2 grid", "pegs2", None, 0.0, False, "default"),
    ("PeGS2 grid, JPEG 75", "pegs2", 75, 0.0, False, "default"),
    ("PeGS2 grid, JPEG 75, solver balance rows off", "pegs2", 75, 0.0, False, "bw0"),
    ("PeGS2 grid, JPEG 75, angle test 0.01", "pegs2", 75, 0.0, False, "angle"),
    ("PeGS2 grid, JPEG 75, centres 0.35 px off", "pegs2", 75, 0.35, False, "default"),
    ("PeGS2 grid, JPEG 75, a tenth of disks repaired", "pegs2", 75, 0.0, True, "default"),
)


def run_variant(sc: dict, variant: tuple) -> list:
    name, conv, jpeg, jitter, rep, solver = variant
    s = repaired(sc) if rep else sc
    img = to_8bit(render(s, conv, jitter), jpeg)
    settings = SolverSettings(balance_weight=0.0) if solver == "bw0" else None
    opts = {"angle_level": 0.01} if solver == "angle" else {}
    res, cpu = solve(s, img, settings, **opts)
    m = score(s, res)
    return [name, m["sides"], round(m["median"], 3), round(m["medians"], 3),
            round(m["total"], 3), round(m["slip"], 3), round(cpu, 1)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    sc = scene()
    rows = []
    for v in VARIANTS:
        rows.append(run_variant(sc, v))
        print(rows[-1], flush=True)
    cols = ["render", "sides", "median ratio", "ratio of medians", "total ratio",
            "|f_t| > 0.5 f_n", "CPU s"]
    notes = (f"{sc['x1'].size} disks of frame 6's centres ({WINDOW[2]}-px patch), "
             f"{sc['disk'].size} one-sided contact sides with normal-only forces through "
             "PeGS2's balance step; the contacts given to solve_frame. Ratios: each disk's "
             "own normal force over the force listed for that side (for repaired disks "
             "their partners' forces, as PeGS2 lists them). First call includes numba "
             "compilation.")
    write_result("pegs2_forward", "PeGS2's rendering conventions through granlab's solver",
                 "python benchmarks/pegs2_forward.py",
                 [table("One-sided normal forces recovered from PeGS2-convention renders",
                        cols, rows, notes)],
                 data="real centres (annulus-pegs2-synth frame 6) with drawn forces",
                 path=a.json)


if __name__ == "__main__":
    main()
