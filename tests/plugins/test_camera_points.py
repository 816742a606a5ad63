"""camera.apply: points — raw frames for the stages, coordinates mapped (docs/camera.md)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import yaml
from scipy.spatial import cKDTree

from granlab.core.errors import ConfigError
from granlab.core.experiment import Experiment, load_experiment
from granlab.core.imaging.camera import CameraBlock, distort_points, radial_lens
from granlab.core.imaging.geometry import cell_to_px
from granlab.core.imaging.pointmode import (
    lens_jacobian,
    local_scale,
    output_from_raw,
    points_lens,
    raw_label_map,
    raw_mask,
    raw_walls,
    tables_to_raw,
)

K1 = -0.01  # 1 % barrel distortion at the edge


def _experiment(**camera) -> Experiment:
    return Experiment.model_validate({
        "name": "pm", "geometry": {"kind": "none"}, "particles": {"diameters_m": [0.01]},
        "optics": {"pixel_size_m": 2e-4, "fringe_constant_n_per_m": 100.0},
        "timing": {"frame_interval_s": 1.0}, **({"camera": camera} if camera else {})})


def _disks(exp, n=40, size=600, seed=0):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(20, size - 20, (2, n))
    r = rng.uniform(20, 30, n)
    cx, cy, cr, th = exp.cell_coordinates(x, y)
    return pd.DataFrame({"frame": 0, "particle": np.arange(n) + 5, "x_px": x, "y_px": y,
                         "radius_px": r, "x": cx, "y": cy, "r": cr, "theta": th,
                         "radius": r * 2e-4})


def test_points_lens_only_in_points_mode():
    lens = radial_lens((600, 600), K1)
    assert points_lens(_experiment(lens=lens.model_dump())) == lens  # points: default
    assert points_lens(_experiment(lens=lens.model_dump(), apply="frames")) is None
    assert points_lens(_experiment(apply="points")) is None  # no lens
    assert points_lens(_experiment()) is None


def test_disk_rows_go_to_the_raw_frame_and_back():
    lens = radial_lens((600, 600), -0.05)
    exp = _experiment(lens=lens.model_dump(), apply="points")
    t = _disks(exp)
    raw = tables_to_raw({"trajectories": t}, lens)["trajectories"]
    xd, yd = distort_points(lens, t["x_px"], t["y_px"])
    np.testing.assert_allclose(raw["x_px"], xd)
    np.testing.assert_allclose(raw["radius_px"], t["radius_px"] * local_scale(lens, t["x_px"],
                                                                             t["y_px"]))
    assert np.abs(raw["x_px"] - t["x_px"]).max() > 5  # the lens moves edge disks by px
    np.testing.assert_array_equal(raw["x"], t["x"])  # cell frame (m) untouched
    # a detector's rows on the raw frame (x, y from the raw pixels) come back undistorted
    det = raw.assign(**dict(zip(("x", "y", "r", "theta"),
                                exp.cell_coordinates(raw["x_px"], raw["y_px"]))),
                     radius=raw["radius_px"] * 2e-4)
    back = output_from_raw(det, {}, lens, exp)
    for col in ("x_px", "y_px", "radius_px", "x", "y", "r", "theta", "radius"):
        np.testing.assert_allclose(back[col], t[col], rtol=1e-7, atol=1e-7, err_msg=col)


def test_contacts_come_back_with_cell_angles_and_scaled_forces():
    lens = radial_lens((600, 600), -0.05)
    exp = _experiment(lens=lens.model_dump(), apply="points")
    t = _disks(exp, n=6)
    beta = np.linspace(-3, 3, 6)
    jac = lens_jacobian(lens, t["x_px"], t["y_px"])
    d = jac @ np.stack([np.cos(beta), -np.sin(beta)], axis=1)[:, :, None]
    b_raw = np.arctan2(-d[:, 1, 0], d[:, 0, 0])  # what a solver sees on the raw frame
    assert np.abs(b_raw - beta).max() > 0.01
    part = pd.DataFrame({"frame": 0, "i": t["particle"], "j": -1, "beta": b_raw,
                         "alpha": 0.1, "f": 2.0, "f_n": 1.5, "f_t": 0.5, "x_c": 0.0,
                         "y_c": 0.0})
    back = output_from_raw(part, {"trajectories": t}, lens, exp)
    np.testing.assert_allclose(back["beta"], beta, atol=1e-7)
    np.testing.assert_allclose(back["x_c"], t["x"] + t["radius"] * np.cos(beta))
    np.testing.assert_allclose(back["y_c"], t["y"] + t["radius"] * np.sin(beta))
    m = local_scale(lens, t["x_px"], t["y_px"])
    np.testing.assert_allclose(back["f"], 2.0 / m)
    np.testing.assert_allclose(back["f_n"], 1.5 / m)
    np.testing.assert_array_equal(back["alpha"], 0.1)


def test_wall_circles_and_ring_maps_drawn_through_the_lens():
    lens = radial_lens((400, 400), -0.04)
    c = lens.centre_px
    geo = {"kind": "annulus", "centre_px": c, "inner_radius_px": 80.0,
           "outer_radius_px": 190.0}
    raw = raw_walls(geo, lens)
    for key in ("inner_radius_px", "outer_radius_px"):
        xd, _ = distort_points(lens, np.array([c[0] + geo[key]]), np.array([c[1]]))
        assert raw[key] == pytest.approx(xd[0] - c[0], abs=1e-6)
    assert raw_walls(geo, None) is geo
    from granlab.core.slip.walls import catalogue

    wall = next(iter(catalogue().values()))
    outlined = raw_walls(dict(geo, outer_wall=wall, pixel_size_m=1e-3), lens)
    assert outlined["outer_wall"].radius_m == pytest.approx(1e-3 * raw["outer_radius_px"])
    yy, xx = np.mgrid[0:400, 0:400]
    labels = (np.hypot(xx - c[0], yy - c[1]) // 50).astype(np.int16)
    rmap, r0, c0 = raw_label_map(labels, 0, 0, (400, 400), lens)
    inside = raw_mask(np.hypot(xx - c[0], yy - c[1]) < 150.0, lens)
    row = int(round(c[1]))
    edge = distort_points(lens, np.array([c[0] + 150.0]), np.array([c[1]]))[0][0]
    assert inside[row, int(np.floor(edge)) - 1] and not inside[row, int(np.ceil(edge)) + 1]
    # a raw pixel at distorted radius D(150.5) is labelled with ring 3 (undistorted 150.5)
    xd, _ = distort_points(lens, np.array([c[0] + 150.5, c[0] + 149.5]), np.array([c[1]] * 2))
    row = int(round(c[1])) - r0
    assert rmap[row, int(round(xd[0])) - c0] == 3 and rmap[row, int(round(xd[1])) - c0] == 2


def test_bad_apply_value_is_a_config_error_naming_the_field(tmp_path):
    (tmp_path / "experiment.yaml").write_text(yaml.safe_dump({
        "name": "pm", "geometry": {"kind": "none"}, "particles": {"diameters_m": [0.01]},
        "optics": {"pixel_size_m": 2e-4}, "timing": {"frame_interval_s": 1.0},
        "camera": {"apply": "centres"}}))
    with pytest.raises(ConfigError) as err:
        load_experiment(tmp_path)
    assert err.value.fields.get("field") == "camera.apply"
    assert CameraBlock().apply == "points"


# -- a distorted twin through the pipeline -------------------------------------------------
@pytest.fixture(scope="module")
def twin_modes(tmp_path_factory):
    """The same distorted mini twin with the true lens, in frames and in points mode."""
    from granlab.plugins.twin import synth

    base = tmp_path_factory.mktemp("points")
    src = synth(base / "bent", cell="mini", frames=2, seed=2, mode="kinematic",
                render={"camera": {"edge_distortion": K1}})
    out = {}
    for mode in ("frames", "points"):
        d = base / mode
        d.mkdir()
        for p in src.iterdir():
            (d / p.name).symlink_to(p)
        (d / "experiment.yaml").unlink()
        doc = yaml.safe_load((src / "experiment.yaml").read_text())
        doc["camera"] = {"lens": "truth/lens.json", "apply": mode}
        (d / "experiment.yaml").write_text(yaml.safe_dump(doc))
        out[mode] = d
    return out


def _analyze_cli(exp_dir, run, monkeypatch):
    """``granlab analyze`` on one experiment to detection; counts the frame remaps."""
    from granlab.cli import main
    from granlab.core.imaging import correction

    calls = []
    real = correction.undistort_image
    monkeypatch.setattr(correction, "undistort_image",
                        lambda img, lens: calls.append(1) or real(img, lens))
    cfg = run.parent / f"{run.name}.yaml"
    cfg.write_text(yaml.safe_dump({"experiments": [{"name": "e", "path": str(exp_dir)}],
                                   "models": []}))
    assert main(["analyze", str(cfg), "--out", str(run), "--until", "detection"]) == 0
    return pd.read_parquet(run / "experiments" / "e" / "particles.parquet"), len(calls)


def _truth(exp_dir):
    exp = load_experiment(exp_dir)
    t = pd.read_parquet(exp_dir / "truth" / "particles.parquet")
    xp, yp = cell_to_px(t["x"], t["y"], exp.centre_px(), exp.optics.pixel_size_m)
    return t.assign(x_px=xp, y_px=yp), exp


def _errors(found, truth):
    """Per detection: distance to the nearest true centre and that centre's distance
    from the frame centre over the half-width (rho)."""
    out = []
    for f, part in found.groupby("frame"):
        t = truth[truth["frame"] == f]
        dist, j = cKDTree(t[["x_px", "y_px"]].to_numpy()).query(part[["x_px", "y_px"]])
        out.append(pd.DataFrame({"frame": f, "err": dist, "j": t.index.to_numpy()[j]}))
    return pd.concat(out, ignore_index=True)


def test_points_and_frames_modes_agree_on_the_cell_frame_centres(twin_modes, tmp_path,
                                                                  monkeypatch):
    found = {m: _analyze_cli(d, tmp_path / f"run-{m}", monkeypatch) for m, d in
             twin_modes.items()}
    (frames, n_remap_frames), (points, n_remap_points) = found["frames"], found["points"]
    assert n_remap_frames >= 2 and n_remap_points == 0  # the CLI reached camera.apply
    truth, exp = _truth(twin_modes["points"])
    e_f, e_p = _errors(frames, truth), _errors(points, truth)
    assert (e_p["err"] < 5).sum() > 400
    rms = {k: float(np.sqrt(np.mean(e[e["err"] < 5]["err"] ** 2)))
           for k, e in (("frames", e_f), ("points", e_p))}
    assert rms["frames"] < 0.15 and rms["points"] < 0.15
    # the same disks in both modes: cell-frame centres within 0.3 px (0.1 px RMS)
    both = cKDTree(frames[["x", "y"]].to_numpy()).query(points[["x", "y"]].to_numpy())[0]
    diff = both / exp.optics.pixel_size_m
    assert np.sqrt(np.mean(diff**2)) < 0.1 and diff.max() < 0.3


def test_without_the_mapping_edge_centres_are_off_by_pixels(twin_modes):
    """What points mode hands the detector is the raw frame: its centres, not mapped
    back, are off by more than 1 px near the frame edge; mapped, within 0.2 px."""
    from granlab.core.engine.registry import Registry
    from granlab.core.imaging.frames import open_frames, prepare_image
    from granlab.core.stages import FrameData, StageContext

    truth, exp = _truth(twin_modes["points"])
    reg = Registry()
    det = reg.create("detector", "hough")
    lens = points_lens(exp)
    src = open_frames(exp, reg)
    frame = FrameData(0, prepare_image(src.read(0), exp), lens=lens)
    raw = det.process_frame(frame, StageContext(exp))
    half = 0.5 * max(frame.image.shape[:2])
    c = np.array(lens.centre_px)
    edge = np.hypot(raw["x_px"] - c[0], raw["y_px"] - c[1]) > 0.8 * half
    assert edge.sum() > 20
    e_raw = _errors(raw, truth)
    e_map = _errors(output_from_raw(raw, {}, lens, exp), truth)
    assert np.median(e_raw["err"][edge.to_numpy()]) > 1.0
    assert np.sqrt(np.mean(e_map["err"][edge.to_numpy()] ** 2)) < 0.2


def test_stages_that_do_not_declare_lens_aware_get_undistorted_frames(twin_modes):
    from granlab.core.engine.chunks import ChunkTask, frame_data, open_source
    from granlab.core.engine.registry import Registry
    from granlab.core.imaging.frames import prepare_image
    from granlab.core.stages import PerFrameStage, StageContext

    class Plain(PerFrameStage):
        family, name = "detector", "plain"
        input_tables = ("trajectories",)

        def process_frame(self, frame, ctx):
            return pd.DataFrame()

    class Aware(Plain):
        lens_aware = True

    truth, exp = _truth(twin_modes["points"])
    t = truth[truth["frame"] == 0].assign(radius_px=25.0, particle=0)
    out = {}
    for cls in (Plain, Aware):
        task = ChunkTask(cls(), StageContext(exp), [0], {"trajectories": t}, Registry())
        src = open_source(task)
        out[cls.name if cls is Plain else "aware"] = frame_data(task, src, 0), src.read(0)
        src.close()
    (plain, raw), (aware, _) = out["plain"], out["aware"]
    assert plain.lens is None and aware.lens == points_lens(exp)
    np.testing.assert_array_equal(plain.image, prepare_image(raw, exp, undistort=True))
    np.testing.assert_array_equal(aware.image, prepare_image(raw, exp, undistort=False))
    np.testing.assert_array_equal(plain.tables["trajectories"]["x_px"], t["x_px"])
    moved = aware.tables["trajectories"]["x_px"].to_numpy() - t["x_px"].to_numpy()
    assert np.abs(moved).max() > 3  # the edge disks, on the raw frame
