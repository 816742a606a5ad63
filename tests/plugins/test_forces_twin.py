"""Integration: the ``photoelastic`` solver on a digital-twin frame (mini cell)."""

import numpy as np
import pandas as pd
import pytest

from granlab.core.engine.registry import Registry, make_plugin_manager
from granlab.core.experiment import load_experiment
from granlab.core.imaging.frames import open_frames, prepare_image
from granlab.core.imaging.geometry import cell_to_px
from granlab.core.stages import FrameData, StageContext


@pytest.fixture(scope="module")
def twin_frame(tmp_path_factory):
    from granlab.plugins.twin import synth

    exp = load_experiment(synth(tmp_path_factory.mktemp("twin"), cell="mini", frames=1, seed=3))
    reg = Registry(make_plugin_manager())
    img = prepare_image(open_frames(exp, reg).read(0), exp)
    tp = pd.read_parquet(exp.directory / "truth" / "particles.parquet")
    t0 = tp[tp.frame == 0].copy()
    t0["x_px"], t0["y_px"] = cell_to_px(t0["x"], t0["y"], exp.centre_px(),
                                        exp.optics.pixel_size_m)
    t0["radius_px"] = t0["radius"] / exp.optics.pixel_size_m
    truth = pd.read_parquet(exp.directory / "truth" / "contacts.parquet")
    return exp, reg, FrameData(0, img, {"trajectories": t0}), truth[truth.frame == 0]


def test_twin_contacts_found_and_forces_recovered(twin_frame):
    exp, reg, frame, truth = twin_frame
    assert exp.optics.blur_px == pytest.approx(0.8)  # the render blur, modelled by the fit
    # the twin's per-disk forces are not in torque balance (see the report): balance off,
    # in the fit and in the third-law reconciliation (its balance rows would pull every
    # side towards a balance the truth does not have: 0.07-0.10 rad on seeds 0-4,
    # benchmarks/twin_reconcile_balance.py); the fit then recovers the truth to a few
    # 1e-4 (seed 3: f 3e-4, alpha 6e-4 rad), which the bounds below hold to within 1e-2.
    # The kinematic twin contacts the walls as plain circles (radial normals) and so names
    # no catalogue wall: the default (outline contacts) gives the plain circles here
    # (tests/plugins/test_forces_walls.py tests the outlines against DEM-like geometry)
    assert exp.geometry.inner_wall is None and exp.geometry.outer_wall is None
    stage = reg.get("force_solver", "photoelastic")({"balance_weight": 0.0,
                                                      "reconcile_balance": 0.0, "restarts": 1})
    ctx = StageContext(experiment=exp)
    stage.prepare(ctx)
    out = stage.process_frame(frame, ctx)
    m = truth.merge(out, on=["i", "j"], suffixes=("_true", ""))
    assert len(m) == len(truth)  # every true contact side is detected
    np.testing.assert_allclose(m["beta"], m["beta_true"], atol=1e-6)
    rel_f = np.abs(m["f"] - m["f_true"]) / m["f_true"]
    assert np.median(rel_f) <= 0.01 and np.quantile(rel_f, 0.9) <= 0.05
    assert np.median(np.abs(m["alpha"] - m["alpha_true"])) <= 0.01
