"""The force solver's stand-ins for numba's numpy implementations give the same results
bit for bit (granlab.plugins.force_solver.lean_numpy)."""

import numba as nb
import numpy as np
import pytest

from granlab.plugins.force_solver import lean_numpy as lean


@nb.njit(cache=True)
def _numba_numpy(x, k, a, b):
    """What the solver's kernels called before: numba's own implementations."""
    return np.median(x), np.sort(x)[k], np.argsort(x), np.linalg.solve(a, b)


def _same(u, v) -> bool:
    return bool(np.array_equal(u, v, equal_nan=True))


def test_same_results_as_numbas_numpy_on_random_inputs():
    rng = np.random.default_rng(3)
    for case in range(600):
        n = int(rng.integers(1, 90))
        x = rng.random(n)
        if case % 3 == 0:  # ties: argsort must order equal values as numba does
            x = np.round(x * 4.0) / 4.0
        if case % 7 == 0:
            x[rng.random(n) < 0.2] = np.nan
        k = int(rng.integers(0, n))
        m = int(rng.integers(1, 13))
        a = rng.standard_normal((m, m)) + np.diag(rng.random(m))
        b = rng.standard_normal(m)
        med, kth, order, sol = _numba_numpy(x, k, a, b)
        if not np.isnan(x).any():  # median: NaN-free input (numba's order is arbitrary)
            assert lean.median(x) == med, case
        assert _same(lean.order_statistic(x, k), kth), case
        assert np.array_equal(lean.argsort(x), order), case
        assert np.array_equal(lean.solve(a, b), sol), case  # bit for bit, same LAPACK


def test_solve_non_symmetric_and_inputs_unchanged():
    a = np.array([[0.0, 2.0, 1.0], [1.0, 1.0, 0.0], [3.0, 0.0, 1.0]])
    b = np.array([1.0, 2.0, 3.0])
    a0, b0 = a.copy(), b.copy()
    x = lean.solve(a, b)
    assert np.allclose(a0 @ x, b0, rtol=0, atol=1e-14)
    assert np.array_equal(a, a0) and np.array_equal(b, b0)


def test_solve_errors_as_numpy():
    with pytest.raises(np.linalg.LinAlgError, match="singular"):
        lean.solve(np.ones((3, 3)), np.ones(3))
    bad = np.eye(2)
    bad[0, 1] = np.nan
    with pytest.raises(np.linalg.LinAlgError, match="infs or NaNs"):
        lean.solve(bad, np.ones(2))
    with pytest.raises(np.linalg.LinAlgError, match="infs or NaNs"):
        lean.solve(np.eye(2), np.array([1.0, np.inf]))


def test_median_of_empty_and_even_sizes():
    assert np.isnan(lean.median(np.zeros(0)))
    assert lean.median(np.array([4.0, 1.0, 3.0, 2.0])) == 2.5
    assert lean.median(np.array([5.0, 1.0, 3.0])) == 3.0
