"""Combine several runs of one wall: the ensemble mean of their profiles, with an error
that includes the variance between packings.

A run's standard errors (``*_sem``) hold the noise of its own frames: they are errors
*given its packing*. Parts of a profile that are fixed for a whole run (the disks
quenched in the wall's features, a ring's share of large disks) differ from packing to
packing and no single run sees them. Runs of the same wall with independent packings
do: their scatter beyond their own errors is the between-packing variance τ², and the
random-effects mean of the runs carries it in its error.

Estimator (per ring and column, over the k runs that have a finite value and error
s): by default each run counts once (``weights="equal"``): the mean of the runs, its
error their scatter sd/√k, and τ² = max(0, sd² − mean s²). With
``weights="random-effects"``: τ² by DerSimonian–Laird, max(0, (Q − (k − 1)) /
(Σw − Σw²/Σw)), Q = Σ w (x − x̄_w)², w = 1/s²; the mean with weights
w* = 1/(s² + τ²); its error Hartung–Knapp–Sidik–Jonkman's,
√(Σ w* (x − mean)² / ((k − 1) Σ w*)), never below √(1/Σw*). Either error has k − 1
degrees of freedom: a 95 % interval is ± t₀.₉₇₅(k − 1) errors. Equal weights are the
default because a run's error is itself estimated (uncertain by 20–30 % from 120
frames) and, for the MAE, grows with the value: inverse-variance weights favour the
runs whose error came out small, and pull the mean towards them.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from granlab.core.engine.results import Run
from granlab.core.engine.runstore import write_table
from granlab.core.errors import ConfigError, DataError

#: the profile tables combined (those every source has)
TABLES = ("velocity_profile", "stress_profile", "rheology_measured", "fluctuation_profile")
#: value columns whose error column is not ``<value>_sem``
SEM_OF = {"v_theta": "v_sem"}
#: scalars of ``results.json``: name -> (section, value key, error key)
SCALARS = {"v_slip_m_s": ("kinematics", "v_slip_m_s", "v_slip_sem_m_s"),
           "mae": ("fluctuations", "mae", "mae_sem"),
           "mae_debiased": ("fluctuations", "mae_debiased", "mae_debiased_sem")}
METHODS = {"equal": "equal weights, error sd/sqrt(k) of the runs' scatter, between-run "
                    "variance sd^2 - mean s^2; k - 1 degrees of freedom",
           "random-effects": "random-effects weights 1/(s^2 + tau^2) (DerSimonian-"
                             "Laird tau^2), Hartung-Knapp error not below 1/sqrt(sum w); "
                             "k - 1 degrees of freedom"}


@dataclass(frozen=True)
class RandomEffects:
    """Per-column random-effects combination of k runs (arrays of one shape).

    Attributes
    ----------
    mean : ensemble mean, units of the input.
    sem : its standard error, between-run variance included.
    sem_within : the error of the same mean if the runs differed only by their own
        noise (the error given these packings).
    between_sd : τ, the standard deviation between runs beyond their own errors.
    n_runs : k, runs with a finite value and a positive error.
    """

    mean: np.ndarray
    sem: np.ndarray
    sem_within: np.ndarray
    between_sd: np.ndarray
    n_runs: np.ndarray


def random_effects(values: np.ndarray, sems: np.ndarray,
                   weights: str = "equal") -> RandomEffects:
    """Ensemble mean over runs of each column, between-run variance included.

    Parameters
    ----------
    values : (k, m) array, one row per run (any units; NaN where a run has no value).
    sems : (k, m) array of the runs' standard errors, same units.
    weights : ``"equal"`` (each run once) or ``"random-effects"`` (1/(s² + τ²)).

    Returns
    -------
    RandomEffects
        (m,) arrays; NaN where fewer than two runs have a value and a positive error.
    """
    x = np.atleast_2d(np.asarray(values, float))
    s = np.atleast_2d(np.asarray(sems, float))
    if x.shape != s.shape:
        raise DataError(f"values {x.shape} and errors {s.shape} differ in shape")
    if weights not in METHODS:
        raise ConfigError(f"weights {weights!r}: expected one of {', '.join(METHODS)}",
                          field="weights")
    ok = np.isfinite(x) & np.isfinite(s) & (s > 0)
    k = ok.sum(axis=0)
    w = np.where(ok, 1.0 / np.where(ok, s, 1.0) ** 2, 0.0)
    xz = np.where(ok, x, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        sw = w.sum(axis=0)
        if weights == "equal":
            mean = xz.sum(axis=0) / k
            var = (np.where(ok, xz - mean, 0.0) ** 2).sum(axis=0) / (k - 1)
            s2 = (np.where(ok, s, 0.0) ** 2).sum(axis=0)
            tau2 = np.maximum(0.0, var - s2 / k)
            sem, within = np.sqrt(var / k), np.sqrt(s2) / k
        else:
            fixed = (w * xz).sum(axis=0) / sw
            q = (w * (xz - fixed) ** 2).sum(axis=0)
            c = sw - (w**2).sum(axis=0) / sw
            tau2 = np.maximum(0.0, (q - (k - 1)) / c)
            ws = np.where(ok, 1.0 / (np.where(ok, s, 1.0) ** 2 + tau2), 0.0)
            sws = ws.sum(axis=0)
            mean = (ws * xz).sum(axis=0) / sws
            hk = (ws * (xz - mean) ** 2).sum(axis=0) / ((k - 1) * sws)
            sem = np.sqrt(np.maximum(hk, 1.0 / sws))
            within = np.sqrt(1.0 / sw)
    bad = k < 2
    nan = np.full(mean.shape, np.nan)
    return RandomEffects(mean=np.where(bad, nan, mean), sem=np.where(bad, nan, sem),
                         sem_within=np.where(bad, nan, within),
                         between_sd=np.where(bad, nan, np.sqrt(tau2)), n_runs=k)


def _pairs(df: pd.DataFrame) -> list[tuple[str, str]]:
    """(value column, error column) pairs of a profile table."""
    out = []
    for col in df.columns:
        err = SEM_OF.get(col, f"{col}_sem")
        if err in df.columns and col not in ("dr", "r") and not col.endswith("_sem"):
            out.append((col, err))
    return out


def combine_tables(tables: Sequence[pd.DataFrame], weights: str = "equal") -> pd.DataFrame:
    """One profile table from the same table of several runs.

    Rows are matched by their distance from the inner wall (``dr``) on the ring spacing
    of the first table; per value column with an error column the output has the
    random-effects ``<col>``, ``<col>_sem`` (the error column's name kept),
    ``<col>_sem_within`` and ``<col>_between_sd``; ``n_runs`` counts the runs per row.
    """
    first = tables[0].sort_values("dr")
    step = float(np.median(np.diff(first["dr"].to_numpy(float)))) if len(first) > 1 else 1.0
    keyed = [t.assign(_ring=np.round(t["dr"].to_numpy(float) / step).astype(int))
             .drop_duplicates("_ring").set_index("_ring") for t in tables]
    rings = sorted(set().union(*(set(t.index) for t in keyed)))
    out = pd.DataFrame(index=pd.Index(rings, name="_ring"))
    out["dr"] = pd.concat([t["dr"] for t in keyed], axis=1).reindex(rings).mean(axis=1)
    if all("r" in t for t in keyed):
        out["r"] = pd.concat([t["r"] for t in keyed], axis=1).reindex(rings).mean(axis=1)
    out["n_runs"] = sum(t.index.to_series().reindex(rings).notna().astype(int) for t in keyed)
    for col, err in _pairs(first):
        if not all(col in t and err in t for t in keyed):
            continue
        v = np.array([t[col].reindex(rings).to_numpy(float) for t in keyed])
        s = np.array([t[err].reindex(rings).to_numpy(float) for t in keyed])
        re = random_effects(v, s, weights)
        out[col], out[err] = re.mean, re.sem
        out[f"{col}_sem_within"], out[f"{col}_between_sd"] = re.sem_within, re.between_sd
    return out.reset_index(drop=True)


def _sources(run_dirs: Sequence[str | Path], experiments: Sequence[str] | None) -> list:
    """(Run, experiment name) of every requested experiment of every run."""
    out = []
    for d in run_dirs:
        run = Run(d)
        names = list(experiments) if experiments else run.experiments
        have = [n for n in names if n in run.experiments]
        if experiments and not have:
            raise ConfigError(f"run {run.dir} has none of the experiments "
                              f"{', '.join(experiments)}; it has: "
                              f"{', '.join(run.experiments) or 'none'}", path=str(run.dir))
        out += [(run, n) for n in have]
    if len(out) < 2:
        raise ConfigError(f"combining needs at least two experiments of one wall; got "
                          f"{len(out)} from {len(run_dirs)} run(s)")
    return out


def _check_same_wall(sources: list) -> str:
    """The one outer wall of all sources (ConfigError naming them otherwise)."""
    walls = {}
    for run, name in sources:
        geo = run.experiment(name).geometry
        walls[f"{run.dir.name}/{name}"] = (geo.outer_wall, geo.inner_wall)
    if len(set(walls.values())) > 1:
        listed = "; ".join(f"{k}: {v[0]} (inner {v[1]})" for k, v in walls.items())
        raise ConfigError("runs of different walls cannot be combined into one "
                          f"ensemble: {listed}")
    return str(next(iter(walls.values()))[0])


def _scalars(sources: list, weights: str) -> dict[str, Any]:
    out = {}
    for name, (section, key, err) in SCALARS.items():
        res = [run.results(exp).get(section, {}) for run, exp in sources]
        v = np.array([[r.get(key, np.nan) if r.get(key) is not None else np.nan]
                      for r in res], float)
        s = np.array([[r.get(err, np.nan) if r.get(err) is not None else np.nan]
                      for r in res], float)
        re = random_effects(v, s, weights)
        if int(re.n_runs[0]) >= 2:
            out[name] = {"value": float(re.mean[0]), "sem": float(re.sem[0]),
                         "sem_within": float(re.sem_within[0]),
                         "between_sd": float(re.between_sd[0]),
                         "n_runs": int(re.n_runs[0]), "dof": int(re.n_runs[0]) - 1,
                         "runs": [float(x) for x in v[:, 0]]}
    return out


def combine_runs(run_dirs: Sequence[str | Path], experiments: Sequence[str] | None = None,
                 out: str | Path | None = None, weights: str = "equal") -> dict[str, Any]:
    """Ensemble profiles and scalars of several runs (or experiments) of one wall.

    Parameters
    ----------
    run_dirs : run directories written by ``granlab analyze``.
    experiments : experiment names to take from each run (default: all of each run's).
    out : when given, a folder for ``<table>.parquet`` per combined table and
        ``combined.json`` (scalars, sources, method).
    weights : ``"equal"`` (default) or ``"random-effects"``, see the module notes.

    Returns
    -------
    dict
        ``wall``, ``sources`` (``run/experiment``), ``method``, ``scalars`` (per scalar:
        value, sem, sem_within, between_sd, n_runs, dof, runs) and ``tables``
        (name -> DataFrame).
    """
    if weights not in METHODS:
        raise ConfigError(f"weights {weights!r}: expected one of {', '.join(METHODS)}",
                          field="weights")
    sources = _sources(run_dirs, experiments)
    wall = _check_same_wall(sources)
    tables = {}
    for name in TABLES:
        got = [run.table(exp, name) for run, exp in sources]
        if all(t is not None and "dr" in t for t in got):
            tables[name] = combine_tables(got, weights)
    result = {"wall": wall, "sources": [f"{r.dir}/{e}" for r, e in sources],
              "method": METHODS[weights], "scalars": _scalars(sources, weights),
              "tables": tables}
    if out is not None:
        folder = Path(out)
        folder.mkdir(parents=True, exist_ok=True)
        for name, df in tables.items():
            write_table(folder / f"{name}.parquet", df, {"combined": result["sources"],
                                                          "method": METHODS[weights]})
        doc = {k: v for k, v in result.items() if k != "tables"}
        doc["tables"] = sorted(tables)
        (folder / "combined.json").write_text(json.dumps(doc, indent=1))
    return result
