"""Noise-debiased MAE: the folded-normal inversion and its bias on known-answer profiles."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from test_fluctuations import experiment

from granlab.core.fluctuations.debias import debiased_abs, debiased_mae, folded_mean
from granlab.core.fluctuations.profile import FluctuationOptions, fluctuation_fit

X = np.arange(12) * 0.57 + 0.28  # ring positions Δr/d
FIT, EXC = (X >= 1.0) & (X <= 4.5), X >= 4.5


def test_folded_mean_and_its_inverse():
    assert math.isclose(float(folded_mean(0.0)), math.sqrt(2 / math.pi), rel_tol=1e-12)
    assert math.isclose(float(folded_mean(6.0)), 6.0, rel_tol=1e-6)
    # Monte Carlo E|Z + m|
    z = np.random.default_rng(0).standard_normal(400_000)
    for m in (0.5, 1.0, 2.0):
        assert abs(np.abs(z + m).mean() - float(folded_mean(m))) < 0.01
    m = np.array([0.2, 1.0, 2.5, 8.0, 30.0])
    s = np.array([0.01, 0.02, 0.5, 1.0, 1.0])
    np.testing.assert_allclose(debiased_abs(-s * folded_mean(m), s), m * s, rtol=2e-3)
    # what noise alone gives on average, or less, reads as no deviation at all
    assert np.all(debiased_abs([0.0, 0.7, -0.79], 1.0) == 0.0)
    assert float(debiased_abs(0.3, 0.0)) == 0.3  # no noise: |D| unchanged


def _runs(mu: np.ndarray, n_runs: int, seed: int, frames: int = 80):
    """Profiles of ``frames`` frames: a line plus the true excess ``mu`` plus per-frame
    noise (independent per ring, and a common brightness change of all rings); the
    profile is the frame mean, the replicates delete one frame each."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_runs):
        fr = (0.8 - 0.01 * X + mu + 0.04 * rng.standard_normal((frames, X.size))
              + 0.02 * rng.standard_normal((frames, 1)))
        out.append((fr.mean(axis=0), (fr.sum(axis=0) - fr) / (frames - 1)))
    return out


def test_debiased_mae_removes_most_of_the_noise_bias():
    """Excess of 0, ±1 and 3 noise errors in the four wall rings (true MAE 1.25 errors):
    the raw MAE of a run is biased up by the noise (E|μ + e| > |μ|), the debiased one
    by less than half as much, and its error matches the scatter of the runs."""
    se = 0.04 / math.sqrt(80)
    mu = np.zeros(X.size)
    mu[EXC] = [0.0, se, -se, 3 * se]
    true = float(np.mean(np.abs(mu[EXC])))
    raw, deb, sems, dev_sems = [], [], [], []
    for y, reps in _runs(mu, 300, seed=5):
        v, s, dev_sem = debiased_mae(X, y, reps, FIT, EXC)
        line = np.polyval(np.polyfit(X[FIT], y[FIT], 1), X)
        raw.append(np.mean(np.abs(y - line)[EXC]))
        deb.append(v)
        sems.append(s)
        dev_sems.append(dev_sem)
    raw_bias, deb_bias = np.mean(raw) - true, np.mean(deb) - true
    noise = np.std(raw) / math.sqrt(len(raw))
    assert raw_bias > 0.3 * se and raw_bias > 8 * noise  # the bias is there
    assert abs(deb_bias) < 0.5 * raw_bias
    assert 0.8 < np.sqrt(np.mean(np.square(sems))) / np.std(deb, ddof=1) < 1.4
    # each ring's deviation error: its own noise and the extrapolated line's (the
    # common brightness change cancels in a deviation from the line)
    xf = X[FIT]
    exact = se * np.sqrt(1 + 1 / xf.size + (X[EXC] - xf.mean()) ** 2
                         / ((xf - xf.mean()) ** 2).sum())
    ratio = np.median(np.array(dev_sems) / exact, axis=0)
    assert np.all((ratio > 0.85) & (ratio < 1.15))


def test_far_above_the_noise_debiasing_changes_nothing():
    se = 0.04 / math.sqrt(80)
    mu = np.zeros(X.size)
    mu[EXC] = [20 * se, -25 * se, 30 * se, 40 * se]
    for y, reps in _runs(mu, 5, seed=9):
        v, s, _ = debiased_mae(X, y, reps, FIT, EXC)
        line = np.polyval(np.polyfit(X[FIT], y[FIT], 1), X)
        assert math.isclose(v, np.mean(np.abs(y - line)[EXC]), rel_tol=1e-3)
        assert 0.5 * se < s < 1.5 * se


def test_fluctuation_fit_reports_the_debiased_mae():
    exp = experiment()  # gap 10 d: rings of 0.57 d up to 9.97 d
    x = (np.arange(17) + 0.5) * 0.57
    rng = np.random.default_rng(2)
    fr = 0.8 - 0.01 * x + 0.03 * (x > 7) + 0.02 * rng.standard_normal((40, x.size))
    y = fr.mean(axis=0)
    reps = (fr.sum(axis=0) - fr) / 39
    prof = pd.DataFrame({"dr": x * 0.005, "F_norm": y, "F": y, "n_pixels": 100,
                         **{f"F_norm_jk{g}": reps[g] for g in range(40)}})
    opt = FluctuationOptions(fit_start_d=1.0, excess_from_outer_d=3.0)
    fit = fluctuation_fit(prof, exp, opt)
    assert len(fit["mae_deviations"]) == len(fit["mae_deviation_sem"]) == fit["n_excess"]
    assert math.isclose(np.mean(np.abs(fit["mae_deviations"])), fit["mae"], rel_tol=1e-9)
    assert 0 < fit["mae_debiased"] <= fit["mae"] and fit["mae_debiased_sem"] > 0
    bare = fluctuation_fit(prof[["dr", "F", "F_norm", "n_pixels"]], exp, opt)
    assert bare["mae_debiased"] is None and bare["mae_deviations"] is None


def _correlated_profile(rng, t=120, phi=0.5):
    """A profile of T frames whose rings carry independent AR(1) noise in time (φ, sd
    0.02; τ = (1 + φ)/(1 − φ) frames), with its delete-one-frame replicate columns."""
    x = (np.arange(17) + 0.5) * 0.57
    e = np.empty((t, x.size))
    e[0] = rng.standard_normal(x.size)
    for k in range(1, t):
        e[k] = phi * e[k - 1] + np.sqrt(1 - phi**2) * rng.standard_normal(x.size)
    fr = 0.8 - 0.01 * x + 0.03 * (x > 7) + 0.02 * e
    reps = (fr.sum(axis=0) - fr) / (t - 1)
    y = fr.mean(axis=0)
    return pd.DataFrame({"dr": x * 0.005, "F_norm": y, "F": y, "n_pixels": 100,
                         "sem_group_frames": 1.0,
                         **{f"F_norm_jk{g}": reps[g] for g in range(t)}})


def test_mae_sem_from_the_excess_rings_correlation():
    """Rings correlated in time (τ = 3 frames), T = 120: the MAE's standard error, with
    the autocorrelation of the excess rings' series together, matches the scatter of the
    MAE over independent runs; τ, the window and the degrees of freedom are recorded,
    and ± t₀.₉₇₅(dof) sem holds the mean MAE in about 95 % of the runs."""
    from scipy.stats import t as t_dist

    exp = experiment()
    opt = FluctuationOptions(fit_start_d=1.0, excess_from_outer_d=3.0)
    rng = np.random.default_rng(21)
    fits = [fluctuation_fit(_correlated_profile(rng), exp, opt) for _ in range(60)]
    mae = np.array([f["mae"] for f in fits])
    sem = np.array([f["mae_sem"] for f in fits])
    assert np.std(mae, ddof=1) / np.sqrt(np.mean(sem**2)) == pytest.approx(1.0, abs=0.2)
    tau = np.array([f["mae_sem_autocorrelation_time_frames"] for f in fits])
    assert np.median(tau) == pytest.approx(3.0, rel=0.3)
    dof = np.array([f["mae_sem_dof"] for f in fits])
    assert np.all((dof > 3) & (dof < 119))
    assert all(f["mae_sem_window_frames"] >= 1 for f in fits)
    inside = np.abs(mae - mae.mean()) <= t_dist.ppf(0.975, dof) * sem
    assert inside.mean() >= 0.85
    # the noise-debiased MAE's error uses the same correlation time
    dsem = np.array([f["mae_debiased_sem"] for f in fits])
    assert np.std([f["mae_debiased"] for f in fits], ddof=1) / np.sqrt(np.mean(dsem**2)) \
        == pytest.approx(1.0, abs=0.25)
