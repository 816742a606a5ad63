"""Overlap-free disk packings in an annulus (numba kernels, SI units).

:func:`relax` removes overlaps by repeated pairwise separation (a position-based,
inertia-free relaxation), with the walls as circles ``r_min <= r <= r_max``; it seeds
the DEM (and the rendering benchmark) with an overlap-free random packing.
"""

from __future__ import annotations

import numpy as np
from numba import njit

import granlab.core.engine.numba_cache  # noqa: F401 - stamps the kernels' disk cache


@njit(cache=True)
def _pairs_sorted(x, y, rad, order, reach):
    """Candidate pairs (i < j in ``order`` sweep) with |dx| < reach: arrays (m,), (m,)."""
    n = x.size
    cap = 16 * n + 16
    pi = np.empty(cap, np.int64)
    pj = np.empty(cap, np.int64)
    m = 0
    for a in range(n):
        i = order[a]
        for b in range(a + 1, n):
            j = order[b]
            dx = x[j] - x[i]
            if dx > reach:
                break
            dy = y[j] - y[i]
            if abs(dy) > reach:
                continue
            if dx * dx + dy * dy < (rad[i] + rad[j] + 0.25 * reach) ** 2:
                if m == cap:
                    cap2 = 2 * cap
                    pi2 = np.empty(cap2, np.int64)
                    pj2 = np.empty(cap2, np.int64)
                    pi2[:m] = pi[:m]
                    pj2[:m] = pj[:m]
                    pi, pj, cap = pi2, pj2, cap2
                pi[m] = i
                pj[m] = j
                m += 1
    return pi[:m], pj[:m]


@njit(cache=True)
def _relax_kernel(x, y, rad, r_in, r_out, iters, tol, tangential):
    """In-place separation of overlapping disks; returns the worst overlap left (m).

    ``tangential`` in [0, 1] scales the azimuthal part of each push (1 = along the
    centre line; smaller values favour radial pushes).
    """
    n = x.size
    worst = 0.0
    reach = 2.0 * rad.max() * 1.3
    for it in range(iters):
        if it % 5 == 0:
            order = np.argsort(x)
            pi, pj = _pairs_sorted(x, y, rad, order, reach)
        worst = 0.0
        for k in range(pi.size):
            i, j = pi[k], pj[k]
            dx = x[j] - x[i]
            dy = y[j] - y[i]
            d = np.sqrt(dx * dx + dy * dy) + 1e-15
            ov = rad[i] + rad[j] - d
            if ov > 0.0:
                worst = max(worst, ov)
                ux, uy = dx / d, dy / d
                if tangential < 1.0:
                    xm, ym = 0.5 * (x[i] + x[j]), 0.5 * (y[i] + y[j])
                    rm = np.sqrt(xm * xm + ym * ym) + 1e-15
                    er_x, er_y = xm / rm, ym / rm
                    ur = ux * er_x + uy * er_y
                    ut = -ux * er_y + uy * er_x
                    ut *= tangential
                    ux = ur * er_x - ut * er_y
                    uy = ur * er_y + ut * er_x
                    nrm = np.sqrt(ux * ux + uy * uy) + 1e-15
                    ux, uy = ux / nrm, uy / nrm
                s = 0.5 * (ov + 0.1 * tol)
                x[i] -= s * ux
                y[i] -= s * uy
                x[j] += s * ux
                y[j] += s * uy
        for i in range(n):
            r = np.sqrt(x[i] * x[i] + y[i] * y[i]) + 1e-15
            lo = r_in + rad[i]
            hi = r_out - rad[i]
            if r < lo or r > hi:
                worst = max(worst, max(lo - r, r - hi))
                rn = min(max(r, lo), hi)
                x[i] *= rn / r
                y[i] *= rn / r
        if worst < tol:
            break
    return worst


def relax(x: np.ndarray, y: np.ndarray, rad: np.ndarray, r_in: float, r_out: float,
          iters: int = 2000, tol: float = 1e-6, tangential: float = 1.0) -> float:
    """Remove overlaps in place (arrays (n,), m). Returns the largest overlap left, m."""
    return float(_relax_kernel(x, y, rad, float(r_in), float(r_out), int(iters), float(tol),
                               float(tangential)))


def random_packing(rad: np.ndarray, r_in: float, r_out: float, rng: np.random.Generator,
                   tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Uniformly seeded, relaxed positions (x, y) in m of disks of radii ``rad`` (n,)."""
    n = rad.size
    u = rng.uniform(0.0, 1.0, n)
    r = np.sqrt(r_in**2 + u * (r_out**2 - r_in**2))
    th = rng.uniform(-np.pi, np.pi, n)
    x, y = r * np.cos(th), r * np.sin(th)
    rad_f = rad.astype(float)
    # grow the disks from 85 % of their size: a gentle start for dense fills
    for scale in (0.85, 0.92, 0.97, 1.0):
        relax(x, y, rad_f * scale, r_in, r_out, iters=3000, tol=tol)
    return x, y
