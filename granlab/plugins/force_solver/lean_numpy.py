"""Small hand-written stand-ins for numba's implementations of a few numpy functions
(numba): the same results bit for bit, a fraction of the compile time.

numba compiles its own implementation of ``np.linalg.solve``, ``np.median``, ``np.sort``
and ``np.argsort`` as a tree of small kernels (argument checks, layout copies, generic
sort drivers) and links that tree into every solver kernel that reaches it, where LLVM
optimises it again; in the force solver these implementations were a large share of the
cold compile (``docs/cluster.md``, "Compilation"). The functions here do the same
arithmetic in the same order with less code:

* :func:`solve` calls the same LAPACK routine (``dgesv`` of SciPy's LAPACK, through
  ``scipy.linalg.cython_lapack``) on the same column-major copy as ``np.linalg.solve``;
* :func:`median` and :func:`order_statistic` select with numba's median-of-three
  partition (any exact selection gives the same values);
* :func:`argsort` is numba's quicksort (insertion sort below 15 elements), NaNs last.
"""

from __future__ import annotations

import llvmlite.binding as ll
import numba as nb
import numpy as np
from numba import types
from numba.extending import get_cython_function_address

import granlab.core.engine.numba_cache  # noqa: F401 - stamps the kernels' disk cache

_SYMBOL = "granlab_lapack_dgesv"
ll.add_symbol(_SYMBOL, get_cython_function_address("scipy.linalg.cython_lapack", "dgesv"))
_I = types.CPointer(types.int32)  # LAPACK's Fortran integer (32-bit in SciPy's LAPACK)
_D = types.CPointer(types.float64)
_dgesv = types.ExternalFunction(_SYMBOL, types.void(_I, _I, _D, _I, _I, _D, _I, _I))

_SMALL_SORT = 15  # numba's quicksort: insertion sort below this size
_MAX_STACK = 100


@nb.njit(cache=True)
def solve(a, b):
    """Solution x (n,) of ``a @ x = b`` for a square float64 ``a`` (n, n) and ``b`` (n,):
    LU with partial pivoting (LAPACK ``dgesv``), as ``np.linalg.solve``. Raises
    ``np.linalg.LinAlgError`` for infs or NaNs in ``a`` or ``b`` and for a singular
    ``a``, with numpy's messages."""
    n = b.size
    af = np.empty((n, n))  # row j of af = column j of a: a in column-major order
    for i in range(n):
        for j in range(n):
            v = a[i, j]
            if not np.isfinite(v):
                raise np.linalg.LinAlgError("Array must not contain infs or NaNs.")
            af[j, i] = v
    x = b.copy()
    for i in range(n):
        if not np.isfinite(x[i]):
            raise np.linalg.LinAlgError("Array must not contain infs or NaNs.")
    if n == 0:
        return x
    ints = np.empty(3, np.int32)  # n (= lda = ldb), nrhs, info
    ints[0] = n
    ints[1] = 1
    ints[2] = 0
    ipiv = np.empty(n, np.int32)
    _dgesv(ints.ctypes, ints[1:].ctypes, af.ctypes, ints.ctypes, ipiv.ctypes, x.ctypes,
           ints.ctypes, ints[2:].ctypes)
    if ints[2] != 0:
        raise np.linalg.LinAlgError("Matrix is singular to machine precision.")
    return x


@nb.njit(cache=True, inline="always")
def _lt(a, b):
    """``a < b`` with NaN after every number (numpy's and numba's sort order)."""
    return a < b or (np.isnan(b) and not np.isnan(a))


@nb.njit(cache=True)
def _partition(v, low, high):
    """Partition ``v[low:high + 1]`` in place around its median of three (numba's
    selection pivot); returns the pivot's final index."""
    mid = (low + high) >> 1
    if _lt(v[mid], v[low]):
        v[low], v[mid] = v[mid], v[low]
    if _lt(v[high], v[mid]):
        v[high], v[mid] = v[mid], v[high]
    if _lt(v[mid], v[low]):
        v[low], v[mid] = v[mid], v[low]
    pivot = v[mid]
    v[high], v[mid] = v[mid], v[high]
    i = low
    j = high - 1
    while True:
        while i < high and _lt(v[i], pivot):
            i += 1
        while j >= low and _lt(pivot, v[j]):
            j -= 1
        if i >= j:
            break
        v[i], v[j] = v[j], v[i]
        i += 1
        j -= 1
    v[i], v[high] = v[high], v[i]
    return i


@nb.njit(cache=True)
def _select(v, k, low, high):
    """The ``k``-th smallest of ``v[low:high + 1]`` (``v`` reordered in place)."""
    i = _partition(v, low, high)
    while i != k:
        if i < k:
            low = i + 1
        else:
            high = i - 1
        i = _partition(v, low, high)
    return v[k]


@nb.njit(cache=True)
def median(x):
    """Median of the 1-D float64 array ``x`` without NaNs (NaN if empty), as
    ``np.median``: the middle value, or the mean of the two middle values."""
    v = x.copy()
    n = v.size
    if n == 0:
        return np.nan
    half = n >> 1
    if n & 1:
        return _select(v, half, np.int64(0), n - 1)
    low = np.int64(0)
    high = n - 1
    k = half - 1
    while True:  # the k-th and (k+1)-th smallest together (numba's _select_two)
        i = _partition(v, low, high)
        if i < k:
            low = i + 1
        elif i > k + 1:
            high = i - 1
        elif i == k:
            _select(v, k + 1, i + 1, high)
            break
        else:
            _select(v, k, low, i - 1)
            break
    return (v[k] + v[k + 1]) / 2


@nb.njit(cache=True)
def order_statistic(x, k):
    """``np.sort(x)[k]`` of the 1-D float64 array ``x`` (NaNs last) without sorting all
    of it."""
    v = x.copy()
    return _select(v, k, np.int64(0), v.size - 1)


@nb.njit(cache=True)
def argsort(x):
    """``np.argsort(x)`` of a 1-D float64 array (int64 indices, NaNs last): numba's
    quicksort, the same order for equal values too."""
    n = x.size
    r = np.arange(n)
    if n < 2:
        return r
    lows = np.zeros(_MAX_STACK, np.int64)
    highs = np.zeros(_MAX_STACK, np.int64)
    highs[0] = n - 1
    top = 1
    while top > 0:
        top -= 1
        low = lows[top]
        high = highs[top]
        while high - low >= _SMALL_SORT:
            i = _arg_partition(x, r, low, high)
            if high - i > i - low:  # push the larger part, go on with the smaller
                if high > i:
                    lows[top] = i + 1
                    highs[top] = high
                    top += 1
                high = i - 1
            else:
                if i > low:
                    lows[top] = low
                    highs[top] = i - 1
                    top += 1
                low = i + 1
        for i in range(low + 1, high + 1):  # insertion sort of r[low:high + 1]
            k = r[i]
            v = x[k]
            j = i
            while j > low and _lt(v, x[r[j - 1]]):
                r[j] = r[j - 1]
                j -= 1
            r[j] = k
    return r


@nb.njit(cache=True)
def _arg_partition(x, r, low, high):
    """numba's quicksort partition of the indices ``r[low:high + 1]`` by ``x``."""
    mid = (low + high) >> 1
    if _lt(x[r[mid]], x[r[low]]):
        r[low], r[mid] = r[mid], r[low]
    if _lt(x[r[high]], x[r[mid]]):
        r[high], r[mid] = r[mid], r[high]
    if _lt(x[r[mid]], x[r[low]]):
        r[low], r[mid] = r[mid], r[low]
    pivot = x[r[mid]]
    r[high], r[mid] = r[mid], r[high]
    i = low
    j = high - 1
    while True:
        while i < high and _lt(x[r[i]], pivot):
            i += 1
        while j >= low and _lt(pivot, x[r[j]]):
            j -= 1
        if i >= j:
            break
        r[i], r[j] = r[j], r[i]
        i += 1
        j -= 1
    r[i], r[high] = r[high], r[i]
    return i
