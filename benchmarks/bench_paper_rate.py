"""Rate independence on the paper set: the same wall, packing and settling at the
paper's drive (1.1 cm/s) and at half of it, through the pipeline.

Twin-only. Per wall (``--walls``, default S.I.) two DEM runs of the paper set
(``granlab.plugins.twin.paperset.PAPER_DEM``: paper cell, fixed N, basal friction,
3 % radius spread), seed ``--seed``, ``--settle-d`` d of settling, ``--frames`` frames
``--step-d`` d of inner-wall travel apart, frames rendered at 20 px/d (fringe constant
300 N/m), one at ``sim_speed_m_s`` 0.011 and one at 0.0055 m/s. The twin records times in
the paper's drive (the half-drive run's times are divided by its time scale 0.5), so both
runs are analysed as the same experiment. Each run goes through ``granlab.analyze(...,
until="stress")`` from its truth tables, as in ``bench_twin_sem.py``: trajectories = the
truth particle table, contacts = truth forces with reported Gaussian errors, the rendered
frames for the fluctuation stage (default regions). Errors: the pipeline's own, from
blocks of frames set by each series' autocorrelation (docs/uncertainties.md).

Writes ``benchmarks/results/paper_rate.json``: per wall, v/V per ring at both drives,
their difference against sqrt(sem1² + sem2²); v_slip/V, MAE, MAE debiased, I at the inner
wall, P, CPU time. Finished runs and analyses are reused (``--data``).

    python benchmarks/bench_paper_rate.py --walls SI LI --data /tmp/paper_rate
    python benchmarks/bench_paper_rate.py --only SI:0.0055 --data /tmp/paper_rate  # one run
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import table, target, write_result  # noqa: E402
from bench_twin_sem import noisy_contacts, truth_experiment  # noqa: E402

DRIVES_M_S = (0.011, 0.0055)
#: rings of the shear band: v/V at least this at either drive (the rest creep)
BAND_V = 0.01


def run_dir(data: Path, wall: str, drive: float) -> Path:
    return data / f"{wall}_v{drive * 1000:.2f}mm"


def generate(data: Path, wall: str, drive: float, a: argparse.Namespace) -> Path:
    """One paper-set DEM run with rendered frames (skipped when it is finished)."""
    from granlab.plugins.twin import synth
    from granlab.plugins.twin.cell import make_cell
    from granlab.plugins.twin.paperset import paper_dem
    from granlab.plugins.twin.synth import default_interval

    out = run_dir(data, wall, drive)
    marker = out / "rate_run.json"
    over = {"settle_strain_d": a.settle_d, "sim_speed_m_s": drive}
    if getattr(a, "basal_mu", None) is not None:
        over["basal_mu"] = a.basal_mu
    dem = paper_dem(over)
    if marker.exists():
        kept = json.loads(marker.read_text()).get("dem", {}).get("basal_mu")
        if kept is not None and kept != dem["basal_mu"]:
            raise SystemExit(f"{out}: a run with basal_mu {kept}, not {dem['basal_mu']}; "
                             "use another --data folder")
        return out
    t0 = time.process_time()
    synth(out, wall=wall, cell="paper", frames=a.frames, seed=a.seed, mode="dem",
          interval_s=default_interval(make_cell("paper", wall), a.step_d),
          px_per_d=20.0, name=f"{wall}-v{drive}", dem=dem, write_frames=True,
          render={"f_sigma_n_per_m": 300.0})
    marker.write_text(json.dumps({"cpu_s": time.process_time() - t0, "dem": dem,
                                  "frames": a.frames, "step_d": a.step_d, "seed": a.seed}))
    return out



def analyse(run: Path, a: argparse.Namespace) -> dict:
    """The pipeline up to the stress step (fluctuations included) on one run; per-ring
    v/V and the scalars with their errors (cached in ``rate_record.json``)."""
    import granlab
    from granlab.plugins.twin.paperset import wall_figures

    rec_path = run / "rate_record.json"
    if rec_path.exists():
        return json.loads(rec_path.read_text())
    t0 = time.process_time()
    contacts = noisy_contacts(run, a.force_rel, a.force_floor, a.seed + 7)
    cfg = {"experiments": [{"name": "twin", "path": str(truth_experiment(run, contacts))}],
           "models": []}
    shutil.rmtree(run / "bench_run", ignore_errors=True)
    res = granlab.analyze(cfg, run / "bench_run", until="stress")
    truth = json.loads((run / "truth" / "truth.json").read_text())
    v_wall = float(truth["figures"]["v_slip_m_s"] / truth["figures"]["v_slip_over_v_wall"])
    vp = res.table("twin", "velocity_profile").sort_values("r")
    kin = res.results("twin").get("kinematics", {})
    fl = res.results("twin").get("fluctuations", {})
    rec = {"dr_d": (vp["dr"] / truth["cell"]["mean_diameter_m"]).tolist(),
           "v_over_V": (vp["v_theta"] / v_wall).tolist(),
           "v_sem_over_V": (vp["v_sem"] / v_wall).tolist(),
           "v_slip_over_V": kin.get("v_slip_m_s", np.nan) / v_wall,
           "v_slip_sem_over_V": kin.get("v_slip_sem_m_s", np.nan) / v_wall,
           "tau_v_frames": kin.get("autocorrelation_time_frames"),
           "tau_v_slip_frames": kin.get("autocorrelation_time_frames_v_slip"),
           "analysis_cpu_s": time.process_time() - t0,
           "gen_cpu_s": json.loads((run / "rate_run.json").read_text())["cpu_s"],
           "figures": wall_figures(run)}
    for k in ("mae", "mae_sem", "mae_debiased", "mae_debiased_sem", "mae_sem_dof",
              "mae_sem_autocorrelation_time_frames"):
        rec[k] = fl.get(k)
    rec_path.write_text(json.dumps(rec, indent=1))
    return rec


def _f(x: float | None, nd: int = 3) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), nd)


#: rate-independent: at least these fractions of rings within 1 and 2 combined errors
#: (what equal flows give), and the MAE within 1
WITHIN1, WITHIN2 = 0.68, 0.95


def ring_counts(v1, e1, v2, e2) -> tuple[np.ndarray, dict]:
    """|v1 − v2| / √(e1² + e2²) per ring (NaN where undefined) and the counts of rings
    within 1 and 2 combined errors, of all rings and of the shear band (v/V ≥
    ``BAND_V`` at either drive)."""
    n = min(len(v1), len(v2))
    v1, e1, v2, e2 = (np.asarray(x, float)[:n] for x in (v1, e1, v2, e2))
    e = np.hypot(e1, e2)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(e > 0, np.abs(v1 - v2) / e, np.nan)
    ok = np.isfinite(z)
    band = ok & (np.maximum(v1, v2) >= BAND_V)
    return z, {"rings": int(ok.sum()), "within1": int((z[ok] < 1).sum()),
               "within2": int((z[ok] < 2).sum()), "band": int(band.sum()),
               "band1": int((z[band] < 1).sum()), "band2": int((z[band] < 2).sum())}


def rate_independent(counts: dict) -> bool:
    """The target: ≥ ``WITHIN1`` of the rings within 1 error, ≥ ``WITHIN2`` within 2, the
    MAE within 1 (``counts["z_mae"]``)."""
    return bool(counts["within1"] >= WITHIN1 * counts["rings"]
                and counts["within2"] >= WITHIN2 * counts["rings"] and counts["z_mae"] < 1)


def compare(wall: str, full: dict, half: dict) -> tuple[dict, dict]:
    """The per-wall table and its counts of rings within 1 and 2 combined errors."""
    zs, counts = ring_counts(full["v_over_V"], full["v_sem_over_V"], half["v_over_V"],
                             half["v_sem_over_V"])
    rows = []
    for k, z in enumerate(zs):
        v1, v2 = full["v_over_V"][k], half["v_over_V"][k]
        e = float(np.hypot(full["v_sem_over_V"][k], half["v_sem_over_V"][k]))
        rows.append([f"ring {k + 1} (Δr {full['dr_d'][k]:.2f} d)", _f(v1), _f(v2),
                     _f(v1 - v2), _f(e), _f(z, 2)])

    def scalar(name: str, key: str, sem: str | None, nd: int = 4) -> list:
        v1, v2 = full[key], half[key]
        if sem is None:
            return [name, _f(v1, nd), _f(v2, nd), _f(v1 - v2, nd), None, None]
        e = float(np.hypot(full[sem], half[sem]))
        return [name, _f(v1, nd), _f(v2, nd), _f(v1 - v2, nd), _f(e, nd),
                _f(abs(v1 - v2) / e, 2)]

    rows += [scalar("v_slip / V", "v_slip_over_V", "v_slip_sem_over_V"),
             scalar("MAE", "mae", "mae_sem"),
             scalar("MAE debiased", "mae_debiased", "mae_debiased_sem")]
    ff, fh = full["figures"], half["figures"]
    rows += [["I at the inner wall (truth, measured)", _f(ff["inertial_number_inner_measured"],
                                                          5),
              _f(fh["inertial_number_inner_measured"], 5), None, None, None],
             ["P on the outer wall (N/m, truth)", _f(ff["outer_pressure_n_per_m"]),
              _f(fh["outer_pressure_n_per_m"]), None, None, None],
             ["CPU s (DEM + render / analysis)",
              f"{full['gen_cpu_s']:.0f} / {full['analysis_cpu_s']:.0f}",
              f"{half['gen_cpu_s']:.0f} / {half['analysis_cpu_s']:.0f}", None, None, None]]
    z_mae = abs(full["mae"] - half["mae"]) / np.hypot(full["mae_sem"], half["mae_sem"])
    counts.update(z_mae=float(z_mae), z_slip=float(
        abs(full["v_slip_over_V"] - half["v_slip_over_V"]) / np.hypot(
            full["v_slip_sem_over_V"], half["v_slip_sem_over_V"])))
    note = (f"Twin-only. Wall {wall}, paper set, seed/settling as in the command; "
            f"|diff|/error = |full − half| / sqrt(sem_full² + sem_half²), the pipeline's "
            f"block errors (v: per ring, τ_v median {full['tau_v_frames']:.1f} / "
            f"{half['tau_v_frames']:.1f} frames; MAE: dof {full['mae_sem_dof']:.1f} / "
            f"{half['mae_sem_dof']:.1f}). Rings within 1 combined error: {counts['within1']} "
            f"of {counts['rings']}, within 2: {counts['within2']}; of the "
            f"{counts['band']} rings of the "
            f"band (v/V >= {BAND_V} at either drive): {counts['band1']} and "
            f"{counts['band2']}; |Δ|/error of v_slip {counts['z_slip']:.2f}. Equal drives "
            f"would put 68 % of rings within 1 error and 95 % within 2 (the target). "
            f"V = the inner wall's "
            f"speed of each run (times of the half-drive run are in the paper's drive).")
    tab = table(f"{wall}: drive 1.1 cm/s (the paper's) against 0.55 cm/s",
                ["quantity", "1.1 cm/s", "0.55 cm/s", "difference", "combined error",
                 "|diff| / error"], rows, note)
    return tab, counts


def summarise(data: Path, walls: list[str], a: argparse.Namespace) -> None:
    tables, targets = [], []
    for wall in walls:
        recs = [analyse(run_dir(data, wall, d), a) for d in DRIVES_M_S]
        tab, c = compare(wall, *recs)
        tables.append(tab)
        targets.append(target(
            f"{wall}: v/V per ring and MAE at half the drive",
            "≥ 68 % / 95 % of rings within 1 / 2 errors, MAE within 1",
            f"{c['within1']}/{c['rings']}, {c['within2']}/{c['rings']}; MAE "
            f"{c['z_mae']:.2f}", rate_independent(c)))
    cmd = ("python benchmarks/bench_paper_rate.py --walls " + " ".join(walls)
           + f" --frames {a.frames} --step-d {a.step_d} --settle-d {a.settle_d}"
           + f" --seed {a.seed}")
    write_result("paper_rate", "Paper set at half the drive (twin-only)", cmd, tables,
                 data="twin (granlab-generated DEM runs, truth tables + rendered frames)",
                 targets=targets)


def run_arguments(doc: str, walls: list[str]) -> argparse.ArgumentParser:
    """The options of a paper-set run shared by this script and bench_paper_six.py."""
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("--walls", nargs="+", default=walls)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--step-d", type=float, default=0.1)
    ap.add_argument("--settle-d", type=float, default=4.0)
    ap.add_argument("--force-rel", type=float, default=0.05)
    ap.add_argument("--force-floor", type=float, default=1e-4)
    ap.add_argument("--data", default="paper_rate_data")
    ap.add_argument("--basal-mu", type=float, default=None,
                    help="basal friction coefficient of the DEM (default: the paper set's "
                    "0.2); runs with another value need their own --data folder")
    return ap


def main() -> None:
    ap = run_arguments(__doc__, ["SI"])
    ap.add_argument("--only", default=None,
                    help="WALL:DRIVE: generate and analyse one run, write no summary")
    a = ap.parse_args()
    data = Path(a.data).resolve()
    if a.only:
        wall, drive = a.only.split(":")
        analyse(generate(data, wall, float(drive), a), a)
        return
    for wall in a.walls:
        for d in DRIVES_M_S:
            analyse(generate(data, wall, d, a), a)
    summarise(data, a.walls, a)
    print((ROOT / "benchmarks" / "results" / "paper_rate.json").read_text())


if __name__ == "__main__":
    main()
