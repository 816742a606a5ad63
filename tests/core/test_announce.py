"""Progress from the first second to the last: phases, heartbeat with ETA, closing block."""

from __future__ import annotations

import io
import json
import time

import pytest
from _coreplugins import test_registry, write_config, write_experiment

from granlab.cli import main
from granlab.core.engine import announce


@pytest.fixture()
def stream(monkeypatch):
    buf = io.StringIO()
    announce.set_stream(buf)
    monkeypatch.setattr(announce, "HEARTBEAT_S", 0.3)
    yield buf
    announce.set_stream(None)


def test_phases_nest_inherit_and_time(stream):
    with announce.phase("outer", enabled=True, detail="what it does"):
        with announce.phase("inner") as ph:  # inherits enabled
            ph.total, ph.unit = 2, "walls"
            ph.advance(1, "wall SI written")
    with announce.phase("silent", enabled=False):
        announce.say("never printed")
    lines = stream.getvalue().splitlines()
    assert lines[0] == "==> outer: what it does"
    assert lines[1] == "==> inner"
    assert lines[2] == "  inner: wall SI written (1/2 walls)"
    assert lines[3].startswith("<== inner: done in ") and lines[4].startswith("<== outer: done")
    assert "silent" not in stream.getvalue() and "never" not in stream.getvalue()


def test_heartbeat_names_the_innermost_work_with_counts_and_eta(stream):
    done = [0]
    with announce.phase("step 4/8 forces", enabled=True):
        with announce.track("forces [solver] SI", lambda: (done[0], 4)):
            time.sleep(1.6)  # nothing done yet: a heartbeat without ETA
            done[0] = 2
            time.sleep(1.6)
    beats = [x for x in stream.getvalue().splitlines() if x.startswith("... ")]
    assert beats, stream.getvalue()
    assert beats[0].startswith("... forces [solver] SI: ") and "0/4 frames" in beats[0]
    assert any("2/4 frames" in b and "left" in b for b in beats)


def test_a_loop_with_nothing_finished_says_why_once(stream, monkeypatch):
    monkeypatch.setattr(announce, "WAIT_HINT_S", 0.5)
    with announce.phase("step 4/8 forces", enabled=True):
        with announce.track("forces SI", lambda: (0, 4), wait_hint="chunks of 2 frames"):
            time.sleep(2.0)
    beats = [x for x in stream.getvalue().splitlines() if x.startswith("... forces SI")]
    hinted = [b for b in beats if "chunks of 2 frames" in b]
    assert len(hinted) == 1 and "compiles" not in stream.getvalue()
    assert "still on the first chunks" in beats[-1]


def test_the_wait_hint_names_the_chunk_and_compiles_only_undeclared_kernels():
    from granlab.core.engine.stagerun import wait_hint

    class Plain:
        def jit_kernels(self):
            return ()

    class Jitted:
        def jit_kernels(self):
            return (object(),)

    assert "all 5 frames of its chunk" in wait_hint(Jitted(), 5)
    assert "compile" not in wait_hint(Jitted(), 5)  # compiled in the parent first
    assert "compile numba kernels" in wait_hint(Plain(), 5)


def test_chunks_are_the_fewest_of_at_most_chunk_size_and_equal():
    from granlab.core.engine.stagerun import make_chunks

    assert make_chunks(range(10), 8) == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9]]
    assert [len(c) for c in make_chunks(range(17), 8)] == [6, 6, 5]
    assert [len(c) for c in make_chunks(range(16), 8)] == [8, 8]
    assert make_chunks([4, 9, 12], 1) == [[4], [9], [12]]
    assert make_chunks([], 8) == []
    chunks = make_chunks(range(0, 100, 7), 4)
    assert sum(chunks, []) == list(range(0, 100, 7)) and max(map(len, chunks)) <= 4


def test_heartbeat_uses_the_expected_time_without_counts(stream):
    with announce.phase("generating", enabled=True, expected_s=100.0):
        time.sleep(1.2)
    beats = [x for x in stream.getvalue().splitlines() if x.startswith("... ")]
    assert beats and "typically about" in beats[0] and "left" in beats[0]


def test_a_failed_phase_says_so(stream):
    with pytest.raises(RuntimeError), announce.phase("report", enabled=True):
        raise RuntimeError("x")
    assert "<== report: failed after" in stream.getvalue()


def test_closing_block_names_the_report_and_its_conclusions(tmp_path):
    (tmp_path / "report").mkdir()
    (tmp_path / "report" / "report.json").write_text(json.dumps(
        {"conclusions": ["nonlocal-kk describes the walls best."]}))
    text = announce.closing_block(tmp_path)
    assert str(tmp_path / "report" / "report.html") in text
    assert "- nonlocal-kk describes the walls best." in text
    assert "no report yet" in announce.closing_block(tmp_path / "elsewhere")


def test_analyze_announces_every_step_and_ends_with_the_report(tmp_path, capsys):
    exp = write_experiment(tmp_path / "data", n_frames=3, n_disks=4)
    cfg = write_config(tmp_path, [exp])
    code = main(["analyze", str(cfg), "--out", str(tmp_path / "r"), "--until", "stress"],
                registry_factory=test_registry)
    err = capsys.readouterr().err
    assert code == 0, err
    for i, step in enumerate(("detection", "tracking", "kinematics", "forces", "stress"), 1):
        assert f"==> step {i}/8 {step}: " in err and f"<== step {i}/8 {step}: " in err
    assert "<== step 4/8 forces: done in" in err
    assert "<== step 1/8 detection: skipped" in err  # the tables were provided
    assert "rheology" not in err.split("<== step 5/8 stress")[0].split("==> step 5/8")[0]
    assert err.rstrip().splitlines()[-1].startswith("   no report yet")


def test_step_outcome_says_computed_reused_or_skipped():
    rec = {"status": "running", "experiments": {"a": {"status": "cached"},
                                                "b": {"status": "skipped: provided"}}}
    assert announce.step_outcome(rec) == "cached"
    rec["experiments"]["a"]["status"] = "skipped: provided"
    assert announce.step_outcome(rec) == "skipped: provided"
    rec["experiments"]["a"]["status"] = "done"
    assert announce.step_outcome(rec) == "done"
    assert announce.step_outcome({"status": "skipped: needs 2 walls"}) == "skipped: needs 2 walls"
