"""Ensemble of several runs of one wall: random-effects mean with between-run variance."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from _runfixture import make_run
from scipy.stats import t as t_dist

import granlab
from granlab.cli import main
from granlab.core.engine.combine import combine_runs, random_effects
from granlab.core.errors import ConfigError, DataError


def test_equal_errors_give_the_textbook_numbers():
    # three runs, equal errors 1: mean 7/3, scatter var 7/3, τ² = 7/3 − 1 (both estimators
    # agree when the errors are equal), error sd/√3
    x, s = np.array([[1.0], [2.0], [4.0]]), np.ones((3, 1))
    var = np.var(x, ddof=1)
    for weights in ("equal", "random-effects"):
        re = random_effects(x, s, weights)
        assert re.mean[0] == pytest.approx(7 / 3)
        assert re.sem[0] == pytest.approx(np.sqrt(var / 3))
        assert re.between_sd[0] == pytest.approx(np.sqrt(var - 1))
        assert re.sem_within[0] == pytest.approx(1 / np.sqrt(3))
        assert re.n_runs[0] == 3


def test_no_excess_scatter_keeps_the_runs_own_error():
    # runs that agree better than their errors say: τ = 0; the random-effects error is
    # then the inverse-variance one (Hartung-Knapp would go below it)
    x, s = np.array([[1.0], [1.1], [0.95]]), np.array([[1.0], [2.0], [1.0]])
    re = random_effects(x, s, "random-effects")
    w = 1 / s[:, 0] ** 2
    assert re.between_sd[0] == 0.0
    assert re.mean[0] == pytest.approx(np.sum(w * x[:, 0]) / w.sum())
    assert re.sem[0] == pytest.approx(1 / np.sqrt(w.sum()))


def test_intervals_cover_the_ensemble_mean_with_packing_variance():
    # k = 5 runs, each with its own error 0.7-1.3 and a packing offset of sd 1.3: the
    # t(k-1) intervals hold the mean in 95 %; the runs' own errors alone do not
    rng = np.random.default_rng(1)
    k, m, tau = 5, 4000, 1.3
    s = rng.uniform(0.7, 1.3, (k, m))
    x = rng.normal(0, tau, (k, m)) + rng.normal(0, 1, (k, m)) * s
    q = t_dist.ppf(0.975, k - 1)
    for weights in ("equal", "random-effects"):
        re = random_effects(x, s, weights)
        assert 0.93 <= np.mean(np.abs(re.mean) / re.sem <= q) <= 0.985
        assert np.mean(np.abs(re.mean) / re.sem_within <= 1.96) < 0.82
    k = 40
    s = rng.uniform(0.7, 1.3, (k, 2000))
    x = rng.normal(0, tau, (k, 2000)) + rng.normal(0, 1, (k, 2000)) * s
    assert np.mean(random_effects(x, s).between_sd ** 2) == pytest.approx(tau**2, rel=0.05)


def test_too_few_runs_and_bad_shapes():
    re = random_effects(np.array([[1.0, 2.0], [np.nan, 3.0]]), np.ones((2, 2)))
    assert np.isnan(re.mean[0]) and re.n_runs.tolist() == [1, 2]
    with pytest.raises(DataError, match="shape"):
        random_effects(np.ones((2, 3)), np.ones((3, 2)))
    with pytest.raises(ConfigError, match="weights"):
        random_effects(np.ones((2, 1)), np.ones((2, 1)), "median")


def _runs(tmp_path, n=3):
    """n fake runs of the wall SI whose speed profiles differ by a packing factor."""
    dirs = []
    for k in range(n):
        d = make_run(tmp_path / f"run{k}", n_walls=1, seed=10 + k, with_model=False)
        p = d / "experiments" / "SI" / "velocity_profile.parquet"
        vel = pd.read_parquet(p)
        vel["v_theta"] *= 1.0 + 0.2 * (k - 1)
        vel.to_parquet(p, index=False)
        dirs.append(d)
    return dirs


def test_combine_runs_api_and_cli(tmp_path, capsys):
    dirs = _runs(tmp_path)
    res = granlab.combine_runs(dirs, out=tmp_path / "ens")
    vel = res["tables"]["velocity_profile"]
    each = np.array([pd.read_parquet(d / "experiments" / "SI" / "velocity_profile.parquet")
                     ["v_theta"].to_numpy() for d in dirs])
    assert res["wall"] == "SI" and (vel["n_runs"] == 3).all()
    np.testing.assert_allclose(vel["v_theta"], each.mean(axis=0))
    np.testing.assert_allclose(vel["v_sem"], each.std(axis=0, ddof=1) / np.sqrt(3))
    assert (vel["v_sem"] > 3 * vel["v_theta_sem_within"]).all()  # the packing factor
    slip = res["scalars"]["v_slip_m_s"]
    assert slip["n_runs"] == 3 and slip["dof"] == 2 and len(slip["runs"]) == 3
    doc = json.loads((tmp_path / "ens" / "combined.json").read_text())
    assert doc["scalars"]["v_slip_m_s"]["value"] == pytest.approx(slip["value"])
    assert pd.read_parquet(tmp_path / "ens" / "velocity_profile.parquet").shape == vel.shape

    code = main(["combine", *map(str, dirs), "-e", "SI", "--out", str(tmp_path / "cli"),
                 "--json"])
    out, _ = capsys.readouterr()
    assert code == 0 and json.loads(out)["scalars"]["v_slip_m_s"]["n_runs"] == 3
    assert (tmp_path / "cli" / "fluctuation_profile.parquet").is_file()


def test_combine_refuses_mixed_walls_and_missing_experiments(tmp_path, capsys):
    mixed = make_run(tmp_path / "mixed", n_walls=2, with_model=False)
    with pytest.raises(ConfigError, match=r"different walls.*SI.*SO"):
        combine_runs([mixed])
    one = make_run(tmp_path / "one", n_walls=1, with_model=False)
    with pytest.raises(ConfigError, match="at least two"):
        combine_runs([one])
    with pytest.raises(ConfigError, match="none of the experiments LO; it has: SI"):
        combine_runs([one, mixed], experiments=["LO"])
    code = main(["combine", str(mixed), "--out", str(tmp_path / "x")])
    assert code == 1 and "different walls" in capsys.readouterr().err
