"""Γ-method standard errors on synthetic series whose variance of the mean is known.

Each test draws many independent realisations, computes the exact variance of the time
mean from the process's autocovariance, and checks the mean of the estimated SEM² over
the realisations against it (a biased estimator fails; the tolerances are several times
the Monte Carlo error of the mean of the estimates)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.signal import lfilter

from granlab.core.fluctuations.profile import FluctuationStage
from granlab.core.kinematics.autocorr import (
    effective_dof,
    frame_groups,
    initial_sequence_time,
    integrated_time,
    pooled_replicate_sem,
    replicate_sem,
    scaled_deviations,
    series_sem,
)


def _exact_var_of_mean(acov: np.ndarray, t: int) -> float:
    """Var of the mean of T values of a stationary series with autocovariance acov."""
    lags = np.arange(1, t)
    return float((acov[0] + 2.0 * np.sum((1 - lags / t) * acov[1:t])) / t)


def _ar1(rng, n_real: int, t: int, phi: float, sigma: float = 1.0) -> np.ndarray:
    """(n_real, t) stationary AR(1) series of standard deviation sigma."""
    burn = int(10 / (1 - phi))
    e = sigma * np.sqrt(1 - phi**2) * rng.standard_normal((n_real, t + burn))
    return lfilter([1.0], [1.0, -phi], e, axis=1)[:, burn:]


def _ratio_of_estimates(x: np.ndarray, exact: float) -> float:
    est = np.array([series_sem(row)[0] ** 2 for row in x])
    return float(est.mean() / exact)


def test_positive_ar1_matches_the_exact_variance_of_the_mean():
    """AR(1), φ = 0.8 (τ = 9 frames), T = 600: the naive σ²/T is 9× too small."""
    rng = np.random.default_rng(0)
    phi, t = 0.8, 600
    x = _ar1(rng, 400, t, phi)
    exact = _exact_var_of_mean(phi ** np.arange(t), t)
    assert np.var(x.mean(axis=1)) == pytest.approx(exact, rel=0.2)  # the draws are right
    assert _ratio_of_estimates(x, exact) == pytest.approx(1.0, abs=0.1)
    at = integrated_time(x[0])
    assert at.tau == pytest.approx(9.0, rel=0.35) and at.window >= 9


def test_negative_lobe_after_the_first_zero_crossing_is_counted():
    """MA series positive at lags 1-2, negative at lags 5-7: τ_true = 0.54, while a
    window that stops at the first zero crossing sees 2.2 (its variance would be 4× too
    large)."""
    b = np.array([1.0, 0.6, 0.3, 0.0, 0.0, 0.0, -0.5, -0.4])
    acov = np.array([np.sum(b[: len(b) - k] * b[k:]) for k in range(len(b))])
    rng = np.random.default_rng(1)
    t = 800
    x = lfilter(b, [1.0], rng.standard_normal((400, t + len(b))), axis=1)[:, len(b):]
    full = np.zeros(t)
    full[: len(acov)] = acov
    exact = _exact_var_of_mean(full, t)
    assert _ratio_of_estimates(x, exact) == pytest.approx(1.0, abs=0.15)
    tau_true = b.sum() ** 2 / acov[0]
    taus = [integrated_time(row).tau for row in x[:50]]
    assert np.mean(taus) == pytest.approx(tau_true, rel=0.25)


def test_slow_drift_on_top_of_fast_noise():
    """White noise plus a slow AR(1) drift (φ = 0.98, τ = 99 frames, a third of the
    variance), T = 3000: the window grows with the drift's correlation."""
    rng = np.random.default_rng(2)
    phi, t = 0.98, 3000
    slow = _ar1(rng, 200, t, phi, sigma=np.sqrt(0.5))
    x = slow + rng.standard_normal(slow.shape)
    acov = 0.5 * phi ** np.arange(t)
    acov[0] += 1.0
    exact = _exact_var_of_mean(acov, t)
    assert _ratio_of_estimates(x, exact) == pytest.approx(1.0, abs=0.2)
    assert np.median([integrated_time(row).window for row in x[:20]]) > 99


def test_replicates_of_a_mean_give_the_series_error_and_the_jackknife():
    rng = np.random.default_rng(3)
    x = _ar1(rng, 1, 500, 0.7)[0]
    reps = (x.sum() - x) / (x.size - 1)  # delete-one-frame replicates of the mean
    np.testing.assert_allclose(replicate_sem(reps)[0], series_sem(x)[0], rtol=1e-9)
    # deviations scaled to the standard error keep its size
    draws = scaled_deviations(np.c_[reps, reps], replicate_sem(reps)[1])
    np.testing.assert_allclose(np.sqrt(np.mean(draws[:, 0] ** 2)), replicate_sem(reps)[0],
                               rtol=1e-9)


def test_frame_groups_cap_the_number_of_replicates():
    frames = np.repeat(np.arange(1000), 2)
    group, n, length = frame_groups(frames, 300)
    assert length == 4 and n == 250 and group.max() == 249
    group, n, length = frame_groups(np.arange(50), 300)
    assert length == 1 and n == 50 and np.array_equal(group, np.arange(50))


def _fringe_sums(rng, t: int, rings: int, drift_phi: float, pixels: int = 60):
    """Per-frame ring sums of pixel intensities 0.4 + b(t) + noise, b a slow common
    brightness drift (AR(1), sd 0.02) and pixel noise sd 0.05 (rings independent)."""
    b = 0.02 * _ar1(rng, 1, t, drift_phi)[0]
    i = 0.4 + b[:, None, None] + 0.05 * rng.standard_normal((t, rings, pixels))
    rows = []
    for f in range(t):
        rows.append(pd.DataFrame({
            "frame": f, "ring": np.arange(rings), "r": 0.1 + 0.01 * np.arange(rings),
            "dr": 0.01 * np.arange(rings), "count": float(pixels),
            "sum": i[f].sum(axis=1), "sumsq": (i[f] ** 2).sum(axis=1),
            "sum_fstd": i[f].std(axis=1, ddof=1), "sum_fstd2": i[f].var(axis=1, ddof=1),
            "n_frames": 1, "block": f}))
    return pd.concat(rows, ignore_index=True)


def test_fluctuation_sem_sees_a_slow_brightness_drift():
    """F (std over time and pixels) grows with a slow drift of the frame brightness; its
    reported F_sem matches the scatter of F over independent runs, and a drift-blind
    error (delete-one-frame jackknife taken as independent) is far too small."""
    rng = np.random.default_rng(4)
    stage = FluctuationStage()
    fs, sems, naive = [], [], []
    for _ in range(80):
        prof = stage.conclude(_fringe_sums(rng, 400, 3, 0.9), None)
        fs.append(prof["F"].to_numpy())
        sems.append(prof["F_sem"].to_numpy())
        reps = prof[[c for c in prof.columns if c.startswith("F_jk")]].to_numpy().T
        g = reps.shape[0]  # 200 groups of 2 frames (at most sem_groups = 200)
        naive.append(np.sqrt((g - 1) / g * np.sum((reps - reps.mean(axis=0)) ** 2, axis=0)))
    scatter2 = np.var(np.array(fs), axis=0, ddof=1).mean()
    ratio = np.sqrt(scatter2 / np.mean(np.array(sems) ** 2))
    assert ratio == pytest.approx(1.0, abs=0.25)
    assert np.sqrt(scatter2 / np.mean(np.array(naive) ** 2)) > 2.0
    assert prof["sem_autocorrelation_time_frames"].iloc[0] > 2.0


def _mean_replicates(x: np.ndarray) -> np.ndarray:
    """(T, ...) delete-one-frame replicates of the time mean of (T, ...) values."""
    return (x.sum(axis=0) - x) / (x.shape[0] - 1)


@pytest.mark.parametrize("phi", [0.0, 0.8])
def test_initial_sequence_gives_the_exact_variance_of_the_mean(phi):
    """White noise and AR(1) with φ = 0.8 (τ = 9), T = 1000: the mean of the estimated
    SEM² over 300 draws is the exact variance of the mean (its known bias, from keeping
    only positive pair sums, stays below +6 % at this length)."""
    rng = np.random.default_rng(10)
    t = 1000
    x = _ar1(rng, 300, t, phi)
    exact = _exact_var_of_mean(phi ** np.arange(t), t)
    est = np.array([series_sem(row, rule="initial-sequence")[0] ** 2 for row in x])
    mc = est.std() / np.sqrt(len(est)) / exact  # Monte Carlo error of the mean ratio
    assert est.mean() / exact == pytest.approx(1.0, abs=0.06 + 3 * mc)
    taus = [initial_sequence_time(row).tau for row in x[:40]]
    assert np.mean(taus) == pytest.approx((1 + phi) / (1 - phi), rel=0.1)


def test_initial_sequence_sees_a_weak_correlation_in_a_short_series():
    """AR(1) with φ = 0.2 (τ = 1.5), T = 120: every ρ(l) lies inside the noise band
    ±2/√T = ±0.18, so the flat-top rule mostly stops at M = 0 and its SEM² is low on
    average; the initial monotone sequence keeps the correlation (within 10 %)."""
    rng = np.random.default_rng(11)
    t, phi = 120, 0.2
    x = _ar1(rng, 800, t, phi)
    exact = _exact_var_of_mean(phi ** np.arange(t), t)
    ims = np.mean([series_sem(row, rule="initial-sequence")[0] ** 2 for row in x]) / exact
    flat = np.mean([series_sem(row)[0] ** 2 for row in x]) / exact
    assert ims == pytest.approx(1.0, abs=0.1)
    assert flat < 0.92 and flat < ims - 0.1


def test_t_interval_with_the_effective_dof_covers_at_the_nominal_rate():
    """AR(1) φ = 0.8, T = 120 (13 correlation times): mean ± t₀.₉₇₅(ν) SEM holds the
    true mean in 95 % of 1500 draws, ± 1.96 SEM in fewer (the SEM is uncertain by far
    more than a normal quantile allows); white noise: ν near T − 1 over a short window."""
    from scipy.stats import t as t_dist

    rng = np.random.default_rng(12)
    x = _ar1(rng, 1500, 120, 0.8)
    z, q = [], []
    for row in x:
        sem, at, dof = pooled_replicate_sem(_mean_replicates(row), _mean_replicates(row))
        z.append(abs(row.mean()) / sem)
        q.append(t_dist.ppf(0.975, dof))
    z, q = np.array(z), np.array(q)
    assert np.mean(z <= q) == pytest.approx(0.95, abs=0.02)  # 3 binomial sd: 0.017
    assert np.mean(z <= 1.96) < np.mean(z <= q) - 0.03
    white = integrated_time(np.zeros(5))  # no variance: no window
    assert effective_dof(white) == 4.0
    at = initial_sequence_time(rng.standard_normal(120))
    assert effective_dof(at, "initial-sequence") == pytest.approx(119 / (1 + 2 * at.window))


def test_pooled_replicate_sem_of_a_ring_average():
    """A statistic that averages three independent rings of the same AR(1) correlation
    (φ = 0.3): its correlation measured on the rings together gives the exact variance
    of its mean, with a less noisy τ than its own single series."""
    rng = np.random.default_rng(13)
    t, phi, n = 120, 0.3, 400
    rings = np.stack([_ar1(rng, n, t, phi) for _ in range(3)], axis=-1)  # (n, T, 3)
    exact = _exact_var_of_mean(phi ** np.arange(t), t) / 3
    pooled, own = [], []
    for x in rings:
        reps = _mean_replicates(x)
        sem, at, _ = pooled_replicate_sem(reps.mean(axis=1), reps)
        pooled.append((sem**2, at.tau))
        own.append(initial_sequence_time(x.mean(axis=1)).tau)
    pooled = np.array(pooled)
    assert pooled[:, 0].mean() / exact == pytest.approx(1.0, abs=0.1)
    assert np.std(pooled[:, 1]) < 0.8 * np.std(own)
    with pytest.raises(ValueError, match="window rule"):
        series_sem(rings[0], rule="sokal")
