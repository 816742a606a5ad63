"""Leave-one-wall-out slip of a fitted slip predictor, and Spearman's ρ with a
bootstrap interval: the statistics shared by the slip step and its comparison of
predictors (:mod:`granlab.core.slip.compare`)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd


def _loo_slip(predictor, table: pd.DataFrame) -> pd.DataFrame:
    """Each experiment's slip from the predictor fitted without it: without every
    experiment of its ``wall`` group when the table has that column (the packings of
    one wall left out together), else without that experiment alone."""
    parts = []
    groups = table["wall"].to_numpy() if "wall" in table else np.arange(len(table))
    for i in range(len(table)):
        train = table[groups != groups[i]]
        fitted = predictor.fit(train.reset_index(drop=True))
        pred = predictor.predict(fitted, table.iloc[[i]].reset_index(drop=True))
        pred = pred.assign(loo_form=fitted.get("form", ""))
        parts.append(pred)
    out = pd.concat(parts, ignore_index=True)
    return out.rename(columns={"v_slip_pred": "v_slip_loo", "v_slip_lo": "v_slip_loo_lo",
                               "v_slip_hi": "v_slip_loo_hi", "clipped": "loo_clipped",
                               "identified": "loo_identified"})


def rank_correlation(x: np.ndarray, y: np.ndarray, n_boot: int = 2000, level: float = 0.95,
                     seed: int = 0, groups: Any = None) -> dict[str, Any]:
    """Spearman's ρ of x and y and a percentile bootstrap interval: walls resampled with
    replacement, resamples with a constant column skipped. With ``groups`` (the wall of
    each point, e.g. the slip table's ``wall``) that has repeats, whole walls are
    resampled with all their runs (a cluster bootstrap: several packings of one wall are
    not independent walls); ``n_walls`` is then reported beside ``n``."""
    from scipy.stats import spearmanr

    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    g = None if groups is None else np.asarray(groups)[ok]
    if x.size < 3 or not (np.ptp(x) > 0 and np.ptp(y) > 0):  # no ranks to correlate
        return {"rho": None, "ci": None, "n": int(x.size)}
    rho = float(spearmanr(x, y).statistic)
    rng = np.random.default_rng(seed)
    if repeated(g):
        return {"rho": rho, **_cluster_interval(x, y, g, n_boot, level, rng)}
    idx = rng.integers(0, x.size, (n_boot, x.size))
    reps = _row_spearman(x[idx], y[idx])
    reps = reps[np.isfinite(reps)]  # resamples with a constant column
    q = 100 * np.array([(1 - level) / 2, (1 + level) / 2])
    ci = [float(v) for v in np.percentile(reps, q)] if len(reps) > 10 else None
    return {"rho": rho, "ci": ci, "n": int(x.size), "level": level}


def repeated(groups: Any) -> bool:
    """True when some group (wall) holds more than one value: the case for
    :func:`cluster_resamples`."""
    return groups is not None and np.unique(groups).size < len(groups)


def cluster_resamples(groups: np.ndarray, n_boot: int, rng: np.random.Generator
                      ) -> tuple[list[np.ndarray], int]:
    """Bootstrap resamples of whole groups: ``n_boot`` index arrays, each the members
    of as many groups as there are, drawn with replacement; and the number of groups."""
    members = [np.flatnonzero(groups == w) for w in np.unique(groups)]
    picks = rng.integers(0, len(members), (n_boot, len(members)))
    return [np.concatenate([members[k] for k in row]) for row in picks], len(members)


def _cluster_interval(x: np.ndarray, y: np.ndarray, groups: np.ndarray, n_boot: int,
                      level: float, rng: np.random.Generator) -> dict[str, Any]:
    """Percentile interval of Spearman's ρ over resamples of whole groups."""
    from scipy.stats import spearmanr

    draws, n_groups = cluster_resamples(groups, n_boot, rng)
    reps = [spearmanr(x[i], y[i]).statistic for i in draws
            if np.ptp(x[i]) > 0 and np.ptp(y[i]) > 0]
    q = 100 * np.array([(1 - level) / 2, (1 + level) / 2])
    ci = [float(v) for v in np.percentile(reps, q)] if len(reps) > 10 else None
    return {"ci": ci, "n": int(x.size), "n_walls": n_groups, "level": level,
            "resampled": "walls (all runs of a wall together)"}


def _row_spearman(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Spearman's ρ of each row pair of (m, n) arrays (average ranks for ties); NaN
    for a row with a constant column."""
    from scipy.stats import rankdata

    rx, ry = rankdata(x, axis=1), rankdata(y, axis=1)
    rx -= rx.mean(axis=1, keepdims=True)
    ry -= ry.mean(axis=1, keepdims=True)
    den = np.sqrt((rx**2).sum(axis=1) * (ry**2).sum(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, (rx * ry).sum(axis=1) / den, np.nan)
