"""Do the reported standard errors of all eleven profiles match the scatter of twin runs?

Twin-only. Independent DEM twin runs of one wall (``--wall``, default S.I.) in the mini
cell (7 d gap), ``--frames`` frames at 0.2 d of inner-wall travel per frame, 20 px/d,
fringe constant 300 N/m (the demo's), one seed per run. Each run goes through
the real pipeline (``granlab.analyze(..., until="rheology")``, no model fit) from the
twin's truth tables:

- ``trajectories``: the truth particle table (``granlab-truth``; no detection, no
  tracking);
- ``contacts``: the truth contact forces with independent Gaussian errors of standard
  deviation ``--force-rel`` |f| + ``--force-floor`` N added to f_n and f_t, the same
  numbers written as ``f_n_sem``, ``f_t_sem`` (what a force solver reports), so the
  stress step's force-error draws have something to propagate;
- frames: the twin's rendered images (fluctuation stage, the demo's fit regions).

Per run it records, per ring, v, γ̇, δv² (kinematics), τ, P (weinhart coarse-grainer),
μ, I, θ (rheology), F (fluctuations) with their standard errors, and v_slip, MAE with
theirs, appending one JSON line per seed to ``--partial`` (a crash loses nothing; a
rerun skips the seeds already there). The summary compares, per profile, the scatter of
the value across seeds with the mean reported standard error (ratio = scatter / SEM,
pooled over rings: √(Σ var / Σ mean SEM²)), and the coverage of the nominal 95 %
intervals of v_slip and the MAE (± t₀.₉₇₅(dof) SEM, dof as each run records it; ± 1.96
SEM beside) against the ensemble value a run estimates, the mean
over the *other* seeds: for v_slip from the truth positions' displacements (the other
seeds' measured v_slip, since the trajectories are the truth table) and from the truth
table's instantaneous velocities in the same rings; for the MAE the other seeds' MAE (no
truth table holds an image MAE). ``--before`` adds the ratios and coverages of another
estimator's records of the same seeds (a ``--partial`` file written by the block
estimator) beside. Writes ``benchmarks/results/twin_sem.json``.

The noise-debiased MAE (``mae_debiased``) is checked the same way, and both MAEs also
against the MAE of the other seeds' mean profile (the wall's MAE without one run's
noise). A within-run table compares block means of each run's own per-frame
contributions (F_norm per ring, the MAE) with the reported errors. Diagnostic tables
(``_twin_sem_diag.py``): every ratio with a bootstrap interval over seeds and the
variance between packings, (scatter² − SEM²)/SEM²; F, F_norm, P and δv² ring by ring;
what each coverage miss is (error size, distribution shape, bias). ``--beside-first N``
shows the first N seeds' ratios and coverages beside. Tables of the output file that
carry their own ``command`` (another invocation, e.g. another wall) are kept.

    python benchmarks/bench_twin_sem.py --seeds 40 --frames 120 --data /tmp/twin_sem \
        --beside-first 20
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import _results as R  # noqa: E402
import _twin_sem_diag as D  # noqa: E402

#: profile name -> (table, value column, error column)
PROFILES = {
    "v": ("velocity_profile", "v_theta", "v_sem"),
    "gamma_dot": ("velocity_profile", "gamma_dot", "gamma_dot_sem"),
    "dv2": ("velocity_profile", "dv2", "dv2_sem"),
    "tau": ("rheology_measured", "tau", "tau_sem"),
    "P": ("rheology_measured", "pressure", "pressure_sem"),
    "mu": ("rheology_measured", "mu", "mu_sem"),
    "I": ("rheology_measured", "I", "I_sem"),
    "theta": ("rheology_measured", "theta_T", "theta_T_sem"),
    "F": ("fluctuation_profile", "F", "F_sem"),
}
SCALARS = {"v_slip": ("kinematics", "v_slip_m_s", "v_slip_sem_m_s", "v_slip_sem_dof"),
           "MAE": ("fluctuations", "mae", "mae_sem", "mae_sem_dof"),
           "MAE_debiased": ("fluctuations", "mae_debiased", "mae_debiased_sem",
                            "mae_sem_dof")}
#: autocorrelation times (frames, medians over rings) recorded per seed
KIN_KEYS = ("autocorrelation_time_frames", "autocorrelation_time_frames_gamma_dot",
            "autocorrelation_time_frames_dv2", "autocorrelation_time_frames_v_slip",
            "sem_window_frames", "sem_window_frames_v_slip", "sem_groups",
            "v_slip_sem_dof")
STRESS_KEYS = ("autocorrelation_time_frames", "autocorrelation_time_frames_pressure",
               "autocorrelation_time_frames_mu", "sem_window_frames",
               "sem_window_frames_pressure")
FLUCTUATIONS = {"fit_start_d": 2.0, "excess_from_outer_d": 2.5}  # the demo's regions
Z95 = D.Z95


def generate(out: Path, wall: str, frames: int, seed: int, wait_s: float = 0.0) -> Path:
    """One twin run (DEM, mini cell, 0.2 d per frame, 20 px/d, f_sigma 300 N/m);
    ``wait_s`` > 0: wait that long for another process to write it instead."""
    from granlab.plugins.twin import synth
    from granlab.plugins.twin.cell import make_cell
    from granlab.plugins.twin.synth import default_interval

    done = out / "truth" / "truth.json"  # the twin writes it last
    t0 = time.time()
    while wait_s > 0 and not done.exists() and time.time() - t0 < wait_s:
        time.sleep(10)
    if not done.exists():
        dt = default_interval(make_cell("mini", wall), 0.2)
        synth(out, wall=wall, cell="mini", frames=frames, interval_s=dt, mode="dem",
              seed=seed, px_per_d=20.0, render={"f_sigma_n_per_m": 300.0})
    return out


def noisy_contacts(run: Path, rel: float, floor_n: float, seed: int) -> Path:
    """Truth contacts with Gaussian force errors added and reported (f_n_sem, f_t_sem).

    Both sides of a contact get the same error draw (action-reaction kept)."""
    c = pd.read_parquet(run / "truth" / "contacts.parquet")
    rng = np.random.default_rng(seed)
    fn, ft = c["f_n"].to_numpy(float), c["f_t"].to_numpy(float)
    sn, st = rel * np.abs(fn) + floor_n, rel * np.abs(ft) + floor_n
    pair = np.minimum(c["i"].to_numpy(), np.where(c["j"] >= 0, c["j"], c["i"]))
    key = pd.MultiIndex.from_arrays([c["frame"], pair, np.maximum(c["i"], c["j"])])
    codes, _ = pd.factorize(key)
    en, et = rng.standard_normal(codes.max() + 1), rng.standard_normal(codes.max() + 1)
    fn, ft = fn + sn * en[codes], ft + st * et[codes]
    c = c.assign(f_n=fn, f_t=ft, f=np.hypot(fn, ft), alpha=np.arctan2(ft, fn),
                 f_n_sem=sn, f_t_sem=st)
    path = run / "bench_forces" / "truth" / "contacts.parquet"
    path.parent.mkdir(parents=True, exist_ok=True)
    c.to_parquet(path)
    return path


def truth_experiment(run: Path, contacts: Path) -> Path:
    """``run/experiment_bench.yaml``: the twin run's experiment with its truth particle
    table as the trajectories, ``contacts`` (a truth-contacts table) as the contacts and
    its rendered frames; returns the file."""
    exp = yaml.safe_load((run / "experiment.yaml").read_text())
    exp["tables"] = {
        "trajectories": {"path": "truth/particles.parquet", "format": "granlab-truth"},
        "contacts": {"path": str(contacts.relative_to(run)),
                     "format": "granlab-truth-contacts"}}
    exp["frames"] = {"path": "frames", "reader": "auto"}
    path = run / "experiment_bench.yaml"
    path.write_text(yaml.safe_dump(exp, sort_keys=False))
    return path


def analyse(run: Path, args: argparse.Namespace, seed: int) -> dict:
    """The pipeline on one twin run; per-ring profiles and scalars with their errors."""
    import granlab

    contacts = noisy_contacts(run, args.force_rel, args.force_floor, seed + 7)
    cfg = {"experiments": [{"name": "twin", "path": str(truth_experiment(run, contacts))}],
           "stages": {"fluctuations": {"options": dict(FLUCTUATIONS)}}, "models": []}
    shutil.rmtree(run / "bench_run", ignore_errors=True)  # no stale cached stages
    res = granlab.analyze(cfg, run / "bench_run", until="rheology")
    out: dict = {"seed": seed, "profiles": {}, "scalars": {}}
    for name, (table, col, err) in PROFILES.items():
        df = res.table("twin", table).sort_values("r")
        out["profiles"][name] = {"r": df["r"].tolist(), "value": df[col].tolist(),
                                 "sem": df[err].tolist() if err in df else None}
    results = res.results("twin")
    for name, (section, col, err, dof) in SCALARS.items():
        sec = results.get(section, {})
        out["scalars"][name] = {"value": sec.get(col), "sem": sec.get(err),
                                "dof": sec.get(dof)}
    kin, fl = results.get("kinematics", {}), results.get("fluctuations", {})
    out["blocks"] = {k: kin.get(k) for k in KIN_KEYS}
    out["blocks"]["mae_noise"] = fl.get("mae_noise")
    out["blocks"]["mae_sem_autocorrelation_time_frames"] = fl.get(
        "mae_sem_autocorrelation_time_frames")
    st = res.table("twin", "stress_profile")
    out["stress_blocks"] = {k: float(st[k].iloc[0]) if k in st else None for k in STRESS_KEYS}
    fp = res.table("twin", "fluctuation_profile")
    out["fluctuation_blocks"] = {k: float(fp[k].iloc[0]) if k in fp else None for k in (
        "sem_autocorrelation_time_frames", "sem_group_frames", "sem_groups_used")}
    out["stress_blocks"]["force_share"] = _force_share(st)
    out["mae_fit"] = {"deviations": fl.get("mae_deviations"),
                      "deviation_sem": fl.get("mae_deviation_sem")}
    out["series"] = _pseudo_series(fp, fl)
    truth = json.loads((run / "truth" / "truth.json").read_text())
    out["truth"] = {"v_slip_m_s": truth["figures"]["v_slip_m_s"],
                    "v_slip_rings_m_s": truth_slip(run, out["profiles"]["v"])}
    return out


def _pseudo_series(fp: pd.DataFrame, fl: dict) -> dict:
    """Time-ordered pseudo-value deviations (G − 1)(mean − replicate) of F_norm per ring
    and of the MAE (line refitted on each replicate): the per-frame contributions whose
    block means the within-run check compares with the reported errors."""
    cols = [c for c in fp.columns if c.startswith("F_norm_jk")]
    cols.sort(key=lambda c: int(c[len("F_norm_jk"):]))
    if len(cols) < 3 or not fl.get("inner_region_d"):
        return {}
    reps = fp.sort_values("dr")[cols].to_numpy(float).T
    x = np.sort(fp["dr"].to_numpy(float)) / fl["diameter_m"]
    (a, b), (c, e) = fl["inner_region_d"], fl["outer_region_d"]
    fit, exc = (x >= a) & (x <= b), (x >= c) & (x <= e)
    maes = np.array([np.mean(np.abs(r[exc] - np.polyval(np.polyfit(x[fit], r[fit], 1),
                                                        x[exc]))) for r in reps])
    g = len(reps)
    return {"F_norm": ((g - 1) * (reps.mean(axis=0) - reps)).tolist(),
            "F_norm_sem": fp.sort_values("dr")["F_norm_sem"].tolist(),
            "MAE": ((g - 1) * (maes.mean() - maes)).tolist()}


def slip_series(run: Path, v_profile: dict, slip_bins: int = 3) -> list[float]:
    """Pseudo-value deviations of v_slip per frame pair, in time order: the kinematics
    stage's delete-one-frame replicates (default options) of the mean of the
    ``slip_bins`` outermost finite rings of the measured profile."""
    from granlab.core.experiment import load_experiment
    from granlab.core.imaging.geometry import ring_edges
    from granlab.core.kinematics import autocorr as AC
    from granlab.core.kinematics.kernels import azimuthal_velocities, ring_block_replicates
    from granlab.core.kinematics.profile import KinematicsOptions

    exp = load_experiment(run / "experiment_bench.yaml")
    t = pd.read_parquet(run / "bench_run" / "experiments" / "twin" / "trajectories.parquet")
    opts = KinematicsOptions()
    r_mid, v, f0 = azimuthal_velocities(
        t["particle"].to_numpy(), t["frame"].to_numpy(), t["r"].to_numpy(),
        t["theta"].to_numpy(), opts.frame_step, exp.timing.frame_interval_s)
    geo = exp.geometry
    edges = ring_edges(geo.inner_radius_m, geo.outer_radius_m,
                       opts.ring_width_d * exp.mean_diameter_m)
    group, n_groups, _ = AC.frame_groups(f0, opts.sem_max_groups)
    mean = ring_block_replicates(r_mid, v * exp.drive_sign, edges, group, n_groups)["mean"]
    ok = np.flatnonzero(np.isfinite(np.asarray(v_profile["value"], float)))[-slip_bins:]
    slips = mean[:, ok].mean(axis=1)
    return ((n_groups - 1) * (slips.mean() - slips)).tolist()


def truth_slip(run: Path, v_profile: dict, slip_bins: int = 3) -> float:
    """The truth-table v_slip on the pipeline's own rings: mean tangential truth velocity
    (``truth/particles.parquet``) of the samples in the ``slip_bins`` outermost finite
    rings of the measured profile."""
    r_c = np.asarray(v_profile["r"], float)
    v = np.asarray(v_profile["value"], float)
    width = float(np.median(np.diff(r_c)))
    rings = np.flatnonzero(np.isfinite(v))[-slip_bins:]
    p = pd.read_parquet(run / "truth" / "particles.parquet")
    x, y = p["x"].to_numpy(float), p["y"].to_numpy(float)
    r = np.hypot(x, y)
    vt = (x * p["vy"].to_numpy(float) - y * p["vx"].to_numpy(float)) / r
    means = [vt[np.abs(r - r_c[k]) <= width / 2].mean() for k in rings]
    return float(np.mean(means))


def _force_share(st: pd.DataFrame) -> float | None:
    """Median share of the force-error variance in tau_sem² (None without the columns)."""
    if "tau_sem_forces" not in st.columns or "tau_sem" not in st.columns:
        return None
    with np.errstate(invalid="ignore", divide="ignore"):
        share = (st["tau_sem_forces"] / st["tau_sem"]) ** 2
    return float(np.nanmedian(share))


def ratio(values: np.ndarray, sems: np.ndarray) -> dict:
    """scatter/SEM pooled over rings finite in every seed (:func:`D.pooled_ratio`), and
    the per-ring range."""
    values, sems = D.finite_rings(values, sems)
    if not values.shape[1]:
        return {"pooled": float("nan"), "min": float("nan"), "max": float("nan"),
                "rings": 0}
    per = np.sqrt(np.var(values, axis=0, ddof=1) / np.mean(sems**2, axis=0))
    return {"pooled": D.pooled_ratio(values, sems), "min": float(per.min()),
            "max": float(per.max()), "rings": int(values.shape[1])}


def _stack(records: list[dict], name: str, key: str) -> np.ndarray:
    n = min(len(r["profiles"][name]["value"]) for r in records)
    rows = [np.asarray(r["profiles"][name][key] or [np.nan] * n, float)[:n] for r in records]
    return np.array(rows)


def coverage(values: np.ndarray, sems: np.ndarray, truth: np.ndarray,
             dof: np.ndarray | None = None) -> tuple[float, list]:
    """Fraction of seeds whose value ± q SEM holds the truth, q the Student-t 97.5 %
    quantile of each seed's recorded degrees of freedom (1.96 where none is recorded);
    |dev|/SEM per seed."""
    from scipy.stats import t as t_dist

    z = np.abs(values - truth) / sems
    nu = np.full(len(z), np.nan) if dof is None else np.asarray(dof, float)
    q = np.where(np.isfinite(nu), t_dist.ppf(0.975, np.where(np.isfinite(nu), nu, 1.0)), Z95)
    return float(np.mean(z <= q)), [round(float(x), 2) for x in z]


def _slip_truth(record: dict, args: argparse.Namespace) -> float:
    """The record's truth v_slip on the pipeline's rings (computed from the run's truth
    table when the record predates it)."""
    if "v_slip_rings_m_s" not in record["truth"]:
        run = Path(args.data).resolve() / f"seed_{record['seed']:04d}"
        record["truth"]["v_slip_rings_m_s"] = truth_slip(run, record["profiles"]["v"])
    return record["truth"]["v_slip_rings_m_s"]


def _mae_ensemble(records: list[dict]) -> np.ndarray | None:
    """Per seed, the MAE of the wall's ensemble-mean profile: the mean over the other
    seeds of each excess ring's deviation from its line (deviations are linear in the
    profile), noise-debiased with their error / √(n − 1); None without the deviations."""
    from granlab.core.fluctuations.debias import debiased_abs

    fits = [r.get("mae_fit") or {} for r in records]
    if not all(f.get("deviations") for f in fits):
        return None
    dev = np.array([f["deviations"] for f in fits], float)
    sem = np.array([f["deviation_sem"] for f in fits], float)
    n = len(records)
    out = []
    for i in range(n):
        o = np.arange(n) != i
        out.append(np.mean(debiased_abs(dev[o].mean(axis=0),
                                        np.sqrt((sem[o] ** 2).mean(axis=0) / (n - 1)))))
    return np.array(out)


#: block lengths (frames) of the within-run check
BLOCKS = (8, 15, 30, 40)


def _within_run(records: list[dict], args: argparse.Namespace) -> list[list]:
    """[quantity, √(block-means variance / mean SEM²) per block length]: the variance of
    a run's time mean measured from block means of its own pseudo-value series (pooled
    over seeds, and over rings for F_norm) against the reported error."""
    series = [r.get("series") or {} for r in records]
    if not all(s.get("MAE") for s in series):
        return []
    for r, s in zip(records, series):
        if "v_slip" not in s:
            run = Path(args.data).resolve() / f"seed_{r['seed']:04d}"
            s["v_slip"] = slip_series(run, r["profiles"]["v"])
    rows = []
    for name, sem_of in (("F_norm", lambda r, s: np.asarray(s["F_norm_sem"], float)),
                         ("MAE", lambda r, s: np.asarray([r["scalars"]["MAE"]["sem"]])),
                         ("v_slip",
                          lambda r, s: np.asarray([r["scalars"]["v_slip"]["sem"]]))):
        num = {b: 0.0 for b in BLOCKS}
        den = 0.0
        for r, s in zip(records, series):
            x = np.asarray(s[name], float).reshape(len(s[name]), -1)
            x = x - x.mean(axis=0)
            den += float(np.sum(sem_of(r, s) ** 2))
            for b in BLOCKS:
                nb = len(x) // b
                m = x[: nb * b].reshape(nb, b, -1).mean(axis=1)
                num[b] += float(np.sum(m**2) / (nb - 1) / nb)
        rows.append([name] + [round(float(np.sqrt(num[b] / den)), 2) for b in BLOCKS])
    return rows


def _leave_one_out(x: np.ndarray) -> np.ndarray:
    return (x.sum() - x) / (len(x) - 1)


def _ratios(records: list[dict]) -> list[list]:
    """[profile, pooled ratio, min ring ratio, max ring ratio, rings] per profile."""
    rows = []
    for name in PROFILES:
        r = ratio(_stack(records, name, "value"), _stack(records, name, "sem"))
        rows.append([name, round(r["pooled"], 3), round(r["min"], 3), round(r["max"], 3),
                     r["rings"]])
    for name in SCALARS:
        v, s = _scalar(records, name)
        rows.append([name, round(float(np.std(v, ddof=1) / np.sqrt(np.mean(s**2))), 3),
                     None, None, 1])
    return rows


def _scalar(records: list[dict], name: str) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([r["scalars"][name]["value"] for r in records], float),
            np.array([r["scalars"][name]["sem"] for r in records], float))


def _dof(records: list[dict], name: str) -> np.ndarray:
    """Each seed's recorded degrees of freedom of the SEM (NaN where none)."""
    return np.array([r["scalars"][name].get("dof") or np.nan for r in records], float)


def _coverages(records: list[dict], args: argparse.Namespace) -> list[tuple]:
    """(quantity, truth kind, coverage, value, truth, sem, |dev|/sem, dof) per check."""
    out = []
    ensemble = _mae_ensemble(records)
    for name in SCALARS:
        v, s = _scalar(records, name)
        if not np.all(np.isfinite(v) & np.isfinite(s)):
            continue
        truths = {"displacements" if name == "v_slip" else "other seeds": _leave_one_out(v)}
        if name == "v_slip":
            truths["instantaneous velocities"] = _leave_one_out(
                np.array([_slip_truth(r, args) for r in records]))
        elif ensemble is not None:
            truths["ensemble profile"] = ensemble
        for kind, truth in truths.items():
            cov, z = coverage(v, s, truth, _dof(records, name))
            out.append((name, kind, cov, v, truth, s, z, _dof(records, name)))
    return out


#: per-seed record keys of each profile's autocorrelation time (frames)
TAU_KEYS = {"v": ("blocks", "autocorrelation_time_frames"),
            "gamma_dot": ("blocks", "autocorrelation_time_frames_gamma_dot"),
            "dv2": ("blocks", "autocorrelation_time_frames_dv2"),
            "v_slip": ("blocks", "autocorrelation_time_frames_v_slip"),
            "tau": ("stress_blocks", "autocorrelation_time_frames"),
            "P": ("stress_blocks", "autocorrelation_time_frames_pressure"),
            "mu": ("stress_blocks", "autocorrelation_time_frames_mu"),
            "F": ("fluctuation_blocks", "sem_autocorrelation_time_frames")}


def _tau_rows(records: list[dict]) -> list[list]:
    rows = []
    for name, (sec, key) in TAU_KEYS.items():
        t = np.array([(r.get(sec) or {}).get(key) or np.nan for r in records], float)
        if np.isfinite(t).any():
            rows.append([name, round(float(np.nanmedian(t)), 2),
                         round(float(np.nanmin(t)), 2), round(float(np.nanmax(t)), 2)])
    return rows


def _beside(args: argparse.Namespace,
            beside: tuple[str, list[dict]] | None) -> tuple[dict, dict]:
    """Ratios and coverages of the ``beside`` records, by profile and by check."""
    if not beside:
        return {}, {}
    return ({r[0]: r[1] for r in _ratios(beside[1])},
            {(c[0], c[1]): c[2] for c in _coverages(beside[1], args)})


def _targets(rows: list[list], covs: list[tuple], n: int) -> list[dict]:
    targets = []
    for name in dict.fromkeys(c[0] for c in covs):
        mine = [(c[1], c[2]) for c in covs if c[0] == name]
        targets.append({"what": f"{name}: 95 % intervals cover the truth ("
                                + " / ".join(k for k, _ in mine) + ")",
                        "target": ">= 90 %",
                        "measured": " / ".join(f"{100 * c:.0f} %" for _, c in mine),
                        "met": all(c >= 0.9 for _, c in mine)})
    ok = [0.75 <= row[1] <= 1.25 for row in rows]
    targets.append({"what": f"scatter over {n} seeds / mean SEM, every profile",
                    "target": "0.75-1.25",
                    "measured": ", ".join(f"{row[0]} {row[1]:.2f}" for row in rows)
                    + f" ({sum(ok)} of {len(ok)} within)", "met": all(ok)})
    return targets


def summarise(records: list[dict], args: argparse.Namespace,
              beside: tuple[str, list[dict]] | None = None,
              beside_note: str = "") -> dict:
    """The results document; ``beside`` = (label, records): another set's ratios and
    coverages in columns "…, label" (``beside_note`` says what it is)."""
    rows, covs = _ratios(records), _coverages(records, args)
    old, old_cov = _beside(args, beside)
    for row in rows:
        if beside:
            row.append(old.get(row[0]))
    cover_rows = []
    for name, kind, cov, v, truth, s, z, _ in covs:
        cover_rows.append([name, kind, round(cov, 3), round(float(np.mean(
                              np.asarray(z) <= Z95)), 3)]
                          + ([old_cov.get((name, kind))] if beside else [])
                          + [float(np.mean(v)), float(np.mean(truth)), float(np.mean(s)),
                             float(np.std(v, ddof=1)), z])
    targets = _targets(rows, covs, len(records))
    seeds = [r["seed"] for r in records]
    label = beside[0] if beside else ""
    prev = f" '{label}': {beside_note}." if beside else ""
    return {
        "benchmark": "twin_sem",
        "title": "Standard errors of all profiles against the scatter of independent "
                 "twin runs (twin-only)",
        "command": f"python benchmarks/bench_twin_sem.py --seeds {args.seeds} --frames "
                   f"{args.frames} --wall {args.wall} --force-rel {args.force_rel} "
                   f"--force-floor {args.force_floor}"
                   + (" --before RECORDS.jsonl" if args.before else "")
                   + (f" --beside-first {args.beside_first}" if args.beside_first else ""),
        "date": datetime.now(UTC).strftime("%Y-%m-%d"),
        "machine": f"{platform.machine()} build VM, {platform.system()}, Python "
                   f"{platform.python_version()}",
        "data": "twin (granlab-generated DEM runs, truth tables + rendered frames)",
        "tables": [{
            "title": f"scatter across {len(records)} independent seeds / mean reported SEM",
            "columns": ["profile", "pooled ratio", "min ring ratio", "max ring ratio",
                        "rings"] + ([f"pooled ratio, {label}"] if beside else []),
            "rows": rows,
            "notes": f"DEM twin, wall {args.wall}, mini cell, {args.frames} frames at "
                     f"0.2 d, seeds {min(seeds)}-{max(seeds)}; trajectories = truth "
                     f"particles; contacts = truth forces + N(0, ({args.force_rel}|f| + "
                     f"{args.force_floor} N)²) errors, reported as f_n_sem/f_t_sem. "
                     f"Errors: delete-one-frame replicates, each profile's and ring's own "
                     f"integrated autocorrelation time (flat-top window, automatic "
                     f"bandwidth); v_slip's from the slip rings' series together, the "
                     f"MAEs' from the excess rings' series together (initial monotone "
                     f"sequence). A ratio from {len(records)} seeds is uncertain by about "
                     f"{100 / np.sqrt(2 * (len(records) - 1)):.0f} %." + prev,
        }, {
            "title": "nominal 95 % intervals (± t₀.₉₇₅(dof) SEM) holding the truth",
            "columns": ["quantity", "truth from", "coverage", "coverage, ±1.96 SEM"]
                       + ([f"coverage, {label}"] if beside else [])
                       + ["mean value", "mean truth", "mean SEM", "scatter",
                          "|value - truth|/SEM per seed"],
            "rows": cover_rows,
            "notes": "Intervals ± t SEM, t the Student-t 97.5 % quantile of the degrees "
                     "of freedom each run records with its error (v_slip_sem_dof, "
                     "mae_sem_dof; 1.96 for records without). "
                     "The truth is the ensemble value one run estimates, from the other "
                     "seeds. v_slip from displacements: the truth positions' "
                     "frame-to-frame displacements in the pipeline's 3 outermost rings "
                     "(the trajectories are the truth table, so this is the other seeds' "
                     "measured v_slip); from instantaneous velocities: the tangential "
                     "truth velocity (vx, vy of truth/particles.parquet) in the same "
                     "rings. No truth table holds an image MAE. MAE and MAE_debiased "
                     "(noise-debiased, mae_debiased) from other seeds: the mean of the "
                     "other seeds' values of the same estimator (tests the error bar's "
                     "size, not a bias); from the ensemble profile: the MAE of the other "
                     "seeds' mean F_norm profile (their mean deviations from the line, "
                     "debiased for their remaining noise), the wall's MAE without the "
                     "noise of one run (tests bias and size).",
        }, {
            "title": "within-run check: √(block-means variance / mean reported SEM²)",
            "columns": ["quantity"] + [f"blocks of {b} frames" for b in BLOCKS],
            "rows": _within_run(records, args),
            "notes": "The variance of each run's time mean measured from the block means "
                     "of its own per-frame contributions (pseudo-values of the "
                     "delete-one-frame replicates), pooled over seeds (and rings for "
                     "F_norm; v_slip: the mean of the 3 outermost rings per frame pair), "
                     "over the mean reported SEM²; 1 when the reported error "
                     "sees all of the run's own correlation. Uncertain by about 10-15 % "
                     "(blocks of 30-40 frames: 3-4 blocks per run).",
        }, {
            "title": "integrated autocorrelation time per profile (frames)",
            "columns": ["profile", "median over seeds", "min", "max"],
            "rows": _tau_rows(records),
            "notes": "Medians over rings of each seed's τ_eff (SEM² = σ̂² τ_eff / T).",
        }] + _diagnostic_tables(records, args, covs, rows),
        "targets": targets,
    }


def _diagnostic_tables(records: list[dict], args: argparse.Namespace, covs: list[tuple],
                       rows: list[list]) -> list[dict]:
    """Tables that say where the scatter between runs exceeds the errors (a part of the
    packing), and what each coverage miss is."""
    data = Path(args.data).resolve()
    arrays = {name: (_stack(records, name, "value"), _stack(records, name, "sem"))
              for name in PROFILES}
    norm = [D.f_norm_profile(r, data) for r in records]
    arrays["F_norm"] = (np.array([p["value"] for p in norm], float),
                        np.array([p["sem"] for p in norm], float))
    for name in SCALARS:
        v, s = _scalar(records, name)
        arrays[name] = (v[:, None], s[:, None])
    outer_m, d_m = D.cell_scale(data, [r["seed"] for r in records])
    ring = {k: arrays[k] for k in ("F", "F_norm")}
    stress = {k: arrays[k] for k in ("P", "dv2")}
    ratio = {row[0]: row[1] for row in rows}
    n = len(records)
    return [{
        "title": "scatter / SEM with 95 % intervals, and the variance between packings",
        "columns": ["quantity", "scatter / SEM", "95 % interval",
                    "(scatter² − SEM²) / SEM²", "95 % interval"],
        "rows": D.between_rows(arrays),
        "notes": f"Percentile bootstrap over the {n} seeds ({D.N_BOOT} draws), pooled "
                 "over rings. The fourth column is the variance of the runs' means "
                 "beyond their own errors (a part that does not change during a run), "
                 "in units of the mean SEM²; 0 when the errors hold all the scatter.",
    }, {
        "title": "F and F_norm per ring: scatter / SEM",
        "columns": ["r (m)", "from outer wall (d)", "F", "95 % interval", "F_norm",
                    "95 % interval"],
        "rows": D.ring_rows(ring, np.asarray(records[0]["profiles"]["F"]["r"], float),
                            outer_m, d_m),
        "notes": f"Bootstrap over seeds; distance to the runs' mean outer-wall radius in "
                 f"mean diameters ({d_m * 1e3:.0f} mm).",
    }, {
        "title": "P and δv² per ring: scatter / SEM",
        "columns": ["r (m)", "from outer wall (d)", "P", "95 % interval", "dv2",
                    "95 % interval"],
        "rows": D.ring_rows(stress, np.asarray(records[0]["profiles"]["P"]["r"], float),
                            outer_m, d_m),
        "notes": "As above, on the rings of the kinematics and the coarse-grainer.",
    }, {
        "title": "what a coverage miss is",
        "columns": ["quantity", "truth from", "coverage", "SEM × pooled ratio",
                    "scatter as error", "on ln", "mean (value − truth)/SEM", "skewness",
                    "rank corr(value, SEM)"],
        "rows": D.mae_rows(covs, lambda name: ratio[name]),
        "notes": "Coverage with each run's SEM, with its SEM times the pooled scatter / "
                 "SEM (error size put right), and with the scatter across seeds as "
                 "every run's error (± 1.96; only the distribution's shape left), and "
                 "on the log scale (ln value ± t SEM/value).",
    }]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--first-seed", type=int, default=3000)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--wall", default="SI")
    ap.add_argument("--force-rel", type=float, default=0.05)
    ap.add_argument("--force-floor", type=float, default=0.005)
    ap.add_argument("--data", default="twin_sem_data", help="twin runs are written here")
    ap.add_argument("--partial", default=None, help="JSON lines, one per seed")
    ap.add_argument("--seed-order", type=int, nargs="*", default=None,
                    help="analyse these seeds in this order (a second process can share "
                         "the work with its own --partial)")
    ap.add_argument("--wait", type=float, default=0.0,
                    help="seconds to wait for a run another process generates")
    ap.add_argument("--reanalyse", action="store_true", help="ignore --partial records "
                    "(they are moved aside to <file>.<time>.bak)")
    ap.add_argument("--before", default=None,
                    help="JSON lines of records of the same seeds from another estimator "
                         "(a --partial file of the block estimator), shown beside")
    ap.add_argument("--before-label", default="the same errors with v_slip's and the "
                    "MAEs' correlation from their own series (flat-top window) and "
                    "± 1.96 SEM intervals", help="what the --before records used")
    ap.add_argument("--beside-first", type=int, default=0,
                    help="show the ratios and coverages of the first N seeds beside")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "twin_sem.json"))
    a = ap.parse_args()
    data = Path(a.data).resolve()
    partial = Path(a.partial or data / "records.jsonl")
    if a.reanalyse and partial.exists():  # the old records are kept beside, not deleted
        kept = partial.with_name(f"{partial.name}.{time.strftime('%Y%m%dT%H%M%S')}.bak")
        partial.rename(kept)
        print(f"--reanalyse: earlier records moved to {kept}", flush=True)
    done = {} if not partial.exists() else {
        r["seed"]: r for r in map(json.loads, partial.read_text().splitlines())}
    order = a.seed_order or list(range(a.first_seed, a.first_seed + a.seeds))
    for s in order:
        if s in done:
            continue
        t0 = time.time()
        rec = analyse(generate(data / f"seed_{s:04d}", a.wall, a.frames, s, a.wait), a, s)
        rec["wall_s"] = round(time.time() - t0, 1)
        done[s] = rec
        with partial.open("a") as fh:
            fh.write(json.dumps(rec) + "\n")
        print(f"seed {s}: {rec['wall_s']} s", flush=True)
    records = [done[s] for s in sorted(done) if a.first_seed <= s < a.first_seed + a.seeds]
    beside, note = None, ""
    if a.before:
        old = {r["seed"]: r for r in map(json.loads, Path(a.before).read_text().splitlines())}
        before = [old[r["seed"]] for r in records if r["seed"] in old]
        beside = ("before", before) if len(before) == len(records) else None
        note = f"{a.before_label}, on the same runs and force draws"
    elif a.beside_first:
        first = records[:a.beside_first]
        label = f"seeds {first[0]['seed']}-{first[-1]['seed']}"
        beside, note = (label, first), f"the first {len(first)} seeds alone"
    result = summarise(records, a, beside, note)
    out = Path(a.out)
    if out.exists():  # tables of other invocations (their own "command") are kept
        result["tables"] += [t for t in json.loads(out.read_text())["tables"]
                             if "command" in t]
    R.validate(result, str(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(R.dumps(result) + "\n")
    print(json.dumps(result["tables"], indent=1))


if __name__ == "__main__":
    main()
