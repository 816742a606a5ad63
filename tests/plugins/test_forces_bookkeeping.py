"""The force solver's vectorised per-frame bookkeeping gives the values of the plain
disk-by-disk definitions it replaces (bit for bit, except the wall-rotation scan)."""

import numpy as np
import pytest

from granlab.core.imaging.photoelastic import gsquared
from granlab.core.slip.walls import get_wall, surface_radius, wall_at_radius
from granlab.plugins.force_solver.contacts import ContactList, spot_g2, spot_g2_many
from granlab.plugins.force_solver.frame import crop_disk
from granlab.plugins.force_solver.gsq import (
    _percentiles,
    disk_g2_stats,
    g2_disk_measures,
    gsquared_stack,
)
from granlab.plugins.force_solver.reconcile import partner_index, third_law_mismatch
from granlab.plugins.force_solver.wall_outline import _gaps


def _image(rng, shape=(90, 110)):
    img = rng.random(shape)
    img[rng.random(shape) < 0.05] = 0.0
    return img


def test_spots_at_their_pixels_equal_spots_of_the_full_g2():
    rng = np.random.default_rng(3)
    img = _image(rng)
    g2 = gsquared(img)
    # spots inside, across the edges and wholly outside the image
    x = np.r_[rng.uniform(-8, 118, 300), -30.0, 150.0]
    y = np.r_[rng.uniform(-8, 98, 300), 40.0, 40.0]
    r = np.r_[rng.uniform(0.3, 7.0, 300), 3.0, 3.0]
    want = np.array([spot_g2(g2, a, b, c) for a, b, c in zip(x, y, r)])
    got = spot_g2_many(img, x, y, r)
    assert np.array_equal(got, want)
    assert got[-1] == got[-2] == 0.0 and np.count_nonzero(got) > 200


def test_g2_stack_and_percentiles_equal_numpy():
    rng = np.random.default_rng(4)
    stack = rng.random((5, 21, 21))
    stack[2, 3, 4] = np.nan
    g = gsquared_stack(stack, chunk=2)
    for i in range(5):
        assert np.array_equal(g[i], gsquared(stack[i]), equal_nan=True)
    for n in (1, 2, 3, 7, 50, 51, 1234):
        v = np.round(rng.random(n), 2)  # ties included
        p98, p2 = _percentiles(v, (98, 2))
        assert p98 == np.percentile(v, 98) and p2 == np.percentile(v, 2)


def test_g2_measures_of_stacked_crops_equal_disk_by_disk():
    rng = np.random.default_rng(5)
    img = _image(rng, (200, 220))
    x = rng.uniform(-5, 225, 40)  # some crops run off the image (NaN there)
    y = rng.uniform(-5, 205, 40)
    r = rng.choice([9.0, 9.6, 11.2], 40)
    crops, fracs = zip(*(crop_disk(img, a, b, c) for a, b, c in zip(x, y, r)))
    crops = [np.nan_to_num(c) for c in crops]
    fracs = np.array(fracs)
    betas = [rng.uniform(-np.pi, np.pi, rng.integers(0, 6)) for _ in range(len(crops))]
    means, scales, spots = g2_disk_measures(crops, r, fracs, betas, 0.1, 0.3)
    for i, c in enumerate(crops):
        m, s = disk_g2_stats(c, float(r[i]), tuple(map(float, fracs[i])), betas[i], 0.1, 0.3)
        inside = c[c > 0]
        scale = float(np.percentile(inside, 98) - np.percentile(inside, 2)) \
            if inside.size else 1.0
        assert means[i] == m and np.array_equal(spots[i], s) and scales[i] == scale
    with pytest.raises(IndexError):  # a crop off its radius's grid, as disk_g2_stats
        g2_disk_measures([np.ones((5, 5))], np.array([1.5]), np.zeros((1, 2)), [betas[0]])


def test_contact_groups_ranks_and_partners():
    disk = np.array([2, 0, 2, 1, 0, 2, 1])
    other = np.array([0, 2, -1, 2, -3, 1, -1])
    cl = ContactList(disk, other, np.zeros(7), np.zeros(7))
    groups = cl.groups(4)
    assert [g.tolist() for g in groups] == [cl.of(i).tolist() for i in range(4)]
    rank = cl.rank()
    for g in groups:
        assert rank[g].tolist() == list(range(g.size))
    assert partner_index(disk, other).tolist() == [1, 0, -1, 5, -1, 3, -1]


def test_third_law_mismatch_per_pair():
    # pair (0, 1) balanced, pair (0, 2) off by its full force, wall side ignored
    disk = np.array([0, 1, 0, 2, 0])
    other = np.array([1, 0, 2, 0, -1])
    beta = np.array([0.0, np.pi, np.pi / 2, -np.pi / 2, np.pi])
    f = np.array([1.0, 1.0, 2.0, 0.0, 5.0])
    out = third_law_mismatch(disk, other, f, np.zeros(5), beta)
    assert out == pytest.approx([0.0, 2.0 / 1.0], abs=1e-12)


def test_wall_gaps_equal_the_direct_distance():
    wall = wall_at_radius(get_wall("SI"), 0.12)
    px_m = 2.5e-4
    r0 = wall.radius_m / px_m
    rng = np.random.default_rng(6)
    ang = rng.uniform(0, 2 * np.pi, 30)
    rad = rng.uniform(18, 22, 30)
    rho = r0 - rad + rng.uniform(-4, 3, 30)
    x, y = rho * np.cos(ang), rho * np.sin(ang)
    phis = np.arange(0.0, 2 * np.pi / wall.feature.count, 1.0 / r0)
    got, idx = _gaps(x, y, rad, wall, px_m, phis, 0.5, 2.0)
    assert idx.size == 30
    # the same vertices, distances by np.hypot, outline turned vertex by vertex
    ext = wall.feature.depth_m / px_m + 1.0  # the window of _gaps
    hw = int(np.ceil(1.1 * np.arcsin((rad.max() + 2.0) / (r0 - ext)) / (0.5 / r0))) + 1
    th = np.arctan2(y, x)[:, None] + np.arange(-hw, hw + 1)[None, :] * (0.5 / r0)
    for k, phi in enumerate(phis):
        rr = surface_radius(wall, th, float(phi)) / px_m
        want = np.hypot(x[:, None] - rr * np.cos(th), y[:, None] - rr * np.sin(th)).min(1)
        assert got[k] == pytest.approx(want - rad, rel=0, abs=1e-9)
    assert (got < 0).any() and (got > 0).any()
