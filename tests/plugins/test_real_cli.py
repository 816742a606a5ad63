"""Another lab's real files through ``granlab analyze`` as a user runs it (docs/real-data.md).

The experiment directories are built in tmp_path and link the files of
``../shared/data/real/`` (skipped when that directory is absent); the force runs use a
crop of the PeGS2 frame or one square-compression frame so each test stays short.
These check that the data reach the solver right (disks, cell, walls, units); the
force accuracy on these frames is measured by benchmarks/real_cli.py.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from _real_data import PEGS2, PEGS2_FMIN_N, SQUARE, pegs2_experiment, square_experiment

from granlab.cli import main
from granlab.core.engine.results import Run

pytestmark = pytest.mark.skipif(not (PEGS2.is_dir() and SQUARE.is_dir()),
                                reason="real data (../shared/data/real) not available")

PEGS2_MEDIAN_FN_N = 1.53e-3  # frame 6, their adjacency list (data README)


def _analyze(cfg, out, until: str, capsys) -> Run:
    rc = main(["analyze", str(cfg), "--out", str(out), "--until", until])
    text = capsys.readouterr()
    assert rc == 0, text.out + text.err
    return Run(out)


def _fitted_geometry(tmp_path, capsys) -> tuple[dict, np.ndarray]:
    """Frame 6 with all its centres up to tracking (no image is read): the annulus
    fitted from the wall rows, and the centres file (x, y, r, edge; 1-based)."""
    cfg = pegs2_experiment(tmp_path / "full", 6)
    run = _analyze(cfg, tmp_path / "run-full", "tracking", capsys)
    exp = yaml.safe_load((run.dir / "experiments" / "pegs2-frame6" / "experiment.yaml")
                         .read_text())
    return exp["geometry"], np.loadtxt(PEGS2 / "Img0006_centers.txt", delimiter=",")


def test_pegs2_centres_read_and_cell_fitted_from_the_wall_rows(tmp_path, capsys):
    geo, c = _fitted_geometry(tmp_path, capsys)
    px = 1.59744408945687e-5
    cx, cy = geo["centre_px"]
    r_i, r_o = geo["inner_radius_m"] / px, geo["outer_radius_m"] / px
    assert 1200 < r_i < r_o < 3200 and 2500 < cx < 3800 and 2500 < cy < 3800
    # their wall rows sit one disk radius inside the fitted walls (their labels, our fit)
    dist = np.hypot(c[:, 0] - 1 - cx, c[:, 1] - 1 - cy)
    inner, outer = c[:, 3] == -1, c[:, 3] == 1
    gap_i = dist[inner] - c[inner, 2] - r_i
    gap_o = r_o - dist[outer] - c[outer, 2]
    assert np.mean(np.abs(gap_i) < 0.5 * c[inner, 2]) > 0.9
    assert np.mean(np.abs(gap_o) < 0.5 * c[outer, 2]) > 0.9
    # bulk disks lie between the walls
    bulk = c[:, 3] == 0
    assert np.all((dist[bulk] > r_i) & (dist[bulk] < r_o))


def test_pegs2_crop_forces_through_the_cli(tmp_path, capsys):
    geo, c = _fitted_geometry(tmp_path, capsys)
    cx, cy = geo["centre_px"]
    r_i = geo["inner_radius_m"] / 1.59744408945687e-5
    size = 560  # a crop at the inner wall below the centre, where the force chains are
    window = (int(cx) - size // 2, int(cy + r_i) - 60, size)
    cfg = pegs2_experiment(tmp_path / "crop", 6, geometry=geo, window=window)
    run = _analyze(cfg, tmp_path / "run", "forces", capsys)
    st = run.step_status()
    assert st["forces"] == "done" and st["kinematics"] == "skipped"
    assert run.manifest["steps"]["forces"]["experiments"]["pegs2-frame6"]["disks"].startswith(
        "particles")
    sub = np.loadtxt(tmp_path / "crop" / "Img0006_centers.txt", delimiter=",")
    contacts = run.table("pegs2-frame6", "contacts")
    assert 10 <= len(sub) and set(contacts["i"]) <= set(range(len(sub)))
    # the inner wall of the fitted cell touches exactly the disks that lab labelled as
    # its row (the labels reach the contact detection through the CLI)
    wall = set(contacts.loc[contacts["j"] == -1, "i"])
    inner_row = set(np.flatnonzero(sub[:, 3] == -1))
    assert inner_row and wall == inner_row
    assert not (contacts["j"] == -2).any()  # the outer wall is far from this crop
    # f_sigma and the pixel size reach the solver: forces of the lab's magnitude
    fn = contacts["f_n"].to_numpy()
    med = np.median(fn[fn > PEGS2_FMIN_N])
    assert 0.1 < med / PEGS2_MEDIAN_FN_N < 10


def test_square_compression_frame_forces_and_cell_stress_through_the_cli(tmp_path, capsys):
    cfg = square_experiment(tmp_path / "square", (11,))
    run = _analyze(cfg, tmp_path / "run", "stress", capsys)
    st = run.step_status()
    assert st["forces"] == "done" and st["stress"] == "done"
    assert any("annulus geometry" in n for n in run.step_notes()["kinematics"])
    contacts = run.table("square-compression", "contacts")
    c = np.loadtxt(SQUARE / "Step06-0011_centers.txt", delimiter=",")
    assert set(contacts["i"]) == set(range(len(c))) == set(range(29))
    # disks touching the fitted box walls have wall contacts (j <= -3)
    x, y, r = c[:, 0] - 1, c[:, 1] - 1, c[:, 2]
    touching = (np.isclose(x - r, (x - r).min(), atol=3) | np.isclose(x + r, (x + r).max(),
                atol=3) | np.isclose(y - r, (y - r).min(), atol=3)
                | np.isclose(y + r, (y + r).max(), atol=3))
    walled = set(contacts.loc[contacts["j"] <= -3, "i"])
    assert set(np.flatnonzero(touching)) <= walled
    # the compressed cell is under compression: positive pressure of the cell tensor
    cell = run.results("square-compression")["stress_cell"]
    assert cell["pressure_n_per_m"] > 0 and cell["n_frames"] == 1
    assert (run.dir / "experiments" / "square-compression" / "figures" /
            "stress-map.png").is_file()


def test_pegs2_crop_disks_without_fringes_get_no_force(tmp_path, capsys):
    """A crop round a disk whose only light is its neighbours' at the rim (frame 6,
    centres row 1368): through the CLI (float32 intensities) every disk with no pixel
    above two grey levels inside 0.9 R carries no force on any side."""
    import cv2

    geo, _ = _fitted_geometry(tmp_path, capsys)
    cfg = pegs2_experiment(tmp_path / "crop", 6, geometry=geo, window=(196, 2723, 400))
    run = _analyze(cfg, tmp_path / "run", "forces", capsys)
    sub = np.loadtxt(tmp_path / "crop" / "Img0006_centers.txt", delimiter=",")
    img = cv2.imread(str(next((tmp_path / "crop" / "frames").iterdir())),
                     cv2.IMREAD_GRAYSCALE) / 255.0
    yy, xx = np.mgrid[:img.shape[0], :img.shape[1]]
    contacts = run.table("pegs2-frame6", "contacts")
    dark = [k for k, (x, y, r, _) in enumerate(sub)
            if img[np.hypot(xx - (x - 1), yy - (y - 1)) < 0.9 * r].max() <= 2 / 255]
    assert dark
    mine = contacts[contacts["i"].isin(dark)]
    assert len(mine) and (mine["f"] == 0).all() and (mine["f_side"] == 0).all()
