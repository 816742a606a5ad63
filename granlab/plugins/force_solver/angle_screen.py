"""What makes the angle test of :mod:`.tangential` cheap: the optics blur as a sparse
matrix, and a quadratic screen of the hypotheses it tests.

The screen. At the free fit ``p_1`` (Cartesian reduced forces, and the intensity where
the disk fits its own) the cost is close to ``C_1 + (p - p_1)^T H (p - p_1)`` with
``H = J^T J + W^T W`` (pixel Jacobian ``J``, balance rows ``W``). Holding the angles
of a set ``S`` of contacts at 0 is the linear constraint ``A p = 0`` (one row per
contact: its tangential component), so the quadratic model's cost increase is
``(A p_1)^T (A H^-1 A^T)^-1 (A p_1)`` -- for one contact the Wald statistic
``(f_t / sem_t)^2`` in cost units -- and its minimiser is a start close to the held fit.
:func:`~.tangential.angle_test` refits (and so tests exactly) only the hypotheses whose
quadratic statistic is at most a factor ``screen`` above the threshold: one far above
it cannot pass, and needs no refit.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix

from .linear_lm import gauss_taps


def blur_matrix(blur: tuple) -> csr_matrix:
    """The optics blur of :class:`~.tangential.DiskPixels` ``blur`` = (sigma_px, ngrid,
    (erow, ecol), (frow, fcol), _) as a sparse (P, E) matrix: values at the E eval pixels
    (zero elsewhere on the ngrid x ngrid grid) to their blurred values at the P fitted
    pixels; the same as two ``gaussian_filter1d`` passes (``mode="constant"``)."""
    sigma, ngrid, (erow, ecol), (frow, fcol), _ = blur
    w = gauss_taps(float(sigma))  # the solver's taps (truncated at 3 sigma)
    rad = (w.size - 1) // 2
    index = np.full((ngrid + 2 * rad, ngrid + 2 * rad), -1)
    index[np.asarray(erow) + rad, np.asarray(ecol) + rad] = np.arange(len(erow))
    rows, cols, vals = [], [], []
    frow, fcol = np.asarray(frow), np.asarray(fcol)
    for a in range(-rad, rad + 1):
        for b in range(-rad, rad + 1):
            e = index[frow + a + rad, fcol + b + rad]
            ok = e >= 0
            rows.append(np.flatnonzero(ok))
            cols.append(e[ok])
            vals.append(np.full(int(ok.sum()), w[a + rad] * w[b + rad]))
    return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(frow.size, len(erow)))


class QuadraticCost:
    """The quadratic model of a disk's cost at its free fit (module docstring).

    ``pv`` (2k,): the free fit's Cartesian forces; ``jac`` (P, 2k): the model's pixel
    Jacobian there (intensity scale applied); ``extra`` (P, 2) or None: the Jacobian of
    the scale and offset where fitted; ``balance`` (3, 2k): the balance rows; ``beta``
    (k,): rim angles.
    """

    def __init__(self, pv: np.ndarray, jac: np.ndarray, extra: np.ndarray | None,
                 balance: np.ndarray, beta: np.ndarray):
        k = beta.size
        full = jac if extra is None else np.c_[jac, extra]
        bal = np.zeros((3, full.shape[1]))
        bal[:, :2 * k] = balance
        h = full.T @ full + bal.T @ bal
        self.hinv = np.linalg.pinv(h)
        self.p1 = np.r_[pv, np.zeros(full.shape[1] - 2 * k)]
        self.beta = beta
        self.tangent = np.zeros((k, full.shape[1]))  # tangent (sin b, -cos b) of contact m
        self.tangent[np.arange(k), np.arange(k)] = np.sin(beta)
        self.tangent[np.arange(k), k + np.arange(k)] = -np.cos(beta)

    def increase(self, held: np.ndarray) -> tuple[float, np.ndarray]:
        """Cost increase of holding the angles of ``held`` (k,) bool at 0, and the
        model's minimiser under that constraint (the parameter step from the free fit,
        forces first, then scale and offset where fitted)."""
        a = self.tangent[np.asarray(held, bool)]
        if a.shape[0] == 0:
            return 0.0, np.zeros_like(self.p1)
        ap = a @ self.p1
        m = a @ self.hinv @ a.T
        lam = np.linalg.lstsq(m, ap, rcond=None)[0]
        return float(ap @ lam), -self.hinv @ a.T @ lam
