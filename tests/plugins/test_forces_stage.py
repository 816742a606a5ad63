"""The ``photoelastic`` and ``gsquared`` ForceSolver plugins on a rendered frame."""

import numpy as np
import pandas as pd
import pytest

from granlab.core.engine.registry import Registry, make_plugin_manager
from granlab.core.schemas import CONTACTS
from granlab.core.stages import FrameData, StageContext

from ._forces_frame import FS, S, chain_frame, render_frame, trajectories


@pytest.fixture(scope="module")
def chain():
    exp, disks, contacts = chain_frame()
    img = render_frame((80, 140), disks, contacts)
    frame = FrameData(frame=3, image=img, tables={"trajectories": trajectories(disks, exp, 3)})
    return exp, frame


def test_plugins_are_registered():
    reg = Registry(make_plugin_manager())
    assert {"photoelastic", "gsquared"} <= set(reg.names("force_solver"))
    assert reg.get("force_solver", "photoelastic").name == "photoelastic"


def test_photoelastic_solves_the_chain(chain):
    exp, frame = chain
    reg = Registry(make_plugin_manager())
    stage = reg.get("force_solver", "photoelastic")({})
    ctx = StageContext(experiment=exp)
    stage.prepare(ctx)
    out = stage.process_frame(frame, ctx)
    assert set(CONTACTS.names) <= set(out.columns)
    pairs = set(zip(out["i"], out["j"]))
    # the disk pair appears from both sides, plus one wall each (left -3, right -4)
    assert {(10, 11), (11, 10), (10, -3), (11, -4)} == pairs
    np.testing.assert_allclose(out["f"], 0.06, rtol=0.02)
    assert np.all(np.abs(out["alpha"]) < 0.03)
    assert out["converged"].all() and (out["frame"] == 3).all()
    # the pair's sides are reconciled: equal f and alpha
    a = out[(out.i == 10) & (out.j == 11)].iloc[0]
    b = out[(out.i == 11) & (out.j == 10)].iloc[0]
    assert a.f == pytest.approx(b.f, rel=1e-9) and a.alpha == pytest.approx(b.alpha, abs=1e-9)
    # contact point of disk 10 with 11 lies on its right rim (cell frame, m)
    assert a.x_c == pytest.approx(frame.tables["trajectories"].x.iloc[0] + 25 * 2e-4)


def test_gsquared_estimates_the_chain(chain):
    exp, frame = chain
    stage = Registry(make_plugin_manager()).get("force_solver", "gsquared")({})
    out = stage.process_frame(frame, StageContext(experiment=exp))
    assert len(out) == 4
    np.testing.assert_allclose(out["f"], 0.06, rtol=0.5)
    assert (out["alpha"] == 0).all()


def test_missing_fringe_constant_is_a_config_error(chain):
    from granlab.core.errors import ConfigError

    exp, frame = chain
    bad = exp.model_copy(update={"optics": exp.optics.model_copy(
        update={"fringe_constant_n_per_m": None})})
    stage = Registry(make_plugin_manager()).get("force_solver", "photoelastic")({})
    with pytest.raises(ConfigError, match="fringe constant"):
        stage.prepare(StageContext(experiment=bad))


def test_force_network_figure_is_written(chain, tmp_path):
    exp, frame = chain
    stage = Registry(make_plugin_manager()).get("force_solver", "photoelastic")(
        {"figure_frame": 3, "restarts": 0})
    out = stage.process_frame(frame, StageContext(experiment=exp, run_dir=tmp_path))
    png = tmp_path / "experiments" / exp.name / "figures" / "forces_frame_00003.png"
    assert len(out) == 4 and png.exists() and png.stat().st_size > 1000


def test_contacts_previous_warm_starts_the_stage(chain):
    exp, frame = chain
    stage = Registry(make_plugin_manager()).get("force_solver", "photoelastic")({})
    ctx = StageContext(experiment=exp)
    first = stage.process_frame(frame, ctx)
    prev = first.assign(f_side=first["f_side"] * 1.05)  # the previous frame: 5 % off
    warm = FrameData(frame=4, image=frame.image,
                     tables={**frame.tables, "contacts_previous": prev})
    out = stage.process_frame(warm, ctx)
    np.testing.assert_allclose(out["f"].to_numpy(), first["f"].to_numpy(), rtol=1e-4)
    assert out["converged"].all() and (out["frame"] == 4).all()


def test_solve_frames_uses_the_previous_frame(chain):
    from granlab.plugins.force_solver import _geometry
    from granlab.plugins.force_solver.previous import solve_frames

    exp, frame = chain
    traj = frame.tables["trajectories"]
    fringe = frame.channel("green").astype(float)
    tracks = pd.concat([traj.assign(frame=0), traj.assign(frame=1)])
    res = solve_frames({0: fringe, 1: fringe}, tracks, _geometry(exp, traj), FS * S)
    assert set(res) == {0, 1}
    for r in res.values():
        np.testing.assert_allclose(r["f"], 0.06, rtol=0.02)
        assert r["disk_converged"].all()
    assert list(res[1]["ids"]) == [10, 11]
    assert res[0]["warm_from"] is None and res[1]["warm_from"] == 0


def test_solve_frames_keeps_the_pipelines_travel_limit(chain):
    from granlab.plugins.force_solver import _geometry
    from granlab.plugins.force_solver.previous import solve_frames

    exp, frame = chain
    traj = frame.tables["trajectories"]
    fringe = frame.channel("green").astype(float)
    tracks = pd.concat([traj.assign(frame=k) for k in (0, 1, 5)])
    # 0.1 d of inner-wall travel per frame: frame 1 is 0.1 d after 0, frame 5 0.4 d after 1
    moving = _drive(exp, 0.1 * exp.particles.mean_diameter_m, 1.0)
    res = solve_frames({0: fringe, 1: fringe, 5: fringe}, tracks, _geometry(exp, traj),
                       FS * S, experiment=moving, max_travel_d=0.3)
    assert [res[k]["warm_from"] for k in (0, 1, 5)] == [None, 0, None]
    for r in res.values():
        np.testing.assert_allclose(r["f"], 0.06, rtol=0.02)
    free = solve_frames({0: fringe, 5: fringe}, tracks, _geometry(exp, traj), FS * S,
                        experiment=moving, max_travel_d=0.0)  # 0: any distance
    assert free[5]["warm_from"] == 0


def _drive(exp, speed_m_s, interval_s):
    return exp.model_copy(update={
        "drive": exp.drive.model_copy(update={"inner_wall_speed_m_s": speed_m_s}),
        "timing": exp.timing.model_copy(update={"frame_interval_s": interval_s})})


def test_previous_frame_warm_starts_only_within_the_travel_limit():
    from granlab.plugins.force_solver.previous import travel_since, usable_previous

    exp, _, _ = chain_frame()
    d = exp.particles.mean_diameter_m
    exp = _drive(exp, 0.1 * d, 1.0)  # the inner wall moves 0.1 d per frame
    prev = pd.DataFrame({"frame": [10, 10], "i": [1, 2]})
    assert travel_since(prev, 13, exp) == pytest.approx(0.3)
    assert usable_previous(prev, 13, exp, 0.4) is prev
    assert usable_previous(prev, 15, exp, 0.4) is None  # 0.5 d: a worse start than G2
    assert usable_previous(prev, 15, exp, 0.0) is prev  # 0: any distance
    assert usable_previous(None, 13, exp, 0.4) is None
    assert usable_previous(prev, 99, _drive(exp, 0.0, 1.0), 0.4) is prev  # no drive


def test_stage_skips_a_previous_frame_too_far_back(chain, monkeypatch):
    import granlab.plugins.force_solver as fs

    exp, frame = chain
    d = exp.particles.mean_diameter_m
    exp = _drive(exp, 0.2 * d, 1.0)  # 0.2 d per frame
    seen = []
    real = fs.solve_frame

    def spy(*args, previous=None, **kw):
        seen.append(previous)
        return real(*args, previous=previous, **kw)

    monkeypatch.setattr(fs, "solve_frame", spy)
    stage = Registry(make_plugin_manager()).get("force_solver", "photoelastic")({})
    ctx = StageContext(experiment=exp)
    first = stage.process_frame(frame, ctx)  # frame 3
    for later, used in ((4, True), (6, False)):  # 0.2 d: warm; 0.6 d: cold (limit 0.4)
        warm = FrameData(frame=later, image=frame.image,
                         tables={**frame.tables, "contacts_previous": first})
        stage.process_frame(warm, ctx)
        assert (seen[-1] is first) is used
