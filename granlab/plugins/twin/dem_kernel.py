"""Soft-disk DEM kernel (numba): linear spring-dashpot, Coulomb friction with a
tangential spring (Cundall–Strack), disks against polygonal walls (SI units).

Walls are closed polygons sampled uniformly in angle (``granlab.core.slip.walls`` outlines):
wall 0 the inner wall (rigidly rotated by ``phi``), wall 1 the outer wall (pushed out
radially by ``s`` and per-leaf displacements ``u``). A disk touches a wall at each
local minimum of the distance to the polygon segments within an angular window, so a
smooth curve gives one contact and a cavity can give two.
"""

from __future__ import annotations

import numpy as np
from numba import njit

import granlab.core.engine.numba_cache  # noqa: F401 - stamps the kernels' disk cache


@njit(cache=True)
def build_pairs(x, y, rad, skin, old_i, old_j, old_xi, n_old):
    """Verlet list of pairs (i < j) closer than r_i + r_j + skin; carries tangential springs."""
    n = x.size
    order = np.argsort(x)
    reach = 2.0 * rad.max() + skin
    cap = 8 * n + 16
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
            lim = rad[i] + rad[j] + skin
            if dx * dx + dy * dy < lim * lim:
                if m == cap:
                    cap *= 2
                    pi2 = np.empty(cap, np.int64)
                    pj2 = np.empty(cap, np.int64)
                    pi2[:m] = pi[:m]
                    pj2[:m] = pj[:m]
                    pi, pj = pi2, pj2
                pi[m] = min(i, j)
                pj[m] = max(i, j)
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
def _seg_closest(px, py, ax, ay, bx, by):
    ex, ey = bx - ax, by - ay
    ll = ex * ex + ey * ey
    t = ((px - ax) * ex + (py - ay) * ey) / ll if ll > 0 else 0.0
    t = min(max(t, 0.0), 1.0)
    qx, qy = ax + t * ex, ay + t * ey
    return qx, qy, np.sqrt((px - qx) ** 2 + (py - qy) ** 2)


@njit(cache=True)
def _contact_force(dlt, vn, vt, xi, m_eff, kn, kt, gn_c, gt_c, mu, dt):
    """Normal and tangential force magnitudes and the updated tangential spring."""
    gn = gn_c * np.sqrt(m_eff * kn)
    fn = kn * dlt + gn * vn
    if fn < 0.0:
        fn = 0.0
    xi = xi + vt * dt
    ft = -kt * xi - gt_c * np.sqrt(m_eff * kt) * vt
    lim = mu * fn
    if abs(ft) > lim:
        ft = lim if ft > 0 else -lim
        xi = -ft / kt
    return fn, ft, xi


@njit(cache=True)
def run_steps(nsteps, dt, x, y, vx, vy, w, rad, mass, inertia,
              pi, pj, pxi, wbx, wby, wlim, wleaf, wpsi, phi, omega_in, s_out, u_leaf, wslot_seg,
              wslot_xi,
              kn, kt, gn_c, gt_c, mu, mu_wall, basal_mu_g, v_reg, record,
              rec_i, rec_j, rec_fx, rec_fy, rec_xc, rec_yc, rec_x, rec_y, wall_out,
              v_leaf, leaf_k, leaf_m, leaf_c):
    """Advance ``nsteps`` semi-implicit Euler steps in place.

    ``wlim``: (2,) largest radius of the inner outline, smallest of the outer one.
    ``wleaf``: (nseg,) leaf of each outer-wall vertex (-1: none); ``wpsi``: (nseg,) the
    leaf's deflection shape at that vertex (1 everywhere: a rigid leaf moved as one piece;
    ``sin(pi s)``: a strip pinned at both ends; ``s^2 (3 - s) / 2``: a cantilever clamped
    at ``s = 0``; ``s`` in [0, 1] across the leaf). The vertex moves out by
    ``u_leaf[leaf] * wpsi``, and a contact loads its leaf by the radial force times
    ``wpsi`` there (the generalised force of that shape).
    ``wall_out`` receives [radial force on the outer wall (N), torque on the inner wall
    (N m), then the generalised force on each leaf]. With ``record`` the contacts of the
    last step are written to ``rec_*`` (force on disk i; ``rec_x, rec_y`` the disk
    positions they refer to) and their count returned. With ``leaf_m > 0`` each leaf is an
    oscillator (stiffness ``leaf_k`` N/m, mass ``leaf_m`` kg, damping ``leaf_c`` N s/m,
    deflection ``u_leaf`` >= 0, velocity ``v_leaf``) advanced every step under the
    generalised force of the disks on it.
    """
    n = x.size
    nseg = wbx.shape[1]
    fx = np.zeros(n)
    fy = np.zeros(n)
    tq = np.zeros(n)
    nrec = 0
    two_pi = 2.0 * np.pi
    psi_min = wpsi.min()
    for step in range(nsteps):
        last = record and step == nsteps - 1
        fx[:] = 0.0
        fy[:] = 0.0
        tq[:] = 0.0
        for c in range(wall_out.size):
            wall_out[c] = 0.0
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
            m_eff = mass[i] * mass[j] / (mass[i] + mass[j])
            fn, ft, pxi[k] = _contact_force(dlt, vn, vt, pxi[k], m_eff, kn, kt, gn_c, gt_c,
                                            mu, dt)
            gx, gy = -fn * nx + ft * tx, -fn * ny + ft * ty
            fx[i] += gx
            fy[i] += gy
            fx[j] -= gx
            fy[j] -= gy
            tq[i] += ai * ft
            tq[j] += aj * ft
            if last and fn > 0.0:
                rec_i[nrec], rec_j[nrec] = i, j
                rec_fx[nrec], rec_fy[nrec] = gx, gy
                rec_xc[nrec], rec_yc[nrec] = x[i] + ai * nx, y[i] + ai * ny
                nrec += 1
        cphi, sphi = np.cos(phi), np.sin(phi)
        for i in range(n):
            rp = np.sqrt(x[i] * x[i] + y[i] * y[i])
            thp = np.arctan2(y[i], x[i])
            for wl in range(2):
                if wl == 0:
                    rw = wlim[0]
                    if rp - rad[i] > rw + 1e-9:
                        for sl in range(2):
                            wslot_seg[i, 0, sl] = -1
                            wslot_xi[i, 0, sl] = 0.0
                        continue
                    th_loc = thp - phi
                else:
                    rw = wlim[1] + s_out + u_leaf.min() * psi_min
                    if rp + rad[i] < rw - 1e-9:
                        for sl in range(2):
                            wslot_seg[i, 1, sl] = -1
                            wslot_xi[i, 1, sl] = 0.0
                        continue
                    th_loc = thp
                k0 = int(np.floor((th_loc % two_pi) / two_pi * nseg))
                hw = int(np.ceil(1.5 * rad[i] / (0.8 * rw) * nseg / two_pi)) + 2
                nwin = 2 * hw + 1
                dd = np.empty(nwin)
                qxs = np.empty(nwin)
                qys = np.empty(nwin)
                for q in range(nwin):
                    s0 = (k0 - hw + q) % nseg
                    s1 = (s0 + 1) % nseg
                    ax, ay, bx, by = wbx[wl, s0], wby[wl, s0], wbx[wl, s1], wby[wl, s1]
                    if wl == 0:
                        ax, ay = cphi * ax - sphi * ay, sphi * ax + cphi * ay
                        bx, by = cphi * bx - sphi * by, sphi * bx + cphi * by
                    else:
                        ra = np.sqrt(ax * ax + ay * ay)
                        rb = np.sqrt(bx * bx + by * by)
                        ua = s_out + (u_leaf[wleaf[s0]] * wpsi[s0] if wleaf[s0] >= 0 else 0.0)
                        ub = s_out + (u_leaf[wleaf[s1]] * wpsi[s1] if wleaf[s1] >= 0 else 0.0)
                        ax, ay = ax * (1 + ua / ra), ay * (1 + ua / ra)
                        bx, by = bx * (1 + ub / rb), by * (1 + ub / rb)
                    qxs[q], qys[q], dd[q] = _seg_closest(x[i], y[i], ax, ay, bx, by)
                new_seg = np.full(2, -1)
                new_xi = np.zeros(2)
                nc = 0
                for q in range(1, nwin - 1):
                    if dd[q] < rad[i] and dd[q] <= dd[q - 1] and dd[q] < dd[q + 1] and nc < 2:
                        seg = (k0 - hw + q) % nseg
                        xi = 0.0
                        for sl in range(2):
                            os_ = wslot_seg[i, wl, sl]
                            if os_ >= 0:
                                dseg = abs(os_ - seg)
                                dseg = min(dseg, nseg - dseg)
                                if dseg <= hw:
                                    xi = wslot_xi[i, wl, sl]
                        dlt = rad[i] - dd[q]
                        nx, ny = (qxs[q] - x[i]) / dd[q], (qys[q] - y[i]) / dd[q]
                        rq = np.sqrt(qxs[q] ** 2 + qys[q] ** 2)
                        if (wl == 0 and rp < rq) or (wl == 1 and rp > rq):
                            # centre beyond the wall surface: push back out
                            dlt = rad[i] + dd[q]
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
                        fn, ft, xi = _contact_force(dlt, vn, vt, xi, mass[i], kn, kt, gn_c,
                                                    gt_c, mu_wall, dt)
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
                        else:
                            wall_out[1] += -(qxs[q] * gy - qys[q] * gx)
                        if last and fn > 0.0:
                            rec_i[nrec], rec_j[nrec] = i, -1 - wl
                            rec_fx[nrec], rec_fy[nrec] = gx, gy
                            rec_xc[nrec], rec_yc[nrec] = qxs[q], qys[q]
                            nrec += 1
                        new_seg[nc] = seg
                        new_xi[nc] = xi
                        nc += 1
                for sl in range(2):
                    wslot_seg[i, wl, sl] = new_seg[sl]
                    wslot_xi[i, wl, sl] = new_xi[sl]
        if last:  # the positions the recorded contacts refer to
            rec_x[:] = x
            rec_y[:] = y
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
                if u_leaf[lf] < 0.0:  # the leaf rests on its stop
                    u_leaf[lf] = 0.0
                    v_leaf[lf] = max(v_leaf[lf], 0.0)
        phi += omega_in * dt
    return nrec, phi
