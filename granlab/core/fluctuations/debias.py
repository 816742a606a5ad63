"""Noise-debiased mean absolute excess of a fluctuation profile.

The MAE ``<|F − F′|>`` of a measured profile is biased upward by the profile's own
noise: for a ring whose true deviation from the fitted line is μ and whose measured
deviation D = μ + e carries a noise of standard deviation s, E|D| = s φ(μ/s)
(the mean of a folded normal), which is 0.80 s at μ = 0 and 1.16 s at μ = s, however
long the run. :func:`debiased_abs` inverts that mean ring by ring (method of moments):
the m ≥ 0 whose folded-normal mean equals |D|, or 0 where |D| ≤ s √(2/π) (what noise
alone gives on average). Its mean bias is below 0.1 s for μ ≥ 1.5 s and 0.5 s at μ = 0
(against 0.8 s of |D|); no estimator of |μ| is unbiased at every μ.

:func:`debiased_mae` applies it to the excess rings with s from the profile's
delete-one-frame replicates (the line refitted on each replicate, so the line's own
error and the correlation between rings are in s; the autocorrelation time from the
excess rings' series together, :func:`excess_time`) and gives its standard error from
noise draws: the replicates' deviations scaled to that standard error
(:func:`~granlab.core.kinematics.autocorr.scaled_deviations`) added to the profile,
the statistic recomputed on each draw. A linearised (jackknife) error would hold the
signs of the deviations fixed and have an infinite slope at the threshold; the draws
let a sign flip and the threshold act.
"""

from __future__ import annotations

import math

import numpy as np

from granlab.core.kinematics import autocorr as AC

#: grid of μ/s on which the folded-normal mean is tabulated for the inversion
_GRID = np.linspace(0.0, 12.0, 2401)


def folded_mean(m_over_s: np.ndarray) -> np.ndarray:
    """E|Z + m| / 1 for a standard normal Z: √(2/π) exp(−m²/2) + m (1 − 2Φ(−m))."""
    m = np.abs(np.asarray(m_over_s, float))
    phi_neg = 0.5 * np.vectorize(math.erfc)(m / math.sqrt(2.0))
    return math.sqrt(2.0 / math.pi) * np.exp(-0.5 * m * m) + m * (1.0 - 2.0 * phi_neg)


_TABLE = folded_mean(_GRID)


def debiased_abs(dev: np.ndarray, sem: np.ndarray) -> np.ndarray:
    """Method-of-moments estimate of |μ| from D = μ + e, e ~ N(0, s²).

    Parameters
    ----------
    dev : (...) array
        Measured deviations D (any unit).
    sem : (...) array
        Their noise standard deviations s (same unit; broadcast against ``dev``).

    Returns
    -------
    (...) array
        m ≥ 0 with s · :func:`folded_mean` (m/s) = |D|; 0 where |D| ≤ s √(2/π); |D|
        where s is 0 or not finite.
    """
    d = np.abs(np.asarray(dev, float))
    s = np.broadcast_to(np.asarray(sem, float), d.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = d / s
    m = np.interp(q, _TABLE, _GRID, left=0.0)
    big = q > _TABLE[-1]  # far above the noise: the bias is negligible
    out = np.where(big, d, m * s)
    return np.where(np.isfinite(s) & (s > 0), out, d)


def line_deviations(x: np.ndarray, ys: np.ndarray, fit: np.ndarray, exc: np.ndarray) -> np.ndarray:
    """Deviations (m, n_exc) of each row of ``ys`` (m, n) from its own line over ``fit``."""
    xf = x[fit]
    xm = xf.mean()
    yf = ys[:, fit]
    c = ((xf - xm) * (yf - yf.mean(axis=1, keepdims=True))).sum(axis=1) / ((xf - xm) ** 2).sum()
    a = yf.mean(axis=1) - c * xm
    return ys[:, exc] - (a[:, None] + c[:, None] * x[None, exc])


def debiased_mae(x: np.ndarray, y: np.ndarray, reps: np.ndarray, fit: np.ndarray,
                 exc: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Noise-debiased MAE of a profile about its line, its standard error, the rings' s.

    Parameters
    ----------
    x : (n,) array
        Ring positions Δr/d.
    y : (n,) array
        The profile (F or F_norm).
    reps : (G, n) array
        Its delete-one-group replicates in time order (G ≥ 3), finite on ``fit | exc``.
    fit, exc : (n,) bool arrays
        Rings of the line fit and of the excess.

    Returns
    -------
    mae, sem, dev_sem
        The mean of :func:`debiased_abs` over the excess rings; the standard deviation
        of that statistic over the G noise draws; the noise standard deviation s of each
        excess ring's deviation from the line (replicate errors, line refitted).
    """
    r = np.asarray(reps, float)
    dev = line_deviations(x, np.asarray(y, float)[None, :], fit, exc)[0]
    rdev = line_deviations(x, r, fit, exc)
    tau = excess_time(r, exc).tau
    dev_sem = np.sqrt(np.mean(AC.pseudo_deviations(rdev) ** 2, axis=0) * tau / r.shape[0])
    value = float(np.mean(debiased_abs(dev, dev_sem)))
    draws = np.asarray(y, float)[None, :] + AC.scaled_deviations(r, tau)
    vals = debiased_abs(line_deviations(x, draws, fit, exc), dev_sem[None, :]).mean(axis=1)
    return value, float(np.std(vals, ddof=1)), dev_sem


def excess_time(reps: np.ndarray, exc: np.ndarray) -> AC.AutocorrTime:
    """Autocorrelation time (in replicate groups) of the excess rings' per-frame series
    together: ρ pooled over the deviations of their (G, n) replicates ``reps[:, exc]``,
    initial monotone sequence rule. The MAE and its noise-debiased form are sums over
    these rings; one ring's or the MAE's own series alone is too short to show a weak
    correlation."""
    return AC.initial_sequence_time(
        AC.pseudo_deviations(np.asarray(reps, float)[:, np.asarray(exc, bool)]))
