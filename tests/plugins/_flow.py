"""Synthetic sheared-annulus motion (tables only): known ids and a known v(Δr)."""

from __future__ import annotations

import numpy as np
import pandas as pd
from _synthetic import pack_annulus


def sheared_frames(exp, n_frames, rng, n_target=800, v_wall_d=0.3, xi_d=3.0, v_slip_d=0.0,
                   jitter_d=0.01, drop=0.0, gap=0.5):
    """Per-frame particle tables of disks rotating with v(Δr) = v_w e^{-Δr/ξ} + v_slip.

    Speeds in diameters per frame. Returns (particles table with a ``true_id`` column,
    per-particle truth DataFrame with r and the true azimuthal speed in m/s).
    """
    s = exp.optics.pixel_size_m
    d_px = exp.mean_diameter_m / s
    c = exp.centre_px()
    rin, rout = exp.geometry.inner_radius_m / s, exp.geometry.outer_radius_m / s
    radii = 0.5 * np.asarray(exp.particles.diameters_m) / s
    x, y, r = pack_annulus(rng, c, rin, rout, radii, n_target, gap=gap)
    rho = np.hypot(x - c[0], y - c[1])
    th = np.arctan2(-(y - c[1]), x - c[0])  # cell frame angle (y up)
    v_px = (v_wall_d * np.exp(-(rho - rin) / (xi_d * d_px)) + v_slip_d) * d_px  # px/frame
    omega = exp.drive_sign * v_px / rho
    rows = []
    for f in range(n_frames):
        thf = th + omega * f
        xx = c[0] + rho * np.cos(thf) + rng.normal(0, jitter_d * d_px, len(x))
        yy = c[1] - rho * np.sin(thf) + rng.normal(0, jitter_d * d_px, len(x))
        keep = rng.uniform(size=len(x)) >= drop
        rows.append(pd.DataFrame({"frame": f, "x_px": xx[keep], "y_px": yy[keep],
                                  "radius_px": r[keep], "true_id": np.flatnonzero(keep)}))
    df = pd.concat(rows, ignore_index=True)
    xc, yc, rc, tc = exp.cell_coordinates(df["x_px"].to_numpy(), df["y_px"].to_numpy())
    df["particle"] = -1
    df["x"], df["y"], df["r"], df["theta"] = xc, yc, rc, tc
    df["radius"] = df["radius_px"] * s
    df["size_class"] = (df["radius_px"] > radii.mean()).astype(int)
    df["score"] = 1.0
    truth = pd.DataFrame({"r": rho * s,
                          "v_true": v_px * s / exp.timing.frame_interval_s})
    return df, truth


def link_accuracy(traj: pd.DataFrame) -> tuple[float, int]:
    """Fraction of consecutive links (same track id) that join the same true disk."""
    t = traj.sort_values(["particle", "frame"])
    same_track = t["particle"].to_numpy()[1:] == t["particle"].to_numpy()[:-1]
    same_true = t["true_id"].to_numpy()[1:] == t["true_id"].to_numpy()[:-1]
    n = int(same_track.sum())
    return float((same_track & same_true).sum() / max(n, 1)), n
