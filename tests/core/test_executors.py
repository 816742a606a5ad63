"""Serial, process-pool and dask executors give identical tables."""

from __future__ import annotations

import os
import pickle

import pandas as pd
import pytest
import yaml
from _coreplugins import PairSolver, test_registry, write_config, write_experiment

import granlab
from granlab.core.engine.chunks import ChunkTask, run_chunk
from granlab.core.engine.executors import DaskExecutor, make_executor
from granlab.core.errors import ConfigError, DataError
from granlab.core.hookspecs import hookimpl
from granlab.core.stages import StageContext


def test_serial_processes_dask_identical(tmp_path):
    exps = [write_experiment(tmp_path / "data", name=n, n_frames=7, n_disks=6, seed=s)
            for s, n in enumerate(["a", "b"])]
    cfg = write_config(tmp_path, exps)
    runs = {"serial": granlab.analyze(cfg, tmp_path / "serial", until="stress",
                                      registry=test_registry())}
    runs["processes"] = granlab.analyze(cfg, tmp_path / "proc", until="stress",
                                        executor="processes", workers=2,
                                        registry=test_registry())
    from distributed import LocalCluster

    # a dask LocalCluster of 2 workers, joined by address as `--scheduler ADDRESS` does
    with LocalCluster(n_workers=2, processes=False, dashboard_address=None) as cluster:
        with make_executor("serial", scheduler=cluster.scheduler_address) as ex:
            assert isinstance(ex, DaskExecutor)
            runs["dask"] = granlab.analyze(cfg, tmp_path / "dask", until="stress",
                                           executor=ex, registry=test_registry())
    assert runs["processes"].manifest["executor"] == {"executor": "processes", "workers": 2}
    assert runs["dask"].manifest["executor"] == {"executor": "dask", "workers": 2,
                                                 "scheduler": cluster.scheduler_address}
    for name in ("a", "b"):
        for table in ("contacts", "stress_profile"):
            ref = runs["serial"].table(name, table)
            assert len(ref) > 0
            for kind in ("processes", "dask"):
                pd.testing.assert_frame_equal(runs[kind].table(name, table), ref, check_exact=True)


def test_run_chunk_names_the_frame_and_skips_bad_frames(tmp_path):
    exp_dir = write_experiment(tmp_path, n_frames=3, n_disks=4)
    exp = granlab.load_experiment(exp_dir)
    traj = pd.read_parquet(exp_dir / "trajectories.parquet")
    stage = PairSolver({"bad_frames": [1]})
    task = ChunkTask(stage, StageContext(exp), [0, 1, 2], {"trajectories": traj})
    with pytest.raises(DataError) as info:
        run_chunk(task)
    assert info.value.frame == 1
    task.skip_bad_frames = True
    res = run_chunk(task)
    assert [b["frame"] for b in res.bad_frames] == [1]
    assert sorted(res.table["frame"].unique()) == [0, 2]


def test_unknown_executor():
    with pytest.raises(ConfigError, match="choose one of serial, processes, dask"):
        make_executor("threads")


class _RenamedSolver:
    @hookimpl
    def register_force_solvers(self, register):
        register(PairSolver, name="pair-renamed")


def test_a_stage_registered_under_another_name_runs_on_worker_processes(tmp_path):
    exp = write_experiment(tmp_path / "data", n_frames=6, n_disks=5)
    cfg = yaml.safe_load(write_config(tmp_path, [exp]).read_text())
    cfg["stages"]["force_solver"]["plugin"] = "pair-renamed"
    cfg["stages"]["force_solver"]["options"] = {"log": str(tmp_path / "frames.log")}
    reg = test_registry(_RenamedSolver())
    stage = reg.create("force_solver", "pair-renamed")
    clone = pickle.loads(pickle.dumps(stage))
    assert type(clone) is type(stage) and clone.name == "pair-renamed"
    assert clone.options == stage.options
    run = granlab.analyze(cfg, tmp_path / "proc", until="forces", executor="processes",
                          workers=2, registry=reg)
    assert run.step_status()["forces"] == "done"
    assert run.table_meta("e1", "contacts")["plugin"] == "pair-renamed"
    logged = sorted(int(x) for x in (tmp_path / "frames.log").read_text().split())
    assert logged == list(range(6))  # every frame went through a worker
    ref = granlab.analyze(cfg | {"run": {"chunk_size": 3}}, tmp_path / "serial",
                          until="forces", registry=reg)
    pd.testing.assert_frame_equal(run.table("e1", "contacts"), ref.table("e1", "contacts"))


class _ReapedElsewhere:
    """A pool process that another thread has reaped but whose code is not stored yet:
    its ``exitcode`` reads None for a few reads (``waitpid`` finds no child), then 3."""

    def __init__(self, code: int, none_reads: int) -> None:
        self.code, self.none_reads = code, none_reads

    def join(self, timeout=None) -> None:
        pass

    @property
    def exitcode(self):
        if self.none_reads:
            self.none_reads -= 1
            return None
        return self.code


def test_exit_status_waits_for_a_code_another_thread_is_storing():
    from granlab.core.engine.workers import exit_status

    assert exit_status([_ReapedElsewhere(3, none_reads=5)], timeout_s=5.0) == "exit code 3"
    assert exit_status([_ReapedElsewhere(-11, none_reads=5)], timeout_s=5.0) == \
        "killed by SIGSEGV"


def test_exit_status_of_a_process_that_never_reports_gives_up():
    from granlab.core.engine.workers import exit_status

    assert exit_status([_ReapedElsewhere(3, none_reads=10**9)], timeout_s=0.1) == \
        "it ended abruptly"


def _square_or_fail(x):
    if x == 3:
        raise ValueError("three")
    if x == 5:
        os._exit(5)  # noqa: SLF001 - a worker that dies
    return x * x


@pytest.mark.parametrize("kind", ["serial", "processes"])
def test_map_keeps_order_and_raises_the_first_error(kind):
    from granlab.core.engine.executors import make_executor

    with make_executor(kind, workers=2) as ex:
        assert ex.map(_square_or_fail, [0, 1, 2, 4]) == [0, 1, 4, 16]
        with pytest.raises(ValueError, match="three"):
            ex.map(_square_or_fail, [1, 3, 2])


def test_map_names_the_work_of_a_worker_that_dies():
    from granlab.core.engine.executors import make_executor
    from granlab.core.errors import StageError

    with make_executor("processes", workers=2) as ex:
        with pytest.raises(StageError, match=r"died \(exit code 5\) while refitting"):
            ex.map(_square_or_fail, [1, 5, 2], "refitting")
        assert ex.map(_square_or_fail, [2, 4]) == [4, 16]  # a fresh pool afterwards
