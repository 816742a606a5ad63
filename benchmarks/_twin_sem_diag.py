"""Diagnostics of ``bench_twin_sem.py``: where the scatter between twin runs exceeds the
reported errors, and why an interval misses.

Plain functions on the benchmark's per-seed records (one dict per seed, see
``bench_twin_sem.analyse``); intervals are percentile bootstraps over seeds (a seed is
one independent packing, so resampling seeds keeps every ring's correlation with the
others).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

#: bootstrap replicates over seeds, and their generator's seed (fixed: the tables are
#: reproducible from the records)
N_BOOT = 2000
BOOT_SEED = 0
Z95 = 1.959964


def boot_index(n: int, reps: int = N_BOOT, seed: int = BOOT_SEED) -> np.ndarray:
    """(reps, n) seed indices drawn with replacement."""
    return np.random.default_rng(seed).integers(0, n, size=(reps, n))


def pooled_ratio(values: np.ndarray, sems: np.ndarray) -> float:
    """√(Σ_rings var over seeds / Σ_rings mean SEM²) for (seeds, rings) arrays."""
    return float(np.sqrt(np.var(values, axis=0, ddof=1).sum() / np.mean(sems**2, axis=0).sum()))


def ratio_with_interval(values: np.ndarray, sems: np.ndarray,
                        idx: np.ndarray) -> tuple[float, float, float]:
    """Pooled scatter / SEM and its 95 % bootstrap interval over seeds."""
    boots = [pooled_ratio(values[i], sems[i]) for i in idx]
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return pooled_ratio(values, sems), float(lo), float(hi)


def finite_rings(values: np.ndarray, sems: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rings (columns) finite in every seed."""
    ok = np.all(np.isfinite(values), axis=0) & np.all(np.isfinite(sems), axis=0)
    return values[:, ok], sems[:, ok]


def f_norm_profile(record: dict, data: Path) -> dict:
    """The record's F_norm profile (r, value, sem), read from the run's fluctuation
    profile when the record predates it."""
    prof = record["profiles"].get("F_norm")
    if prof is None:
        path = (data / f"seed_{record['seed']:04d}" / "bench_run" / "experiments" / "twin"
                / "fluctuation_profile.parquet")
        fp = pd.read_parquet(path).sort_values("r")
        prof = {"r": fp["r"].tolist(), "value": fp["F_norm"].tolist(),
                "sem": fp["F_norm_sem"].tolist()}
        record["profiles"]["F_norm"] = prof
    return prof


def between_rows(arrays: dict[str, tuple[np.ndarray, np.ndarray]]) -> list[list]:
    """[quantity, scatter / SEM, its 95 % interval, (scatter² − SEM²)/SEM², interval]:
    the variance of the runs' means beyond what their own errors give (a part that does
    not change during a run: the packing), over the mean SEM², pooled over rings."""
    rows = []
    for name, (v, s) in arrays.items():
        v, s = finite_rings(v, s)
        idx = boot_index(len(v))
        r, lo, hi = ratio_with_interval(v, s, idx)
        rows.append([name, round(r, 3), f"{lo:.2f}-{hi:.2f}", round(r**2 - 1, 2),
                     f"{lo**2 - 1:.2f} to {hi**2 - 1:.2f}"])
    return rows


def ring_rows(arrays: dict[str, tuple[np.ndarray, np.ndarray]], r_m: np.ndarray,
              outer_m: float, diameter_m: float) -> list[list]:
    """Per ring: r, distance from the outer wall in diameters, then per quantity the
    ring's scatter / SEM with its 95 % interval."""
    idx = boot_index(len(next(iter(arrays.values()))[0]))
    rows = []
    for k, r in enumerate(r_m):
        row = [round(float(r), 4), round(float((outer_m - r) / diameter_m), 2)]
        for v, s in arrays.values():
            ratio, lo, hi = ratio_with_interval(v[:, k:k + 1], s[:, k:k + 1], idx)
            row += [round(ratio, 2), f"{lo:.2f}-{hi:.2f}"]
        rows.append(row)
    return rows


def cell_scale(data: Path, seeds: list[int]) -> tuple[float, float]:
    """Mean outer-wall radius (m) of the runs and the mean disk diameter (m)."""
    outer, diam = [], 0.0
    for s in seeds:
        exp = yaml.safe_load((data / f"seed_{s:04d}" / "experiment.yaml").read_text())
        outer.append(exp["geometry"]["outer_radius_m"])
        p = exp["particles"]
        diam = float(np.dot(p["diameters_m"], p["fractions"]) / np.sum(p["fractions"]))
    return float(np.mean(outer)), diam


def skewness(x: np.ndarray) -> float:
    """Sample skewness (adjusted Fisher–Pearson)."""
    n, d = len(x), x - x.mean()
    g = np.mean(d**3) / np.mean(d**2) ** 1.5
    return float(g * np.sqrt(n * (n - 1)) / (n - 2))


def mae_rows(checks: list[tuple], ratio_of: Callable[[str], float]) -> list[list]:
    """What a coverage miss is, per (estimator, truth) check of ``bench_twin_sem``:
    coverage as reported; with each SEM times the pooled scatter / SEM (the error's size
    put right on average); with the scatter across seeds as every seed's error (only the
    shape of the distribution left); on the log scale (ln value ± q SEM/value: an error
    proportional to the value); the mean signed (value − truth)/SEM (a bias); the
    values' skewness; the rank correlation of value and SEM."""
    from scipy.stats import spearmanr
    from scipy.stats import t as t_dist

    rows = []
    for name, kind, _cov, v, truth, s, _z, dof in checks:
        q = np.where(np.isfinite(dof), t_dist.ppf(0.975, np.where(np.isfinite(dof), dof, 1)),
                     Z95)
        dev = v - truth
        scale = ratio_of(name)
        rows.append([name, kind, round(float(np.mean(np.abs(dev) / s <= q)), 3),
                     round(float(np.mean(np.abs(dev) / (s * scale) <= q)), 3),
                     round(float(np.mean(np.abs(dev) / np.std(v, ddof=1) <= Z95)), 3),
                     round(float(np.mean(np.abs(np.log(v / truth)) / (s / v) <= q)), 3),
                     round(float(np.mean(dev / s)), 2), round(skewness(v), 2),
                     round(float(spearmanr(v, s).statistic), 2)])
    return rows
