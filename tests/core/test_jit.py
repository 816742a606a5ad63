"""Compiling a stage's numba kernels once, in the parent, and saying so."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pandas as pd
import pytest

from granlab.core.engine.jit import precompile, uncached
from granlab.core.stages import PerFrameStage

KERNEL = '''
import numba

@numba.njit(cache=True)
def twice(x):
    return 2.0 * x
'''


def _load(path, name):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def kernel_file(tmp_path):
    p = tmp_path / "gl_jit_kernel.py"
    p.write_text(KERNEL)
    yield p
    for name in ("gl_jit_a", "gl_jit_b", "gl_jit_c", "gl_jit_d", "gl_jit_e", "gl_jit_f"):
        sys.modules.pop(name, None)


def test_uncached_sees_the_disk_cache(kernel_file):
    a = _load(kernel_file, "gl_jit_a")
    assert uncached([a.twice]) == ["gl_jit_a.twice"]  # nothing on disk yet
    assert a.twice(2.0) == 4.0
    assert uncached([a.twice]) == []  # compiled in this process
    b = _load(kernel_file, "gl_jit_b")  # a fresh dispatcher: finds the cache file
    assert not b.twice.signatures
    assert uncached([b.twice]) == []


class _Stage(PerFrameStage):
    name = "toy"

    def __init__(self, mod):
        super().__init__()
        self.mod, self.frames = mod, []

    def process_frame(self, frame, ctx):
        return pd.DataFrame({"frame": [frame.frame]})

    def jit_kernels(self):
        return [self.mod.twice]

    def precompile(self, frame, ctx):
        self.frames.append(frame)
        self.mod.twice(1.0)


def test_precompile_runs_the_warm_up_only_when_cold_and_says_so(kernel_file):
    stage = _Stage(_load(kernel_file, "gl_jit_c"))
    lines: list[str] = []
    rep = precompile(stage, None, lambda: "frame 0", lines.append, "forces SI")
    assert rep is not None and rep.uncached == ["gl_jit_c.twice"] and not rep.error
    assert stage.frames == ["frame 0"]
    assert len(lines) == 2 and lines[0].startswith("forces SI: compiling numba kernels")
    assert "cached on disk" in lines[0] and "compiled in" in lines[1]
    assert precompile(stage, None, lambda: "frame 0", lines.append) is None  # warm now
    assert stage.frames == ["frame 0"] and len(lines) == 2


def test_precompile_reports_a_failing_warm_up_without_raising(kernel_file):
    stage = _Stage(_load(kernel_file, "gl_jit_a"))

    def boom(frame, ctx):
        raise ValueError("bad frame")

    stage.precompile = boom
    rep = precompile(stage, None, lambda: None)
    assert rep is not None and "bad frame" in rep.error


def test_a_stage_without_kernels_is_left_alone():
    class Plain(PerFrameStage):
        name = "plain"

        def process_frame(self, frame, ctx):
            return pd.DataFrame()

    assert precompile(Plain(), None, lambda: pytest.fail("no frame needed")) is None


def test_run_per_frame_compiles_before_the_executor_and_notes_it(kernel_file, tmp_path,
                                                                    capsys):
    from granlab.core.engine.executors import SerialExecutor
    from granlab.core.engine.runstore import RunStore
    from granlab.core.engine.stagerun import FrameJob, FrameRunner, run_per_frame
    from granlab.core.stages import StageContext

    mod = _load(kernel_file, "gl_jit_b")
    order: list[str] = []

    class Stage(_Stage):
        needs_image = False
        family = "detector"

        def prepare(self, ctx):
            pass

        def precompile(self, frame, ctx):
            order.append(f"precompile {frame.frame}")
            self.mod.twice(1.0)

        def process_frame(self, frame, ctx):
            order.append(f"frame {frame.frame}")
            return pd.DataFrame({"frame": [frame.frame], "v": [self.mod.twice(1.0)]})

        def merge(self, parts):
            return pd.concat(parts, ignore_index=True)

        def conclude(self, table, ctx):
            return table

    store = RunStore(tmp_path / "run")
    tables = {"t": pd.DataFrame({"frame": np.arange(3)})}
    job = FrameJob(step="toy", table="toy", frames=[0, 1, 2], tables=tables, key="k")
    runner = FrameRunner(store=store, executor=SerialExecutor(), registry=None, progress=True,
                         label="toy")
    out = run_per_frame(Stage(mod), StageContext(None), job, runner)
    assert order == ["precompile 0", "frame 0", "frame 1", "frame 2"]
    assert list(out.table["v"]) == [2.0, 2.0, 2.0]
    err = capsys.readouterr().err
    assert "toy: compiling numba kernels" in err and "toy: kernels compiled in" in err


def test_chunks_run_with_the_executors_opencv_threads():
    cv2 = pytest.importorskip("cv2")
    from granlab.core.engine.chunks import opencv_threads

    before = cv2.getNumThreads()
    with opencv_threads(1):
        assert cv2.getNumThreads() == 1
    assert cv2.getNumThreads() == before


def test_plain_functions_are_not_kernels():
    def plain(x):
        return x

    assert uncached([plain]) == []


class _AheadStage(PerFrameStage):
    """A stage whose kernel lives in a file: picklable (path and module name), so that
    a spawned process can compile it."""

    name = "toy-ahead"

    def __init__(self, path, module):
        super().__init__()
        self.path, self.module, self.frames = str(path), module, []

    def kernel(self):
        mod = sys.modules.get(self.module) or _load(self.path, self.module)
        return mod.twice

    def process_frame(self, frame, ctx):
        return pd.DataFrame({"frame": [frame.frame]})

    def jit_kernels(self):
        return [self.kernel()]

    def precompile(self, frame, ctx):
        self.frames.append(frame)
        self.kernel()(1.0)

    def precompile_ahead(self, experiment):
        self.kernel()(float(experiment))


def test_compile_ahead_fills_the_cache_and_precompile_waits_for_it(kernel_file):
    from granlab.core.engine.jit import compile_ahead

    stage = _AheadStage(kernel_file, "gl_jit_d")
    assert uncached(stage.jit_kernels()) == ["gl_jit_d.twice"]
    assert compile_ahead(stage, 3.0)  # a background process compiles it
    assert not compile_ahead(stage, 3.0)  # one at a time per stage
    lines: list[str] = []
    assert precompile(stage, None, lambda: "frame 0", lines.append, "forces SI") is None
    assert stage.frames == []  # no warm-up here: the background process filled the cache
    assert all("compiling numba kernels" not in line for line in lines)
    fresh = _AheadStage(kernel_file, "gl_jit_e")  # a new dispatcher finds the cache
    assert uncached(fresh.jit_kernels()) == []
    # a stage without a frame-free warm-up is left to precompile, and so is a warm one
    assert not compile_ahead(_Stage(_load(kernel_file, "gl_jit_f")), 3.0)
    assert not compile_ahead(fresh, 3.0)


def test_analyze_starts_the_force_solvers_compile_when_the_run_begins(tmp_path, monkeypatch):
    """A run that reaches the forces step starts the solver's background compile before
    its first step (so it overlaps detection and tracking); one that stops earlier, a
    one-core machine, or a solver without images starts none."""
    import io
    import shutil

    import cv2
    import yaml
    from _coreplugins import CorePlugins, MeanDetector, PairSolver

    import granlab
    from granlab.core.engine import runner
    from granlab.core.engine.announce import set_stream
    from granlab.core.engine.registry import Registry, make_plugin_manager
    from granlab.core.hookspecs import hookimpl

    class ImageSolver(PairSolver):
        name = "image-pair-test"
        needs_image = True

    class TwoDisks(MeanDetector):  # the pair solver needs two disks per frame
        name = "two-test"

        def process_frame(self, frame, ctx):
            one = super().process_frame(frame, ctx)
            two = one.assign(x_px=one["x_px"] + 20.0, x=one["x"] + 20.0 * 2e-4)
            return pd.concat([one, two], ignore_index=True)

    class Plugins:
        @hookimpl
        def register_force_solvers(self, register):
            register(ImageSolver)

        @hookimpl
        def register_detectors(self, register):
            register(TwoDisks)

    exp = tmp_path / "img"
    (exp / "frames").mkdir(parents=True)
    for k in range(3):
        cv2.imwrite(str(exp / "frames" / f"f{k:03d}.png"), np.full((64, 64, 3), 40, np.uint8))
    (exp / "experiment.yaml").write_text(yaml.safe_dump({
        "name": "img", "geometry": {"kind": "none"}, "particles": {"diameters_m": [0.01]},
        "optics": {"pixel_size_m": 2e-4}, "timing": {"frame_interval_s": 0.1},
        "frames": {"path": "frames"}}))
    calls: list[tuple[str, str, bool]] = []

    def fake_compile_ahead(stage, experiment):
        done = any(tmp_path.glob("run*/experiments/img/particles.parquet"))
        calls.append((stage.name, experiment.name, done))
        return False

    monkeypatch.setattr(runner, "compile_ahead", fake_compile_ahead)
    reg = Registry(make_plugin_manager(load_entry_points=False, default_plugins=[
        "granlab.plugins.reader"], extra_plugins=[CorePlugins(), Plugins()]))

    def run(solver, until):
        cfg = tmp_path / "pipeline.yaml"
        cfg.write_text(yaml.safe_dump({
            "experiments": [{"name": "img", "path": str(exp)}], "models": [],
            "stages": {"detector": {"plugin": "two-test"}, "tracker": {"plugin": "copy-test"},
                       "force_solver": {"plugin": solver}}}))
        granlab.analyze(cfg, tmp_path / f"run{len(list(tmp_path.glob('run*')))}",
                        until=until, registry=reg)

    run("image-pair-test", "tracking")
    assert calls == []  # the run stops before the forces step
    for old in tmp_path.glob("run*"):
        shutil.rmtree(old)
    run("image-pair-test", "forces")
    assert calls == [("image-pair-test", "img", False)]  # before detection ran
    run("pair-test", "forces")
    assert len(calls) == 1  # a solver that reads no image compiles nothing ahead
    monkeypatch.setattr(runner.os, "cpu_count", lambda: 1)
    run("image-pair-test", "forces")
    assert len(calls) == 1  # one core: nothing to overlap
    monkeypatch.setattr(runner.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(runner, "compile_ahead", lambda stage, experiment: True)
    buf = io.StringIO()
    set_stream(buf)
    try:
        cfg = tmp_path / "pipeline.yaml"
        granlab.analyze(cfg, tmp_path / "run_said", until="forces", registry=reg,
                        progress=True)
    finally:
        set_stream(None)
    assert "forces [image-pair-test]: its numba kernels have no compiled copy" in buf.getvalue()
