"""Do the kinematics' standard errors match the scatter between independent runs?

A cheap kinematic twin (generated here, tables only, no images): disks in an annulus
move with a prescribed v(Δr) = V e^{-Δr/ξ} + v_s, multiplied by a collective
fluctuation 1 + a(t) shared by all disks (an Ornstein-Uhlenbeck process, correlation
time ``--tau-global`` frames: the intermittent flow that makes neighbouring frames
alike), plus each disk's own OU velocity fluctuation (``--tau-disk`` frames) and a slow
radial random walk. For each of ``--seeds`` independent runs the kinematics step
measures v, γ̇, δv² per ring and v_slip with their standard errors; the benchmark
compares the mean reported SEM with the standard deviation of the same quantity
across the runs (ratio = scatter / SEM, 1 is right), for the default replicate estimator
(``sem: blocks``) and the particle-speed scatter (``sem: samples``). Writes
``benchmarks/results/profile_sem.json``.

    python benchmarks/bench_profile_sem.py --seeds 16
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import t as student_t

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from granlab.core.experiment import Experiment  # noqa: E402
from granlab.core.kinematics.kernels import ring_profile  # noqa: E402
from granlab.core.kinematics.profile import KinematicsOptions, velocity_profile  # noqa: E402

R_I, R_O, D, V, DT = 0.10, 0.20, 0.01, 0.01, 0.1
PX = 1e-4


def experiment() -> Experiment:
    return Experiment.model_validate({
        "name": "ou-twin",
        "geometry": {"kind": "annulus", "inner_radius_m": R_I, "outer_radius_m": R_O,
                     "centre_px": [0.0, 0.0]},
        "particles": {"diameters_m": [D], "density_kg_m3": 1060.0, "thickness_m": 0.006},
        "optics": {"pixel_size_m": PX},
        "timing": {"frame_interval_s": DT},
        "drive": {"inner_wall_speed_m_s": V},
        "frames": None,
    })


def _ou(rng, shape, tau: float, sigma: float) -> np.ndarray:
    """OU series along axis 0 with correlation time tau (frames), stationary std sigma."""
    phi = np.exp(-1.0 / tau)
    out = np.empty(shape)
    out[0] = sigma * rng.standard_normal(shape[1:])
    kick = sigma * np.sqrt(1 - phi**2)
    for t in range(1, shape[0]):
        out[t] = phi * out[t - 1] + kick * rng.standard_normal(shape[1:])
    return out


def true_speed(r: np.ndarray) -> np.ndarray:
    """The prescribed mean speed v(r), m/s (the twin's truth)."""
    return V * np.exp(-(np.asarray(r) - R_I) / (3 * D)) + 0.02 * V


def _true_rings(traj: pd.DataFrame, summ: dict) -> np.ndarray:
    """Truth per ring: the prescribed speed averaged over the ring's samples."""
    width = summ["ring_width_m"]
    edges = R_I + width * np.arange(int((R_O - R_I) / width + 1e-9) + 1)
    r = traj["r"].to_numpy()
    return ring_profile(r, true_speed(r), edges)["mean"]


def twin_trajectories(seed: int, frames: int, n_disks: int, tau_global: float,
                      tau_disk: float) -> pd.DataFrame:
    """The ``trajectories`` table of one twin run (cell frame, m and px)."""
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform((R_I + D / 2) ** 2, (R_O - D / 2) ** 2, n_disks))
    th = rng.uniform(0, 2 * np.pi, n_disks)
    glob = _ou(rng, (frames,), tau_global, 0.15)
    own = _ou(rng, (frames, n_disks), tau_disk, 1.0)
    rows_r, rows_t = np.empty((frames, n_disks)), np.empty((frames, n_disks))
    for t in range(frames):
        rows_r[t], rows_t[t] = r, th
        v_mean = true_speed(r)
        v = v_mean * (1 + glob[t]) + (0.2 * v_mean + 0.02 * V) * own[t]
        th = th + v * DT / r
        r = r + 0.02 * D * rng.standard_normal(n_disks)
        lo, hi = R_I + D / 2, R_O - D / 2
        r = np.where(r < lo, 2 * lo - r, np.where(r > hi, 2 * hi - r, r))
    x, y = rows_r * np.cos(rows_t), rows_r * np.sin(rows_t)
    frame = np.repeat(np.arange(frames), n_disks)
    return pd.DataFrame({
        "frame": frame, "particle": np.tile(np.arange(n_disks), frames),
        "x_px": x.ravel() / PX, "y_px": -y.ravel() / PX, "radius_px": np.full(x.size, D / 2 / PX),
        "x": x.ravel(), "y": y.ravel(), "r": rows_r.ravel(),
        "theta": np.mod(rows_t.ravel(), 2 * np.pi), "radius": np.full(x.size, D / 2),
        "size_class": 0, "score": 1.0,
    })


QUANTITIES = (("v_theta", "v_sem"), ("gamma_dot", "gamma_dot_sem"), ("dv2", "dv2_sem"))


def measure(seeds, frames, n_disks, tau_g, tau_d, sem: str):
    """Per seed: profile values and SEMs (arrays (S, B)), v_slip and its SEM (S,)."""
    exp = experiment()
    vals = {q: [] for q, _ in QUANTITIES}
    sems = {q: [] for q, _ in QUANTITIES}
    slip, slip_sem, info = [], [], []
    for s in seeds:
        traj = twin_trajectories(s, frames, n_disks, tau_g, tau_d)
        prof, summ = velocity_profile(traj, exp, KinematicsOptions(sem=sem))
        truth = _true_rings(traj, summ)[: len(prof)]
        last = np.flatnonzero(np.isfinite(prof["v_theta"].to_numpy()))[-3:]
        summ["v_slip_true"] = float(np.mean(truth[last]))
        summ["v_true"] = truth
        for q, e in QUANTITIES:
            vals[q].append(prof[q].to_numpy(float))
            if e in prof.columns:
                sems[q].append(prof[e].to_numpy(float))
            else:  # sem: samples has no dv2 error: the Gaussian formula of rheology
                n = prof["n"].to_numpy(float)
                sems[q].append(np.abs(prof["dv2"].to_numpy(float)) * np.sqrt(2 / (n - 1)))
        slip.append(summ["v_slip_m_s"])
        slip_sem.append(summ["v_slip_sem_m_s"])
        info.append({k: summ.get(k) for k in ("sem_window_frames", "sem_groups",
                                              "autocorrelation_time_frames", "v_slip_true",
                                              "v_true", "v_slip_sem_dof")})
    return ({q: np.array(v) for q, v in vals.items()},
            {q: np.array(v) for q, v in sems.items()}, np.array(slip), np.array(slip_sem),
            info)


def ratios(vals, sems, slip, slip_sem) -> dict[str, dict[str, float]]:
    """scatter/SEM: pooled over rings (√(Σ var_across / Σ mean SEM²)), per-ring median
    and range."""
    out = {}
    for q, _ in QUANTITIES:
        v, s = vals[q], sems[q]
        ok = np.all(np.isfinite(v), axis=0) & np.all(np.isfinite(s), axis=0)
        var = np.var(v[:, ok], axis=0, ddof=1)
        ms2 = np.mean(s[:, ok] ** 2, axis=0)
        per = np.sqrt(var / ms2)
        out[q] = {"pooled": float(np.sqrt(var.sum() / ms2.sum())),
                  "median": float(np.median(per)), "min": float(per.min()),
                  "max": float(per.max()), "rings": int(ok.sum())}
    out["v_slip"] = {"pooled": float(np.std(slip, ddof=1) / np.sqrt(np.mean(slip_sem**2))),
                     "median": float("nan"), "min": float("nan"), "max": float("nan"),
                     "rings": 1}
    return out


def coverage(vals, sems, slip, slip_sem, info) -> dict[str, float]:
    """Fraction of seeds (and seed x ring) whose nominal 95 % interval holds the truth:
    v_slip ± t₀.₉₇₅(dof) SEM with the dof the run records (as docs/uncertainties.md
    states the interval; ± 1.96 where none is recorded), and ± 1.96 SEM beside it."""
    z = 1.959964
    dof = np.array([i.get("v_slip_sem_dof") or np.nan for i in info], float)
    z_slip = np.where(np.isfinite(dof) & (dof > 0), student_t.ppf(0.975, dof), z)
    truth_slip = np.array([i["v_slip_true"] for i in info])
    v_true = np.array([i["v_true"] for i in info])
    v, s = vals["v_theta"], sems["v_theta"]
    ok = np.isfinite(v) & np.isfinite(s) & np.isfinite(v_true)
    off = np.abs(slip - truth_slip)
    return {"v_slip": float(np.mean(off <= z_slip * slip_sem)),
            "v_slip (±1.96)": float(np.mean(off <= z * slip_sem)),
            "v_theta": float(np.mean(np.abs(v - v_true)[ok] <= z * s[ok]))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=16)
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--disks", type=int, default=300)
    ap.add_argument("--tau-global", type=float, default=20.0)
    ap.add_argument("--tau-disk", type=float, default=5.0)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "profile_sem.json"))
    a = ap.parse_args()
    seeds = list(range(1000, 1000 + a.seeds))
    rows, targets, infos, cover_rows = [], [], None, []
    for sem in ("blocks", "samples"):
        vals, sems, slip, slip_sem, info = measure(seeds, a.frames, a.disks, a.tau_global,
                                                   a.tau_disk, sem)
        infos = info if sem == "blocks" else infos
        cov = coverage(vals, sems, slip, slip_sem, info)
        cover_rows += [[sem, q, round(c, 3)] for q, c in cov.items()]
        if sem == "blocks":
            targets.append({"what": f"v_slip: 95 % intervals cover the truth ({a.seeds} "
                                    "seeds)", "target": ">= 90 %",
                            "measured": f"{100 * cov['v_slip']:.0f} %",
                            "met": bool(cov["v_slip"] >= 0.9)})
        for q, r in ratios(vals, sems, slip, slip_sem).items():
            rows.append([sem, q, round(r["pooled"], 3), round(r["median"], 3),
                         round(r["min"], 3), round(r["max"], 3), r["rings"]])
            if sem == "blocks":
                targets.append({"what": f"{q}: scatter over {a.seeds} seeds / mean SEM",
                                "target": "0.75-1.25", "measured": f"{r['pooled']:.2f}",
                                "met": bool(0.75 <= r["pooled"] <= 1.25)})
    lengths = [i["sem_window_frames"] for i in infos]
    taus = [i["autocorrelation_time_frames"] for i in infos]
    result = {
        "benchmark": "profile_sem",
        "title": "Standard errors of the kinematic profiles against the scatter of "
                 "independent twin runs",
        "command": f"python benchmarks/bench_profile_sem.py --seeds {a.seeds} --frames "
                   f"{a.frames} --disks {a.disks} --tau-global {a.tau_global} "
                   f"--tau-disk {a.tau_disk}",
        "date": datetime.now(UTC).strftime("%Y-%m-%d"),
        "machine": f"{platform.machine()} build VM, {platform.system()}, Python "
                   f"{platform.python_version()}",
        "data": "twin (granlab-generated kinematic OU twin, tables only)",
        "tables": [{
            "title": f"scatter across {a.seeds} independent seeds / mean reported SEM",
            "columns": ["sem method", "quantity", "pooled ratio", "median ring ratio",
                        "min ring ratio", "max ring ratio", "rings"],
            "rows": rows,
            "notes": f"{a.frames} frames, {a.disks} disks, collective fluctuation 15 % with "
                     f"correlation time {a.tau_global} frames, own fluctuation correlation "
                     f"time {a.tau_disk} frames. Window bandwidth of v (frames, median over "
                     f"rings) chosen per run: median {np.median(lengths):.0f} (range "
                     f"{min(lengths):.0f}-{max(lengths):.0f}),"
                     f" autocorrelation time median {np.median(taus):.1f} frames. A ratio "
                     f"from {a.seeds} seeds is itself uncertain by about "
                     f"{100 / np.sqrt(2 * (a.seeds - 1)):.0f} % per ring.",
        }, {
            "title": "nominal 95 % intervals holding the twin's truth (v_slip: ± t(dof) "
                     "SEM; ± 1.96 SEM beside it and for v_theta)",
            "columns": ["sem method", "quantity", "coverage"],
            "rows": cover_rows,
            "notes": "Truth: the prescribed mean speed averaged over each ring's samples; "
                     "v_theta pooled over seeds and rings, v_slip over seeds.",
        }],
        "targets": targets,
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result["tables"], indent=1))


if __name__ == "__main__":
    main()
