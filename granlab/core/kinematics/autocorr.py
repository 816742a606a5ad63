"""Standard errors of time averages from the data's own autocorrelation (Γ-method).

Every time-averaged profile of a run (ring means of v, δv², stresses, F ...) is a
statistic θ of a time-ordered series of frames. Its standard error is measured in two
steps, the same for every profile:

1. **Influence series.** The statistic is recomputed with each group of consecutive
   frames left out in turn (delete-one-group jackknife, groups of one frame unless the
   run has more than ``max_groups`` frames). The deviations
   ``d_g = (G − 1)(θ̄ − θ_(g))`` are the jackknife pseudo-values minus their mean: for a
   mean they are the frames' own deviations, for any smooth statistic (a ratio, a
   standard deviation, a refitted line, a shear rate) its linearised per-frame
   contribution. A slow drift of the data shows in them, whatever the statistic.
2. **Integrated autocorrelation time with an automatic window.** The normalised
   autocorrelation ρ(l) of d, per column (ring) by default — rings next to a wall
   decorrelate at their own rate — or pooled over the columns, is summed with the
   flat-top (trapezoid) lag window of Politis & Romano (1995), λ = 1 up to M/2, then
   linearly down to 0 at M, whose bandwidth M = 2m̂ follows the automatic rule of
   Politis & White (2004): m̂ is the first lag after which ρ stays within the noise
   band for K = max(5, √log₁₀T) lags in a row. The band is the 95 % white-noise band
   ±2/√T (Politis and White's ±2 √(log₁₀T / T) is 1.4x wider at T = 120 frames and
   cuts moderately correlated short series too early: 20 % low variance for an AR(1)
   with φ = 0.3-0.5 and T = 120, against 7 % with the 95 % band). The window
   therefore runs past zero crossings and over every negative lobe that stands out of
   the noise, and grows with a slow drift. τ̂ = 1 + 2 Σ λ(l/M) ρ(l). The
   autocovariance of a series whose mean is estimated is biased low by the variance of
   that mean at every lag; to first order this is undone by dividing by T − Λ instead
   of T, Λ = 1 + 2 Σ λ(l/M) the window's weight:

       SEM² = σ̂² τ̂ / (T − Λ),  σ̂² = mean d².

The reported time is τ_eff = τ̂ T/(T − Λ) (SEM² = σ̂² τ_eff / T), the window the
bandwidth M.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: half-width of the window rule's noise band, in units of 1/√T
WINDOW_C = 2.0
#: smallest τ̂ accepted (a strongly anticorrelated or noisy estimate stays positive)
MIN_TAU = 0.1
#: window rules of :func:`series_sem`: :func:`integrated_time`, :func:`initial_sequence_time`
RULES = ("flat-top", "initial-sequence")


@dataclass(frozen=True)
class AutocorrTime:
    """Result of :func:`integrated_time`: τ_eff and the bandwidth M (in rows), ρ(0..M)."""

    tau: float
    window: int
    rho: np.ndarray
    groups: int


def _centred(series: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(series, float)
    if x.ndim == 1:
        x = x[:, None]
    x = x.reshape(x.shape[0], -1)
    ok = np.isfinite(x)
    count = np.maximum(ok.sum(axis=0, keepdims=True), 1)
    mean = np.where(ok, x, 0.0).sum(axis=0, keepdims=True) / count
    return np.where(ok, x - mean, 0.0), ok


class _Lags:
    """ρ(l) of (T, C) series pooled over columns, computed lag by lag on demand."""

    def __init__(self, series: np.ndarray) -> None:
        self.dev, self.ok = _centred(series)
        self.var = np.sum(self.dev * self.dev) / max(self.ok.sum(), 1)

    def rho(self, lag: int) -> float:
        t = self.dev.shape[0]
        if not self.var > 0 or lag >= t:
            return float("nan")
        pairs = (self.ok[: t - lag] & self.ok[lag:]).sum()
        if not pairs:
            return float("nan")
        return float(np.sum(self.dev[: t - lag] * self.dev[lag:]) / pairs / self.var)


def pooled_autocorrelation(series: np.ndarray, max_lag: int) -> np.ndarray:
    """Normalised autocorrelation ρ(l), l = 0..max_lag, of (T, C) series pooled over
    the columns (each column centred on its own mean; products summed over columns and
    divided by the pairs; NaN entries left out). NaN where no pair exists."""
    lags = _Lags(series)
    return np.array([lags.rho(lag) for lag in range(max_lag + 1)])


def _flat_top(lag: np.ndarray, bandwidth: int) -> np.ndarray:
    """Politis-Romano trapezoid lag window: 1 up to M/2, then linearly to 0 at M."""
    x = lag / max(bandwidth, 1)
    return np.clip(np.where(x <= 0.5, 1.0, 2.0 * (1.0 - x)), 0.0, 1.0)


def integrated_time(series: np.ndarray, c: float = WINDOW_C,
                    max_lag: int | None = None) -> AutocorrTime:
    """Integrated autocorrelation time of (T, C) series, automatic flat-top window.

    Parameters
    ----------
    series : (T, C) or (T,) array
        Time-ordered values (rows: frames or groups of frames; columns: rings, pooled);
        NaN where missing.
    c : float
        Width of the noise band of the window rule, ±c/√T (2: the 95 % band).
    max_lag : int, optional
        Largest bandwidth M; default T // 3.

    Returns
    -------
    AutocorrTime
        ``tau`` = τ̂ T/(T − Λ) (bias-corrected; τ̂ at least ``MIN_TAU``),
        ``window`` the bandwidth M, ``rho`` ρ(0..M), ``groups`` T.
    """
    t = int(np.asarray(series).shape[0])
    max_lag = max(1, t // 3) if max_lag is None else int(max(1, max_lag))
    lags = _Lags(series)
    if t < 3 or not lags.var > 0:
        return AutocorrTime(1.0, 0, np.array([1.0]), t)
    thr = c / math.sqrt(t)  # the white-noise band of ρ̂
    k_n = max(5, math.ceil(math.sqrt(math.log10(t))))
    rho = [1.0]
    m, quiet = None, 0
    for lag in range(1, min(t - 1, max_lag // 2 + k_n) + 1):
        r = lags.rho(lag)
        rho.append(r)
        quiet = quiet + 1 if not abs(r) >= thr else 0  # NaN counts as quiet
        if quiet == k_n:
            m = lag - k_n
            break
    bandwidth = int(min(2 * (m if m is not None else max_lag // 2), max_lag))
    while len(rho) <= bandwidth:
        rho.append(lags.rho(len(rho)))
    r = np.nan_to_num(np.array(rho[: bandwidth + 1]), nan=0.0)
    lam = _flat_top(np.arange(1, bandwidth + 1), bandwidth)
    tau_hat = max(1.0 + 2.0 * float(np.sum(lam * r[1:])), MIN_TAU)
    weight = 1.0 + 2.0 * float(np.sum(lam))  # Λ: lags the mean's variance biases
    tau = tau_hat * t / (t - weight) if t > weight else float("nan")
    return AutocorrTime(float(tau), bandwidth, r, t)


def initial_sequence_time(series: np.ndarray, max_lag: int | None = None) -> AutocorrTime:
    """Integrated autocorrelation time by Geyer's initial monotone sequence estimator.

    The sums of neighbouring autocorrelations Γ_k = ρ(2k) + ρ(2k + 1) of a reversible
    (or any positively correlated) stationary series are positive and decreasing; their
    estimates are summed while positive, each clipped to the one before (Geyer 1992,
    the standard effective-sample-size rule of Markov-chain Monte Carlo):
    τ̂ = −1 + 2 Σ_{k=0}^{K−1} Γ̂_k. Unlike a window that stops where ρ̂ first enters the
    noise band, it keeps correlations too weak to stand out at any single lag
    (ρ = 0.1 at T = 120, where the band is ±0.18) as long as they add up. Without a
    correction for the estimated mean: the mean's negative bias of ρ̂ and the positive
    one of keeping only positive Γ̂_k nearly cancel (T = 120: mean τ̂ within +10 % of
    the truth for AR(1) series with τ ≤ 3, −12 % at τ = 9).

    Parameters
    ----------
    series : (T, C) or (T,) array
        Time-ordered values, columns pooled (as in :func:`integrated_time`); NaN where
        missing.
    max_lag : int, optional
        Largest lag summed; default T // 2.

    Returns
    -------
    AutocorrTime
        ``tau`` = τ̂ (at least ``MIN_TAU``), ``window`` the last lag summed (2K − 1;
        0 when Γ̂_0 ≤ 0), ``rho`` ρ(0..window), ``groups`` T.
    """
    t = int(np.asarray(series).shape[0])
    max_lag = max(1, t // 2) if max_lag is None else int(max(1, max_lag))
    lags = _Lags(series)
    if t < 3 or not lags.var > 0:
        return AutocorrTime(1.0, 0, np.array([1.0]), t)
    rho, total, prev, k = [1.0], 0.0, math.inf, 0
    while 2 * k + 1 <= min(max_lag, t - 1):
        rho.extend([lags.rho(2 * k + 1)] if k == 0 else [lags.rho(2 * k), lags.rho(2 * k + 1)])
        pair = min(float(np.nan_to_num(rho[2 * k] + rho[2 * k + 1], nan=0.0)), prev)
        if not pair > 0:
            break
        total, prev, k = total + pair, pair, k + 1
    window = 2 * k - 1 if k else 0
    r = np.nan_to_num(np.array(rho[: window + 1]), nan=0.0)
    return AutocorrTime(float(max(2.0 * total - 1.0, MIN_TAU)), window, r, t)


def _time(series: np.ndarray, c: float, rule: str) -> AutocorrTime:
    if rule == "flat-top":
        return integrated_time(series, c)
    if rule == "initial-sequence":
        return initial_sequence_time(series)
    raise ValueError(f"unknown autocorrelation window rule {rule!r} "
                     f"(one of {', '.join(RULES)})")


def series_sem(series: np.ndarray, c: float = WINDOW_C, pooled: bool = False,
               rule: str = "flat-top") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Standard error of the time mean of each column of (T, C) series.

    Parameters
    ----------
    series : (T, C) or (T,) array
        Time-ordered values; NaN where missing.
    c : float
        Window factor of :func:`integrated_time`.
    pooled : bool
        False (default): each column its own τ_eff and window; True: one τ_eff from ρ
        pooled over the columns.
    rule : {"flat-top", "initial-sequence"}
        Window rule: :func:`integrated_time` (default) or :func:`initial_sequence_time`.

    Returns
    -------
    sem, tau, window : (C,) arrays (scalars for 1-D input)
        √(σ̂² τ_eff / T) with σ̂² the mean squared deviation from the column mean (NaN
        below 3 finite values); τ_eff and W of each column.
    """
    x = np.asarray(series, float)
    one = x.ndim == 1
    x2 = x.reshape(x.shape[0], -1)
    dev, ok = _centred(x2)
    n = ok.sum(axis=0)
    if pooled:
        at = _time(x2, c, rule)
        tau = np.full(x2.shape[1], at.tau)
        win = np.full(x2.shape[1], at.window)
    else:
        times = [_time(x2[ok[:, k], k], c, rule) if n[k] >= 3 else None
                 for k in range(x2.shape[1])]
        tau = np.array([t.tau if t else np.nan for t in times])
        win = np.array([t.window if t else 0 for t in times])
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.sum(dev * dev, axis=0) / n
        sem = np.where(n >= 3, np.sqrt(var * tau / n), np.nan)
    if one:
        return sem[0], tau[0], win[0]
    return sem, tau, win


def replicate_sem(replicates, c: float = WINDOW_C, pooled: bool = False,
                  rule: str = "flat-top") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Standard error of a statistic from its time-ordered delete-one-group replicates.

    Parameters
    ----------
    replicates : (G, ...) array
        The statistic recomputed with group g of consecutive frames left out, g in time
        order (G ≥ 3).
    c, pooled, rule
        As in :func:`series_sem` (each column its own τ, flat-top window by default).

    Returns
    -------
    sem, tau, window : (...) arrays
        √(σ̂² τ_eff / G) of the deviations d_g = (G − 1)(θ̄ − θ_(g)); equal to the
        jackknife standard error when no lag stands out (M = 0). τ_eff and M
        in groups. NaN where fewer than 3 replicates are finite.
    """
    rep = np.asarray(replicates, float)
    shape = rep.shape[1:]
    g = rep.shape[0]
    if g < 3:
        nan = np.full(shape, np.nan)
        return nan, nan.copy(), np.zeros(shape, int)
    sem, tau, win = series_sem(pseudo_deviations(rep), c, pooled, rule)
    return sem.reshape(shape), tau.reshape(shape), win.reshape(shape)


def pseudo_deviations(replicates) -> np.ndarray:
    """(G, C) deviations (G − 1)(θ̄ − θ_(g)) of (G, ...) time-ordered replicates, θ̄ the
    mean of the finite ones (NaN where a replicate is NaN): the statistic's per-group
    contributions whose correlation and mean square give its standard error."""
    flat = np.asarray(replicates, float)
    flat = flat.reshape(flat.shape[0], -1)
    ok = np.isfinite(flat)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(ok, flat, 0.0).sum(axis=0) / ok.sum(axis=0)
        return (flat.shape[0] - 1) * (mean - flat)


def effective_dof(at: AutocorrTime, rule: str = "flat-top") -> float:
    """Equivalent degrees of freedom of a SEM² estimated with lag window λ over G rows:
    (G − 1) / (1 + 2 Σ_{l=1}^{W} λ(l)²) (Bartlett's variance of a lag-window estimate
    at frequency zero; G − 1 without a window). λ = 1 for ``initial-sequence``, the
    flat-top trapezoid for ``flat-top``. The 95 % interval of the mean is ± t₀.₉₇₅(ν)
    SEM."""
    g, w = at.groups, int(at.window)
    if w <= 0:
        return float(max(g - 1, 1))
    lag = np.arange(1, w + 1)
    lam = np.ones(w) if rule == "initial-sequence" else _flat_top(lag, w)
    return float(max((g - 1) / (1.0 + 2.0 * float(np.sum(lam**2))), 1.0))


def pooled_replicate_sem(replicates, sources, rule: str = "initial-sequence"
                         ) -> tuple[float, AutocorrTime, float]:
    """Standard error of one statistic with its correlation measured on the per-frame
    series it is computed from.

    A scalar made of a few rings (the wall slip from the rings next to the wall, an
    excess summed over rings) has a single time series; its autocorrelation is
    measured on the replicate series of those rings together (pooled over them), and
    its own deviations give the variance.

    Parameters
    ----------
    replicates : (G,) array
        The statistic's delete-one-group replicates, in time order.
    sources : (G, C) array
        The same replicates of the C quantities it is computed from (e.g. ring means).
    rule : {"initial-sequence", "flat-top"}
        Window rule (:func:`initial_sequence_time` by default).

    Returns
    -------
    sem, time, dof
        √(σ̂² τ / G) with σ̂² the mean squared deviation (G − 1)(θ̄ − θ_(g)) of the
        statistic (NaN below 3 finite replicates); the pooled :class:`AutocorrTime` of
        the sources' deviations (τ and window in groups); :func:`effective_dof`.
    """
    dev = pseudo_deviations(replicates)[:, 0]
    ok = np.isfinite(dev)
    if ok.sum() < 3:
        return float("nan"), AutocorrTime(float("nan"), 0, np.array([1.0]),
                                          int(ok.sum())), float("nan")
    at = _time(pseudo_deviations(sources)[ok], WINDOW_C, rule)
    sem = math.sqrt(float(np.mean(dev[ok] ** 2)) * at.tau / ok.sum())
    return sem, at, effective_dof(at, rule)


def scaled_deviations(replicates, tau) -> np.ndarray:
    """Draws of the estimation error of a profile from its (G, ...) replicates:
    (G − 1) √(τ_eff / G) (θ_(g) − θ̄), whose mean square is the squared
    :func:`replicate_sem` of each column (``tau``: its τ_eff in groups) and whose
    covariance between columns is that of the replicates (``tau`` a float or one
    value per column)."""
    a = np.asarray(replicates, float)
    g = a.shape[0]
    k = (g - 1) * np.sqrt(np.maximum(np.asarray(tau, float), 0.0) / max(g, 1))
    return k * (a - np.nanmean(a, axis=0))


def frame_groups(frames: np.ndarray, max_groups: int) -> tuple[np.ndarray, int, int]:
    """(group index of each sample, number of groups G, frames per group): groups of
    consecutive distinct frames, one frame each unless there are more than
    ``max_groups`` frames (then ⌈T / max_groups⌉ frames per group; a short last group
    joins the previous one)."""
    uf, inv = np.unique(np.asarray(frames), return_inverse=True)
    length = max(1, math.ceil(len(uf) / max(max_groups, 1)))
    n = max(1, len(uf) // length)
    group = np.minimum(np.arange(len(uf)) // length, n - 1)
    return group[inv], int(n), int(length)
