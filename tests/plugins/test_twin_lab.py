"""Lab-like twin renders: single-channel frames, camera gamma, uneven light, JPEG, and the
per-decade force benchmark's building blocks (granlab.plugins.twin.lab)."""

import importlib.util
import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from granlab.plugins.twin.lab import (
    FRINGE_DECADES,
    LabFrameSpec,
    disk_errors,
    lab_frame,
    solve_lab_frame,
    summarize,
    with_look,
)
from granlab.plugins.twin.render import RenderOptions, jpeg_roundtrip, render_frame

FLAT = RenderOptions(channels="gray", background=0.25, illumination=0.0, illumination_tilt=0.0,
                     blur_sigma_px=0.0, noise_sigma=0.0, leak_red_into_green=0.0,
                     leak_green_into_red=0.0)
NONE = (np.zeros(0), np.zeros(0), np.zeros(0))


def _empty(opts, shape=(64, 80)):
    return render_frame(shape, np.zeros(0), np.zeros(0), np.zeros(0), 2e-4, [], opts,
                        np.random.default_rng(0))


def test_gray_frame_is_one_channel_at_the_background_level():
    img = _empty(FLAT)
    assert img.shape == (64, 80) and img.dtype == np.uint8
    assert (img == round(255 * 0.25)).all()


@pytest.mark.parametrize("gamma", [1.0, 1.8, 2.2])
def test_camera_gamma_encodes_intensity_to_the_power_one_over_gamma(gamma):
    img = _empty(replace(FLAT, camera_gamma=gamma))
    assert (img == int(255 * 0.25 ** (1 / gamma) + 0.5)).all()


def test_uneven_illumination_falls_off_to_the_corners_and_tilts():
    img = _empty(replace(FLAT, background=0.8, illumination=0.2), (65, 65)).astype(float)
    centre = img[32, 32]
    assert centre == pytest.approx(255 * 0.8, abs=0.6)
    # 1 - illumination * (x^2 + y^2) / 2 at the corners (x, y = +-1): 0.8 of the centre
    assert img[0, 0] == pytest.approx(0.8 * centre, abs=1.0)
    tilt = _empty(replace(FLAT, background=0.5, illumination_tilt=0.1), (65, 65)).astype(float)
    # 1 + tilt (0.8 x - 0.6 y): right edge (x = 1) brighter by 8 %, top (y = -1) by 6 %
    assert tilt[32, -1] / tilt[32, 32] == pytest.approx(1.08, abs=0.01)
    assert tilt[0, 32] / tilt[32, 32] == pytest.approx(1.06, abs=0.01)


def _fringe_frame(opts):
    b, a = np.array([0.3, 0.3 + np.pi]), np.zeros(2)
    f = np.full(2, 0.6)
    return render_frame((90, 90), np.array([45.2]), np.array([44.7]), np.array([38.0]), 2e-4,
                        [(b, a, f)], opts, np.random.default_rng(0))


def test_gray_render_is_the_green_channel_without_background_and_leaks():
    gray = _fringe_frame(replace(FLAT, background=0.0))
    rgb = _fringe_frame(replace(FLAT, background=0.0, channels="rgb"))
    assert gray.ndim == 2 and gray.max() > 150
    np.testing.assert_array_equal(gray, rgb[:, :, 1])


def test_jpeg_changes_the_image_by_a_few_levels_more_at_low_quality():
    clean = _fringe_frame(replace(FLAT, noise_sigma=0.01))
    q90 = _fringe_frame(replace(FLAT, noise_sigma=0.01, jpeg_quality=90))
    q30 = jpeg_roundtrip(clean, 30)
    assert q90.shape == clean.shape and q90.dtype == np.uint8
    e90 = np.abs(q90.astype(float) - clean).mean()
    e30 = np.abs(q30.astype(float) - clean).mean()
    assert 0.2 < e90 < 3.0 and e30 > 1.5 * e90
    rgb = _fringe_frame(replace(FLAT, channels="rgb"))
    assert jpeg_roundtrip(rgb, 95).shape == rgb.shape
    # colour JPEG subsamples the chroma (4:2:0): saturated red/green edges lose more
    err = np.abs(jpeg_roundtrip(rgb, 95).astype(float) - rgb).mean(axis=(0, 1))
    assert 0 < err[1] < 8.0


def test_bad_render_options_are_refused_by_name():
    for bad, name in [({"channels": "cmyk"}, "channels"), ({"camera_gamma": 0.0},
                      "camera_gamma"), ({"jpeg_quality": 120}, "jpeg_quality")]:
        with pytest.raises(ValueError, match=name):
            RenderOptions(**bad)


def test_lab_frame_sets_the_centre_fringe_order_of_each_disk():
    spec = LabFrameSpec(diameter_px=60.0, fringe_orders=(0.5, 0.8), grid=2)
    fr = lab_frame(spec, 0)
    assert fr["image"].ndim == 2 and fr["x_px"].size == 4
    assert ((fr["fringe_order"] >= 0.5) & (fr["fringe_order"] <= 0.8)).all()
    # mean contact force = the diametric load of n orders: pi D f_sigma s n / 8
    mean_f = np.bincount(fr["disk"], fr["f"]) / np.bincount(fr["disk"])
    expect = np.pi * 2 * fr["radius_px"] * 2e-4 * 100.0 * fr["fringe_order"] / 8
    np.testing.assert_allclose(mean_f, expect, rtol=1e-9)


def test_summarize_of_known_errors():
    e = {"ratio": np.array([1.0, 1.1, 0.9, 1.5, np.nan]), "converged": np.array(
        [True, True, False, True, True]), "contact_error": np.array([0.0, 0.1, 0.1, 0.5, 1]),
         "fringe_order": np.ones(5), "diameter_px": np.ones(5)}
    s = summarize(e)
    assert s["n"] == 5 and s["median_bias"] == pytest.approx(0.05)
    assert s["scatter"] == pytest.approx(1.4826 * 0.1)
    assert s["converged"] == pytest.approx(0.8)
    assert s["converged_wrong"] == pytest.approx(0.4)  # the 1.5 and the failed NaN fit
    assert s["contact_error"] == pytest.approx(0.1)


def test_solve_recovers_the_forces_of_a_clean_lab_frame_and_flags_a_wrong_one():
    spec = with_look(LabFrameSpec(diameter_px=50.0, fringe_orders=(0.5, 1.5), grid=2),
                     jpeg_quality=0, noise_sigma=0.0, illumination=0.0,
                     illumination_tilt=0.0, blur_sigma_px=0.0)
    fr = lab_frame(spec, 1)
    s = summarize(disk_errors(fr, solve_lab_frame(fr)))
    assert abs(s["median_bias"]) < 0.02 and s["contact_error"] < 0.03
    assert s["converged"] == 1.0 and s["converged_wrong"] == 0.0
    res = solve_lab_frame(fr)
    res["f_side"] = res["f_side"] * 1.4  # a solve 40 % off is reported as such
    bad = summarize(disk_errors(fr, res))
    assert bad["median_bias"] == pytest.approx(0.4, abs=0.03) and bad["converged_wrong"] == 1


def test_benchmark_writes_its_tables_on_a_tiny_case(tmp_path):
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_forces_lab.py"
    env = dict(os.environ)
    spec = importlib.util.spec_from_file_location("bench_forces_lab", path)
    bench = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(bench)
    finally:
        os.environ.clear()
        os.environ.update(env)
    out, fig = tmp_path / "r.json", tmp_path / "f.png"
    bench.main(["--seeds", "1", "--grid", "1", "--sizes", "50,100", "--sweep", "0,50",
                "--out", str(out), "--figure", str(fig)])
    rec = json.loads(out.read_text())
    assert rec["benchmark"] == "forces_lab" and fig.stat().st_size > 1000
    acc = rec["tables"][0]
    assert len(acc["rows"]) == 2 * len(FRINGE_DECADES)
    assert [r[1] for r in acc["rows"][:4]] == [f"{lo:g}-{hi:g}" for lo, hi in FRINGE_DECADES]
    cpu = rec["tables"][2]["rows"]
    assert [r[0] for r in cpu] == [50, 100] and all(r[1] > 0 and r[2] > 0 for r in cpu)
    sweep = rec["tables"][3]["rows"]
    assert [r[0] for r in sweep] == ["recorded", 50.0] * 2
    assert {t["what"].split(" at ")[0] for t in rec["targets"]} >= {"median bias"}


def test_cli_synth_writes_single_channel_jpeg_gamma_frames(tmp_path):
    import cv2
    import yaml
    from click.testing import CliRunner

    from granlab.plugins.twin.cli import synth_command

    out = tmp_path / "x"
    res = CliRunner().invoke(synth_command, [
        str(out), "--frames", "1", "--px-per-d", "12", "--mode", "kinematic",
        "--render", "channels=gray", "--render", "camera_gamma=2.2",
        "--render", "jpeg_quality=80"])
    assert res.exit_code == 0, res.output
    img = cv2.imread(str(out / "frames" / "frame_00000.png"), cv2.IMREAD_UNCHANGED)
    assert img.ndim == 2
    optics = yaml.safe_load((out / "experiment.yaml").read_text())["optics"]
    assert optics["fringe_channel"] == "gray" and optics["particle_channel"] == "gray"
    t = json.loads((out / "truth" / "truth.json").read_text())
    assert t["generator"]["render"]["camera_gamma"] == 2.2
    bad = CliRunner().invoke(synth_command, [str(tmp_path / "y"), "--render", "gama=2"])
    assert bad.exit_code == 2 and "gama" in bad.output
    bad = CliRunner().invoke(synth_command, [str(tmp_path / "y"), "--render", "jpeg_quality=900"])
    assert bad.exit_code == 2 and "jpeg_quality" in bad.output
