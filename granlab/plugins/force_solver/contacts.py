"""Contact detection kernel: neighbour pairs and walls, confirmed by spot G^2.

Disk pairs closer than ``r_i + r_j + tol`` are candidates; a candidate is kept if the
mean G^2 (4-direction stencil) of the fringe channel in a small spot at the contact
exceeds a threshold on both disks. Wall contacts come from the experiment geometry:
inner (j = -1) and outer (j = -2) annulus walls at R_i, R_o; for a ``box`` the walls
left (-3), right (-4), top (-5), bottom (-6) in image terms (top = smallest row).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

WALL_INNER, WALL_OUTER = -1, -2
BOX_LEFT, BOX_RIGHT, BOX_TOP, BOX_BOTTOM = -3, -4, -5, -6


@dataclass
class ContactList:
    """Candidate contacts of one frame, one row per disk side.

    ``disk`` (index into the frame's disk arrays), ``other`` (index of the other disk,
    or a negative wall code), ``beta`` (rim angle on ``disk``, rad, cell frame, CCW
    from +x), ``spot_g2`` (mean G^2 in the spot on ``disk``).
    """

    disk: np.ndarray
    other: np.ndarray
    beta: np.ndarray
    spot_g2: np.ndarray

    def of(self, i: int) -> np.ndarray:
        return np.flatnonzero(self.disk == i)

    def groups(self, n: int) -> list[np.ndarray]:
        """``[self.of(i) for i in range(n)]`` in one pass: the sides of every disk."""
        order = np.argsort(self.disk, kind="stable")
        counts = np.bincount(self.disk, minlength=n)[:n] if self.disk.size else \
            np.zeros(n, np.int64)
        ends = np.cumsum(counts)
        return [order[a:b] for a, b in zip((ends - counts).tolist(), ends.tolist())]

    def rank(self) -> np.ndarray:
        """(m,) position of each side among its disk's sides (the column of the disk's
        per-contact arrays, as :meth:`of` orders them)."""
        order = np.argsort(self.disk, kind="stable")
        d = self.disk[order]
        start = np.r_[0, np.flatnonzero(np.diff(d)) + 1] if d.size else np.zeros(0, int)
        first = np.repeat(start, np.diff(np.r_[start, d.size]))
        out = np.empty(d.size, np.int64)
        out[order] = np.arange(d.size) - first
        return out


def spot_g2(g2: np.ndarray, x_px: float, y_px: float, radius_px: float) -> float:
    """Mean of ``g2`` in a disk of ``radius_px`` around (x_px, y_px); 0 outside the image."""
    h, w = g2.shape
    r = max(radius_px, 1.0)
    x0, x1 = int(max(np.floor(x_px - r), 0)), int(min(np.ceil(x_px + r) + 1, w))
    y0, y1 = int(max(np.floor(y_px - r), 0)), int(min(np.ceil(y_px + r) + 1, h))
    if x1 <= x0 or y1 <= y0:
        return 0.0
    yy, xx = np.mgrid[y0:y1, x0:x1]
    sel = (xx - x_px) ** 2 + (yy - y_px) ** 2 <= r * r
    return float(g2[y0:y1, x0:x1][sel].mean()) if sel.any() else 0.0


def spot_g2_many(image: np.ndarray, x_px: np.ndarray, y_px: np.ndarray,
                 radius_px: np.ndarray) -> np.ndarray:
    """:func:`spot_g2` of many spots at once: centres ``x_px``, ``y_px`` and radii
    ``radius_px`` (k,), px, on the G^2 of ``image`` (H, W), computed at the spots' pixels
    only (the stencil of :func:`~granlab.core.imaging.photoelastic.gsquared`, image
    edges zero). Returns (k,) the same values as ``spot_g2(gsquared(image), ...)``
    spot by spot (intensity^2 / px^2)."""
    h, w = image.shape
    x, y = np.asarray(x_px, float), np.asarray(y_px, float)
    r = np.maximum(np.asarray(radius_px, float), 1.0)
    out = np.zeros(x.size)
    x0 = np.maximum(np.floor(x - r), 0).astype(np.int64)
    x1 = np.minimum(np.ceil(x + r) + 1, w).astype(np.int64)
    y0 = np.maximum(np.floor(y - r), 0).astype(np.int64)
    y1 = np.minimum(np.ceil(y + r) + 1, h).astype(np.int64)
    ok = np.flatnonzero((x1 > x0) & (y1 > y0))
    if ok.size == 0:
        return out
    x, y, r, x0, x1, y0, y1 = (a[ok] for a in (x, y, r, x0, x1, y0, y1))
    b = int(max((x1 - x0).max(), (y1 - y0).max()))
    cols = x0[:, None] + np.arange(b)[None, :]  # (k, b) image columns of each box
    rows = y0[:, None] + np.arange(b)[None, :]
    sel = ((cols - x[:, None]) ** 2)[:, None, :] + ((rows - y[:, None]) ** 2)[:, :, None] \
        <= (r * r)[:, None, None]
    sel &= (cols < x1[:, None])[:, None, :] & (rows < y1[:, None])[:, :, None]
    val = _gsquared_boxes(np.asarray(image, float), rows, cols)[sel]  # row-major per box
    counts = sel.sum(axis=(1, 2))
    ends = np.cumsum(counts).tolist()
    for s, (a, e) in enumerate(zip([0] + ends[:-1], ends)):
        if e > a:
            out[ok[s]] = float(np.add.reduce(val[a:e]) / (e - a))
    return out


def _gsquared_boxes(im: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """(k, b, b) :func:`~granlab.core.imaging.photoelastic.gsquared` of the (H, W) image
    ``im`` on k boxes of image rows ``rows`` and columns ``cols`` (k, b) each (the
    image's edges zero; a box pixel outside the image gets a meaningless value)."""
    h, w = im.shape
    pad = np.arange(-1, rows.shape[1] + 1)
    pr = np.clip(rows[:, :1] + pad[None, :], 0, h - 1)  # the boxes with a 1 px margin
    pc = np.clip(cols[:, :1] + pad[None, :], 0, w - 1)
    patch = im[pr[:, :, None], pc[:, None, :]]
    gx = patch[:, 1:-1, 2:] - patch[:, 1:-1, :-2]
    gy = patch[:, 2:, 1:-1] - patch[:, :-2, 1:-1]
    d1 = patch[:, 2:, 2:] - patch[:, :-2, :-2]
    d2 = patch[:, :-2, 2:] - patch[:, 2:, :-2]
    g = (gx**2 + gy**2 + 0.5 * (d1**2 + d2**2)) / 4.0
    edge = ((rows == 0) | (rows == h - 1))[:, :, None] | ((cols == 0) | (cols == w - 1))[:, None, :]
    g[edge] = 0.0
    return g


def _spots_at(image, x, y, rad, beta, spot_frac):
    """:func:`_spot_at` of many contacts (k,) on the G^2 of ``image``."""
    d = (1.0 - spot_frac) * rad
    return spot_g2_many(image, x + d * np.cos(beta), y - d * np.sin(beta), spot_frac * rad)


def wall_candidates(x_px, y_px, radius_px, geometry: dict, tol_px: float):
    """(disk, wall code, beta) of disks touching walls. ``geometry``: ``kind`` and for an
    annulus ``centre_px``, ``inner_radius_px``, ``outer_radius_px``; for a box
    ``left, right, top, bottom`` (px). An annulus may carry ``wall_rows`` ((n,) int, the
    lab's labels of the disks touching the inner (-1) or outer (+1) wall, see
    :func:`_touching_circle`).

    An annulus geometry with ``inner_wall`` / ``outer_wall`` (catalogue
    :class:`~granlab.core.slip.walls.Wall` at the experiment's radius, metres) and
    ``pixel_size_m`` uses that wall's real outline (:mod:`.wall_outline`): a disk touches
    it at each local minimum of its distance to the outline within ``radius + tol`` (at
    most two per wall), beta towards that point; the outline's rotation and, for a
    compliant wall, each leaf's deflection are estimated from the disks (or taken from
    ``inner_rotation_rad`` / ``outer_rotation_rad`` when given). A wall given as None, or
    one without features, is the plain circle with a radial normal."""
    kind = geometry.get("kind", "none")
    if kind == "annulus":
        return _annulus_candidates(x_px, y_px, radius_px, geometry, tol_px)
    rows = []
    if kind == "box":
        tests = ((x_px - radius_px < geometry["left"] + tol_px, BOX_LEFT, np.pi),
                 (x_px + radius_px > geometry["right"] - tol_px, BOX_RIGHT, 0.0),
                 (y_px - radius_px < geometry["top"] + tol_px, BOX_TOP, np.pi / 2),
                 (y_px + radius_px > geometry["bottom"] - tol_px, BOX_BOTTOM, -np.pi / 2))
        for sel, code, beta in tests:
            rows += [(i, code, beta) for i in np.flatnonzero(sel)]
    return rows


def _annulus_candidates(x_px, y_px, radius_px, geometry: dict, tol_px: float):
    from .wall_outline import outline_wall_contacts

    cx, cy = geometry["centre_px"]
    dx, dy = x_px - cx, y_px - cy
    dist = np.hypot(dx, dy)
    out_beta = np.arctan2(-dy, dx)  # cell frame angle of the outward radial direction
    rows = []
    for code, key, sign in ((WALL_INNER, "inner", -1.0), (WALL_OUTER, "outer", 1.0)):
        wall = geometry.get(f"{key}_wall")
        if wall is not None and wall.feature.kind != "none" and wall.feature.count > 0:
            tol = geometry.get("wall_tolerance_px", tol_px)
            disk, beta = outline_wall_contacts(
                dx, -dy, radius_px, wall, geometry["pixel_size_m"], tol,
                geometry.get(f"{key}_rotation_rad"), geometry.get("wall_max_points", 2),
                geometry.get("drive_sign", 0.0) if code == WALL_INNER else 0.0)
            rows += [(int(i), code, float(b)) for i, b in zip(disk, beta)]
            continue
        sel = _touching_circle(dist, radius_px, geometry, key, tol_px)
        off = np.pi if sign < 0 else 0.0
        rows += [(int(i), code, float(out_beta[i] + off)) for i in np.flatnonzero(sel)]
    return rows


def _touching_circle(dist, radius_px, geometry: dict, key: str, tol_px: float):
    """(n,) bool: disks touching the plain-circle wall ``key`` (``inner``/``outer``).

    With ``geometry["wall_rows"]`` ((n,) int: -1 the inner wall's row, +1 the outer
    wall's, 0 neither; PeGS2's ``edge`` column) the lab's labels decide: a real cell's
    wall is a circle only to within a fraction of a disk radius (the de-warped PeGS2
    frames: 10 px RMS about the circle fitted to these rows, gaps up to 20 px), so a gap
    test misses wall rows (PeGS2 frames 6, 7: 30-40 % of them at 0.1 R, 0-4 % at 0.4 R)
    or, loosened, takes in the next row. Without labels, a disk touches the wall when
    its gap to the circle is below ``tol_px``."""
    rows = geometry.get("wall_rows")
    if rows is not None:
        rows = np.asarray(rows)
        if rows.shape != dist.shape:
            raise ValueError(f"wall_rows has {rows.size} labels for {dist.size} disks")
        return rows == (-1 if key == "inner" else 1)
    r_wall = geometry[f"{key}_radius_px"]
    if key == "inner":
        return dist - radius_px < r_wall + tol_px
    return dist + radius_px > r_wall - tol_px


def detect_contacts(
    x_px: np.ndarray, y_px: np.ndarray, radius_px: np.ndarray, fringe: np.ndarray | None,
    geometry: dict, tol_frac: float = 0.1, spot_frac: float = 0.25,
    g2_threshold: float = 0.0, wall_g2_threshold: float | None = None,
) -> ContactList:
    """Contacts of one frame.

    Parameters
    ----------
    x_px, y_px, radius_px : (n,) disk centres and radii, px.
    fringe : (H, W) fringe channel in [0, 1], or None to skip the G^2 confirmation.
    geometry : see :func:`wall_candidates`.
    tol_frac : pair tolerance, fraction of the mean radius of the pair.
    spot_frac : spot radius (and its depth inside the rim), fraction of R.
    g2_threshold : minimum spot G^2 on both disks (intensity^2/px^2); 0 keeps all.
    """
    x_px, y_px, radius_px = (np.asarray(a, float) for a in (x_px, y_px, radius_px))
    i, j = _close_pairs(x_px, y_px, radius_px, tol_frac)
    b_ij = np.arctan2(-(y_px[j] - y_px[i]), x_px[j] - x_px[i])
    b_ji = b_ij + np.pi
    wall = wall_candidates(x_px, y_px, radius_px, geometry, tol_frac * float(np.mean(radius_px)))
    w_disk = np.array([row[0] for row in wall], np.int64)
    w_code = np.array([row[1] for row in wall], np.int64)
    w_beta = np.array([row[2] for row in wall], float)
    if fringe is not None:  # the spots of both sides of every pair, then the walls
        sides = np.r_[i, j, w_disk]
        spots = _spots_at(fringe, x_px[sides], y_px[sides], radius_px[sides],
                          np.r_[b_ij, b_ji, w_beta], spot_frac)
        si, sj, sw = np.split(spots, [i.size, 2 * i.size])
        keep = ~(np.where(sj < si, sj, si) < g2_threshold)  # min(si, sj) < threshold
        wt = g2_threshold if wall_g2_threshold is None else wall_g2_threshold
        w_keep = ~(sw < wt)
    else:
        si = sj = np.zeros(i.size)
        sw = np.zeros(w_disk.size)
        keep, w_keep = np.ones(i.size, bool), np.ones(w_disk.size, bool)
    i, j, b_ij, b_ji, si, sj = (a[keep] for a in (i, j, b_ij, b_ji, si, sj))
    disk = np.r_[np.c_[i, j].ravel(), w_disk[w_keep]].astype(int)
    other = np.r_[np.c_[j, i].ravel(), w_code[w_keep]].astype(int)
    beta = np.r_[np.c_[b_ij, b_ji].ravel(), w_beta[w_keep]]
    sg = np.r_[np.c_[si, sj].ravel(), sw[w_keep]]
    beta = np.pi - np.mod(np.pi - beta, 2 * np.pi)  # (-pi, pi]
    order = np.lexsort((beta, disk))
    return ContactList(disk[order], other[order], beta[order], sg[order])


def _close_pairs(x_px, y_px, radius_px, tol_frac: float) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) of the disk pairs (i < j) whose gap is at most ``tol_frac`` x their mean
    radius."""
    if len(x_px) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    tree = cKDTree(np.c_[x_px, y_px])
    rmax = float(radius_px.max())
    pairs = tree.query_pairs(2 * rmax * (1 + tol_frac), output_type="ndarray")
    i, j = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
    gap = np.hypot(x_px[j] - x_px[i], y_px[j] - y_px[i]) - radius_px[i] - radius_px[j]
    ok = ~(gap > tol_frac * 0.5 * (radius_px[i] + radius_px[j]))
    return i[ok], j[ok]


def box_from_disks(x_px, y_px, radius_px) -> dict:
    """Box walls fitted from the outermost disks (their outer edges)."""
    return {"kind": "box", "left": float(np.min(x_px - radius_px)),
            "right": float(np.max(x_px + radius_px)), "top": float(np.min(y_px - radius_px)),
            "bottom": float(np.max(y_px + radius_px))}


def annulus_walls(experiment, wall_outline: bool = True) -> dict:
    """Keys that :func:`wall_candidates` adds to an annulus geometry for the real wall
    outlines: ``inner_wall`` / ``outer_wall`` (the catalogue walls named by the
    experiment, at its radii, see :func:`granlab.core.slip.walls.wall_at_radius`; None when
    unnamed, not in the catalogue or ``wall_outline`` is off) and ``pixel_size_m``."""
    from granlab.core.errors import ConfigError
    from granlab.core.slip.walls import get_wall, wall_at_radius

    g = experiment.geometry
    out = {"pixel_size_m": experiment.optics.pixel_size_m, "inner_wall": None,
           "outer_wall": None,
           "drive_sign": experiment.drive_sign if experiment.drive.inner_wall_speed_m_s else 0.0}
    if not wall_outline:
        return out
    for key, name, radius in (("inner_wall", g.inner_wall, g.inner_radius_m),
                              ("outer_wall", g.outer_wall, g.outer_radius_m)):
        if not name:
            continue
        try:
            out[key] = wall_at_radius(get_wall(name), radius)
        except ConfigError:
            out[key] = None  # a lab's own wall: the plain circle
    return out
