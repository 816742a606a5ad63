"""Digital twin: files, determinism, truth conventions, kinematics, rendering physics."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from granlab.core.experiment import load_experiment
from granlab.core.imaging.photoelastic import force_directions
from granlab.core.schemas import validate_table
from granlab.plugins.twin import synth, synth_calibration
from granlab.plugins.twin.cell import make_cell
from granlab.plugins.twin.kinematic import default_velocity
from granlab.plugins.twin.readers import TruthContacts, TruthTrajectories
from granlab.plugins.twin.render import RenderOptions, render_frame


def _files(d):
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*"))
            if p.is_file()}


@pytest.fixture(scope="module")
def kin(tmp_path_factory):
    base = tmp_path_factory.mktemp("kin")
    a = synth(base / "a", wall="smooth", cell="mini", frames=3, seed=1, mode="kinematic",
              px_per_d=20)
    b = synth(base / "b", wall="smooth", cell="mini", frames=3, seed=1, mode="kinematic",
              px_per_d=20)
    return a, b


def test_kinematic_files_and_same_bytes(kin):
    a, b = kin
    fa, fb = _files(a), _files(b)
    for name in ("experiment.yaml", "frames/frame_00000.png", "frames/frame_00002.png",
                 "truth/particles.parquet", "truth/contacts.parquet", "truth/truth.json",
                 "truth/stress_profile.parquet"):
        assert name in fa
    assert fa == fb
    exp = load_experiment(a)
    # kinematic mode: the walls are plain circles, so no catalogue wall (= outline) is named
    assert exp.geometry.outer_wall is None and exp.geometry.inner_wall is None
    assert "standing in for inner-SI (inner) and smooth (outer)" in exp.notes
    assert exp.optics.fringe_constant_n_per_m > 0
    validate_table(pd.read_parquet(a / "truth" / "stress_profile.parquet"), "stress_profile")


def test_different_seed_differs(tmp_path, kin):
    c = synth(tmp_path / "c", wall="smooth", cell="mini", frames=3, seed=2, mode="kinematic",
              px_per_d=20)
    assert _files(c)["truth/particles.parquet"] != _files(kin[0])["truth/particles.parquet"]


def _check_action_reaction(c: pd.DataFrame):
    pairs = c[c.j >= 0]
    key_a = pairs.set_index(["frame", "i", "j"]).sort_index()
    key_b = pairs.rename(columns={"i": "j", "j": "i"}).set_index(["frame", "i", "j"]).sort_index()
    assert len(key_a) == len(key_b) and key_a.index.equals(key_b.index)
    fa = force_directions(key_a.beta.to_numpy(), key_a.alpha.to_numpy()) * key_a.f.to_numpy()[
        :, None]
    fb = force_directions(key_b.beta.to_numpy(), key_b.alpha.to_numpy()) * key_b.f.to_numpy()[
        :, None]
    assert np.allclose(fa, -fb, atol=1e-12)
    np.testing.assert_array_equal(key_a.f.to_numpy(), key_b.f.to_numpy())


def test_kinematic_truth(kin):
    a = kin[0]
    c = validate_table(pd.read_parquet(a / "truth" / "contacts.parquet"), "contacts")
    _check_action_reaction(c)
    p = pd.read_parquet(a / "truth" / "particles.parquet")
    xy = p[["x", "y"]].to_numpy()
    # no overlaps at all in any frame
    for _, g in p.groupby("frame"):
        d = np.hypot(*(g[["x", "y"]].to_numpy()[:, None, :] - g[["x", "y"]].to_numpy()[None])
                     .transpose(2, 0, 1))
        lim = g.radius.to_numpy()[:, None] + g.radius.to_numpy()[None]
        np.fill_diagonal(d, np.inf)
        assert (d >= lim - 1e-12).all()
    # mean azimuthal speed = prescription at each disk's radius (fluctuations average out)
    cell = make_cell("mini", "smooth")
    r = np.hypot(xy[:, 0], xy[:, 1])
    vt = (-p.vx * xy[:, 1] + p.vy * xy[:, 0]) / r
    v0 = default_velocity(cell)(r - cell.inner_radius_m)
    rel = (vt - v0) / v0
    assert abs(rel.mean()) < 0.02
    assert 0.02 < rel.std() < 0.6  # fluctuations are there


def test_kinematic_model_table_velocity(tmp_path):
    table = pd.DataFrame({"dr": [0.0, 0.07], "v_theta": [0.01, 0.001]})
    d = synth(tmp_path / "t", wall="SI", frames=2, mode="kinematic", velocity=table, dv=0.0,
              px_per_d=10)
    p = pd.read_parquet(d / "truth" / "particles.parquet")
    r = np.hypot(p.x, p.y)
    vt = (-p.vx * p.y + p.vy * p.x) / r
    expect = np.exp(np.interp(r - 0.05, [0.0, 0.07], np.log([0.01, 0.001])))
    assert np.allclose(vt, expect, rtol=2e-3)


def test_truth_readers(kin):
    a = kin[0]
    exp = load_experiment(a)
    tr = TruthTrajectories().read_table(a / "truth" / "particles.parquet", exp)
    validate_table(tr, "trajectories")
    img = __import__("cv2").imread(str(a / "frames" / "frame_00000.png"))[:, :, ::-1]
    f0 = tr[tr.frame == 0]
    red = img[np.round(f0.y_px).astype(int), np.round(f0.x_px).astype(int), 0]
    assert np.median(red) > 120  # disk centres drawn where the reader puts them
    assert np.median(img[:5, :5, 0]) < 40
    c = TruthContacts().read_table(a / "truth" / "contacts.parquet", exp)
    assert len(c) > 3 * 100 and (c.f > 0).all()


def _brazil(x, f, d):
    """sigma1 - sigma2 (N/m) on the diameter perpendicular to a diametric load f."""
    s0 = 2 * f / (np.pi * d)
    sx = s0 * ((d**2 - 4 * x**2) / (d**2 + 4 * x**2)) ** 2
    sy = -s0 * (4 * d**4 / (d**2 + 4 * x**2) ** 2 - 1)
    return np.abs(sx - sy)


def _brazil_load_axis(y, f, d):
    """sigma1 - sigma2 on the loaded diameter (y from the centre)."""
    sx = 2 * f / (np.pi * d)
    sy = -(2 * f / np.pi) * (2 / (d - 2 * y) + 2 / (d + 2 * y) - 1 / d)
    return np.abs(sx - sy)


def test_green_channel_matches_brazil_test():
    opts = RenderOptions(f_sigma_n_per_m=100.0, background=0.0, illumination=0.0,
                         illumination_tilt=0.0, green_level=1.0, blur_sigma_px=0.0,
                         noise_sigma=0.0, leak_red_into_green=0.0, leak_green_into_red=0.0)
    d, pix, f = 0.011, 0.011 / 60, 0.6
    rpx = 0.5 * d / pix
    side = 81
    c = 40.0
    per = [(np.array([np.pi / 2, -np.pi / 2]), np.zeros(2), np.full(2, f))]
    img = render_frame((side, side), np.array([c]), np.array([c]), np.array([rpx]), pix, per,
                       opts, np.random.default_rng(0))
    g = img[:, :, 1].astype(float) / 255
    cols = np.arange(side)
    xs = (cols - c) * pix
    inner = np.abs(xs) < 0.8 * 0.5 * d
    expect = np.sin(np.pi * _brazil(xs[inner], f, d) / 100.0) ** 2
    assert np.max(np.abs(g[int(c), inner] - expect)) < 3 / 255
    rows = np.arange(side)
    ys = -(rows - c) * pix  # image rows down -> cell y up
    inner = np.abs(ys) < 0.6 * 0.5 * d
    expect = np.sin(np.pi * _brazil_load_axis(ys[inner], f, d) / 100.0) ** 2
    assert np.max(np.abs(g[inner, int(c)] - expect)) < 3 / 255
    yy, xx = np.mgrid[:side, :side]
    outside = np.hypot(xx - c, yy - c) > rpx + 1
    assert g[outside].max() == 0 and img[:, :, 0][outside].max() == 0  # no leak, dark field


def test_calibration_set(tmp_path):
    d = synth_calibration(tmp_path / "cal", px_per_d=30, n_forces=3)
    loads = pd.read_parquet(d / "truth" / "loads.parquet")
    assert len(loads) == 6 and sorted(loads.size_class.unique()) == [0, 1]
    assert len(list((d / "frames").glob("frame_*.png"))) == 6
    exp = load_experiment(d)
    assert exp.geometry.kind == "none"
    # more force -> more fringe light on the same disk size
    import cv2

    green = [cv2.imread(str(d / "frames" / f"frame_{k:05d}.png"))[:, :, 1].mean()
             for k in range(3)]
    assert green[0] < green[2]


def test_cli_synth(tmp_path):
    from click.testing import CliRunner

    from granlab.plugins.twin.cli import synth_command

    res = CliRunner().invoke(synth_command, [str(tmp_path / "x"), "--wall", "SO", "--frames",
                                             "2", "--px-per-d", "12", "--mode", "kinematic"])
    assert res.exit_code == 0, res.output
    t = json.loads((tmp_path / "x" / "truth" / "truth.json").read_text())
    assert t["generator"]["wall"] == "SO" and t["generator"]["frames"] == 2


def test_registered_readers_and_hooks():
    from granlab.core.engine.registry import Registry, make_plugin_manager

    reg = Registry(make_plugin_manager(load_entry_points=False))
    names = {c.name for c in reg.readers("table")}
    assert {"granlab-truth", "granlab-truth-contacts"} <= names


def test_render_options_roundtrip():
    o = dataclasses.replace(RenderOptions(), noise_sigma=0.0)
    assert RenderOptions(**o.to_dict()) == o


def test_kinematic_velocity_from_registered_model(tmp_path):
    from granlab.plugins.twin.synth import KINEMATIC_PHI, model_velocity

    spec = {"model": "nonlocal-kk", "params": {"A": 0.5, "b": 1.9, "mu_s": 0.38},
            "v_slip_m_s": 2e-4}
    d = synth(tmp_path / "m", wall="SI", frames=2, mode="kinematic", velocity=spec, dv=0.0,
              px_per_d=10)
    vfun = model_velocity(spec, make_cell("mini", "SI", phi=KINEMATIC_PHI), 40.0, 0.45)
    p = pd.read_parquet(d / "truth" / "particles.parquet")
    r = np.hypot(p.x, p.y)
    vt = (-p.vx * p.y + p.vy * p.x) / r
    assert np.allclose(vt, vfun(r - 0.05), rtol=0.01)
    assert vt.min() > 0 and vt.max() > 5 * vt.min() and np.corrcoef(r, vt)[0, 1] < 0


@pytest.mark.parametrize("blur", [0.0, 0.8])
def test_experiment_states_the_render_blur(blur):
    """The optics blur the twin rendered with is the one its experiment.yaml states; an
    unblurred render says 0 (not "unknown", which would make the force stage measure it)."""
    from granlab.plugins.twin.writer import make_experiment

    exp = make_experiment("e", make_cell("mini", "SI"), 1e-4, (10.0, 10.0), 0.1,
                          RenderOptions(blur_sigma_px=blur), "ccw", "")
    assert exp.optics.blur_px == blur
