"""Faster soft-disk DEM kernel (numba), the same physics as :mod:`.dem_kernel`.

Same contact law, wall model, operation order and therefore the same numbers (tested
bit for bit against :func:`granlab.plugins.twin.dem_kernel.run_steps`); faster because

* the Verlet list is built from a cell list (O(n), instead of a sweep over x);
* per-pair and per-disk damping prefactors ``g sqrt(m_eff k)`` are computed once per
  list, not every step;
* a disk's wall window is searched only over the segments that can reach it (a bound
  from the outline's radial extent; the others provably stay a radius away), its
  vertices moved once, not once per segment end, in scratch arrays allocated once per
  chunk, and the helpers are inlined (no per-disk call overhead).

All lengths m, masses kg, forces N, times s. Argument groups are tuples (numba reads
them as typed tuples), see :func:`run_steps_fast`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

import granlab.core.engine.numba_cache  # noqa: F401 - stamps the kernels' disk cache

from .dem_kernel import _seg_closest


@njit(cache=True)
def build_pairs_cells(x, y, rad, skin, old_i, old_j, old_xi, n_old):
    """Verlet list of pairs (i < j) closer than r_i + r_j + skin, sorted by i * n + j,
    found through a cell list of cell size 2 max(r) + skin; carries the tangential springs
    of pairs already in the old list. Arrays (n,) in, (m,) out: i, j, spring (m)."""
    n = x.size
    reach = 2.0 * rad.max() + skin
    x0, y0 = x.min(), y.min()
    nx_ = int((x.max() - x0) / reach) + 1
    ny_ = int((y.max() - y0) / reach) + 1
    cx = ((x - x0) / reach).astype(np.int64)
    cy = ((y - y0) / reach).astype(np.int64)
    cid = cx * ny_ + cy
    start = np.zeros(nx_ * ny_ + 1, np.int64)
    for i in range(n):
        start[cid[i] + 1] += 1
    for c in range(nx_ * ny_):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    members = np.empty(n, np.int64)
    for i in range(n):
        members[fill[cid[i]]] = i
        fill[cid[i]] += 1
    cap = 8 * n + 16
    pi = np.empty(cap, np.int64)
    pj = np.empty(cap, np.int64)
    m = 0
    for i in range(n):
        for ax in range(max(cx[i] - 1, 0), min(cx[i] + 2, nx_)):
            for ay in range(max(cy[i] - 1, 0), min(cy[i] + 2, ny_)):
                c = ax * ny_ + ay
                for q in range(start[c], start[c + 1]):
                    j = members[q]
                    if j <= i:
                        continue
                    dx, dy = x[j] - x[i], y[j] - y[i]
                    lim = rad[i] + rad[j] + skin
                    if dx * dx + dy * dy < lim * lim:
                        if m == cap:
                            cap *= 2
                            pi2 = np.empty(cap, np.int64)
                            pj2 = np.empty(cap, np.int64)
                            pi2[:m] = pi[:m]
                            pj2[:m] = pj[:m]
                            pi, pj = pi2, pj2
                        pi[m] = i
                        pj[m] = j
                        m += 1
    pi, pj = pi[:m], pj[:m]
    key = pi * n + pj
    srt = np.argsort(key)
    pi, pj, key = pi[srt], pj[srt], key[srt]
    xi = np.zeros(m)
    if n_old > 0:
        okey = old_i[:n_old] * n + old_j[:n_old]
        osrt = np.argsort(okey)
        okey_s = okey[osrt]
        pos = np.searchsorted(okey_s, key)
        for k in range(m):
            if pos[k] < n_old and okey_s[pos[k]] == key[k]:
                xi[k] = old_xi[:n_old][osrt[pos[k]]]
    return pi, pj, xi


@njit(cache=True)
def pair_damping(pi, pj, mass, kn, kt, gn_c, gt_c):
    """Per-pair normal and tangential dashpot prefactors g sqrt(m_eff k), (m,) each (N s/m)."""
    gn = np.empty(pi.size)
    gt = np.empty(pi.size)
    for k in range(pi.size):
        i, j = pi[k], pj[k]
        m_eff = mass[i] * mass[j] / (mass[i] + mass[j])
        gn[k] = gn_c * np.sqrt(m_eff * kn)
        gt[k] = gt_c * np.sqrt(m_eff * kt)
    return gn, gt


@njit(cache=True, inline="always")
def _force(dlt, vn, vt, xi, gn, gt, kn, kt, mu, dt):
    """:func:`dem_kernel._contact_force` with the dashpot prefactors given."""
    fn = kn * dlt + gn * vn
    if fn < 0.0:
        fn = 0.0
    xi = xi + vt * dt
    ft = -kt * xi - gt * vt
    lim = mu * fn
    if abs(ft) > lim:
        ft = lim if ft > 0 else -lim
        xi = -ft / kt
    return fn, ft, xi


@njit(cache=True, inline="always")
def _pair_forces(disks, pairs, p, last, rec, f, nrec):
    x, y, vx, vy, w, rad = disks[0], disks[1], disks[2], disks[3], disks[4], disks[5]
    pi, pj, pxi, pgn, pgt = pairs
    fx, fy, tq = f
    kn, kt, mu, dt = p[3], p[4], p[7], p[15]
    for k in range(pi.size):
        i, j = pi[k], pj[k]
        dx, dy = x[j] - x[i], y[j] - y[i]
        dist = np.sqrt(dx * dx + dy * dy)
        dlt = rad[i] + rad[j] - dist
        if dlt <= 0.0:
            pxi[k] = 0.0
            continue
        nx, ny = dx / dist, dy / dist
        tx, ty = -ny, nx
        ai, aj = rad[i] - 0.5 * dlt, rad[j] - 0.5 * dlt
        vrx = vx[i] - vx[j] - (w[i] * ai + w[j] * aj) * ny
        vry = vy[i] - vy[j] + (w[i] * ai + w[j] * aj) * nx
        vn = vrx * nx + vry * ny
        vt = vrx * tx + vry * ty
        fn, ft, pxi[k] = _force(dlt, vn, vt, pxi[k], pgn[k], pgt[k], kn, kt, mu, dt)
        gx, gy = -fn * nx + ft * tx, -fn * ny + ft * ty
        fx[i] += gx
        fy[i] += gy
        fx[j] -= gx
        fy[j] -= gy
        tq[i] += ai * ft
        tq[j] += aj * ft
        if last and fn > 0.0:
            rec[0][nrec], rec[1][nrec] = i, j
            rec[2][nrec], rec[3][nrec] = gx, gy
            rec[4][nrec], rec[5][nrec] = x[i] + ai * nx, y[i] + ai * ny
            nrec += 1
    return nrec


@njit(cache=True)
def _walls_step(disks, walls, ws, p, sc, rec, last, nrec):
    """Disk-wall contacts of one step (the reference kernel's wall loop, same order and
    numbers); forces into ``sc[7:10]``, wall loads into ``ws[4]``. Returns ``nrec``."""
    x, y, vx, vy, w, rad, wgn, wgt = (disks[0], disks[1], disks[2], disks[3], disks[4],
                                      disks[5], disks[8], disks[9])
    wbx, wby, wr, wlim, wleaf, wpsi = walls
    slot_seg, slot_xi, u_leaf, wall_out, t_leaf = ws[0], ws[1], ws[2], ws[4], ws[5]
    dd, qxs, qys, vx_, vy_, trig, dv2, fx, fy, tq = sc
    phi, omega_in, s_out, kn, kt, mu_wall, dt = p[0], p[1], p[2], p[3], p[4], p[8], p[15]
    rlo_in, rlo_out, leaf_kt = p[17], p[18], p[20]
    nseg = wbx.shape[1]
    nl = t_leaf.size
    two_pi = 2.0 * np.pi
    cphi, sphi = np.cos(phi), np.sin(phi)
    rw_out = wlim[1] + s_out + u_leaf.min() * wpsi.min()
    extra = 0.0  # angular reach added by tangential leaf shifts, in segments
    if leaf_kt > 0.0:
        extra = np.abs(t_leaf).max() / rlo_out * nseg / two_pi + 1.0
    for i in range(x.size):
        rp = np.sqrt(x[i] * x[i] + y[i] * y[i])
        if rp - rad[i] > wlim[0] + 1e-9 and rp + rad[i] < rw_out - 1e-9:
            for wl in range(2):  # touches neither wall: its wall springs are gone
                if slot_seg[i, wl, 0] != -1 or slot_seg[i, wl, 1] != -1:
                    for sl in range(2):
                        slot_seg[i, wl, sl] = -1
                        slot_xi[i, wl, sl] = 0.0
            continue
        thp = np.arctan2(y[i], x[i])
        for wl in range(2):
            if wl == 0:
                rw = wlim[0]
                th_loc = thp - phi
                rlo, band = rlo_in, max(0.0, rp - rw)
                far = rp - rad[i] > rw + 1e-9
            else:
                rw = rw_out
                th_loc = thp
                rlo, band = rlo_out, max(0.0, rlo_out - rp)
                far = rp + rad[i] < rw - 1e-9
            # a wall point at radius R >= rlo, angle dth from the disk centre, lies at
            # distance^2 (rp - R)^2 + 4 rp R sin^2(dth / 2) >= band^2 + 4 rp rlo
            # sin^2(dth / 2): only segments of the wedge where that can be < r^2
            # (+ 2 segments) can touch the disk
            s2 = (rad[i] * rad[i] * (1.0 + 1e-6) - band * band) / (4.0 * rp * rlo)
            if far or s2 <= 0.0:
                for sl in range(2):
                    slot_seg[i, wl, sl] = -1
                    slot_xi[i, wl, sl] = 0.0
                continue
            k0 = int(np.floor((th_loc % two_pi) / two_pi * nseg))
            hw = int(np.ceil(1.5 * rad[i] / (0.8 * rw) * nseg / two_pi)) + 2
            nwin = 2 * hw + 1
            if 2 * hw + 2 > vx_.size:
                raise ValueError("wall window larger than its scratch array")
            frac = (th_loc % two_pi) / two_pi * nseg - k0
            reach = 2.0 * np.arcsin(np.sqrt(min(s2, 1.0))) * nseg / two_pi + 2.0
            if wl == 1:
                reach += extra
            lo = max(0, int(hw - 1 + frac - reach))
            hi = min(nwin - 1, int(hw + frac + reach) + 1)
            # the window's vertices lo .. hi + 1 where they are now
            sv = (k0 - hw + lo) % nseg
            for q in range(lo, hi + 2):
                if q > lo:
                    sv += 1
                    if sv == nseg:
                        sv = 0
                ax, ay = wbx[wl, sv], wby[wl, sv]
                if wl == 0:
                    vx_[q], vy_[q] = cphi * ax - sphi * ay, sphi * ax + cphi * ay
                else:
                    lf = wleaf[sv]
                    ua = s_out + (u_leaf[lf] * wpsi[sv] if lf >= 0 else 0.0)
                    vx_[q], vy_[q] = ax * (1 + ua / wr[wl, sv]), ay * (1 + ua / wr[wl, sv])
                    if leaf_kt > 0.0 and lf >= 0:  # the leaf dragged along the wall
                        ts = t_leaf[lf] * wpsi[sv] / wr[wl, sv]
                        vx_[q] -= ay * ts
                        vy_[q] += ax * ts
                dv2[q] = (x[i] - vx_[q]) ** 2 + (y[i] - vy_[q]) ** 2
            # distances; +inf where provably >= r (distance^2 >= min end distance^2 -
            # length^2 / 4): neither a contact nor a smaller neighbour of one
            bound = rad[i] * rad[i] * (1.0 + 1e-9)
            for q in range(lo, hi + 1):
                l2 = (vx_[q + 1] - vx_[q]) ** 2 + (vy_[q + 1] - vy_[q]) ** 2
                if min(dv2[q], dv2[q + 1]) - 0.25 * l2 >= bound:
                    dd[q] = np.inf
                else:
                    qxs[q], qys[q], dd[q] = _seg_closest(x[i], y[i], vx_[q], vy_[q],
                                                         vx_[q + 1], vy_[q + 1])
            if lo > 0:
                dd[lo - 1] = np.inf
            if hi < nwin - 1:
                dd[hi + 1] = np.inf
            ns0, ns1, nx0, nx1 = -1, -1, 0.0, 0.0
            nc = 0
            for q in range(max(1, lo), min(nwin - 1, hi + 1)):
                if not (dd[q] < rad[i] and dd[q] <= dd[q - 1] and dd[q] < dd[q + 1]
                        and nc < 2):
                    continue
                seg = (k0 - hw + q) % nseg
                xi = 0.0
                for sl in range(2):
                    os_ = slot_seg[i, wl, sl]
                    if os_ >= 0:
                        dseg = abs(os_ - seg)
                        dseg = min(dseg, nseg - dseg)
                        if dseg <= hw:
                            xi = slot_xi[i, wl, sl]
                dlt = rad[i] - dd[q]
                nx, ny = (qxs[q] - x[i]) / dd[q], (qys[q] - y[i]) / dd[q]
                rq = np.sqrt(qxs[q] ** 2 + qys[q] ** 2)
                if (wl == 0 and rp < rq) or (wl == 1 and rp > rq):
                    dlt = rad[i] + dd[q]  # centre beyond the wall surface: push back out
                    nx, ny = -nx, -ny
                tx, ty = -ny, nx
                ai = rad[i] - dlt
                vwx, vwy = 0.0, 0.0
                if wl == 0:
                    vwx, vwy = -omega_in * qys[q], omega_in * qxs[q]
                vrx = vx[i] - w[i] * ai * ny - vwx
                vry = vy[i] + w[i] * ai * nx - vwy
                vn = vrx * nx + vry * ny
                vt = vrx * tx + vry * ty
                fn, ft, xi = _force(dlt, vn, vt, xi, wgn[i], wgt[i], kn, kt, mu_wall, dt)
                gx, gy = -fn * nx + ft * tx, -fn * ny + ft * ty
                fx[i] += gx
                fy[i] += gy
                tq[i] += ai * ft
                if wl == 1:
                    rq = np.sqrt(qxs[q] ** 2 + qys[q] ** 2)
                    fr = -(gx * qxs[q] + gy * qys[q]) / rq
                    wall_out[0] += fr
                    lf = wleaf[seg]
                    if lf >= 0:
                        wall_out[2 + lf] += fr * wpsi[seg]
                        if leaf_kt > 0.0:  # force on the leaf along the wall
                            wall_out[2 + nl + lf] += (gx * qys[q] - gy * qxs[q]) / rq * wpsi[seg]
                else:
                    wall_out[1] += -(qxs[q] * gy - qys[q] * gx)
                if last and fn > 0.0:
                    rec[0][nrec], rec[1][nrec] = i, -1 - wl
                    rec[2][nrec], rec[3][nrec] = gx, gy
                    rec[4][nrec], rec[5][nrec] = qxs[q], qys[q]
                    nrec += 1
                if nc == 0:
                    ns0, nx0 = seg, xi
                else:
                    ns1, nx1 = seg, xi
                nc += 1
            slot_seg[i, wl, 0], slot_seg[i, wl, 1] = ns0, ns1
            slot_xi[i, wl, 0], slot_xi[i, wl, 1] = nx0, nx1
    return nrec


@njit(cache=True)
def run_steps_fast(nsteps, disks, pairs, walls, ws, p, rec):
    """Advance ``nsteps`` semi-implicit Euler steps in place; returns (n recorded, phi).

    disks : (x, y, vx, vy, w, rad, mass, inertia, wgn, wgt), arrays (n,); wgn, wgt the
        disk-wall dashpot prefactors g sqrt(m k).
    pairs : (i, j, spring, gn, gt), arrays (m,) (:func:`build_pairs_cells`,
        :func:`pair_damping`).
    walls : (wbx, wby, wr, wlim, wleaf, wpsi): outlines (2, nseg) m, their vertex radii
        (2, nseg), (2,) reach of the inner and outer outline, leaf of each outer vertex
        (-1 none) and its deflection shape (nseg,).
    ws : (slot_seg (n, 2, 2), slot_xi (n, 2, 2), u_leaf, v_leaf, wall_out, t_leaf,
        vt_leaf) wall state: radial deflection (m) and velocity of each leaf, the loads
        (radial force on the outer wall, torque on the inner one, the radial and, with
        tangential leaves, the tangential generalised force on each leaf), the leaves'
        shift along the wall (m) and its velocity.
    p : floats (phi, omega_in, s_out, kn, kt, gn_c, gt_c, mu, mu_wall, basal_mu_g, v_reg,
        leaf_k, leaf_m, leaf_c, skin (unused), dt, record, rlo_in, rlo_out, extra, leaf_kt,
        leaf_ct): ``rlo_*`` a
        lower bound of the radius of every point of the inner / outer outline (m; the
        outer one includes ``s_out``), ``extra`` unused, ``leaf_kt``, ``leaf_ct``: the
        tangential stiffness (N/m, 0 = off) and damping (N s/m) of a leaf.
    rec : (i, j, fx, fy, xc, yc, x, y) recording arrays (the old kernel's ``rec_*``).
    """
    x, y, vx, vy, w, mass, inertia = (disks[0], disks[1], disks[2], disks[3], disks[4],
                                      disks[6], disks[7])
    u_leaf, v_leaf, wall_out, t_leaf, vt_leaf = ws[2], ws[3], ws[4], ws[5], ws[6]
    omega_in = p[1]
    basal_mu_g, v_reg, leaf_k, leaf_m, leaf_c, dt = p[9], p[10], p[11], p[12], p[13], p[15]
    leaf_kt, leaf_ct = p[20], p[21]
    record = p[16] > 0.0
    n, nl = x.size, t_leaf.size
    nscr = 2 * int(np.ceil(1.5 * disks[5].max() / (0.8 * walls[3][0]) * walls[0].shape[1]
                           / (2.0 * np.pi))) + 8
    fx, fy, tq = np.zeros(n), np.zeros(n), np.zeros(n)
    sc = (np.empty(nscr), np.empty(nscr), np.empty(nscr), np.empty(nscr + 1),
          np.empty(nscr + 1), np.zeros(6), np.empty(nscr + 1), fx, fy, tq)
    phi = p[0]
    nrec = 0
    for step in range(nsteps):
        last = record and step == nsteps - 1
        fx[:] = 0.0
        fy[:] = 0.0
        tq[:] = 0.0
        wall_out[:] = 0.0
        nrec = _pair_forces(disks, pairs, p, last, rec, (fx, fy, tq), nrec)
        nrec = _walls_step(disks, walls, ws, (phi,) + p[1:], sc, rec, last, nrec)
        if last:
            rec[6][:] = x
            rec[7][:] = y
        for i in range(n):
            if basal_mu_g > 0.0:
                sp = np.sqrt(vx[i] ** 2 + vy[i] ** 2)
                c = basal_mu_g * mass[i] / max(sp, v_reg)
                fx[i] -= c * vx[i]
                fy[i] -= c * vy[i]
            vx[i] += fx[i] / mass[i] * dt
            vy[i] += fy[i] / mass[i] * dt
            w[i] += tq[i] / inertia[i] * dt
            x[i] += vx[i] * dt
            y[i] += vy[i] * dt
        if leaf_m > 0.0:
            for lf in range(u_leaf.size):
                v_leaf[lf] += (wall_out[2 + lf] - leaf_k * u_leaf[lf]
                               - leaf_c * v_leaf[lf]) / leaf_m * dt
                u_leaf[lf] += v_leaf[lf] * dt
                if u_leaf[lf] < 0.0:
                    u_leaf[lf] = 0.0
                    v_leaf[lf] = max(v_leaf[lf], 0.0)
            if leaf_kt > 0.0:  # along the wall: no stop
                for lf in range(nl):
                    vt_leaf[lf] += (wall_out[2 + nl + lf] - leaf_kt * t_leaf[lf]
                                    - leaf_ct * vt_leaf[lf]) / leaf_m * dt
                    t_leaf[lf] += vt_leaf[lf] * dt
        phi += omega_in * dt
    return nrec, phi
