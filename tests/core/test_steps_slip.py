"""The slip step's cache key: the predictor's version and options enter it."""

from __future__ import annotations

import json
import types

import granlab.core.engine.steps as steps


class _Predictor:
    def __init__(self, version):
        self.version = version


def _engine(tmp_path, version, previous_key=None):
    store = types.SimpleNamespace(
        dir=tmp_path,
        results=lambda name: {"fluctuations": {}, "kinematics": {}, "_keys": {"k": name}},
        path=lambda *parts: tmp_path.joinpath(*parts))
    choice = types.SimpleNamespace(plugin="fluctuation-log", options_dict=lambda: {"form": "exp"})
    cfg = types.SimpleNamespace(stages={"slip_predictor": choice}, models=[])
    previous = {"steps": {"slip": {"key": previous_key}}} if previous_key else {}
    return types.SimpleNamespace(exps=["a", "b"], store=store, cfg=cfg, registry=None,
                                 create=lambda family: _Predictor(version),
                                 manifest={"steps": {}}, previous=previous,
                                 mark=lambda output, key: None, fit_mapper=lambda: None)


def test_a_new_predictor_version_reruns_the_slip_step(tmp_path, monkeypatch):
    calls = []

    def fake_run_slip(run, registry, options, mapper):
        calls.append(options)
        return {"status": "ok"}

    monkeypatch.setattr(steps, "run_slip", fake_run_slip)
    (tmp_path / "slip").mkdir()
    (tmp_path / "manifest.json").write_text("{}")  # Run() needs a run directory
    first: dict = {}
    steps.step_slip(_engine(tmp_path, "3"), first)
    assert first["status"] == "done" and len(calls) == 1
    assert json.loads((tmp_path / "slip" / "slip.json").read_text()) == {"status": "ok"}
    # the predictor's options are what run_slip gets (no version field mixed in)
    assert calls[0] == {"plugin": "fluctuation-log", "options": {"form": "exp"}, "models": []}
    same: dict = {}
    steps.step_slip(_engine(tmp_path, "3", first["key"]), same)
    assert same["status"] == "cached" and len(calls) == 1
    newer: dict = {}
    steps.step_slip(_engine(tmp_path, "4", first["key"]), newer)
    assert newer["status"] == "done" and newer["key"] != first["key"] and len(calls) == 2
