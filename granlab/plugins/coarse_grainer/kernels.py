"""Coarse-graining kernels: plain array functions (no I/O, no plugin machinery).

Conventions (docs/stages/coarse_grainer.md):

* 2-D stress in N/m, **compression positive**. One row of the ``contacts`` table
  (disk ``i``, force ``f`` acting *on* ``i`` at contact point ``c``) contributes the dyad
  ``D = -f ⊗ b`` (``D_ab = -f_a b_b``), ``b = c - x_i`` the branch from the centre of
  ``i`` to the contact point, spread uniformly along that half-branch. A pair appears
  twice, so the two half-branches make the full centre-to-centre branch; a wall contact
  has only its disk side (centre → contact point). The spatial integral of the field is
  therefore exactly ``sum D``.
* Width ``w`` is the **standard deviation per axis** of the 2-D kernel
  (``<x^2> = w^2``): the Gaussian ``exp(-s^2 / 2 w^2) / (2 pi w^2)`` is cut at
  ``cutoff_w * w`` (default 3) and renormalised to unit integral; the Lucy polynomial
  ``5 / (pi c^2) (1 + 3 s/c)(1 - s/c)^3`` has cutoff ``c = sqrt(56/5) w ≈ 3.35 w``, which
  gives it the same standard deviation ``w``.
* Radial profiles: polar components averaged over θ at fixed r, computed exactly with the
  angular moments ``K_n(r, ρ) = (1/2π) ∫ φ(|r e(θ) - ρ e(0)|) cos(nθ) dθ`` (n = 0, 2) of the
  kernel, tabulated on a fine ρ grid and linearly interpolated in ρ.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial import cKDTree

import granlab.core.engine.numba_cache  # noqa: F401 - stamps the kernels' disk cache

LUCY_CUTOFF_PER_W = float(np.sqrt(56.0 / 5.0))
KERNELS = ("gaussian", "lucy")


def kernel_cutoff_m(width_m: float, kind: str = "gaussian", cutoff_w: float = 3.0) -> float:
    """Support radius (m) of the kernel of standard deviation ``width_m``."""
    if kind == "gaussian":
        return float(cutoff_w * width_m)
    if kind == "lucy":
        return float(LUCY_CUTOFF_PER_W * width_m)
    raise ValueError(f"unknown kernel {kind!r} (known: {', '.join(KERNELS)})")


def kernel_value(
    dist_m: np.ndarray, width_m: float, kind: str = "gaussian", cutoff_w: float = 3.0
) -> np.ndarray:
    """2-D coarse-graining kernel φ(s) (1/m²) at distances ``dist_m`` (m, any shape).

    Normalised so that ``∫ φ dA = 1`` over the plane, including the cutoff.
    """
    s = np.asarray(dist_m, float)
    c = kernel_cutoff_m(width_m, kind, cutoff_w)
    inside = s < c
    if kind == "gaussian":
        norm = 2.0 * np.pi * width_m**2 * (1.0 - np.exp(-0.5 * cutoff_w**2))
        return np.where(inside, np.exp(-0.5 * (s / width_m) ** 2) / norm, 0.0)
    u = np.minimum(s / c, 1.0)
    return np.where(inside, 5.0 / (np.pi * c * c) * (1.0 + 3.0 * u) * (1.0 - u) ** 3, 0.0)


def branch_quadrature(n_points: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes ``s`` in (0, 1) and weights (sum 1) along a branch, shape (n,)."""
    x, w = np.polynomial.legendre.leggauss(int(n_points))
    return 0.5 * (x + 1.0), 0.5 * w


def contact_dyads(
    centre_x: np.ndarray, centre_y: np.ndarray, x_c: np.ndarray, y_c: np.ndarray,
    fx: np.ndarray, fy: np.ndarray,
) -> tuple[np.ndarray, ...]:
    """Branch vectors and dyads ``D = -f ⊗ b`` of contact rows, all shape (n,).

    Parameters
    ----------
    centre_x, centre_y : (n,) m, centre of disk i.
    x_c, y_c : (n,) m, contact point.
    fx, fy : (n,) N, force on disk i.

    Returns
    -------
    bx, by, dxx, dxy, dyx, dyy : (n,) arrays; ``b`` in m, ``D`` in N·m.
    """
    bx = np.asarray(x_c, float) - np.asarray(centre_x, float)
    by = np.asarray(y_c, float) - np.asarray(centre_y, float)
    fx = np.asarray(fx, float)
    fy = np.asarray(fy, float)
    return bx, by, -fx * bx, -fx * by, -fy * bx, -fy * by


def branch_deposits(
    centre_x: np.ndarray, centre_y: np.ndarray, bx: np.ndarray, by: np.ndarray,
    n_points: int = 3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Quadrature points along each half-branch: (px, py, weight, source row), shape (n·k,)."""
    s, w = branch_quadrature(n_points)
    px = (np.asarray(centre_x, float)[:, None] + s[None, :] * np.asarray(bx)[:, None]).ravel()
    py = (np.asarray(centre_y, float)[:, None] + s[None, :] * np.asarray(by)[:, None]).ravel()
    n = len(np.atleast_1d(centre_x))
    return px, py, np.tile(w, n), np.repeat(np.arange(n), len(s))


def stress_field(
    x: np.ndarray, y: np.ndarray, px: np.ndarray, py: np.ndarray, weight: np.ndarray,
    dyads: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    width_m: float, kind: str = "gaussian", cutoff_w: float = 3.0,
) -> np.ndarray:
    """Coarse-grained Cartesian tensor field at query points (N/m).

    Parameters
    ----------
    x, y : (m,) m, query points.
    px, py, weight : (n,) deposit points (m) and their weights (e.g. from
        :func:`branch_deposits`).
    dyads : four (n,) arrays ``(D_xx, D_xy, D_yx, D_yy)`` (N·m) of each deposit.

    Returns
    -------
    (m, 4) array: σ_xx, σ_xy, σ_yx, σ_yy at each query point.
    """
    q = np.column_stack([np.ravel(x), np.ravel(y)])
    p = np.column_stack([np.ravel(px), np.ravel(py)])
    c = kernel_cutoff_m(width_m, kind, cutoff_w)
    dm = cKDTree(q).sparse_distance_matrix(cKDTree(p), c, output_type="coo_matrix")
    phi = kernel_value(dm.data, width_m, kind, cutoff_w) * np.asarray(weight)[dm.col]
    out = np.zeros((len(q), 4))
    for k, d in enumerate(dyads):
        out[:, k] = np.bincount(dm.row, weights=phi * np.asarray(d)[dm.col], minlength=len(q))
    return out


@dataclass(frozen=True)
class RadialTable:
    """Angular moments of a kernel, ``K0, K2`` of shape (n_r, n_rho) in 1/m².

    ``rho_m`` is a uniform grid (spacing ``drho_m``); deposits outside it contribute
    nothing at the radii ``r_m`` (the grid spans ``[min r - cutoff, max r + cutoff]``).
    """

    r_m: np.ndarray
    rho_m: np.ndarray
    drho_m: float
    k0: np.ndarray
    k2: np.ndarray


def radial_table(
    r_m: np.ndarray, width_m: float, kind: str = "gaussian", cutoff_w: float = 3.0,
    drho_per_w: float = 0.01, n_theta: int = 64,
) -> RadialTable:
    """Tabulate ``K_n(r, ρ) = (1/2π) ∫ φ(|r e(θ) - ρ e(0)|) cos(nθ) dθ`` for n = 0, 2.

    Memoised: the same arguments return the same (read-only) table.

    The θ integral runs over the kernel's support only (``|x - p| < cutoff``) with
    ``n_theta`` Gauss–Legendre nodes, so it is exact to rounding for smooth kernels.
    """
    key = (np.asarray(r_m, float).tobytes(), float(width_m), kind, float(cutoff_w),
           float(drho_per_w), int(n_theta))
    if key not in _TABLES:
        if len(_TABLES) >= 16:
            _TABLES.pop(next(iter(_TABLES)))
        _TABLES[key] = _radial_table(np.array(r_m, float), width_m, kind, cutoff_w,
                                     drho_per_w, n_theta)
    return _TABLES[key]


_TABLES: dict = {}


def _radial_table(r, width_m, kind, cutoff_w, drho_per_w, n_theta) -> RadialTable:
    c = kernel_cutoff_m(width_m, kind, cutoff_w)
    h = drho_per_w * width_m
    lo = max(float(r.min()) - c - h, 0.0)
    n_rho = int(np.ceil((float(r.max()) + c + h - lo) / h)) + 1
    rho = lo + h * np.arange(n_rho)
    k0 = np.zeros((len(r), n_rho))
    k2 = np.zeros_like(k0)
    xg, wg = np.polynomial.legendre.leggauss(n_theta)
    step = max(1, int(4e6 // (n_rho * n_theta)))
    for a in range(0, len(r), step):
        k0[a:a + step], k2[a:a + step] = _angular_moments(
            r[a:a + step], rho, c, xg, wg, width_m, kind, cutoff_w)
    for arr in (r, rho, k0, k2):  # shared through the memo: read-only
        arr.flags.writeable = False
    return RadialTable(r, rho, h, k0, k2)


def inside_fraction(table: RadialTable, inner_radius_m: float,
                    outer_radius_m: float) -> np.ndarray:
    """Mass of the kernel centred at ``table.r_m`` that lies inside R_i < ρ < R_o, (n_r,).

    ``∫ 2πρ K0(r, ρ) dρ`` over the cell (midpoint rule on the table's ρ grid with the
    end cells cut at the walls); 1 far from the walls.
    """
    rho, h = table.rho_m, table.drho_m
    lo = np.clip(rho - 0.5 * h, inner_radius_m, outer_radius_m)
    hi = np.clip(rho + 0.5 * h, inner_radius_m, outer_radius_m)
    return table.k0 @ (2.0 * np.pi * rho * (hi - lo))


def _angular_moments(r, rho, c, xg, wg, width_m, kind, cutoff_w):
    rr, pp = r[:, None], rho[None, :]
    prod = rr * pp
    with np.errstate(divide="ignore", invalid="ignore"):
        cos_c = np.where(prod > 0, (rr * rr + pp * pp - c * c) / (2.0 * prod),
                         np.where(np.abs(rr - pp) < c, -1.0, 1.0))
    theta_c = np.arccos(np.clip(cos_c, -1.0, 1.0))  # 0 where the kernel cannot reach
    th = 0.5 * (xg + 1.0)[None, None, :] * theta_c[..., None]
    wt = 0.5 * wg[None, None, :] * theta_c[..., None] / np.pi
    dist = np.sqrt(np.maximum(rr[..., None] ** 2 + pp[..., None] ** 2
                              - 2.0 * prod[..., None] * np.cos(th), 0.0))
    phi = kernel_value(dist, width_m, kind, cutoff_w) * wt
    return phi.sum(axis=-1), (phi * np.cos(2.0 * th)).sum(axis=-1)


def _deposit(table: RadialTable, frame_index: np.ndarray, n_frames: int, rho: np.ndarray,
             values: list[np.ndarray]) -> list[np.ndarray]:
    """Linear (cloud-in-cell) deposit of per-point ``values`` onto (n_frames, n_rho)."""
    n_rho = len(table.rho_m)
    t = (rho - table.rho_m[0]) / table.drho_m
    m = np.floor(t).astype(np.int64)
    ok = (m >= 0) & (m < n_rho - 1)
    m, frac, fi = m[ok], (t - np.floor(t))[ok], frame_index[ok]
    base = fi * n_rho + m
    out = []
    for v in values:
        v = v[ok]
        acc = np.bincount(base, weights=v * (1.0 - frac), minlength=n_frames * n_rho)
        acc += np.bincount(base + 1, weights=v * frac, minlength=n_frames * n_rho)
        out.append(acc.reshape(n_frames, n_rho))
    return out


def radial_profiles(
    table: RadialTable, frame_index: np.ndarray, n_frames: int, px: np.ndarray,
    py: np.ndarray, weight: np.ndarray, dxx: np.ndarray, dxy: np.ndarray, dyx: np.ndarray,
    dyy: np.ndarray,
) -> dict[str, np.ndarray]:
    """θ-averaged polar stress components at ``table.r_m`` for each frame (N/m).

    Parameters
    ----------
    table : from :func:`radial_table`.
    frame_index : (n,) int in [0, n_frames), the frame of each deposit.
    px, py, weight : (n,) deposit points (m) and weights.
    dxx, dxy, dyx, dyy : (n,) dyad of each deposit (N·m).

    Returns
    -------
    dict of (n_frames, n_r) arrays: ``sigma_rr``, ``sigma_tt``, ``sigma_rt`` (the
    symmetric part (σ_rθ + σ_θr)/2) and ``sigma_asym`` (the antisymmetric part
    ``σ_rθ - sigma_rt`` = (D_xy - D_yx)/2 spread, ~0 for torque-balanced disks).
    """
    rho2 = np.maximum(px * px + py * py, 1e-300)
    rho = np.sqrt(rho2)
    c2, s2 = (px * px - py * py) / rho2, 2.0 * px * py / rho2
    w = np.asarray(weight, float)
    half_tr = 0.5 * (dxx + dyy) * w
    half_dev = 0.5 * (dxx - dyy)
    sym = 0.5 * (dxy + dyx)
    b = (half_dev * c2 + sym * s2) * w
    cc = (-half_dev * s2 + sym * c2) * w
    asym = 0.5 * (dxy - dyx) * w
    fi = np.asarray(frame_index, np.int64)
    a_, b_, c_, d_ = _deposit(table, fi, n_frames, rho, [half_tr, b, cc, asym])
    k0t, k2t = table.k0.T, table.k2.T
    iso, dev = a_ @ k0t, b_ @ k2t
    return {"sigma_rr": iso + dev, "sigma_tt": iso - dev, "sigma_rt": c_ @ k2t,
            "sigma_asym": d_ @ k0t}


def ring_virial(
    ring: np.ndarray, n_rings: int, theta: np.ndarray, dxx: np.ndarray, dxy: np.ndarray,
    dyx: np.ndarray, dyy: np.ndarray, ring_area_m2: np.ndarray,
) -> dict[str, np.ndarray]:
    """Ring-averaged virial stress: Σ (per-disk virial rotated to polar) / ring area (N/m).

    ``ring`` (n,) is the ring of the disk each dyad belongs to (-1: none) and ``theta`` (n,)
    the polar angle of that disk's centre. Returns (n_rings,) arrays ``sigma_rr``,
    ``sigma_tt``, ``sigma_rt`` (symmetric part).
    """
    ok = ring >= 0
    c, s = np.cos(theta[ok]), np.sin(theta[ok])
    xx, xy, yx, yy = dxx[ok], dxy[ok], dyx[ok], dyy[ok]
    srr = c * c * xx + c * s * (xy + yx) + s * s * yy
    stt = s * s * xx - c * s * (xy + yx) + c * c * yy
    srt = (yy - xx) * c * s + 0.5 * (xy + yx) * (c * c - s * s)
    out = {}
    for key, v in (("sigma_rr", srr), ("sigma_tt", stt), ("sigma_rt", srt)):
        out[key] = np.bincount(ring[ok], weights=v, minlength=n_rings) / ring_area_m2
    return out


@numba.njit(cache=True, nogil=True)
def _deposit_branches(frame_pos, cx, cy, bx, by, fx, fy, s_nodes, s_weights, rho0, h, out):
    n_rho = out.shape[2]
    for k in range(cx.shape[0]):
        fi = frame_pos[k]
        dxx, dxy = -fx[k] * bx[k], -fx[k] * by[k]
        dyx, dyy = -fy[k] * bx[k], -fy[k] * by[k]
        half_tr = 0.5 * (dxx + dyy)
        half_dev = 0.5 * (dxx - dyy)
        sym = 0.5 * (dxy + dyx)
        asym = 0.5 * (dxy - dyx)
        for q in range(s_nodes.shape[0]):
            px = cx[k] + s_nodes[q] * bx[k]
            py = cy[k] + s_nodes[q] * by[k]
            rho2 = px * px + py * py
            if rho2 <= 0.0:
                continue
            rho = np.sqrt(rho2)
            c2 = (px * px - py * py) / rho2
            s2 = 2.0 * px * py / rho2
            t = (rho - rho0) / h
            m = int(np.floor(t))
            if m < 0 or m >= n_rho - 1:
                continue
            fr = t - m
            w = s_weights[q]
            vals = (half_tr * w, (half_dev * c2 + sym * s2) * w,
                    (-half_dev * s2 + sym * c2) * w, asym * w)
            for j in range(4):
                out[j, fi, m] += vals[j] * (1.0 - fr)
                out[j, fi, m + 1] += vals[j] * fr


def branch_profiles(
    table: RadialTable, frame_index: np.ndarray, n_frames: int, centre_x: np.ndarray,
    centre_y: np.ndarray, bx: np.ndarray, by: np.ndarray, fx: np.ndarray, fy: np.ndarray,
    n_points: int = 3,
) -> dict[str, np.ndarray]:
    """Same as :func:`radial_profiles` for contact rows spread along their half-branches
    (fused, one pass: no per-point temporaries). Inputs (n,) per contact row: frame
    index, disk centre (m), branch (m), force on the disk (N)."""
    s, w = branch_quadrature(n_points)
    acc = np.zeros((4, n_frames, len(table.rho_m)))
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    _deposit_branches(np.ascontiguousarray(frame_index, dtype=np.int64), f64(centre_x),
                      f64(centre_y), f64(bx), f64(by), f64(fx), f64(fy), s, w,
                      float(table.rho_m[0]), float(table.drho_m), acc)
    k0t, k2t = table.k0.T, table.k2.T
    iso, dev = acc[0] @ k0t, acc[1] @ k2t
    return {"sigma_rr": iso + dev, "sigma_tt": iso - dev, "sigma_rt": acc[2] @ k2t,
            "sigma_asym": acc[3] @ k0t}
