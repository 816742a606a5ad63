"""The six walls of the paper set at a slower drive against the paper's: rate independence.

Twin-only. Reads two data folders of ``bench_paper_six.py``, analysed by it: one at the
paper's drive (1.1 cm/s) and one at a slower simulated drive (``--drive``), same seed,
settling and frames (the slower run is recorded in the time of the paper's drive, so
both are the same experiment if the flow is rate-independent):

    python benchmarks/bench_paper_six.py --data DIR                       # 1.1 cm/s
    python benchmarks/bench_paper_six.py --drive 0.0015 --data DIR_SLOW   # 0.15 cm/s
    python benchmarks/bench_paper_slow.py --data DIR DIR_SLOW --drive 0.0015

Per wall: v/V ring by ring at both drives against their combined block error
√(SEM₁² + SEM₂²) (the rings within 1 and 2 errors; equal flows would put 68 % within 1
and 95 % within 2), the same for v_slip/V and the MAE, and the inertial number at the
inner wall of each run (truth: γ̇ between the first two rings, in the simulated time).
The table goes into ``benchmarks/results/paper_six.json`` after the others (title marked
with the drive).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import table  # noqa: E402
from bench_paper_packings import z_diff  # noqa: E402
from bench_paper_rate import BAND_V, WITHIN1, WITHIN2, rate_independent, ring_counts  # noqa: E402
from bench_paper_six import (  # noqa: E402
    DRIVE_M_S,
    DRIVE_TAG,
    LABEL,
    RESULT_PATH,
    _f,
    add_tables,
    truth_figures,
    v_wall,
)

from granlab.core.engine.results import Run  # noqa: E402

#: the table's title ends with the drive's mark and this (bench_paper_six.py --drive
#: replaces only the tables that end with the drive's mark)
RATE_MARK = " (rate)"


def wall_record(run: Run, data: Path, wall: str, drive: float) -> dict:
    """v/V per ring with its error, v_slip/V, the MAE and the truth I of one run."""
    truth = truth_figures(data, wall, drive)
    vw = v_wall(data, wall, truth)
    vp = run.table(wall, "velocity_profile").sort_values("r")
    res = run.results(wall)
    kin, fl = res.get("kinematics", {}), res.get("fluctuations", {})
    return {"v": vp["v_theta"].to_numpy(float) / vw, "v_sem": vp["v_sem"].to_numpy(float) / vw,
            "v_slip": kin["v_slip_m_s"] / vw, "v_slip_sem": kin["v_slip_sem_m_s"] / vw,
            "mae": fl.get("mae"), "mae_sem": fl.get("mae_sem"),
            "i_truth": truth.get("inertial_number_inner_measured")}


def compare(fast: dict, slow: dict) -> dict:
    """Rings within 1 and 2 combined errors (all rings and those of the shear band,
    :func:`bench_paper_rate.ring_counts`), the largest ring difference, and the v_slip
    and MAE differences in combined errors."""
    zr, counts = ring_counts(fast["v"], fast["v_sem"], slow["v"], slow["v_sem"])
    return {**counts, "z_max": float(np.nanmax(zr)),
            "z_slip": abs(z_diff(fast["v_slip"], fast["v_slip_sem"], slow["v_slip"],
                                 slow["v_slip_sem"])),
            "z_mae": abs(z_diff(fast["mae"], fast["mae_sem"], slow["mae"], slow["mae_sem"]))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", nargs=2, required=True,
                    help="the data folders at the paper's drive and at the slower one")
    ap.add_argument("--drive", type=float, required=True, help="the slower drive (m/s)")
    a = ap.parse_args()
    fast_dir, slow_dir = (Path(d).resolve() for d in a.data)
    fast_run, slow_run = Run(fast_dir / "six_run"), Run(slow_dir / "six_run")
    rows, n_ok, i_max = [], 0, 0.0
    walls = [w for w in LABEL if w in slow_run.experiments]
    for w in walls:
        f = wall_record(fast_run, fast_dir, w, DRIVE_M_S)
        s = wall_record(slow_run, slow_dir, w, a.drive)
        c = compare(f, s)
        ok = rate_independent(c)
        n_ok += ok
        i_max = max(i_max, s["i_truth"])
        rows.append([LABEL[w], f"{c['within1']} / {c['within2']} of {c['rings']}",
                     f"{c['band1']} of {c['band']}", _f(c["z_max"], 2),
                     f"{_f(f['v_slip'])} → {_f(s['v_slip'])}", _f(c["z_slip"], 2),
                     f"{_f(f['mae'], 3)} → {_f(s['mae'], 3)}", _f(c["z_mae"], 2),
                     f"{f['i_truth']:.2g} → {s['i_truth']:.2g}", "yes" if ok else "no"])
    cm_s = a.drive * 100
    note = (f"Twin-only. Seed 0, 4 d settling, 120 frames 0.1 d apart at both drives; the "
            f"{cm_s:.2g} cm/s runs recorded in the paper's time. |Δ|/σ: difference over "
            f"√(SEM₁² + SEM₂²), the pipeline's block errors. Rate-independent: ≥ "
            f"{WITHIN1:.0%} of rings within 1 error, ≥ {WITHIN2:.0%} within 2, MAE within 1 "
            f"(bench_paper_rate.py's criterion): {n_ok} of {len(walls)} walls. Band: rings "
            f"with v/V ≥ {BAND_V} at either drive. I: truth, γ̇ between the first two "
            f"rings in the simulated time; largest at {cm_s:.2g} cm/s: {i_max:.2g}.")
    tag = DRIVE_TAG.format(cm_s=cm_s) + RATE_MARK
    tab = table("Rate independence of the six walls: against 1.1 cm/s" + tag,
                ["wall", "rings within 1 / 2 errors", "band rings within 1", "max |Δ|/σ",
                 "v_slip/V", "|Δ|/σ", "MAE", "|Δ|/σ", "I inner (truth)", "rate-independent"],
                rows, note, command="python benchmarks/bench_paper_slow.py --data DIR "
                f"DIR_SLOW --drive {a.drive}")
    add_tables(RESULT_PATH, [tab], tag)
    for r in rows:
        print(r)
    print(note)


if __name__ == "__main__":
    main()
