"""Many cheap starts for one disk (numba): a quasi-random design over the total force,
the per-contact shares and the force angles, each refined by a few Levenberg–Marquardt
steps on a pixel subsample with the geometry computed once; the best few are returned
for polishing by :mod:`granlab.plugins.forces.disk_solve`. With the optics blur,
:func:`blurred_starts` ranks the design with the blurred model.

Units: pixels (cell axes, y up) and the reduced force ``ft = f / (f_sigma * pixel_size)``.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from granlab.plugins.forces.linear_lm import (
    balance_rows,
    blurred_cost,
    geometry,
    lm_geometry,
    to_cartesian,
    to_polar,
)
from granlab.plugins.forces.scans import balanced_guess, resolved

_PRIMES = np.array([2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59, 61, 67,
                    71, 73, 79, 83, 89, 97, 101, 103, 107, 109, 113, 127])


@nb.njit(cache=True)
def halton(index, base):
    """Radical inverse of ``index`` (>= 1) in ``base``: one Halton coordinate in (0, 1)."""
    f = 1.0
    r = 0.0
    i = index
    while i > 0:
        f = f / base
        r = r + f * (i % base)
        i = i // base
    return r


@nb.njit(cache=True)
def design_start(index, beta, base, lo, hi, share_spread, alpha_half):
    """Start ``index`` of the Halton design: total log-uniform in [lo, hi], shares
    ``base * exp(share_spread * u)`` (u uniform in [-1, 1]) balanced, alpha uniform in
    [-alpha_half, alpha_half]. Returns (ft, alpha), each (k,)."""
    k = beta.size
    t = lo * (hi / lo) ** halton(index, 2)
    w = np.empty(k)
    al = np.empty(k)
    for m in range(k):
        w[m] = base[m] * np.exp(share_spread * (2.0 * halton(index, _PRIMES[1 + m]) - 1.0))
        al[m] = alpha_half * (2.0 * halton(index, _PRIMES[1 + k + m]) - 1.0)
    f = balanced_guess(beta, w, k)
    return f * (t / f.sum()), al


@nb.njit(cache=True)
def cheap_starts(xs, ys, data, radius, beta, base, lo, hi, wb, dark, amax, tol, a0, b0,
                 n_starts, n_iter, n_keep, share_spread, alpha_half):
    """``n_starts`` design starts, each ``n_iter`` LM steps on the pixels ``xs, ys``
    (a subsample; ``wb`` the balance weight for it); returns the ``n_keep`` best as
    (ft, alpha) arrays of shape (n_keep, k), best first."""
    k = beta.size
    ma, mb = geometry(xs, ys, radius, beta)
    bal = balance_rows(beta, wb)
    costs = np.empty(n_starts)
    pvs = np.empty((n_starts, 2 * k))
    for s in range(n_starts):
        f, al = design_start(s + 1, beta, base, lo, hi, share_spread, alpha_half)
        pv, cost, _ = lm_geometry(ma, mb, bal, data, beta, to_cartesian(beta, f, al), dark,
                                  n_iter, amax, tol, a0, b0)
        costs[s] = cost
        pvs[s] = pv
    return best_starts(beta, pvs, costs, n_keep)


@nb.njit(cache=True)
def blurred_starts(xs, ys, data, bz, radius, beta, base, lo, hi, wb, dark, amax, tol, a0,
                   b0, n_starts, n_iter, n_keep, share_spread, alpha_half, sparse_nyq,
                   stride, rank_stride):
    """The design of :func:`cheap_starts` for a disk fitted with the optics blur
    (``bz`` as in :func:`granlab.plugins.forces.disk_solve.final_pass`, taps not empty).

    Each start takes ``n_iter`` unblurred LM steps on every ``stride``-th pixel of sparse
    fringes (fringe density below ``sparse_nyq`` per px at the design's middle total
    ``sqrt(lo hi)``, where the blur leaves the fringes nearly intact), and is then ranked
    by the **blurred** model's relative cost on every ``rank_stride``-th pixel resolved at
    its own forces (0.5 fringes per px). Returns the ``n_keep`` best (ft, alpha), each
    (n_keep, k), best first."""
    k = beta.size
    sub = resolved(xs, ys, radius, beta, base * np.sqrt(lo * hi), sparse_nyq)[::stride]
    ma, mb = geometry(xs[sub], ys[sub], radius, beta)
    bal = balance_rows(beta, wb * np.sqrt(sub.size / xs.size))
    qd = data[sub]
    ema, emb = geometry(bz[2], bz[3], radius, beta)
    costs = np.empty(n_starts)
    pvs = np.empty((n_starts, 2 * k))
    for s in range(n_starts):
        f, al = design_start(s + 1, beta, base, lo, hi, share_spread, alpha_half)
        pv, _, _ = lm_geometry(ma, mb, bal, qd, beta, to_cartesian(beta, f, al), dark,
                               n_iter, amax, tol, a0, b0)
        pvs[s] = pv
        costs[s] = blurred_rel_cost(ema, emb, xs, ys, data, bz, radius, beta, pv, wb, dark,
                                    a0, b0, rank_stride)
    return best_starts(beta, pvs, costs, n_keep)


@nb.njit(cache=True)
def best_starts(beta, pvs, costs, n_keep):
    """The ``n_keep`` lowest-cost of the Cartesian starts ``pvs`` (n, 2k) as (ft, alpha),
    each (n_keep, k), best first."""
    k = beta.size
    order = np.argsort(costs)
    n_out = min(n_keep, costs.size)
    f_out = np.empty((n_out, k))
    a_out = np.empty((n_out, k))
    for j in range(n_out):
        f_out[j], a_out[j] = to_polar(beta, pvs[order[j]])
    return f_out, a_out


@nb.njit(cache=True)
def blurred_rel_cost(ema, emb, xs, ys, data, bz, radius, beta, pv, wb, dark, a0, b0, stride):
    """Relative cost (sum of squares over the data's variance, balance rows included) of
    the blurred model at the Cartesian forces ``pv`` on every ``stride``-th pixel resolved
    at those forces (0.5 fringes per px); ``ema, emb`` the geometry of the eval pixels
    ``bz[2], bz[3]``."""
    frow, fcol, _, _, erow, ecol, ngrid, taps = bz
    ft, _ = to_polar(beta, pv)
    sel = resolved(xs, ys, radius, beta, ft, 0.5)[::stride]
    ld = data[sel]
    var = max(((ld - ld.mean()) ** 2).sum(), 1e-12)
    blur = (erow, ecol, frow[sel], fcol[sel], ngrid, taps)
    c, _, _, _ = blurred_cost(ema, emb, balance_rows(beta, wb * np.sqrt(sel.size / xs.size)),
                              ld, pv, dark, True, a0, b0, blur)
    return c / var
