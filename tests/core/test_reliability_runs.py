"""Run directories stay true to their last configuration; crashes and kills leave no mess.

One test per case of the reliability review: stale fits, stale reports after
``--until``, a dropped experiment's slip result, a worker that dies, executors that
differ in the last bits, a manifest left "running", pool workers outliving their
parent, abandoned chunk folders.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from _coreplugins import ReliabilityPlugins, test_registry, write_config, write_experiment
from _stalefixture import config, experiments, full_registry

import granlab
from granlab.core.engine.results import Run
from granlab.core.engine.threads import blas_threads, one_blas_thread
from granlab.core.errors import StageError


def crash_registry():
    """The test plugins and the crashing/BLAS solver."""
    return test_registry(ReliabilityPlugins())


ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(
    [str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")])}


def _report_results(run_dir: Path) -> str:
    """The report's sections as JSON text, less provenance (which lists every plugin)."""
    doc = json.loads((granlab.report(run_dir, full_registry()) / "report.json").read_text())
    doc["sections"].pop("provenance", None)
    return json.dumps({k: doc[k] for k in ("sections", "summary")})


# -- case 1: stale results --------------------------------------------------------------
def test_dropped_model_leaves_the_run_and_comes_back_cached(tmp_path):
    exps = experiments(tmp_path / "data", 3)
    both = config(tmp_path, exps, ["toy-decay", "toy-decay-b"], name="both.yaml")
    run = granlab.analyze(both, tmp_path / "run", until="slip", registry=full_registry())
    assert sorted(run.models()) == ["toy-decay", "toy-decay-b"]
    one = config(tmp_path, exps, ["toy-decay"], bins=5, name="one.yaml")
    run = granlab.analyze(one, run.dir, until="slip", registry=full_registry())
    assert sorted(run.models()) == ["toy-decay"]  # the other fit is no longer shown
    assert any(m["output"] == "models/toy-decay-b" for m in run.manifest["stale"])
    assert "toy-decay-b" not in _report_results(run.dir)
    again = granlab.analyze(both, run.dir, until="slip", registry=full_registry())
    # the b fit of the first configuration is found again (its inputs returned with it)
    assert again.manifest["steps"]["rheology"]["models"] == {"toy-decay": "cached",
                                                             "toy-decay-b": "cached"}
    assert again.manifest["steps"]["stress"]["experiments"]["SI"]["stress"] == "cached"


def test_until_kinematics_then_report_shows_no_older_step(tmp_path):
    exps = experiments(tmp_path / "data", 3)
    full = config(tmp_path, exps, ["toy-decay"])
    run = granlab.analyze(full, tmp_path / "run", until="slip", registry=full_registry())
    assert run.slip and run.table("SI", "contacts") is not None
    changed = config(tmp_path, exps, ["toy-decay"], bins=6, name="changed.yaml")
    run = granlab.analyze(changed, run.dir, until="kinematics", registry=full_registry())
    assert run.models == {} and not run.slip  # the slip of the older config is gone
    assert run.table("SI", "stress_profile") is None and run.table("SI", "contacts") is None
    assert "fluctuations" not in run.results("SI")
    assert "toy-decay" not in _report_results(run.dir)
    order = json.loads((run.dir / "report" / "report.json").read_text())["order"]
    assert order == ["summary", "kinematics", "fluctuations", "provenance"]  # no fits, slip


def test_dropped_experiment_leaves_no_slip_result(tmp_path):
    exps = experiments(tmp_path / "data", 2)
    run = granlab.analyze(config(tmp_path, exps, []), tmp_path / "run", until="slip",
                          registry=full_registry())
    assert "2 experiment(s) with MAE" in run.slip()["reason"]
    run = granlab.analyze(config(tmp_path, exps[:1], [], name="one.yaml"), run.dir,
                          until="slip", registry=full_registry())
    assert not run.slip
    assert run.experiments == ["SI"] and run.tables("SO") == []


# -- case 6: a dead worker is named, finished chunks are kept -------------------------
def _crashed_run(tmp_path, how: str) -> StageError:
    """The error of a processes run whose plugin kills its worker on frame 7 (``how``:
    ``exit`` or ``segv``). One worker: which chunks finished before the crash is then
    determined (with two, the chunk beside the crashing one may or may not have
    finished: a timing race)."""
    exp = write_experiment(tmp_path / "data", n_frames=12, n_disks=6)
    cfg = write_config(tmp_path, [exp], solver="pair-crash-test", crash_frame=7, crash=how)
    with pytest.raises(StageError) as err:
        granlab.analyze(cfg, tmp_path / "run", until="forces", executor="processes",
                        workers=1, registry=crash_registry())
    return err.value


@pytest.mark.parametrize("how", ["exit", "segv"])
def test_dead_worker_names_stage_plugin_experiment_frames(tmp_path, how):
    e = _crashed_run(tmp_path, how)
    assert (e.stage, e.plugin, e.experiment, e.frames) == ("forces", "pair-crash-test", "e1",
                                                          "6-8")
    chunks = {p.name for p in (tmp_path / "run" / "cache" / "chunks").glob("*/*")}
    # the chunks before it finished (or were under way beside it and ran again): kept
    assert {"chunk_000000_000003.parquet", "chunk_000003_000006.parquet"} <= chunks
    assert "chunk_000006_000009.parquet" not in chunks


@pytest.mark.parametrize("how, says", [("exit", "exit code 3"), ("segv", "SIGSEGV")])
def test_dead_worker_error_names_the_exit_code_or_signal(tmp_path, how, says):
    assert says in str(_crashed_run(tmp_path, how))


def test_killed_dask_worker_names_the_chunk(tmp_path):
    import dask
    from distributed import LocalCluster

    from granlab.core.engine.executors import make_executor

    exp = write_experiment(tmp_path / "data", n_frames=6, n_disks=6)
    cfg = write_config(tmp_path, [exp], solver="pair-crash-test", crash_frame=4)
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cl:
            with make_executor("serial", scheduler=cl.scheduler_address) as ex:
                with pytest.raises(StageError) as err:
                    granlab.analyze(cfg, tmp_path / "run", until="forces", executor=ex,
                                    registry=crash_registry())
    assert (err.value.plugin, err.value.experiment, err.value.frames) == (
        "pair-crash-test", "e1", "3-5")
    assert "KilledWorker" in str(err.value) or "died" in str(err.value)


# -- case 9: executors bit-identical -------------------------------------------------------
def test_one_blas_thread_pins_and_restores():
    import scipy.linalg  # noqa: F401 - one_blas_thread loads SciPy's BLAS too

    before = blas_threads()
    with one_blas_thread():
        assert blas_threads() and set(blas_threads().values()) == {1}
    assert blas_threads() == before


def _set_blas_threads(counts: dict[str, int] | int) -> None:
    from threadpoolctl import ThreadpoolController

    for pool in ThreadpoolController().select(user_api="blas").lib_controllers:
        n = counts if isinstance(counts, int) else counts.get(os.path.basename(pool.filepath))
        if n:
            pool.set_num_threads(n)


def test_tables_do_not_depend_on_the_blas_thread_count(tmp_path):
    counts = blas_threads()
    if max(counts.values(), default=1) < 2:
        pytest.skip("BLAS runs on one thread here anyway")
    exp = write_experiment(tmp_path / "data", n_frames=4, n_disks=6)
    cfg = write_config(tmp_path, [exp], solver="pair-crash-test", blas_n=300)
    many = granlab.analyze(cfg, tmp_path / "many", until="stress", registry=crash_registry())
    _set_blas_threads(1)  # as in a dask worker, or a process started with one thread
    try:
        one = granlab.analyze(cfg, tmp_path / "one", until="stress", registry=crash_registry())
    finally:
        _set_blas_threads(counts)
    for table in ("contacts", "stress_profile"):
        assert ((many.dir / "experiments" / "e1" / f"{table}.parquet").read_bytes()
                == (one.dir / "experiments" / "e1" / f"{table}.parquet").read_bytes())


def test_serial_and_dask_bit_identical_with_blas(tmp_path):
    from distributed import LocalCluster

    from granlab.core.engine.executors import make_executor

    exp = write_experiment(tmp_path / "data", n_frames=4, n_disks=6)
    cfg = write_config(tmp_path, [exp], solver="pair-crash-test", blas_n=300)
    serial = granlab.analyze(cfg, tmp_path / "serial", until="stress", registry=crash_registry())
    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cl:
        with make_executor("serial", scheduler=cl.scheduler_address) as ex:
            dask = granlab.analyze(cfg, tmp_path / "dask", until="stress", executor=ex,
                                   registry=crash_registry())
    for table in ("contacts", "stress_profile"):
        a, b = serial.table("e1", table), dask.table("e1", table)
        pd.testing.assert_frame_equal(a, b, check_exact=True)
        assert (a.select_dtypes("number").to_numpy().tobytes()
                == b.select_dtypes("number").to_numpy().tobytes())


# -- case 10: leftovers after a kill -------------------------------------------------------
SCRIPT = """
import sys
import granlab
from _coreplugins import test_registry
granlab.analyze(sys.argv[1], sys.argv[2], until="forces", registry=test_registry(),
                executor=sys.argv[3], workers=2, progress=False)
"""


def _start(cfg: Path, run_dir: Path, executor: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, str(cfg), str(run_dir), executor],
                            env=ENV)
    deadline = time.monotonic() + 120
    while not list(run_dir.glob("cache/chunks/*/chunk_*.parquet")):
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    return proc


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_sigkill_leaves_manifest_interrupted(tmp_path):
    exp = write_experiment(tmp_path / "data", n_frames=12, n_disks=6)
    cfg = write_config(tmp_path, [exp], delay_s=0.2)
    proc = _start(cfg, tmp_path / "run", "serial")
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    run = Run(tmp_path / "run")
    assert run.manifest["status"] == "interrupted"
    assert run.manifest["steps"]["forces"]["status"] == "interrupted"
    again = granlab.analyze(cfg, run.dir, until="forces", registry=crash_registry())
    assert again.manifest["previous_run"] == "interrupted"
    assert again.manifest["status"] == "done"


def test_pool_workers_die_with_a_killed_parent(tmp_path):
    exp = write_experiment(tmp_path / "data", n_frames=24, n_disks=6)
    cfg = write_config(tmp_path, [exp], delay_s=0.3)
    proc = _start(cfg, tmp_path / "run", "processes")
    workers = [c for c in _children(proc.pid) if _alive(c)]
    assert workers, "no worker processes found"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 10
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers)


def test_abandoned_chunk_folders_are_cleaned(tmp_path):
    exps = experiments(tmp_path / "data", 2)
    run_dir = tmp_path / "run"
    cfg = config(tmp_path, exps, [])
    run = granlab.analyze(cfg, run_dir, until="forces", registry=full_registry())
    abandoned = run_dir / "cache" / "chunks" / ("ab" * 32)
    abandoned.mkdir(parents=True)
    (abandoned / "chunk_000000_000003.parquet").write_bytes(b"left by a killed run")
    granlab.analyze(cfg, run.dir, until="kinematics", registry=full_registry())
    assert abandoned.is_dir()  # a run that stops early may still need it
    granlab.analyze(cfg, run.dir, registry=full_registry())
    assert not abandoned.exists()
