"""Kinematic mode: prescribed v(r), velocity fluctuations and stresses (no dynamics).

Disks sit in concentric lanes (one disk wide, a small gap between disks) that
turn rigidly at the prescribed angular speed v(Δr)/r of their radius, plus Gaussian
velocity fluctuations of prescribed variance (``dv(Δr)``). No two disks can ever
overlap and the mean v_theta at every radius is exactly the prescription. (A dense
random packing sheared kinematically needs overlap relaxation, whose pushes were
measured to halve v near the inner wall: rejected.) The lanes sweep outward together
by about one lane spacing over the sequence so that every ring of the kinematics is
sampled; the area fraction is therefore lower (about 0.6) than in a jammed packing.

Stresses are prescribed too: P(r) = P constant and tau(r) = mu_i P (R_i / r)^2 (torque
balance of a Couette cell), sigma_rr = sigma_thth = P, sigma_rtheta = s tau with s the
drive sense. Contact forces are drawn from that field: for every touching pair
(gap < ``contact_gap`` d) the force on i is ``-w sigma(r_c) n_ij`` with one weight w per
frame such that sum_c w |b_c| = 2 A (isotropic-fabric Love–Weber estimate), so the
coarse-grained stress approximates the prescription; the exact answer for a
rheology fit is ``truth/stress_profile.parquet``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from granlab.core.errors import ConfigError

from .cell import Cell

VelocityLike = Callable[[np.ndarray], np.ndarray] | pd.DataFrame | None


@dataclass
class Motion:
    """A generated sequence. Arrays (F, N) unless stated; SI units.

    ``contacts`` is one DataFrame per frame of unique pairs with columns
    i, j (j < 0 for walls), fx, fy (force on i), x_c, y_c.
    """

    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    omega: np.ndarray
    radius: np.ndarray  # (N,)
    contacts: list[pd.DataFrame]
    interval_s: float
    extra: dict


def default_velocity(cell: Cell) -> Callable[[np.ndarray], np.ndarray]:
    """v(Δr) = V (0.85 exp(-Δr / 2.2 d) + 0.004): a shear band and a slow creep."""
    V, d = cell.inner_wall_speed_m_s, cell.mean_diameter_m
    return lambda dr: V * (0.85 * np.exp(-np.asarray(dr) / (2.2 * d)) + 0.004)


def velocity_callable(v: VelocityLike, cell: Cell) -> Callable[[np.ndarray], np.ndarray]:
    """A callable v(Δr) (m -> m/s) from a callable, a table (dr, v_theta) or None."""
    if v is None:
        return default_velocity(cell)
    if isinstance(v, pd.DataFrame):
        if not {"dr", "v_theta"} <= set(v.columns):
            raise ConfigError("a velocity table needs columns dr and v_theta", field="velocity")
        t = v.sort_values("dr")
        dr = t["dr"].to_numpy(float)
        lv = np.log(np.maximum(t["v_theta"].to_numpy(float), 1e-12))
        return lambda q: np.exp(np.interp(np.asarray(q, float), dr, lv))
    if callable(v):
        return v
    raise ConfigError(f"cannot use {type(v).__name__} as a velocity profile", field="velocity")


def prescribed_stress(cell: Cell, pressure_n_per_m: float, mu_inner: float,
                      bin_d: float = 0.5) -> pd.DataFrame:
    """``stress_profile`` rows of the prescribed field: P constant, tau = mu_i P (R_i/r)^2."""
    d = cell.mean_diameter_m
    edges = np.arange(cell.inner_radius_m, cell.outer_radius_m + 1e-12, bin_d * d)
    r = 0.5 * (edges[1:] + edges[:-1])
    tau = mu_inner * pressure_n_per_m * (cell.inner_radius_m / r) ** 2
    return pd.DataFrame({
        "dr": r - cell.inner_radius_m, "r": r, "tau": tau,
        "pressure": np.full_like(r, pressure_n_per_m), "tau_std": np.zeros_like(r),
        "pressure_std": np.zeros_like(r), "n_frames": np.zeros(r.size, np.int64),
    })


def stress_contacts(x, y, rad, cell: Cell, pressure: float, mu_inner: float, sense: float,
                    gap: float) -> pd.DataFrame:
    """Unique touching pairs and wall contacts with forces from the prescribed stress."""
    dx = x[None, :] - x[:, None]
    dy = y[None, :] - y[:, None]
    dist = np.hypot(dx, dy)
    touch = np.triu(dist < rad[:, None] + rad[None, :] + gap, 1)
    ii, jj = np.nonzero(touch)
    ux, uy = dx[ii, jj] / dist[ii, jj], dy[ii, jj] / dist[ii, jj]
    ri, rj = rad[ii], rad[jj]
    xc = x[ii] + ux * (ri + 0.5 * (dist[ii, jj] - ri - rj))
    yc = y[ii] + uy * (ri + 0.5 * (dist[ii, jj] - ri - rj))
    blen = dist[ii, jj]
    r = np.hypot(x, y)
    wall_i, wall_j, wux, wuy, wxc, wyc, wlen = [], [], [], [], [], [], []
    for j, lim in ((-1, cell.inner_radius_m), (-2, cell.outer_radius_m)):
        sel = np.nonzero(np.abs(r - lim) < rad + gap)[0]
        s = -1.0 if j == -1 else 1.0  # n from disk to wall
        ex, ey = x[sel] / r[sel], y[sel] / r[sel]
        wall_i.append(sel)
        wall_j.append(np.full(sel.size, j))
        wux.append(s * ex)
        wuy.append(s * ey)
        wxc.append(ex * lim)
        wyc.append(ey * lim)
        wlen.append(rad[sel])
    ii = np.concatenate([ii, *wall_i])
    jj = np.concatenate([jj, *wall_j])
    ux = np.concatenate([ux, *wux])
    uy = np.concatenate([uy, *wuy])
    xc = np.concatenate([xc, *wxc])
    yc = np.concatenate([yc, *wyc])
    blen = np.concatenate([blen, *wlen])
    area = np.pi * (cell.outer_radius_m**2 - cell.inner_radius_m**2)
    w = 2.0 * area / max(blen.sum(), 1e-12)
    rc = np.hypot(xc, yc)
    th = np.arctan2(yc, xc)
    tau = sense * mu_inner * pressure * (cell.inner_radius_m / rc) ** 2
    c, s = np.cos(th), np.sin(th)
    # sigma = P I + tau (e_r e_t + e_t e_r) in Cartesian components
    sxx = pressure - 2 * tau * c * s
    syy = pressure + 2 * tau * c * s
    sxy = tau * (c * c - s * s)
    fx = -w * (sxx * ux + sxy * uy)
    fy = -w * (sxy * ux + syy * uy)
    return pd.DataFrame({"i": ii.astype(np.int64), "j": jj.astype(np.int64), "fx": fx, "fy": fy,
                         "x_c": xc, "y_c": yc})


def _lane_layout(cell: Cell, margin: float, rng: np.random.Generator):
    """Lanes of disks: (lane index, angle) per disk, radii, lane count, sweep range S."""
    ri, ro = cell.inner_radius_m, cell.outer_radius_m
    dmax = max(cell.diameters_m)
    a = 0.5 * dmax + margin
    w = dmax + margin
    n_lanes = int(np.floor((ro - ri - 2 * a) / w)) + 1
    sweep = (ro - ri - 2 * a) - (n_lanes - 1) * w
    if sweep < 0.5 * w:  # leave room to sweep the lanes across at least half a lane
        n_lanes -= 1
        sweep += w
    weights = np.asarray(cell.fractions, float) / np.sum(cell.fractions)
    lane, ang, rad = [], [], []
    for k in range(n_lanes):
        r_min = ri + a + k * w  # lanes only grow outward during the sweep: pack at r_min
        sizes, total = [], 0.0
        while True:
            rp = 0.5 * rng.choice(cell.diameters_m, p=weights)
            prev = sizes[-1] if sizes else rp
            step = 2 * np.arcsin(min((rp + prev + margin) / (2 * r_min), 1.0))
            first = sizes[0] if sizes else rp
            close = 2 * np.arcsin(min((rp + first + margin) / (2 * r_min), 1.0))
            if total + step + close > 2 * np.pi and len(sizes) > 2:
                break
            if sizes:
                total += step
            sizes.append(rp)
            ang.append(total)
        nk = len(sizes)
        # spread the leftover arc evenly over the gaps
        last = 2 * np.arcsin(min((sizes[-1] + sizes[0] + margin) / (2 * r_min), 1.0))
        spare = 2 * np.pi - (ang[-1] + last)
        base = ang[-nk:]
        ang[-nk:] = [b + spare * q / nk for q, b in enumerate(base)]
        off = rng.uniform(-np.pi, np.pi)
        ang[-nk:] = [t + off for t in ang[-nk:]]
        lane += [k] * nk
        rad += sizes
    return (np.asarray(lane), np.asarray(ang), np.asarray(rad), n_lanes, w, a, sweep)


def kinematic_motion(
    cell: Cell, frames: int, interval_s: float, rng: np.random.Generator,
    velocity: VelocityLike = None, dv: Callable[[np.ndarray], np.ndarray] | float | None = None,
    pressure_n_per_m: float = 40.0, mu_inner: float = 0.45, sense: float = 1.0,
) -> Motion:
    """Generate ``frames`` frames of prescribed motion in ``cell``.

    Disks sit in concentric lanes that turn rigidly at Omega = v(Δr_lane)/r_lane, so
    no two disks ever overlap and every disk moves at exactly the prescribed v of
    its radius; the lanes sweep outward together (0.01 d per frame at most, up to one
    lane spacing, from a random start) so that every radius gets sampled.
    ``dv``: standard deviation (m/s) of each velocity component, constant or callable
    of Δr (default 0.15 v(Δr) + 0.002 V),
    realised as independent per-frame position jitter u of std dv * interval / sqrt(2)
    (forward differences then have variance dv^2); the jitter is clipped to a third of
    the gap between disks, which is widened for it.
    """
    vfun = velocity_callable(velocity, cell)
    V, d = cell.inner_wall_speed_m_s, cell.mean_diameter_m
    if dv is None:
        def dvfun(dr):
            return 0.15 * vfun(dr) + 0.002 * V
    elif callable(dv):
        dvfun = dv
    else:
        def dvfun(dr, _c=float(dv)):
            return np.full_like(np.asarray(dr, float), _c)
    ri = cell.inner_radius_m
    grid = np.linspace(0, cell.outer_radius_m - ri, 200)
    su_max = float(np.max(dvfun(grid))) * interval_s / np.sqrt(2.0)
    margin = max(0.03 * d, 7.0 * su_max)
    lane, ang, rad, n_lanes, w, a, sweep = _lane_layout(cell, margin, rng)
    # sweep at most 0.01 d per frame (v changes by < 0.5 % over a frame), from a random start
    total = min(sweep, 0.01 * d * frames)
    shift = rng.uniform(0.0, sweep - total) + total * np.arange(frames + 1) / max(frames, 1)
    r_lane = ri + a + w * np.arange(n_lanes)[None, :] + shift[:, None]  # (F+1, L)
    omega = vfun(r_lane - ri) / r_lane
    mid = 0.5 * (omega[1:] + omega[:-1])
    theta_lane = np.vstack([np.zeros((1, n_lanes)), np.cumsum(mid * interval_s, axis=0)])
    th = ang[None, :] + sense * theta_lane[:, lane]
    r = r_lane[:, lane]
    xm, ym = r * np.cos(th), r * np.sin(th)
    su = dvfun(r - ri) * interval_s / np.sqrt(2.0)
    lim = margin / 3.0
    ux = np.clip(su * rng.standard_normal(xm.shape), -lim, lim)
    uy = np.clip(su * rng.standard_normal(xm.shape), -lim, lim)
    X, Y = xm + ux, ym + uy
    vx = (X[1:] - X[:-1]) / interval_s
    vy = (Y[1:] - Y[:-1]) / interval_s
    X, Y = X[:-1], Y[:-1]
    gap = margin + 0.12 * d  # neighbours that carry the prescribed stress
    contacts = [stress_contacts(X[k], Y[k], rad, cell, pressure_n_per_m, mu_inner, sense, gap)
                for k in range(frames)]
    return Motion(X, Y, vx, vy, np.zeros_like(X), rad, contacts, interval_s, {
        "mode": "kinematic", "pressure_n_per_m": pressure_n_per_m, "mu_inner": mu_inner,
        "velocity_fn": vfun, "dv_fn": dvfun, "lanes": int(n_lanes),
        "lane_spacing_m": float(w), "lane_sweep_m": float(sweep), "gap_m": float(margin),
    })
