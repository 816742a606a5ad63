"""The force significance test (granlab.plugins.force_solver.significance): a contact's
force is kept only where the fringes reject f = 0.

Disks rendered with the kernel (``disk_model``) from balanced radial loads plus one
contact with zero true force, noisy 8-bit images.
"""

import numpy as np
import pytest

from granlab.core.imaging.photoelastic import DiskOptics, disk_model, disk_pixel_grid
from granlab.plugins.force_solver.contacts import ContactList
from granlab.plugins.force_solver.frame import solve_frame
from granlab.plugins.force_solver.significance import force_test
from granlab.plugins.force_solver.synthetic import force_for_fringes
from granlab.plugins.force_solver.tangential import DiskPixels, refit

from ._forces_frame import FS, S, experiment, render_frame

R = 25.0
UNIT = FS * S  # N per reduced force unit


def render(order, seed, noise=0.01):
    """One disk: two opposite radial loads at ``order`` fringe orders and a third
    contact (rim angle pi/2) with no force; pixels, grid, rim angles, true forces."""
    rng = np.random.default_rng(seed)
    f = force_for_fringes(order, 2 * R, S, FS)
    beta = np.array([0.1, np.pi + 0.1, np.pi / 2 + 0.1])
    f_true = np.array([f, f, 0.0])
    img, _ = disk_model(R, S, beta[:2], np.zeros(2), f_true[:2], FS,
                        DiskOptics("dark", 0.2, -0.3))
    img = np.round(np.clip(img + rng.normal(0, noise, img.shape), 0, 1) * 255) / 255
    dx, dy, _ = disk_pixel_grid(R, 0.2, -0.3)
    m = dx**2 + dy**2 <= (0.9 * R) ** 2
    wb = 3.0 * np.sqrt(m.sum()) / (2 * R)
    px = DiskPixels(dx[m], -dy[m], img[m], R, beta, True, None, wb)
    return px, np.nonzero(m), beta, f_true / UNIT


@pytest.mark.parametrize("order,seed", [(0.3, 0), (1.0, 1), (1.5, 2)])
def test_zero_force_contact_is_undetermined_loaded_ones_kept(order, seed):
    px, grid, beta, ft = render(order, seed)
    # the start a solver leaves: a small force on the unloaded contact
    start = ft.copy()
    start[2] = 0.1 * ft[0]
    free = refit(px, start, np.zeros(3), (1.0, 0.0, False), np.zeros(3, bool), 1.2)
    out = force_test(px, free.ft, free.alpha, (1.0, 0.0, False), grid, (0.01, 1.2, 0.01))
    assert out.undetermined.tolist() == [False, False, True]
    assert out.ft[2] == 0.0
    np.testing.assert_allclose(out.ft[:2], ft[:2], rtol=0.05)
    assert out.statistic[0] > 10 * out.threshold


def test_solve_frame_reports_the_zero_force_side_undetermined():
    exp = experiment(box=(20.0, 120.0, -30.0, 110.0))
    f = force_for_fringes(1.0, 2 * R, S, FS)
    disks = [(45.0, 40.3, R)]
    rgb = render_frame((80, 140), disks, [[(np.pi, 0.0, f), (0.0, 0.0, f)]], noise=0.01,
                       seed=3)
    img = np.round(rgb[..., 1].astype(float) * 255) / 255
    cl = ContactList(np.zeros(3, int), np.array([-1, -2, -3]),
                     np.array([0.0, np.pi / 2, np.pi]), np.zeros(3))
    args = (img, np.array([45.0]), np.array([40.3]), np.array([R]), exp.geometry, UNIT)
    res = solve_frame(*args, contacts=cl, force_level=0.01, blur_px=0.0)
    assert res["method"].tolist() == ["fringe", "undetermined", "fringe"]
    assert res["f"][1] == 0.0 and res["f_side"][1] == 0.0
    np.testing.assert_allclose(res["f"][[0, 2]], f, rtol=0.1)
    assert res["summary"]["undetermined"] == 1
    off = solve_frame(*args, contacts=cl, blur_px=0.0)
    assert "undetermined" not in off["method"].tolist()
