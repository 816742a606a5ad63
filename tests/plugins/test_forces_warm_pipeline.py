"""Previous-frame warm start of the ``photoelastic`` solver through the pipeline.

A small box experiment on disk: two disks squeezed between the left and right walls,
the load growing slowly from frame to frame, rendered with the kernel (16-bit PNG).
"""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml

import granlab
import granlab.plugins.force_solver as forces_mod
from granlab.core.engine.chunks import ChunkTask, run_chunk
from granlab.core.stages import ForceSolver, StageContext

from ._forces_frame import chain_frame, render_frame, trajectories

N_FRAMES = 6


def _load(k: int) -> float:
    return 0.06 * (1.0 + 0.05 * k)  # N, 5 % more each frame


def write_box_experiment(root, n_frames: int = N_FRAMES):
    exp, disks, _ = chain_frame()
    d = root / "box"
    (d / "frames").mkdir(parents=True)
    rows = []
    for k in range(n_frames):
        f = _load(k)
        cs = [[(np.pi, 0.0, f), (0.0, 0.0, f)], [(np.pi, 0.0, f), (0.0, 0.0, f)]]
        rgb = render_frame((80, 140), disks, cs)
        png = np.round(np.clip(rgb, 0, 1) * 65535).astype(np.uint16)[:, :, ::-1]
        cv2.imwrite(str(d / "frames" / f"frame_{k:05d}.png"), png)
        t = trajectories(disks, exp, k)
        # a trackpy-style table (x, y in px): what the table readers take from a lab
        rows.append(pd.DataFrame({"frame": t["frame"], "particle": t["particle"],
                                  "x": t["x_px"], "y": t["y_px"], "radius_px": t["radius_px"]}))
    pd.concat(rows, ignore_index=True).to_parquet(d / "trajectories.parquet")
    r = np.linspace(0.001, 0.01, 5)
    pd.DataFrame({"dr": r, "r": r, "v_theta": 0.0, "v_sem": 1e-4, "dv2": 0.0,
                  "gamma_dot": 0.0, "gamma_dot_sem": 0.0, "n": 10}).to_parquet(
        d / "velocity_profile.parquet")
    meta = exp.model_dump(mode="json", exclude_none=True)
    meta.update(frames={"path": "frames"},
                tables={"trajectories": {"path": "trajectories.parquet"},
                        "velocity_profile": {"path": "velocity_profile.parquet"}})
    (d / "experiment.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return d


def config(exp_dir, chunk_size=3, frame_step=1, **options):
    options.setdefault("warm_start", True)
    return {"experiments": [{"name": "box", "path": str(exp_dir)}],
            "stages": {"force_solver": {"plugin": "photoelastic", "frame_step": frame_step,
                                        "options": {"figure_frame": -1, **options}}},
            "models": [], "run": {"chunk_size": chunk_size, "figures": False}}


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    return write_box_experiment(tmp_path_factory.mktemp("warm"))


@pytest.fixture(scope="module")
def compiled(box, tmp_path_factory):
    """One run first, so that no kernel warm-up in the parent (a fresh numba cache)
    counts as a solved frame below."""
    granlab.analyze(config(box, chunk_size=8), tmp_path_factory.mktemp("warmup") / "r",
                    until="forces")


@pytest.fixture
def calls(compiled, monkeypatch):
    """Record, per solved frame, the frames of the ``previous`` table it was given."""
    seen: dict[int, list[int] | None] = {}
    real = forces_mod.solve_frame

    def spy(fringe, *args, previous=None, **kw):
        out = real(fringe, *args, previous=previous, **kw)
        seen[len(seen)] = None if previous is None else sorted(set(previous["frame"]))
        return out

    monkeypatch.setattr(forces_mod, "solve_frame", spy)
    return seen


def test_previous_solved_frame_is_fed_within_each_chunk(box, tmp_path, calls):
    run = granlab.analyze(config(box, chunk_size=3), tmp_path / "r", until="forces")
    # frames 0-2 and 3-5: the first frame of a chunk starts cold
    assert [calls[k] for k in range(N_FRAMES)] == [None, [0], [1], None, [3], [4]]
    c = run.table("box", "contacts")
    assert sorted(c["frame"].unique()) == list(range(N_FRAMES))
    assert c["converged"].all()


def test_frame_step_previous_is_the_previous_solved_frame(box, tmp_path, calls):
    granlab.analyze(config(box, chunk_size=8, frame_step=2), tmp_path / "r", until="forces")
    assert [calls[k] for k in range(3)] == [None, [0], [2]]


def test_warm_start_off_feeds_nothing(box, tmp_path, calls):
    granlab.analyze(config(box, warm_start=False), tmp_path / "r", until="forces")
    assert len(calls) == N_FRAMES and all(v is None for v in calls.values())


def test_run_chunk_gives_the_stage_its_previous_output():
    class Echo(ForceSolver):
        name, needs_image, wants_previous = "echo", False, "contacts"

        def process_frame(self, frame, ctx):
            prev = frame.tables.get("contacts_previous")
            got = -1 if prev is None else int(prev["frame"].iloc[0])
            return pd.DataFrame({"frame": [frame.frame], "got": [got]})

    exp, _, _ = chain_frame()
    out = run_chunk(ChunkTask(Echo(), StageContext(exp), [2, 5, 9], {}))
    assert out.table["got"].tolist() == [-1, 2, 5]
    Echo.wants_previous = ""
    assert run_chunk(ChunkTask(Echo(), StageContext(exp), [2, 5], {})).table["got"].tolist() \
        == [-1, -1]


def test_chunk_boundaries_do_not_follow_the_worker_count(box, tmp_path):
    from granlab.core.engine.config import parse_config
    from granlab.core.engine.pipeline import Engine
    from granlab.core.engine.registry import Registry
    from granlab.core.engine.runstore import RunStore

    reg = Registry()
    cfg = parse_config(config(box, chunk_size=4), reg)
    eng = Engine(cfg, reg, RunStore(tmp_path / "r"), type("X", (), {"workers": 2})(), False,
                 "forces")
    warm = reg.create("force_solver", "photoelastic", {})  # the default: on
    cold = reg.create("force_solver", "photoelastic", {"warm_start": False})
    assert warm.wants_previous == "contacts" and cold.wants_previous == ""
    assert eng.chunk_size(6, warm) == 4  # run.chunk_size, whatever the workers
    assert eng.chunk_size(6, cold) == 3  # independent frames: cut for 2 workers
    eng.cfg.chunk_size = 8
    assert eng.chunk_size(6, warm) == 8 and eng.chunk_size(6, cold) == 3


def test_serial_and_processes_identical_and_warm_matches_cold(box, tmp_path):
    # chunk_size 8 with 6 frames: one chunk; a worker-count rule would cut 3 + 3
    cfg = config(box, chunk_size=8)
    serial = granlab.analyze(cfg, tmp_path / "serial", until="forces")
    procs = granlab.analyze(cfg, tmp_path / "procs", until="forces", executor="processes",
                            workers=2)
    a, b = serial.table("box", "contacts"), procs.table("box", "contacts")
    pd.testing.assert_frame_equal(a, b)
    cold = granlab.analyze(config(box, chunk_size=4, warm_start=False), tmp_path / "cold",
                           until="forces").table("box", "contacts")
    assert len(cold) == len(a) and cold["converged"].all() and a["converged"].all()
    key = ["frame", "i", "j"]
    m = a.merge(cold, on=key, suffixes=("", "_cold"))
    assert len(m) == len(a)
    # warm and cold reach the same solution (solver tolerance), and the truth
    np.testing.assert_allclose(m["f"], m["f_cold"], rtol=2e-3)
    np.testing.assert_allclose(m["alpha"], m["alpha_cold"], atol=2e-3)
    np.testing.assert_allclose(a["f"], [_load(k) for k in a["frame"]], rtol=0.02)


def test_cache_key_holds_the_chunking_when_warm(box, tmp_path):
    out = tmp_path / "r"
    granlab.analyze(config(box, chunk_size=3), out, until="forces")
    again = granlab.analyze(config(box, chunk_size=3), out, until="forces")
    assert again.step_status()["forces"] == "cached"
    other = granlab.analyze(config(box, chunk_size=2), out, until="forces")
    assert other.step_status()["forces"] == "done"  # chunks shape warm-started results
    out2 = tmp_path / "cold"
    granlab.analyze(config(box, chunk_size=3, warm_start=False), out2, until="forces")
    cold = granlab.analyze(config(box, chunk_size=2, warm_start=False), out2, until="forces")
    assert cold.step_status()["forces"] == "cached"  # independent frames: no dependence


def test_failed_previous_disks_do_not_warm_start():
    from granlab.plugins.force_solver.contacts import ContactList
    from granlab.plugins.force_solver.previous import previous_guess

    # disk 0 (id 10) touches wall -3 and disk 1 (id 11); disk 1 touches 10 and wall -4
    cl = ContactList(np.array([0, 0, 1, 1]), np.array([-3, 1, 0, -4]),
                     np.array([np.pi, 0.0, np.pi, 0.0]), np.ones(4))
    prev = pd.DataFrame({"i": [10, 10, 11, 11], "j": [-3, 11, 10, -4],
                         "f_side": [0.2, 0.2, 0.3, 0.3], "alpha_side": [0.1, -0.1, 0.0, 0.0],
                         "converged": [True, True, False, False]})
    ft, al, warm = previous_guess(np.array([10, 11]), cl, prev, 0.1)
    assert warm.tolist() == [True, False]
    np.testing.assert_allclose(ft[0], [2.0, 2.0])
    np.testing.assert_allclose(al[0], [0.1, -0.1])
    assert ft[1] is None
