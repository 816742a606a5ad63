"""PeGS2's rendering conventions (benchmarks/pegs2_forward.py): its balance step, its
pixel grid, and granlab's solver on a frame drawn that way."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

from pegs2_forward import pegs2_balance, render, solve, to_8bit  # noqa: E402


def test_balance_step_keeps_a_balanced_set_and_changes_an_unbalanced_one():
    beta = np.array([0.0, 2 * np.pi / 3, -2 * np.pi / 3])
    a, f = pegs2_balance(np.full(3, 2e-3), np.zeros(3), beta)
    assert np.allclose(f, 2e-3) and np.allclose(a, 0.0)
    # unbalanced normal forces: each becomes the resultant of the other two
    a, f = pegs2_balance(np.array([1e-3, 2e-3, 4e-3]), np.zeros(3), beta)
    assert np.allclose(f, [np.sqrt(4 + 16 - 8) * 1e-3, np.sqrt(1 + 16 - 4) * 1e-3,
                           np.sqrt(1 + 4 - 2) * 1e-3])
    # two contacts: the first magnitude for both, collinear (a diametral pair: alpha 0)
    a, f = pegs2_balance(np.array([1e-3, 3e-3]), np.zeros(2), np.array([0.0, np.pi]))
    assert np.allclose(f, 1e-3) and np.allclose(a, 0.0, atol=1e-12)


def _row_scene():
    """Three 44-px disks in a row (1-based centres), each under a diametral pair of
    normal forces (3, 4 and 2 mN): disk-disk contacts between them, walls (box left
    and right) at the ends. One-sided: each disk's image shows its own pair."""
    x = np.array([100.3, 196.6, 292.8])
    y = np.array([120.7, 121.2, 120.4])
    disk = np.array([0, 0, 1, 1, 2, 2])
    other = np.array([-3, 1, 0, 2, 1, -4])
    beta_img = np.array([np.pi, 0.0, np.pi, 0.0, np.pi, 0.0])
    f = np.array([3e-3, 3e-3, 4e-3, 4e-3, 2e-3, 2e-3])
    return {"x1": x, "y1": y, "r": np.full(3, 44.0), "disk": disk, "other": other,
            "beta_img": beta_img, "f": f, "alpha": np.zeros(6), "listed": f.copy(),
            "size": 400}


def test_solver_recovers_forces_from_pegs2_convention_renders():
    sc = _row_scene()
    # granlab's own grid: exact; PeGS2's (a disk 0.5 px wider in radius, sampled finer,
    # at the floored centre): 2-3 % low, the whole of the forward models' difference
    for conv, lo, hi in (("granlab", 0.99, 1.01), ("pegs2", 0.95, 0.995)):
        res, _ = solve(sc, to_8bit(render(sc, conv)))
        fn = res["f_side"] * np.cos(res["alpha_side"])
        order = [int(np.flatnonzero((sc["disk"] == d) & (sc["other"] == o))[0])
                 for d, o in zip(res["disk"], res["other"])]
        ratio = fn / sc["listed"][order]
        assert np.all((ratio > lo) & (ratio < hi)), (conv, ratio)
