"""The two-packing comparison of the paper-set benchmark: its exact Spearman test and
how it adds tables to a results file without touching the others."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"
sys.path.insert(0, str(BENCH))

import bench_paper_packings as packings  # noqa: E402
import bench_paper_six as six  # noqa: E402


def test_spearman_exact_matches_scipy_and_the_exact_null():
    rng = np.random.default_rng(3)
    for _ in range(5):
        x, y = rng.normal(size=6), rng.normal(size=6)
        rho, p = packings.spearman_exact(list(x), list(y))
        assert rho == pytest.approx(stats.spearmanr(x, y).statistic)
        assert 0 < p <= 1
    # perfect order: only the identity and the reversal are as extreme, 2 of 720
    rho, p = packings.spearman_exact([1, 2, 3, 4, 5, 6], [10, 20, 30, 40, 50, 60])
    assert rho == pytest.approx(1.0) and p == pytest.approx(2 / 720)
    with pytest.raises(ValueError, match="n ≤ 8"):
        packings.spearman_exact(list(range(9)), list(range(9)))


def test_add_tables_replaces_only_the_tagged_tables(tmp_path):
    tag = six.SEED_TAG.format(seed=1)
    doc = {"benchmark": "paper_six", "title": "t", "command": "c", "date": "2026-01-01",
           "machine": "m", "data": "twin",
           "tables": [{"title": "seed 0 table", "columns": ["a"], "rows": [[1]]},
                      {"title": "old" + tag, "columns": ["a"], "rows": [[2]]}]}
    path = tmp_path / "paper_six.json"
    path.write_text(json.dumps(doc))
    six.add_tables(path, [{"title": "new" + tag, "columns": ["a"], "rows": [[3]],
                           "command": "c1"}], tag)
    got = json.loads(path.read_text())
    assert [t["title"] for t in got["tables"]] == ["seed 0 table", "new" + tag]
    assert got["command"] == "c" and got["tables"][1]["command"] == "c1"
    assert [t["title"] for t in six.other_tables(path, six.PACKING_MARK)] == ["new" + tag]
    with pytest.raises(SystemExit, match="seed-0"):
        six.add_tables(tmp_path / "missing.json", [], tag)


def test_a_seed0_rewrite_keeps_the_other_packings_and_drives(tmp_path):
    drive = six.DRIVE_TAG.format(cm_s=0.15)
    assert drive == " — drive 0.15 cm/s"
    titles = ["seed 0 table", "a" + six.SEED_TAG.format(seed=1), "b" + drive,
              "c" + six.SEED_TAG.format(seed=1) + drive]
    path = tmp_path / "paper_six.json"
    path.write_text(json.dumps({"tables": [{"title": t} for t in titles]}))
    kept = six.other_tables(path, six.PACKING_MARK, six.DRIVE_TAG.split("{")[0])
    assert [t["title"] for t in kept] == titles[1:]  # each once, in order


def test_pooled_config_names_both_packings_of_each_wall(tmp_path):
    import yaml

    dirs = []
    for seed in (0, 1):
        d = tmp_path / f"d{seed}"
        d.mkdir()
        (d / "six_config.yaml").write_text(yaml.safe_dump(
            {"experiments": [{"name": w, "path": f"/x/{seed}/{w}.yaml"} for w in ("SI", "LO")],
             "models": ["nonlocal-kk"]}))
        dirs.append(d)
    cfg = packings.pooled_config(dirs, [0, 1])
    assert [e["name"] for e in cfg["experiments"]] == ["SI-s0", "LO-s0", "SI-s1", "LO-s1"]
    assert cfg["experiments"][2]["path"] == "/x/1/SI.yaml"
    assert cfg["models"] == ["nonlocal-kk"]


def test_rate_comparison_counts_rings_in_combined_errors():
    import bench_paper_slow as slow

    rng = np.random.default_rng(5)
    v = np.geomspace(0.9, 0.002, 20)
    sem = 0.05 * v + 1e-4

    def rec(shift: float, mae: float) -> dict:
        return {"v": v * (1 + shift) + sem * rng.normal(0, 0.5, v.size), "v_sem": sem,
                "v_slip": v[-1], "v_slip_sem": sem[-1], "mae": mae, "mae_sem": 0.02}

    a, b = rec(0.0, 0.30), rec(0.0, 0.31)
    same = slow.compare(a, b)
    assert same["rings"] == 20 and same["within2"] == 20 and same["within1"] >= 14
    assert same["z_mae"] == pytest.approx(0.01 / np.hypot(0.02, 0.02))
    assert same["band"] == int((np.maximum(a["v"], b["v"]) >= slow.BAND_V).sum())
    assert slow.rate_independent(same)
    wider = slow.compare(rec(0.0, 0.30), rec(0.25, 0.30))  # a 25 % faster band: 5 errors
    assert wider["within1"] <= 2 and not slow.rate_independent(wider)
    assert not slow.rate_independent(slow.compare(rec(0.0, 0.30), rec(0.0, 0.40)))
