"""The optics blur measured from the frame (``blur_px: auto``): the search on known cost
curves, and the estimate on lab-like twin renders of known blur (50 px disks, 1-3
fringe orders, no JPEG: the render's Gaussian blur is the only point-spread function)."""

import numpy as np
import pytest

from granlab.core.errors import ConfigError
from granlab.plugins.force_solver.blur_estimate import measure_blur
from granlab.plugins.force_solver.passes import frame_settings
from granlab.plugins.twin.lab import LabFrameSpec, lab_frame, solve_lab_frame, with_look

#: tolerance of the estimate on renders whose blur is known, px
TOL_PX = 0.1


def _curve(true_px: float, n: int = 5, bad: int = 0):
    """Relative residuals of n disks whose fits are best at ``true_px`` (asymmetric, as
    a too wide blur wipes out contrast faster), plus ``bad`` disks fitted badly at every
    width with their own smallest residual elsewhere."""
    def residuals(sigma):
        d = sigma - true_px
        good = np.sqrt(0.01 + (0.3 if d < 0 else 0.9) * d**2) * np.ones(n)
        return np.r_[good, 0.7 + 0.2 * np.abs(sigma - 2.3) * np.ones(bad)]
    return residuals


@pytest.mark.parametrize("true_px", [0.45, 0.8, 1.3, 1.9])
def test_search_finds_the_least_cost_width(true_px):
    est, rec = measure_blur(_curve(true_px), 5)
    assert est == pytest.approx(true_px, abs=0.02)
    assert rec["sample"] == 5 and len(rec["grid_px"]) == len(rec["cost"])


def test_a_disk_fitted_badly_at_every_width_does_not_move_the_estimate():
    est, rec = measure_blur(_curve(0.8, n=4, bad=2), 6)
    assert est == pytest.approx(0.8, abs=0.02) and rec["used"] == 4


def test_flat_cost_or_no_sample_models_no_blur():
    assert measure_blur(lambda s: np.full(3, 0.2), 3)[0] == 0.0
    assert measure_blur(lambda s: np.zeros(0), 0)[0] == 0.0
    # a best width below the smallest modelled blur: none
    assert measure_blur(_curve(0.05), 5)[0] == 0.0


def test_frame_settings_accept_auto():
    s = frame_settings(None, blur_px="auto")
    assert s.blur_auto and s.solver.blur_px == 0.0
    s = frame_settings(None, blur_px=0.7)
    assert not s.blur_auto and s.solver.blur_px == 0.7


@pytest.fixture(scope="module")
def estimates():
    out = {}
    for blur in (0.5, 1.2):
        spec = with_look(LabFrameSpec(diameter_px=50.0, fringe_orders=(1.0, 3.0), grid=3),
                         blur_sigma_px=blur, jpeg_quality=0)
        fr = lab_frame(spec, 0)
        res = solve_lab_frame(fr, None, frame_settings(None, blur_px="auto"))
        out[blur] = (fr, res)
    return out


@pytest.mark.parametrize("blur", [0.5, 1.2])
def test_estimate_recovers_the_render_blur(estimates, blur):
    fr, res = estimates[blur]
    assert res["blur_px"] == pytest.approx(blur, abs=TOL_PX)
    assert res["summary"]["blur_px"] == res["blur_px"]
    assert res["passes"]["blur"]["sample"] == 6
    # the forces with the measured blur: within 1 % on the converged disks
    true = np.bincount(fr["disk"], fr["f"])
    fit = np.bincount(fr["disk"], res["f_side"])
    conv = res["disk_converged"]
    assert conv.mean() >= 8 / 9
    assert np.median(np.abs(fit[conv] / true[conv] - 1.0)) < 0.01


def test_stage_option_auto_reaches_the_frame_solver_and_the_table():
    from scipy.ndimage import gaussian_filter

    from granlab.core.stages import FrameData, StageContext
    from granlab.plugins.force_solver import PhotoelasticSolver

    from ._forces_frame import chain_frame, experiment, render_frame, trajectories

    _, disks, contacts = chain_frame(0.8)
    img = render_frame((80, 140), disks, contacts)
    img[..., 1] = gaussian_filter(img[..., 1], 1.0, truncate=3.0)
    exp = experiment(box=(20.0, 120.0, -30.0, 110.0), blur_px=1.0)
    stage = PhotoelasticSolver({"blur_px": "auto"})
    assert stage.frame_settings(exp).blur_auto  # the option wins over optics.blur_px
    assert not PhotoelasticSolver({}).frame_settings(exp).blur_auto
    assert PhotoelasticSolver({}).frame_settings(experiment()).blur_auto  # none given
    assert not PhotoelasticSolver({"blur_px": 0}).frame_settings(experiment()).blur_auto
    frame = FrameData(frame=4, image=img, tables={"trajectories": trajectories(disks, exp)})
    ctx = StageContext(experiment=exp)
    stage.prepare(ctx)
    out = stage.process_frame(frame, ctx)
    blur = out.attrs["blur_px"]["4"]
    assert blur == pytest.approx(1.0, abs=0.15)
    other = out.assign(frame=5)
    other.attrs = {"blur_px": {"5": 0.3}}
    merged = stage.merge([other, out])
    assert merged.attrs["blur_px"] == {"4": blur, "5": 0.3}
    with pytest.raises(ConfigError, match="blur_px"):
        PhotoelasticSolver({"blur_px": -1.0})
