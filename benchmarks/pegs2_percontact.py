"""Contact by contact against PeGS2's adjacency lists (annulus-pegs2-synth frames 6 and 7).

PeGS2's adjacency ids are the particle ids of that lab's tracked positions file
(``particle_positions.txt`` in its public annularPeGS repository: ``frame, id, x, y, r,
edge``, MATLAB 1-based), which is not part of the shared data. Given that file, each id
is matched to the nearest row of the centres file (within 3 px), each PeGS2 row
``i -> j`` to granlab's side of the same disk pair in a solved ``contacts`` table
(``benchmarks/real_cli.py`` keeps one per frame), and the one-sided normal forces
(``f_side cos(alpha_side)``) are compared side by side; the sides only one code
carries are counted apart, with the brightest pixel near granlab's contact point
(7 x 7 px at 0.85 R) to show whether the image has a fringe there.

    python benchmarks/pegs2_percontact.py --positions particle_positions.txt \
        --contacts RUN/experiments/pegs2-frame6/contacts.parquet [--frame 6] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import table, write_result  # noqa: E402
from pegs2_compare import FMIN_N  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "annulus-pegs2-synth"
MATCH_PX = 3.0


def id_rows(positions: np.ndarray, centres: np.ndarray) -> dict:
    """PeGS2 id -> row of the centres file (nearest centre within MATCH_PX)."""
    d, k = cKDTree(centres[:, :2]).query(positions[:, 2:4])
    return {int(i): int(r) for i, r, dd in zip(positions[:, 1], k, d) if dd < MATCH_PX}


def copied_rows(adj: np.ndarray) -> np.ndarray:
    """(m,) bool: rows equal to their partner side (PeGS2's repaired disks copy them)."""
    f = {(int(i), int(j)): fn for _, i, j, _, fn in adj}
    return np.array([abs(f.get((int(j), int(i)), -1.0) - fn) <= 1e-9 * fn
                     for _, i, j, _, fn in adj])


def contact_peak(img: np.ndarray, centres: np.ndarray, i: int, j: int) -> float:
    """Brightest pixel of a 7 x 7 px box at 0.85 R from disk i's centre towards j."""
    x, y, r = centres[i, 0] - 1, centres[i, 1] - 1, centres[i, 2]
    u = centres[j, :2] - centres[i, :2]
    px, py = np.array([x, y]) + 0.85 * r * u / np.hypot(*u)
    return float(img[int(py) - 3:int(py) + 4, int(px) - 3:int(px) + 4].max())


def compare(adj, centres, rows: dict, c: pd.DataFrame, img) -> list:
    """Table rows: (which sides, n, median per-side ratio, total ratio, share of PeGS2's
    total, median f_n mN, fraction dark near the contact)."""
    side = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(c["i"], c["j"]))}
    gfn = (c["f_side"] * np.cos(c["alpha_side"])).to_numpy()
    method = c["method"].to_numpy()
    g = np.full(len(adj), np.nan)
    m = np.full(len(adj), "", object)
    listed = set()
    for k, (_, i, j, _, _) in enumerate(adj):
        a, b = rows.get(int(i)), rows.get(int(j))
        listed.add((a, b))
        s = side.get((a, b)) if a is not None and b is not None else None
        if s is not None:
            g[k], m[k] = gfn[s], method[s]
    pe = adj[:, 4]
    both = np.isfinite(g) & (g > FMIN_N)
    cp = copied_rows(adj)
    total = pe.sum()
    out = []
    for name, s in (("both carry", both), ("both, PeGS2 fitted the disk", both & ~cp),
                    ("both, PeGS2 repaired the disk", both & cp),
                    ("both, granlab fringe fit", both & (m == "fringe")),
                    ("both, granlab contact-spot G2", both & (m == "g2")),
                    ("both, PeGS2 f_n >= 2 mN", both & (pe >= 2e-3))):
        out.append([name, int(s.sum()), round(float(np.median(g[s] / pe[s])), 3),
                    round(float(g[s].sum() / pe[s].sum()), 3), round(float(pe[s].sum() / total),
                                                                      3),
                    round(1e3 * float(np.median(pe[s])), 3), ""])
    miss = ~both
    out.append(["PeGS2 only (granlab: no side or no force)", int(miss.sum()), "", "",
                round(float(pe[miss].sum() / total), 3), round(1e3 * float(np.median(pe[miss])),
                                                                3), ""])
    on = (c["j"].to_numpy() >= 0) & (gfn > FMIN_N)
    extra = on & np.array([(int(a), int(b)) not in listed for a, b in zip(c["i"], c["j"])])
    peak = np.array([contact_peak(img, centres, int(a), int(b)) for a, b in
                     zip(c["i"].to_numpy()[extra], c["j"].to_numpy()[extra])])
    out.append(["granlab only (PeGS2 lists no force)", int(extra.sum()), "", "",
                round(float(gfn[extra].sum() / total), 3),
                round(1e3 * float(np.median(gfn[extra])), 3),
                round(float(np.mean(peak <= 3 / 255)), 3)])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--positions", type=Path, required=True)
    ap.add_argument("--contacts", type=Path, required=True)
    ap.add_argument("--frame", type=int, default=6)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    pos = np.loadtxt(a.positions, delimiter=",")
    pos = pos[pos[:, 0] == a.frame]
    centres = np.loadtxt(DATA / f"Img{a.frame:04d}_centers.txt", delimiter=",")
    adj = np.loadtxt(DATA / f"Img{a.frame:04d}_solved_update-Adjacency.txt", delimiter=",")
    img = cv2.imread(str(DATA / f"Img{a.frame:04d}_Synthupdate.jpg"), cv2.IMREAD_GRAYSCALE)
    rows = compare(adj, centres, id_rows(pos, centres), pd.read_parquet(a.contacts),
                   img / 255.0)
    for r in rows:
        print(r)
    cols = ["sides", "n", "median ratio", "total ratio", "share of PeGS2 total",
            "median f_n (mN)", "dark at contact"]
    notes = ("One-sided normal forces, granlab (the CLI's contacts table) over PeGS2's row "
             "of the same side; ids matched through that lab's tracked positions "
             "(not in the shared data). Repaired: rows equal to their partner side. Dark at "
             "contact: no pixel above 3/255 in 7 x 7 px at 0.85 R towards the neighbour.")
    write_result("pegs2_percontact", f"PeGS2 frame {a.frame}, contact by contact",
                 f"python benchmarks/pegs2_percontact.py --positions particle_positions.txt "
                 f"--contacts contacts.parquet --frame {a.frame}",
                 [table("granlab's sides against PeGS2's", cols, rows, notes)],
                 data="real: annulus-pegs2-synth + the lab's tracked positions", path=a.json)


if __name__ == "__main__":
    main()
