"""The frame solver on PeGS2's re-rendered annulus frame (another code's forward model).

A window of disks of ``annulus-pegs2-synth`` frame 6 solved with that lab's centres:
disks that show no fringe get no force, the frame's intensity scale is the image's
saturation level (PeGS2 renders sin^2 on [0, 255]), and the one-sided normal forces of
the force-carrying sides are of PeGS2's size (the weak-load inflation made them x4.7).
Skipped when the shared real data is absent.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data" / "real" / "annulus-pegs2-synth"
pytestmark = pytest.mark.skipif(not (DATA / "Img0006_Synthupdate.jpg").exists(),
                                reason="shared real data (annulus-pegs2-synth) absent")


@pytest.fixture(scope="module")
def solved():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from real_pegs2 import F_SIGMA, METERS_PER_PIXEL, dark_disks, load_frame

    from granlab.plugins.forces.frame import solve_frame

    img, x, y, r, adj = load_frame(6, DATA)
    centre = np.array([2600.0, 5000.0])  # a loaded region with a few dark disks
    d = np.hypot(x - centre[0], y - centre[1])
    sel = d < 330.0
    x, y, r, d = x[sel], y[sel], r[sel], d[sel]
    res = solve_frame(img, x, y, r, {"kind": "none"}, F_SIGMA * METERS_PER_PIXEL)
    return res, dark_disks(img, x, y, r), d < 250.0, adj


def test_dark_disks_carry_no_force(solved):
    res, dark, inner, _ = solved
    assert dark.sum() >= 3
    for i in np.flatnonzero(dark):
        touching = (res["disk"] == i) | (res["other"] == i)
        assert np.all(res["f"][touching] == 0.0), i
    assert np.all(res["disk_unloaded"][dark])


def test_frame_scale_is_the_saturation_level(solved):
    res = solved[0]
    scale, offset = res["intensity"]
    assert 0.9 < scale < 1.05 and abs(offset) < 0.01


def test_forces_of_pegs2_size(solved):
    res, _, inner, adj = solved
    fn = res["f_side"] * np.cos(res["alpha_side"])
    on = (fn > 0) & inner[res["disk"]]
    assert on.sum() >= 20
    ratio = np.median(fn[on]) / np.median(adj[:, 4])
    assert 0.4 < ratio < 2.5, ratio
