"""granlab.core.imaging.camera / correction: lens model, maps, flat field, registration."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from granlab.core.errors import ConfigError, DataError
from granlab.core.imaging.camera import (
    CameraBlock,
    LensModel,
    distort_points,
    edge_distortion,
    load_lens,
    radial_lens,
    save_lens,
    undistort_image,
    undistort_points,
)
from granlab.core.imaging.correction import correct_frame, flat_gain, register_channel
from granlab.core.imaging.frames import prepare_image

sys.path.insert(0, str(Path(__file__).parents[1] / "plugins"))
from _synthetic import annulus_experiment  # noqa: E402


def _lens(k1=-0.01, k2=0.0, size=(400, 300)):
    return radial_lens(size, k1, k2)


def test_radial_lens_edge_distortion_is_k1_plus_k2():
    assert edge_distortion(_lens(-0.01, 0.002)) == pytest.approx(-0.008, rel=1e-9)
    assert edge_distortion(_lens(0.0)) == 0.0


def test_distortion_matches_opencv_projection():
    lens = LensModel(size_px=(640, 480), focal_px=(500.0, 510.0), centre_px=(322.0, 236.0),
                     dist=(-0.2, 0.05, 1e-3, -2e-3, 0.01))
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0, 640, 50), rng.uniform(0, 480, 50)
    xd, yd = distort_points(lens, x, y)
    k = lens.matrix
    obj = np.stack([(x - k[0, 2]) / k[0, 0], (y - k[1, 2]) / k[1, 1], np.ones(50)], axis=1)
    proj, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), k, lens.coefficients)
    np.testing.assert_allclose(np.c_[xd, yd], proj[:, 0, :], atol=1e-6)
    ux, uy = undistort_points(lens, xd, yd)
    np.testing.assert_allclose(np.c_[ux, uy], np.c_[x, y], atol=1e-5)


def test_undistortion_map_moves_a_dot_back():
    lens = _lens(-0.01)
    img = np.zeros((300, 400), np.uint8)
    xd, yd = distort_points(lens, np.array([380.0]), np.array([280.0]))
    cv2.circle(img, (int(round(xd[0] * 16)), int(round(yd[0] * 16))), 3 * 16, 255, -1,
               shift=4)
    out = undistort_image(img, lens).astype(float)
    yy, xx = np.mgrid[0:300, 0:400]
    cx, cy = (out * xx).sum() / out.sum(), (out * yy).sum() / out.sum()
    assert abs(cx - 380.0) < 0.1 and abs(cy - 280.0) < 0.1
    assert np.hypot(xd[0] - 380, yd[0] - 280) > 2.5  # the lens moved it by pixels


def test_lens_file_round_trip_and_bad_file(tmp_path):
    lens = _lens(-0.02, 0.001)
    p = save_lens(lens, tmp_path / "camera.json")
    assert load_lens(p) == lens
    (tmp_path / "bad.json").write_text('{"size_px": [1, 2], "focal_px": "x"}')
    with pytest.raises(ConfigError, match="focal_px"):
        load_lens(tmp_path / "bad.json")
    with pytest.raises(ConfigError, match="not found"):
        load_lens(tmp_path / "missing.json")


def _exp(tmp_path, camera=None):
    exp = annulus_experiment(tmp_path / "exp", 120, (60, 60), 10, 50, 2e-4, [9, 11],
                             leaks=(0.0, 0.0))
    return exp.model_copy(update={"camera": camera}) if camera else exp


def test_flat_and_dark_divided_out(tmp_path):
    rng = np.random.default_rng(2)
    scene = rng.uniform(0.1, 0.6, (120, 120, 3)).astype(np.float32)
    yy, xx = np.mgrid[0:120, 0:120]
    light = (1.0 - 0.3 * ((xx - 60) ** 2 + (yy - 60) ** 2) / 60**2).astype(np.float32)
    dark = np.full((120, 120, 3), 0.05, np.float32)
    raw = scene * light[:, :, None] + dark
    flat = 0.8 * np.repeat(light[:, :, None], 3, 2) + dark
    d = tmp_path / "exp"
    d.mkdir(parents=True)
    cv2.imwrite(str(d / "flat.png"), np.round(flat[:, :, ::-1] * 65535).astype(np.uint16))
    cv2.imwrite(str(d / "dark.png"), np.round(dark[:, :, ::-1] * 65535).astype(np.uint16))
    exp = _exp(tmp_path, CameraBlock(flat="flat.png", dark="dark.png"))
    out = prepare_image(raw, exp)
    # the light field is gone: the scene times the flat's mean transmission
    np.testing.assert_allclose(out, scene * light.mean(), atol=2e-4)


def test_flat_gain_leaves_an_unlit_channel_alone():
    flat = np.zeros((4, 4, 3), np.float32)
    flat[:, :, 0] = 0.5
    g = flat_gain(flat, None)
    assert np.all(g[:, :, 1:] == 1.0) and np.allclose(g[:, :, 0], 1.0)


def test_flat_of_the_wrong_size_is_a_data_error(tmp_path):
    d = tmp_path / "exp"
    d.mkdir(parents=True)
    cv2.imwrite(str(d / "flat.png"), np.full((10, 10, 3), 200, np.uint8))
    exp = _exp(tmp_path, CameraBlock(flat="flat.png"))
    with pytest.raises(DataError, match="flat image is 10x10"):
        prepare_image(np.zeros((120, 120, 3), np.uint8), exp)
    exp = _exp(tmp_path, CameraBlock(flat="nothing.png"))
    with pytest.raises(ConfigError, match="flat"):
        prepare_image(np.zeros((120, 120, 3), np.uint8), exp)


def test_lens_in_experiment_applied_and_size_checked(tmp_path):
    lens = radial_lens((120, 120), -0.05)
    exp = _exp(tmp_path, CameraBlock(lens=lens, apply="frames"))
    raw = np.zeros((120, 120, 3), np.uint8)
    xd, yd = distort_points(lens, np.array([110.0]), np.array([60.0]))
    raw[int(round(yd[0])), int(round(xd[0]))] = 255
    out = correct_frame(raw, exp)
    assert out.dtype == np.uint8  # the integer fast path
    assert out[60, 108:113, 0].max() > 0 and out[60, 100:105, 0].max() == 0
    with pytest.raises(DataError, match="calibrated for 120x120"):
        correct_frame(np.zeros((100, 120, 3), np.uint8), exp)
    points = _exp(tmp_path, CameraBlock(lens=lens, apply="points"))
    np.testing.assert_array_equal(correct_frame(raw, points), raw)  # stages map points
    with pytest.raises(DataError, match="calibrated for 120x120"):
        correct_frame(np.zeros((100, 120, 3), np.uint8), points)


def test_registration_undoes_a_shift_and_scale():
    rng = np.random.default_rng(3)
    base = cv2.GaussianBlur(rng.uniform(0, 1, (200, 240)).astype(np.float32), (0, 0), 3)
    h, w = base.shape
    cx, cy = 0.5 * (w - 1), 0.5 * (h - 1)
    s, dx, dy = 1.004, 2.5, -1.25
    m = np.array([[s, 0, cx * (1 - s) + dx], [0, s, cy * (1 - s) + dy]])
    moved = cv2.warpAffine(base, m, (w, h), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
    back = register_channel(moved, (dx, dy), s)
    inner = (slice(20, -20), slice(20, -20))
    assert np.abs(back[inner] - base[inner]).max() < 0.01
    assert np.abs(moved[inner] - base[inner]).max() > 0.05


def test_registration_needs_a_colour_fringe_channel(tmp_path):
    exp = _exp(tmp_path, CameraBlock(fringe_shift_px=(1.0, 0.0)))
    exp = exp.model_copy(update={"optics": exp.optics.model_copy(
        update={"fringe_channel": "gray"})})
    with pytest.raises(ConfigError, match="gray"):
        correct_frame(np.zeros((120, 120, 3), np.uint8), exp)


def test_camera_block_in_experiment_yaml(tmp_path):
    from granlab.core.experiment import load_experiment, save_experiment

    exp = _exp(tmp_path, CameraBlock(lens="camera.json", flat="flat.tiff"))
    save_experiment(exp, tmp_path / "exp")
    back = load_experiment(tmp_path / "exp")
    assert back.camera.lens == "camera.json" and back.camera.files() == ["camera.json",
                                                                           "flat.tiff"]
    text = (tmp_path / "exp" / "experiment.yaml").read_text()
    (tmp_path / "exp" / "experiment.yaml").write_text(text.replace("fringe_scale: 1.0",
                                                                   "fringe_scale: -1"))
    with pytest.raises(ConfigError, match="camera.fringe_scale"):
        load_experiment(tmp_path / "exp")


def test_fit_registration_recovers_shift_and_scale_and_drops_an_outlier():
    from granlab.core.imaging.registration import fit_registration

    xs, ys = np.meshgrid([100.0, 300.0, 500.0], [100.0, 300.0, 500.0])
    centres = np.c_[xs.ravel(), ys.ravel()]
    c = np.array([299.5, 299.5])
    offsets = np.array([1.5, -0.5]) + 0.002 * (centres - c)
    offsets[4] += (5.0, 5.0)  # a tile that correlated with the wrong thing
    res = fit_registration(centres, offsets, (600, 600))
    assert res["fringe_shift_px"] == pytest.approx([1.5, -0.5], abs=1e-6)
    assert res["fringe_scale"] == pytest.approx(1.002, abs=1e-9)
    assert res["tiles_used"] == 8


def test_fit_surface_recovers_a_smooth_light_field_and_ignores_outliers():
    from granlab.core.imaging.flatfit import fit_surface

    rng = np.random.default_rng(4)
    x, y = rng.uniform(0, 400, 600), rng.uniform(0, 300, 600)
    u, v = (x - 199.5) / 200, (y - 149.5) / 200
    level = 0.7 * (1 - 0.3 * (u**2 + v**2) + 0.05 * u)
    noisy = level * (1 + 0.002 * rng.standard_normal(600))
    noisy[:10] = 0.1  # disks that were not disks
    surface, info = fit_surface(x, y, noisy, (300, 400), degree=4)
    yy, xx = np.mgrid[0:300, 0:400]
    uu, vv = (xx - 199.5) / 200, (yy - 149.5) / 200
    truth = 0.7 * (1 - 0.3 * (uu**2 + vv**2) + 0.05 * uu)
    assert np.abs(surface / truth - 1).max() < 0.01
    assert info["n_used"] <= 590 and info["rms"] < 0.005


def test_camera_files_are_part_of_the_experiment_key(tmp_path):
    from granlab.core.engine.runstore import HashCache, RunStore, hash_experiment

    d = tmp_path / "exp"
    d.mkdir(parents=True)
    save_lens(_lens(-0.01, size=(120, 120)), d / "camera.json")
    cv2.imwrite(str(d / "flat.png"), np.full((120, 120, 3), 200, np.uint8))
    exp = _exp(tmp_path, CameraBlock(lens="camera.json", flat="flat.png"))
    hashes = HashCache(RunStore(tmp_path / "run"))
    files = hash_experiment(exp, hashes)
    assert {"camera.json", "flat.png"} <= set(files)
    save_lens(_lens(-0.02, size=(120, 120)), d / "camera.json")
    again = hash_experiment(exp, HashCache(RunStore(tmp_path / "run2")))
    assert again["camera.json"] != files["camera.json"]


def test_cell_fit_refuses_too_few_disks():
    from granlab.plugins.camera.cellfit import Detections, fit_cell_lens

    n = 20
    det = Detections(np.zeros(n, int), np.arange(n, dtype=float), np.zeros(n),
                     np.full(n, 10.0), np.zeros(n))
    with pytest.raises(DataError, match="too few to fit the lens"):
        fit_cell_lens(det, (400, 400), 20.0)
