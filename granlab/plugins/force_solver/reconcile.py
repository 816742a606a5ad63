"""Newton's-third-law reconciliation: one consistent force network from one-sided fits.

Every disk-disk contact gets one force vector (the force on its lower-index side);
each wall contact its own. A sparse weighted least-squares fits these vectors to the
one-sided estimates together with the force and torque balance of every disk
(weighted rows). Each estimate enters through its normal and tangential components,
each with its own weight (:func:`reconcile_nt`; the solver uses the inverse variances
``1 / f_n_sem^2`` and ``1 / f_t_sem^2``), so a side whose tangential force the fringes
barely fix holds its partner's normal force firmly and its tangential part loosely;
:func:`reconcile` gives both components one weight.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.linalg import lsqr


def side_vectors(beta, alpha, f):
    """(n, 2) force vectors on the disk: f along the inward normal rotated by alpha."""
    ang = np.asarray(beta) + np.pi + np.asarray(alpha)
    return np.c_[np.cos(ang), np.sin(ang)] * np.asarray(f)[:, None]


def _unknowns(disk: np.ndarray, other: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(m,) unknown of each side (a disk pair's two sides share one; a wall side has its
    own; numbered in order of first appearance), (m,) sign of the side's force on that
    unknown (+1: the lower-index side or a wall), and the number of unknowns."""
    m = disk.size
    lo, hi = np.minimum(disk, other), np.maximum(disk, other)
    n = int(max(disk.max(), other.max(), 0)) + 1 if m else 1
    key = np.where(other >= 0, lo * n + hi, -1 - np.arange(m))
    _, first, inv = np.unique(key, return_index=True, return_inverse=True)
    rank = np.empty(first.size, np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(first.size)
    sign = np.where((other < 0) | (disk < other), 1.0, -1.0)
    return rank[inv.ravel()], sign, int(first.size)


def reconcile_nt(disk, other, beta, alpha, f, weights: tuple,
                 balance_weight: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Reconciled angle and magnitude (m,) of every contact side.

    ``disk``, ``other`` (m,) int (other < 0: a wall); ``beta``, ``alpha`` (m,) rad and
    ``f`` (m,) N: the one-sided estimates; ``weights`` = (w_n, w_t), (m,) each, >= 0:
    weights of the normal and tangential components; ``balance_weight``: weight of the
    per-disk balance rows relative to the mean side weight.
    """
    disk, other, beta = np.asarray(disk), np.asarray(other), np.asarray(beta, float)
    m = disk.size
    if m == 0:
        return np.zeros(0), np.zeros(0)
    est = side_vectors(beta, alpha, f)
    unk, sign, nu = _unknowns(disk, other)
    w_n = np.sqrt(np.maximum(np.asarray(weights[0], float), 0.0))
    w_t = np.sqrt(np.maximum(np.asarray(weights[1], float), 0.0))
    n = -np.c_[np.cos(beta), np.sin(beta)]  # inward normal; tangent (-n_y, n_x)
    t = np.c_[-n[:, 1], n[:, 0]]
    # rows 2s, 2s + 1: the normal and tangential component of side s
    rows = np.repeat(np.arange(2 * m), 2)
    cols = np.repeat(np.c_[2 * unk, 2 * unk].ravel(), 2) + np.tile([0, 1], 2 * m)
    vals = np.c_[(w_n * sign)[:, None] * n, (w_t * sign)[:, None] * t].ravel()
    rhs = np.c_[w_n * (n[:, 0] * est[:, 0] + n[:, 1] * est[:, 1]),
                w_t * (t[:, 0] * est[:, 0] + t[:, 1] * est[:, 1])].ravel()
    wb = balance_weight * float(np.mean(np.sqrt(0.5 * (w_n**2 + w_t**2))))
    nx, ny = np.cos(beta), np.sin(beta)
    # three rows per disk (in disk order): net force x, y and torque of its sides
    disks, q = np.unique(disk, return_inverse=True)
    q = q.ravel()
    ws = wb * sign
    row0 = 2 * m + 3 * q
    rows = np.r_[rows, row0, row0 + 1, row0 + 2, row0 + 2]
    cols = np.r_[cols, 2 * unk, 2 * unk + 1, 2 * unk, 2 * unk + 1]
    vals = np.r_[vals, ws, ws, -wb * sign * ny, ws * nx]
    r = 2 * m + 3 * disks.size
    rhs = np.r_[rhs, np.zeros(3 * disks.size)]
    a = coo_matrix((vals, (rows, cols)), shape=(r, 2 * nu)).tocsr()
    sol = lsqr(a, np.asarray(rhs), atol=1e-12, btol=1e-12)[0].reshape(nu, 2)
    vec = sol[unk] * sign[:, None]
    f_r = np.hypot(vec[:, 0], vec[:, 1])
    alpha_r = np.mod(np.arctan2(vec[:, 1], vec[:, 0]) - beta - np.pi + np.pi,
                     2 * np.pi) - np.pi
    return alpha_r, f_r


def reconcile(disk, other, beta, alpha, f, weight, balance_weight: float = 1.0):
    """Joint third-law reconciliation with one weight per side (both components alike):
    :func:`reconcile_nt` with ``weights = (weight, weight)``.

    Parameters
    ----------
    disk, other : (m,) int, the side's disk and the other disk (negative: wall).
    beta, alpha, f : (m,) one-sided rim angle (rad), force angle (rad), magnitude (N).
    weight : (m,) fit-quality weights of the sides (>= 0).
    balance_weight : weight of the per-disk force/torque balance rows, relative to the
        mean side weight.

    Returns
    -------
    alpha_r, f_r : (m,) reconciled angle and magnitude of every side (a pair's two
        sides then satisfy f_ij = f_ji, alpha_ij = alpha_ji).
    """
    return reconcile_nt(disk, other, beta, alpha, f, (weight, weight), balance_weight)


def third_law_mismatch(disk, other, f, alpha, beta) -> np.ndarray:
    """|F_ij + F_ji| / mean(|F_ij|, |F_ji|) per disk-disk pair (one value per pair, in the
    order of the pairs' (i < j) sides)."""
    disk, other, f = np.asarray(disk), np.asarray(other), np.asarray(f)
    vec = side_vectors(beta, alpha, f)
    last, first = _pair_sides(disk, other)
    s = last[np.flatnonzero(first & (disk < other))]  # a pair's (i, j) side ...
    t = partner_index(disk, other)[s]  # ... and its (j, i) side
    s, t = s[t >= 0], t[t >= 0]
    den = 0.5 * (f[s] + f[t])
    ok = den > 0
    v = vec[s[ok]] + vec[t[ok]]
    return np.hypot(v[:, 0], v[:, 1]) / den[ok]


def _pair_sides(disk: np.ndarray, other: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(m,) the last side with each side's (disk, other), and (m,) bool: the side is
    the first with it (walls: -1 and False)."""
    m = disk.size
    last, first = np.full(m, -1, np.int64), np.zeros(m, bool)
    pair = np.flatnonzero(other >= 0)
    if pair.size:
        n = int(max(disk.max(), other.max())) + 1
        key = disk[pair] * n + other[pair]
        _, a, inv = np.unique(key, return_index=True, return_inverse=True)
        _, b = np.unique(key[::-1], return_index=True)
        last[pair] = pair[pair.size - 1 - b][inv.ravel()]
        first[pair[a]] = True
    return last, first


def partner_index(disk, other) -> np.ndarray:
    """(m,) index of the side (j, i) of each disk-disk side (i, j) (the last one, should
    it repeat); -1: a wall side, or no such side."""
    disk, other = np.asarray(disk, np.int64), np.asarray(other, np.int64)
    out = np.full(disk.size, -1, np.int64)
    pair = np.flatnonzero(other >= 0)
    if pair.size == 0:
        return out
    n = int(max(disk.max(), other.max())) + 1
    key = disk[pair] * n + other[pair]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    last = np.r_[ks[1:] != ks[:-1], True]  # the last side of each (i, j) in the sort
    keys, sides = ks[last], pair[order[last]]
    want = other[pair] * n + disk[pair]
    pos = np.minimum(np.searchsorted(keys, want), keys.size - 1)
    hit = keys[pos] == want
    out[pair[hit]] = sides[pos[hit]]
    return out
