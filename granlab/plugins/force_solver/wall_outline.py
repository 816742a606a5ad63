"""Disk contacts with the real outline of an annulus wall (innies, outies, leaf springs).

The walls of the catalogue (:mod:`granlab.core.slip.walls`) are circles carrying features of
about half a disk in depth, so a disk touches them at non-radial angles and sometimes at
two points (both rims of an innie, two bumps). Here the wall is a polygon sampled
uniformly in angle (:func:`outline_polygon`, cell-frame pixels, centre at the origin);
a disk touches it at each local minimum of the centre-to-outline distance closer than
``radius + tol`` (:func:`polygon_contacts`), the contact angle beta pointing from the
disk centre to that point. The wall's rotation (the inner wall turns; an outer wall's
phase in the image is unknown) is estimated per frame from the disks, as the angle at
which the outline overlaps the disks least (:func:`estimate_rotation`); a compliant
wall's leaves, which the disks push outward, are each moved out to the disks that press
on them (:func:`estimate_feature_shifts`).

All lengths in pixels except the wall itself (metres, converted with ``pixel_size_m``);
angles in rad, cell frame, counter-clockwise from +x.
"""

from __future__ import annotations

import numpy as np

from granlab.core.slip.walls import Wall, feature_index, surface_radius


def outline_polygon(wall: Wall, pixel_size_m: float, rotation_rad: float = 0.0,
                    feature_shift_px: np.ndarray | None = None,
                    spacing_px: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Vertex angles ``theta`` (m,) and radii ``r_px`` (m,) of the wall outline, uniform in
    angle with about ``spacing_px`` between vertices, the wall turned by ``rotation_rad``
    and each feature moved out by ``feature_shift_px`` (shape (count,))."""
    r0 = wall.radius_m / pixel_size_m
    m = max(int(np.ceil(2 * np.pi * r0 / spacing_px)), 64)
    theta = np.arange(m) * (2 * np.pi / m)
    shift = None if feature_shift_px is None else np.asarray(feature_shift_px) * pixel_size_m
    return theta, surface_radius(wall, theta, rotation_rad, 0.0, shift) / pixel_size_m


def _window(x, y, reach, theta, r_v):
    """Vertex indices (n, w) of the outline around each point, wide enough to hold every
    vertex within ``reach`` of it."""
    m = theta.size
    rmin = max(float(r_v.min()), reach)
    hw = int(np.ceil(1.1 * np.arcsin(min(reach / rmin, 1.0)) / (2 * np.pi / m))) + 2
    k0 = np.floor(np.mod(np.arctan2(y, x), 2 * np.pi) / (2 * np.pi / m)).astype(np.int64)
    return (k0[:, None] + np.arange(-hw, hw + 1)[None, :]) % m


def _near_wall(x, y, radius_px, r_v, tol_px):
    rho = np.hypot(x, y)
    return np.flatnonzero((rho + radius_px + tol_px > r_v.min())
                          & (rho - radius_px - tol_px < r_v.max()))


def polygon_contacts(x, y, radius_px, theta, r_v, tol_px: float, max_points: int = 2):
    """Contact points of disks with a closed outline polygon.

    Parameters
    ----------
    x, y, radius_px : (n,) disk centres (cell-frame px, wall centre at the origin) and radii.
    theta, r_v : (m,) the polygon's vertices in polar form, uniform in angle.
    tol_px : a point counts when its distance from the centre is < radius + tol_px.
    max_points : at most this many points per disk (the closest ones).

    Returns
    -------
    disk : (k,) int, index of the disk of each point;
    qx, qy : (k,) the points, px; gap : (k,) distance minus radius, px (< 0: overlap).
    """
    x, y, radius_px = (np.asarray(a, float) for a in (x, y, radius_px))
    idx = _near_wall(x, y, radius_px, r_v, tol_px)
    if idx.size == 0:
        e = np.zeros(0)
        return np.zeros(0, np.int64), e, e, e
    vx, vy = r_v * np.cos(theta), r_v * np.sin(theta)
    px, py, rad = x[idx, None], y[idx, None], radius_px[idx, None]
    a = _window(x[idx], y[idx], float(radius_px[idx].max()) + tol_px, theta, r_v)
    b = (a + 1) % theta.size
    ex, ey = vx[b] - vx[a], vy[b] - vy[a]
    t = np.clip(((px - vx[a]) * ex + (py - vy[a]) * ey) / np.maximum(ex * ex + ey * ey, 1e-300),
                0.0, 1.0)
    qx, qy = vx[a] + t * ex, vy[a] + t * ey
    d = np.hypot(px - qx, py - qy)
    mid = d[:, 1:-1]
    lm = (mid <= d[:, :-2]) & (mid < d[:, 2:]) & (mid - rad < tol_px)
    rows, cols = np.nonzero(lm)
    cols = cols + 1
    gap = d[rows, cols] - radius_px[idx[rows]]
    order = np.lexsort((gap, rows))
    rows, cols, gap = rows[order], cols[order], gap[order]
    first = np.r_[0, np.flatnonzero(np.diff(rows)) + 1]
    rank = np.arange(rows.size) - np.repeat(first, np.diff(np.r_[first, rows.size]))
    keep = rank < max_points
    rows, cols, gap = rows[keep], cols[keep], gap[keep]
    return idx[rows], qx[rows, cols], qy[rows, cols], gap


def _gaps(x, y, radius_px, wall, pixel_size_m, phis, spacing_px, tol_px):
    """Distance minus radius (px) from each disk near the wall to the outline turned by
    each of ``phis`` (uniform steps): (len(phis), k) and the disks' indices (k,); vertex
    distances on an outline of ``spacing_px``, the vertices of disk ``i`` at angles
    ``atan2(y_i, x_i) + j * spacing_px / R``, |j| <= the window."""
    ext = _feature_extent(wall, pixel_size_m)
    r0 = wall.radius_m / pixel_size_m
    idx = _near_wall(x, y, radius_px, np.array([r0 - ext, r0 + ext]), tol_px)
    phis = np.asarray(phis, float)
    if idx.size == 0:
        return np.zeros((phis.size, 0)), idx
    dth = spacing_px / r0
    reach = float(radius_px[idx].max()) + tol_px
    hw = int(np.ceil(1.1 * np.arcsin(min(reach / (r0 - ext), 1.0)) / dth)) + 1
    j = np.arange(-hw, hw + 1)
    cj, sj = np.cos(j * dth), np.sin(j * dth)
    rho = np.hypot(x[idx], y[idx])[:, None]
    # in each disk's frame (its centre on the +x axis) the vertex j of rotation k sits at
    # angle j dth, its wall-frame angle base - phis[0] + (u j - v k) delta on one grid
    u, v, delta = _shared_grid(dth, phis)
    lo = -u * hw - v * (phis.size - 1)
    grid = np.arange(lo, u * hw + 1) * delta
    r = surface_radius(wall, np.arctan2(y[idx], x[idx])[:, None] - phis[0] + grid[None, :])
    r /= pixel_size_m
    out = np.empty((phis.size, idx.size))
    a, b = np.empty((idx.size, j.size)), np.empty((idx.size, j.size))
    for k in range(phis.size):
        s0 = -u * hw - v * k - lo
        rk = r[:, s0:s0 + u * (j.size - 1) + 1:u]
        np.subtract(rho, np.multiply(rk, cj, out=a), out=a)
        np.square(a, out=a)
        np.square(np.multiply(rk, sj, out=b), out=b)
        out[k] = np.add(a, b, out=a).min(axis=1)
    return np.sqrt(out) - radius_px[idx], idx


def _shared_grid(dth: float, phis: np.ndarray) -> tuple[int, int, float]:
    """(u, v, delta): the vertex step ``dth`` = u delta and the rotation step of ``phis``
    = v delta, u, v integers (one of them 1; the rotation step rounded to fit)."""
    dphi = float(phis[-1] - phis[0]) / (phis.size - 1) if phis.size > 1 else dth
    if dphi >= dth:
        v = max(int(round(dphi / dth)), 1)
        return 1, v, dth
    u = max(int(round(dth / dphi)), 1)
    return u, 1, dth / u


def _overlap_cost(x, y, radius_px, wall, pixel_size_m, phis, spacing_px, tol_px):
    """Sum of squared overlaps (px^2) of the disks with the wall turned by each of
    ``phis``."""
    g, _ = _gaps(x, y, radius_px, wall, pixel_size_m, phis, spacing_px, tol_px)
    return np.sum(np.minimum(g, 0.0) ** 2, axis=1)


def _feature_extent(wall: Wall, pixel_size_m: float) -> float:
    return wall.feature.depth_m / pixel_size_m + 1.0


def estimate_rotation(x, y, radius_px, wall: Wall, pixel_size_m: float, tol_px: float,
                      lead: float = 0.0, coarse_px: float = 1.0, fine_px: float = 0.05,
                      slack: float = 0.1) -> float:
    """Rotation (rad, in [0, pitch)) of a featured wall that overlaps the disks least.

    The overlap cost (sum of squared disk-outline overlaps, px^2) is scanned over one
    feature pitch in steps of ``coarse_px`` of arc at the wall radius, then in steps of
    ``fine_px`` around the best. Angles whose cost is within ``slack`` (relative, plus
    0.01 px^2) of the lowest are equally good (disks in wide features leave the wall
    room to turn): of that range the end in the direction ``lead`` (+1: counter-
    clockwise, -1: clockwise; 0: the middle) is taken. A driving wall leads with its
    faces on the disks (lead = its sense of rotation), a wall the flow drags past holds
    them back (lead = minus the flow's sense): either way the wall sits against the faces
    the disks press on (on the twin's DEM frames the driven inner wall's rotation is
    found to 0.13 px of arc, median; the middle of the range is 0.44 px off). 0 for a
    wall without features.
    """
    f = wall.feature
    if f.kind == "none" or f.count == 0:
        return 0.0
    x, y, radius_px = (np.asarray(a, float) for a in (x, y, radius_px))
    pitch = 2 * np.pi / f.count
    r0 = wall.radius_m / pixel_size_m
    step = coarse_px / r0
    phis = np.arange(0.0, pitch, step)
    cost = _overlap_cost(x, y, radius_px, wall, pixel_size_m, phis, 0.5, tol_px)
    a, b = _flat_range(phis, cost, pitch, slack)
    fine = np.arange(a - 2 * step, b + 2 * step + 1e-12, fine_px / r0)
    cost = _overlap_cost(x, y, radius_px, wall, pixel_size_m, fine, 0.25, tol_px)
    a, b = _flat_range(fine, cost, None, slack)
    return float(np.mod(b if lead > 0 else a if lead < 0 else 0.5 * (a + b), pitch))


def _flat_range(phis, cost, period, slack):
    """Ends (a, b) of the run of angles around the lowest cost whose cost is within
    ``slack`` (relative, plus 0.01 px^2) of it. ``period``: the angles wrap around (then
    b may exceed the last angle)."""
    ok = cost <= cost.min() * (1.0 + slack) + 0.01
    k = int(np.argmin(cost))
    n = len(phis)
    left = right = k
    for _ in range(n - 1):
        nxt = (left - 1) % n if period else left - 1
        if nxt < 0 or not ok[nxt] or nxt == right:
            break
        left = nxt
    for _ in range(n - 1):
        nxt = (right + 1) % n if period else right + 1
        if nxt >= n or not ok[nxt] or nxt == left:
            break
        right = nxt
    a, b = phis[left], phis[right]
    if period and b < a:
        b += period
    return float(a), float(b)


def estimate_feature_shifts(x, y, radius_px, wall: Wall, pixel_size_m: float,
                            rotation_rad: float, tol_px: float,
                            rounds: int = 3) -> np.ndarray:
    """Outward shift (px, >= 0) of each feature of a compliant wall (one leaf spring per
    feature): the leaf moves out until no disk overlaps it, i.e. by the largest overlap
    of the disks touching it (a leaf pushed by nothing stays at its stop). ``rounds``
    passes, since moving a curved leaf changes which point of it is nearest."""
    u = np.zeros(wall.feature.count)
    for _ in range(rounds):
        theta, r_v = outline_polygon(wall, pixel_size_m, rotation_rad, u, 0.5)
        disk, qx, qy, gap = polygon_contacts(x, y, radius_px, theta, r_v, tol_px, 2)
        if disk.size == 0:
            break
        leaf = feature_index(wall, np.arctan2(qy, qx) - rotation_rad)
        more = np.zeros_like(u)
        np.maximum.at(more, leaf, np.maximum(-gap, 0.0))
        if more.max() < 0.05:
            break
        u += more
    return u


def outline_wall_contacts(x, y, radius_px, wall: Wall, pixel_size_m: float, tol_px: float,
                          rotation_rad: float | None = None, max_points: int = 2,
                          lead: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(disk, beta) of every contact of the disks with ``wall``.

    ``x``, ``y`` (n,): cell-frame px about the cell centre (y up); ``radius_px`` (n,).
    ``rotation_rad``: the wall's rotation, None to estimate it (:func:`estimate_rotation`,
    with ``lead``).
    A compliant wall's leaves are moved out first (:func:`estimate_feature_shifts`).
    """
    x, y, radius_px = (np.asarray(a, float) for a in (x, y, radius_px))
    compliant = wall.rigidity == "compliant"
    if rotation_rad is not None:
        phi = float(rotation_rad)
    else:  # leaves that move out freely leave the overlap no say: the catalogue's phase
        phi = 0.0 if compliant else estimate_rotation(x, y, radius_px, wall, pixel_size_m,
                                                      tol_px, lead)
    shift = estimate_feature_shifts(x, y, radius_px, wall, pixel_size_m, phi, tol_px) \
        if compliant else None
    theta, r_v = outline_polygon(wall, pixel_size_m, phi, shift)
    disk, qx, qy, _ = polygon_contacts(x, y, radius_px, theta, r_v, tol_px, max_points)
    beta = np.arctan2(qy - y[disk], qx - x[disk])
    return disk, beta
