"""One BLAS thread while a chunk runs, so every executor gives the same bits.

A multi-threaded BLAS splits a matrix product or a factorisation among its threads and
adds the partial sums in another order, which changes the last bits of the result.
dask workers run with one BLAS thread; a serial run in a process with N threads would
not, and the tables of the two would differ by ~1e-8 relative. :func:`one_blas_thread`
sets every BLAS library loaded in this process (NumPy's, SciPy's and OpenCV's each bring
their own OpenBLAS) to one thread for the duration of a ``with`` block and restores the
previous counts afterwards, through ``threadpoolctl`` (the library scikit-learn and
NumPy's documentation use for this; it finds the loaded libraries on every platform).
New worker processes are also started with the thread variables of :data:`THREAD_ENV`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

from threadpoolctl import threadpool_info, threadpool_limits

#: environment that pins BLAS/OpenMP thread pools of a process started with it
THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
              "BLIS_NUM_THREADS": "1"}


def blas_threads() -> dict[str, int]:
    """Thread count of each loaded BLAS library, by file name."""
    return {os.path.basename(d["filepath"]): int(d["num_threads"])
            for d in threadpool_info() if d.get("user_api") == "blas"}


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the block with every loaded BLAS on one thread; restore afterwards.

    SciPy's BLAS is loaded first if it is not yet, so that a stage importing SciPy
    inside the block cannot get a multi-threaded copy for its first chunk only."""
    import scipy.linalg  # noqa: F401 - loads SciPy's OpenBLAS, so it is pinned too

    with threadpool_limits(limits=1, user_api="blas"):
        yield
