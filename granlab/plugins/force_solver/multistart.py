"""Many cheap starts for one disk (numba): a quasi-random design over the total force,
the per-contact shares and the force angles, each refined by a few Levenberg–Marquardt
steps on a pixel subsample with the geometry computed once; the best few are returned
for polishing by :mod:`granlab.plugins.force_solver.disk_solve`. With the optics blur,
:func:`blurred_starts` ranks the design with the blurred model.

Units: pixels (cell axes, y up) and the reduced force ``ft = f / (f_sigma * pixel_size)``.
"""

from __future__ import annotations

import numba as nb
import numpy as np

import granlab.core.engine.numba_cache  # noqa: F401 - stamps the kernels' disk cache
from granlab.plugins.force_solver.kernel_types import Blur, Disk, Problem
from granlab.plugins.force_solver.lean_numpy import argsort
from granlab.plugins.force_solver.linear_lm import (
    _lm_loop,
    balance_rows,
    blurred_cost,
    geometry,
    problem,
    to_cartesian,
    to_polar,
)
from granlab.plugins.force_solver.scans import balanced_guess, resolved

# the design: per-contact shares within exp(+-1) of the G^2 split, |alpha| <= 0.4
MULTI_SHARE_SPREAD = 1.0
MULTI_ALPHA = 0.4
# the blurred design's LM steps use only pixels of sparse fringes (below this density
# per px at the design's middle total), which the blur leaves nearly intact: fitted there
# the unblurred model's landscape keeps the right basin, on every resolved pixel it does not
SPARSE_NYQ = 0.15
DESIGN_STRIDE = 8  # every 8th sparse-fringe pixel for the blurred design's LM steps
RANK_STRIDE = 2  # every 2nd resolved pixel for the blurred ranking of the starts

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
    t = lo * (hi / lo) ** halton(index, np.int64(2))
    w = np.empty(k)
    al = np.empty(k)
    for m in range(k):
        w[m] = base[m] * np.exp(share_spread * (2.0 * halton(index, _PRIMES[1 + m]) - 1.0))
        al[m] = alpha_half * (2.0 * halton(index, _PRIMES[1 + k + m]) - 1.0)
    f = balanced_guess(beta, w, k)
    return f * (t / f.sum()), al


@nb.njit(cache=True, inline="always")  # one call site: see docs/cluster.md
def lm_geometry(prob, pv, max_iter):
    """A few Levenberg–Marquardt steps on the precomputed :class:`Problem` ``prob``
    (intensity fixed: ``prob.fit_int`` False) from ``pv`` (projected first). For many
    cheap starts on one disk: the geometry is computed once. Returns (pv, cost, pixel
    ss)."""
    st, _, _ = _lm_loop(prob, pv, max_iter)
    return st.pv, st.cost, st.ss


@nb.njit(cache=True, inline="always")  # one call site: see docs/cluster.md
def cheap_starts(d, base, lo, hi, cfg, n_starts, n_keep):
    """``n_starts`` design starts (:func:`design_start`, totals ``lo``-``hi`` along the
    split ``base``), each ``cfg.multistart_iter`` LM steps with the intensity fixed on the
    pixels of ``d`` (a :class:`~granlab.plugins.force_solver.kernel_types.Disk`, usually a
    subsample, its ``wb`` the balance weight for it); returns the ``n_keep`` best as
    (ft, alpha) arrays of shape (n_keep, k), best first."""
    k = d.beta.size
    prob = problem(d.xs, d.ys, d, d.data, np.bool_(False), cfg)
    costs = np.empty(n_starts)
    pvs = np.empty((n_starts, 2 * k))
    for s in range(n_starts):
        f, al = design_start(s + 1, d.beta, base, lo, hi, MULTI_SHARE_SPREAD, MULTI_ALPHA)
        pv, cost, _ = lm_geometry(prob, to_cartesian(d.beta, f, al), cfg.multistart_iter)
        costs[s] = cost
        pvs[s] = pv
    return best_starts(d.beta, pvs, costs, n_keep)


@nb.njit(cache=True, inline="always")  # one call site: see docs/cluster.md
def blurred_starts(d, base, lo, hi, cfg, n_starts, n_keep):
    """The design of :func:`cheap_starts` for disk ``d`` fitted with the optics blur
    (``d.grid.taps`` not empty).

    Each start takes ``cfg.multistart_iter`` unblurred LM steps on every
    ``DESIGN_STRIDE``-th pixel of sparse fringes (fringe density below ``SPARSE_NYQ`` per
    px at the design's middle total ``sqrt(lo hi)``, where the blur leaves the fringes
    nearly intact), and is then ranked by the **blurred** model's relative cost on every
    ``RANK_STRIDE``-th pixel resolved at its own forces (0.5 fringes per px). Returns the
    ``n_keep`` best (ft, alpha), each (n_keep, k), best first."""
    k = d.beta.size
    sub = resolved(d.xs, d.ys, d.radius, d.beta, base * np.sqrt(lo * hi),
                   SPARSE_NYQ)[::DESIGN_STRIDE]
    q = Disk(d.xs[sub], d.ys[sub], d.data[sub], d.radius, d.beta,
             d.wb * np.sqrt(sub.size / d.xs.size), d.scale, d.offset, d.grid)
    prob = problem(q.xs, q.ys, q, q.data, np.bool_(False), cfg)
    ema, emb = geometry(d.grid.exs, d.grid.eys, d.radius, d.beta)
    costs = np.empty(n_starts)
    pvs = np.empty((n_starts, 2 * k))
    rank = np.int64(RANK_STRIDE)
    for s in range(n_starts):
        f, al = design_start(s + 1, d.beta, base, lo, hi, MULTI_SHARE_SPREAD, MULTI_ALPHA)
        pv, _, _ = lm_geometry(prob, to_cartesian(d.beta, f, al), cfg.multistart_iter)
        pvs[s] = pv
        costs[s] = blurred_rel_cost(ema, emb, d, pv, cfg.dark, rank)
    return best_starts(d.beta, pvs, costs, n_keep)


@nb.njit(cache=True)
def best_starts(beta, pvs, costs, n_keep):
    """The ``n_keep`` lowest-cost of the Cartesian starts ``pvs`` (n, 2k) as (ft, alpha),
    each (n_keep, k), best first."""
    k = beta.size
    order = argsort(costs)
    n_out = min(n_keep, costs.size)
    f_out = np.empty((n_out, k))
    a_out = np.empty((n_out, k))
    for j in range(n_out):
        f_out[j], a_out[j] = to_polar(beta, pvs[order[j]])
    return f_out, a_out


@nb.njit(cache=True)
def blurred_rel_cost(ema, emb, d, pv, dark, stride):
    """Relative cost (sum of squares over the data's variance, balance rows included) of
    the blurred model at the Cartesian forces ``pv`` on every ``stride``-th pixel of disk
    ``d`` resolved at those forces (0.5 fringes per px), intensity refitted; ``ema, emb``
    the geometry of the eval pixels of ``d.grid``."""
    g = d.grid
    ft, _ = to_polar(d.beta, pv)
    sel = resolved(d.xs, d.ys, d.radius, d.beta, ft, 0.5)[::stride]
    ld = d.data[sel]
    var = max(((ld - ld.mean()) ** 2).sum(), 1e-12)
    blur = Blur(g.erow, g.ecol, g.frow[sel], g.fcol[sel], g.ngrid, g.taps)
    prob = Problem(ema, emb, balance_rows(d.beta, d.wb * np.sqrt(sel.size / d.xs.size)),
                   ld, d.beta, blur, dark, np.bool_(True), 0.0, 0.0, d.scale, d.offset)
    c, _, _, _ = blurred_cost(prob, pv)
    return c / var
