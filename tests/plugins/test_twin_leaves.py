"""Digital twin, DEM leaf springs: the deflection shape of a leaf (rigid, bending,
cantilever) moves the wall surface and weights the load on the leaf."""

from __future__ import annotations

import numpy as np
import pytest

from granlab.core.errors import ConfigError
from granlab.plugins.twin.cell import make_cell
from granlab.plugins.twin.dem import _leaf_index, _outline, dem_motion
from granlab.plugins.twin.dem_kernel import run_steps

NSEG = 22 * 64


def test_leaf_shapes():
    wall = make_cell("mini", "leafspring").outer
    leaf, psi = _leaf_index(wall, NSEG, "rigid")
    assert (psi == 1).all() and leaf.min() == 0 and leaf.max() == wall.feature.count - 1
    _, bend = _leaf_index(wall, NSEG, "bending")
    _, cant = _leaf_index(wall, NSEG, "cantilever", 1.0)
    _, back = _leaf_index(wall, NSEG, "cantilever", -1.0)
    one = leaf == 3  # vertices of one leaf, counter-clockwise
    b, c, k = bend[one], cant[one], back[one]
    # pinned at both ends, bowing most at the middle
    assert b[0] < 0.05 and b[-1] < 0.05 and b.max() > 0.99
    assert abs(np.argmax(b) - one.sum() / 2) <= 1
    # clamped at the upstream end, free (deflection 1) at the downstream end
    assert c[0] < 0.01 and c[-1] > 0.97 and (np.diff(c) > 0).all()
    # a clockwise flow swaps which end is clamped
    assert k[0] > 0.97 and k[-1] < 0.01 and (np.diff(k) < 0).all()
    # a wall that is not compliant has no leaves whatever the shape
    none, _ = _leaf_index(make_cell("mini", "LO").outer, NSEG, "cantilever")
    assert (none == -1).all()
    with pytest.raises(ConfigError, match="leaf_shape"):
        _leaf_index(wall, NSEG, "hinged")


def _one_disk_on_leaf(shape: str, frac: float, u0: float, overlap: float = 2e-4):
    """One disk pressed radially into leaf 0 at fraction ``frac`` across it (undeflected
    geometry), leaf 0 deflected by ``u0``: one kernel step. Returns (force on leaf 0,
    radial wall force, shape value at the recorded contact point)."""
    cell = make_cell("mini", "leafspring")
    wall = cell.outer
    ox, oy = _outline(wall, NSEG)
    ix, iy = _outline(cell.inner, NSEG)
    leaf, psi = _leaf_index(wall, NSEG, shape, 1.0)
    pitch = 2 * np.pi / wall.feature.count
    th = (frac - 0.5) * pitch
    k = int(round(th % (2 * np.pi) / (2 * np.pi) * NSEG))
    th = 2 * np.pi * k / NSEG  # on a vertex
    r_wall = np.hypot(ox[k], oy[k])
    rad = np.array([0.005])
    rc = r_wall - rad[0] + overlap
    x, y = np.array([rc * np.cos(th)]), np.array([rc * np.sin(th)])
    z = np.zeros(1)
    mass = np.array([1e-3])
    wall_out = np.zeros(2 + wall.feature.count)
    u_leaf = np.zeros(wall.feature.count)
    u_leaf[0] = u0
    rec = [np.zeros(16, np.int64), np.zeros(16, np.int64)] + [np.zeros(16) for _ in range(4)]
    run_steps(1, 1e-6, x, y, z.copy(), z.copy(), z.copy(), rad, mass, 0.5 * mass * rad**2,
              np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0),
              np.stack([ix, ox]), np.stack([iy, oy]),
              np.array([np.hypot(ix, iy).max(), np.hypot(ox, oy).min()]), leaf, psi, 0.0, 0.0,
              0.0, u_leaf, np.full((1, 2, 2), -1, np.int64), np.zeros((1, 2, 2)), 3000.0,
              1500.0, 0.1, 0.1, 0.5, 0.5, 0.0, 1e-3, True, *rec, z.copy(), z.copy(), wall_out,
              np.zeros(wall.feature.count), 400.0, 0.0, 0.0)
    assert leaf[k] == 0
    if wall_out[0] == 0.0:
        return 0.0, 0.0, np.nan
    th_c = np.arctan2(rec[5][0], rec[4][0])  # contact point on the wall
    s = ((th_c + 0.5 * pitch) / pitch) % 1.0
    shape_at = {"rigid": 1.0, "bending": np.sin(np.pi * s), "cantilever": 0.5 * s**2 * (3 - s)}
    return wall_out[2], wall_out[0], float(shape_at[shape])


@pytest.mark.parametrize("shape", ["rigid", "bending", "cantilever"])
def test_leaf_load_is_weighted_by_its_shape(shape):
    f_leaf, f_wall, psi = _one_disk_on_leaf(shape, 0.75, 0.0)
    assert f_wall > 0.3  # ~ k_n x overlap = 0.6 N, pushed outward
    # the shape is sampled at the wall vertices, 64 per leaf
    assert f_leaf == pytest.approx(psi * f_wall, abs=0.05 * f_wall)
    if shape == "rigid":
        assert f_leaf == f_wall
    elif shape == "cantilever":  # about 3/4 of the way to the free end
        assert 0.4 < psi < 0.75


def test_deflected_leaf_moves_its_surface_by_its_shape():
    # the disk overlaps the undeflected leaf by 0.2 mm at the middle of a cantilever leaf
    # (shape value 5/16): a tip deflection of 0.2 mm leaves 0.2 (1 - 5/16) mm of overlap
    # there; 0.8 mm takes the surface away from the disk
    base, _, psi = _one_disk_on_leaf("cantilever", 0.5, 0.0)
    part, _, _ = _one_disk_on_leaf("cantilever", 0.5, 2e-4)
    gone, _, _ = _one_disk_on_leaf("cantilever", 0.5, 8e-4)
    assert psi == pytest.approx(0.3125, abs=0.02)  # the middle of the leaf: 5/16
    assert part == pytest.approx(base * (1 - psi), rel=0.1)
    assert gone == 0.0
    # near the clamped end the same tip deflection hardly moves the surface
    near, _, psi0 = _one_disk_on_leaf("cantilever", 0.1, 0.0)
    near_d, _, _ = _one_disk_on_leaf("cantilever", 0.1, 2e-4)
    assert psi0 < 0.05 and near_d > 0.9 * near


def test_cantilever_leaves_in_the_dem():
    cell = make_cell("mini", "leafspring")
    m, c = dem_motion(cell, 3, 0.1, np.random.default_rng(2), 40.0, 1.0,
                      {"settle_strain_d": 3.0, "leaf_shape": "cantilever"})
    fig = m.extra["figures"]
    # a leaf clamped at one end carries the load of its length weighted by the tip-load
    # shape (mean 3/8): the tip deflects by ~3/8 of P x leaf length / k
    share = 40.0 * 2 * np.pi * cell.outer_radius_m / cell.outer.feature.count
    tip = 0.375 * share / cell.outer.spring_constant_n_per_m
    assert 0.5 * tip < fig["leaf_deflection_mean_m"] < 2.0 * tip
    assert fig["leaf_deflection_time_std_m"] > 1e-6
    assert abs(fig["outer_pressure_n_per_m"] / 40.0 - 1.0) < 0.3
    assert m.extra["dem"]["leaf_shape"] == "cantilever"
