"""A partial re-run (``until`` before the end) on a finished run keeps its later steps
and its reference run; the run's data are properties (``run.models``, ``run.slip``)."""

from __future__ import annotations

import json

from _coreplugins import test_registry, write_config, write_experiment

import granlab


def _manifest(run_dir):
    return json.loads((run_dir / "manifest.json").read_text())


def test_partial_rerun_keeps_finished_later_steps_and_the_reference(tmp_path):
    exp = write_experiment(tmp_path / "data", n_frames=4, n_disks=4)
    cfg = write_config(tmp_path, [exp])
    ref = tmp_path / "ref"
    (ref / "report").mkdir(parents=True)
    (ref / "report" / "report.json").write_text("{}")
    out = tmp_path / "run"
    granlab.analyze(cfg, out, until="stress", registry=test_registry(), reference=ref)
    first = _manifest(out)
    assert first["steps"]["stress"]["status"] == "done"
    assert first["reference"] == str(ref.resolve())

    later = [out / "experiments" / "e1" / f"{t}.parquet" for t in ("contacts", "stress_profile")]
    assert all(p.is_file() for p in later)
    run = granlab.analyze(cfg, out, until="kinematics", registry=test_registry())
    assert all(p.is_file() for p in later)  # the later steps' results are still there
    man = _manifest(out)
    assert man["reference"] == str(ref.resolve())  # not dropped
    for step in ("forces", "stress"):  # finished before: kept, with a note
        assert man["steps"][step]["status"] == first["steps"][step]["status"]
        assert man["steps"][step]["kept"].startswith("from the previous run")
    assert man["steps"]["report"]["status"] == "not run (until)"  # never ran: said so
    assert run.step_status()["stress"] == "done"


def test_a_changed_config_does_not_keep_later_steps(tmp_path):
    exp = write_experiment(tmp_path / "data", n_frames=4, n_disks=4)
    out = tmp_path / "run"
    granlab.analyze(write_config(tmp_path, [exp]), out, until="stress",
                    registry=test_registry())
    granlab.analyze(write_config(tmp_path, [exp], scale=2.0), out, until="kinematics",
                    registry=test_registry())
    assert _manifest(out)["steps"]["stress"] == {"status": "not run (until)"}


def test_run_data_are_properties(tmp_path):
    exp = write_experiment(tmp_path / "data", n_frames=3, n_disks=4)
    run = granlab.analyze(write_config(tmp_path, [exp]), tmp_path / "run", until="forces",
                          registry=test_registry())
    assert run.experiments == ["e1"]
    assert run.models == {} and run.slip == {}  # data, not methods
    assert run.models() == {}  # the older call style still works
    (run.dir / "slip").mkdir()
    (run.dir / "slip" / "slip.json").write_text(json.dumps({"status": "ok"}))
    assert granlab.Run(run.dir).slip["status"] == "ok"
