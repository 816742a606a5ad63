"""A disk whose brightest pixels sit exactly at the unloaded floor is unloaded, whether
the frame reaches the solver as float64 or as the pipeline's float32.

The regression: ``granlab analyze`` hands the solver float32 intensities, whose grey
level 2/255 lies 5e-10 above the float64 floor 2/255; on PeGS2's re-rendered annulus
frame 6, 11 disks without a fringe inside 0.9 R (their brightest pixels at two grey
levels, light of their neighbours' contacts at the rim) were taken as loaded there and
given contact-spot G^2 forces of up to 3.4 mN, while the float64 solve left them at 0.
"""

import numpy as np
from test_forces_weak import grid_frame

from granlab.plugins.force_solver.contacts import box_from_disks
from granlab.plugins.force_solver.frame import solve_frame
from granlab.plugins.force_solver.intensity import (
    SIGNAL_PIXELS,
    IntensitySettings,
    disk_signal,
    unloaded_disks,
)

FLOOR = 2.0 / 255.0


def test_signal_at_the_floor_is_unloaded_in_float32_and_float64():
    for dtype in (np.float64, np.float32):
        pix = np.zeros(400, dtype)
        pix[:SIGNAL_PIXELS] = np.asarray(2, dtype) / np.asarray(255, dtype)
        sig = disk_signal([pix.astype(float)], 0.0)
        assert unloaded_disks(sig, 0.0, 0.0, IntensitySettings())[0], dtype
    # one grey level more is a fringe
    pix = np.zeros(400, np.float32)
    pix[:SIGNAL_PIXELS] = np.float32(3) / np.float32(255)
    assert not unloaded_disks(disk_signal([pix.astype(float)], 0.0), 0.0, 0.0,
                              IntensitySettings())[0]


def test_float32_frame_leaves_a_floor_level_disk_unloaded():
    img, x, y, r, f = grid_frame(0.2, seed=2, unloaded=(4,))
    # disk 4 (the middle one) shows a few pixels at exactly two grey levels inside 0.9 R
    iy, ix = int(round(y[4])), int(round(x[4]))
    img[iy - 3:iy + 3, ix + 5:ix + 7] = FLOOR
    geo = box_from_disks(x, y, r)
    for frame in (img, img.astype(np.float32)):
        res = solve_frame(frame, x, y, r, geo, 100.0 * 2e-4)
        assert res["disk_unloaded"][4] and res["disk_unloaded"].sum() == 1
        touching = (res["disk"] == 4) | (res["other"] == 4)
        assert np.all(res["f"][touching] == 0.0)
        assert np.all(res["f_side"][touching] == 0.0)
