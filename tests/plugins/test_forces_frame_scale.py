"""The frame's intensity scale measured before the main fit (the scale pass).

A 3x3 grid of 44-px disks at 1.3 fringe orders rendered with the kernel, its exposure
set so that the brightest fringe reaches only ``EXPOSURE`` of the saturation level: the
main fit's starting scale (saturation minus black level) is then 1 / EXPOSURE too
high. The scale pass must measure it on its sample first.
"""

import numpy as np
import pytest
from test_forces_weak import grid_frame

from granlab.plugins.force_solver.contacts import box_from_disks
from granlab.plugins.force_solver.frame import solve_frame
from granlab.plugins.force_solver.frame_scale import scale_sample

EXPOSURE = 0.8


def _frame():
    img, x, y, r, f = grid_frame(1.3)
    return np.round(img * EXPOSURE * 255) / 255, x, y, r, f


def _solve(img, x, y, r, **kw):
    return solve_frame(img, x, y, r, box_from_disks(x, y, r), 100.0 * 2e-4, **kw)


def test_scale_pass_measures_an_exposure_below_saturation():
    img, x, y, r, f = _frame()
    res = _solve(img, x, y, r)
    log = res["passes"]["scale"]
    assert log["scale_before"] == pytest.approx(1.0, abs=0.01)
    assert log["strong"] >= 3
    assert log["scale"] == pytest.approx(EXPOSURE, rel=0.03)
    # the main fit ran at that scale: every disk converged, forces right
    assert res["disk_converged"].all()
    ratio = res["f"] * np.cos(res["alpha"]) / f
    assert abs(np.median(ratio) - 1.0) < 0.02


def test_scale_pass_is_off_with_a_given_scale():
    img, x, y, r, _ = _frame()
    res = _solve(img, x, y, r, settings=None)
    assert "scale" in res["passes"]
    from granlab.plugins.force_solver.intensity import IntensitySettings
    from granlab.plugins.force_solver.passes import FrameSettings

    given = FrameSettings(intensity=IntensitySettings(scale=EXPOSURE))
    res = _solve(img, x, y, r, settings=given)
    assert "scale" not in res["passes"]
    assert res["intensity"][0] == pytest.approx(EXPOSURE)


def test_scale_sample_spreads_over_the_most_loaded_disks():
    g2 = [np.full(3, float(v)) for v in range(100)]  # disk v: load v
    loaded = np.arange(100)
    pick = scale_sample(g2, np.ones(100), loaded, 5)
    assert pick.size == 5
    assert pick.min() >= 75 and 99 in pick  # the top quarter, its densest included
    assert np.unique(pick).size == 5
    assert scale_sample(g2, np.ones(100), loaded[:3], 12).size == 3


def test_bright_disks_fit_their_own_intensity_in_the_main_fit():
    # uneven illumination: the left column at 0.75 of the frame's exposure; each disk
    # shows 1.3 fringe orders, so the main fit gives every disk its own intensity and
    # the own-intensity pass has nothing left to refit
    img, x, y, r, f = _frame()
    img[:, :62] *= 0.75
    res = _solve(img, x, y, r)
    log = res["passes"]
    assert log["fringe_own"] == 9
    assert log["own_intensity"] == 9
    assert res["disk_converged"].all()
    ratio = res["f"] * np.cos(res["alpha"]) / f
    assert np.abs(np.median(ratio) - 1.0) < 0.02
    assert np.abs(ratio - 1.0).max() < 0.05


def test_weak_disks_keep_the_frame_intensity():
    # 0.084 fringe orders at the centre: no disk's fit shows a full order (not even at
    # its contacts), so none keeps its own intensity
    img, x, y, r, f = grid_frame(0.084)
    res = _solve(img, x, y, r)
    assert res["passes"].get("fringe_own", 0) == 0
    assert res["passes"]["own_intensity"] == 0
    ratio = res["f"] * np.cos(res["alpha"]) / f
    assert abs(np.median(ratio) - 1.0) < 0.1
