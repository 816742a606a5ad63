"""The report: report.json numbers, Markdown and self-contained HTML, determinism."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest
from _runfixture import WALLS, _ToyPlugin, make_run
from matplotlib.figure import Figure

from granlab.core.engine.registry import Registry, make_plugin_manager
from granlab.core.engine.report import build_report
from granlab.core.engine.report_html import markdown_to_html
from granlab.core.engine.runview import open_run
from granlab.core.hookspecs import hookimpl
from granlab.core.slip.predict import SlipOptions, run_slip
from granlab.core.stages import ReportSection


class ExtraSection(ReportSection):
    name = "third-party"
    title = "A third-party model"
    order = 70

    def build(self, results):
        return {"n": len(results.experiments), "summary": {"n_experiments":
                                                           len(results.experiments)}}

    def figures(self, data):
        fig = Figure(figsize=(2, 2))
        fig.add_subplot().plot([0, 1], [0, data["n"]])
        return {"line": fig}

    def markdown(self, data):
        return f"This section counted **{data['n']}** experiments."


class BrokenSection(ReportSection):
    name = "broken"
    order = 80

    def build(self, results):
        raise RuntimeError("boom")


class _ExtraPlugin:
    @hookimpl
    def register_report_sections(self, register):
        register(ExtraSection)
        register(BrokenSection)


def _registry():
    pm = make_plugin_manager(load_entry_points=False, strict=True,
                             default_plugins=(
                                 "granlab.plugins.slip_predictor",
                                 "granlab.plugins.report_section",
                             ),
                             extra_plugins=[_ToyPlugin(), _ExtraPlugin()])
    return Registry(pm)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    run_dir = make_run(tmp_path_factory.mktemp("rep") / "run")
    # a second model, worse by 4 in AIC
    other = run_dir / "models" / "toy-slow"
    shutil.copytree(run_dir / "models" / "toy-decay", other)
    fit = json.loads((other / "fit.json").read_text())
    fit["aic"] = fit["aic"] + 4.0
    for e in fit["per_experiment"].values():
        e["aic"] = 2.0
    (other / "fit.json").write_text(json.dumps(fit))
    fit0 = json.loads((run_dir / "models" / "toy-decay" / "fit.json").read_text())
    for i, e in enumerate(fit0["per_experiment"].values()):
        e["aic"] = 2.0 + (i - 2)
    (run_dir / "models" / "toy-decay" / "fit.json").write_text(json.dumps(fit0))
    reg = _registry()
    with pytest.warns(RuntimeWarning, match="broken"):
        run_slip(open_run(run_dir), reg, SlipOptions(model="toy-decay"))
        out = build_report(run_dir, reg)
    return run_dir, out, reg


def _snapshot(out):
    return {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def test_same_inputs_same_bytes(built):
    run_dir, out, reg = built
    first = _snapshot(out)
    with pytest.warns(RuntimeWarning):
        build_report(run_dir, reg)
    second = _snapshot(out)
    assert set(first) == set(second) and len(first) >= 10
    for k in first:
        assert first[k] == second[k], k


def test_html_is_self_contained(built):
    _, out, _ = built
    html = (out / "report.html").read_text()
    assert not re.search(r"https?://", html)
    assert "<script" not in html and "<link" not in html
    srcs = re.findall(r'<img [^>]*src="([^"]+)"', html)
    pngs = list((out / "figures").glob("*.png"))
    assert len(srcs) == len(pngs) >= 8
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    md = (out / "report.md").read_text()
    for p in pngs:
        assert f"(figures/{p.name})" in md


def test_report_json_numbers(built):
    run_dir, out, _ = built
    doc = json.loads((out / "report.json").read_text())
    assert doc["order"][:7] == ["summary", "kinematics", "stress", "models", "collapse",
                                "fluctuations", "slip"]
    assert doc["order"][-1] == "provenance"
    slip = json.loads((run_dir / "slip" / "slip.json").read_text())
    assert doc["summary"]["slip"] == slip["summary"]
    assert doc["summary"]["third-party"] == {"n_experiments": 6}
    assert doc["errors"]["broken"].startswith("RuntimeError: boom")
    run = open_run(run_dir)
    kin = {e["name"]: e for e in doc["sections"]["kinematics"]["data"]["experiments"]}
    vel = run.table("SO", "velocity_profile")
    np.testing.assert_allclose(kin["SO"]["v_m_s"], vel["v_theta"])
    np.testing.assert_allclose(np.array(kin["SO"]["dr_d"]) * 0.01, vel["dr"])
    assert kin["SO"]["v_slip_m_s"] == run.results("SO")["kinematics"]["v_slip_m_s"]


def test_model_comparison_matrix(built):
    _, out, _ = built
    data = json.loads((out / "report.json").read_text())["sections"]["models"]["data"]
    fits, mat = data["fits"], data["matrix"]
    assert fits["toy-slow"]["delta_aic"] == pytest.approx(4.0)
    assert fits["toy-decay"]["weight"] == pytest.approx(1 / (1 + np.exp(-2.0)))
    # per experiment: toy-decay's AIC is 0, 1, 2, 3, 4, 5 against toy-slow's 2
    for i, e in enumerate(WALLS):
        a0, a1 = 2.0 + (i - 2), 2.0
        assert mat["delta_aic"]["toy-decay"][e] == pytest.approx(a0 - min(a0, a1))
        w0 = 1 / (1 + np.exp(-(a1 - a0) / 2))
        assert mat["weight"]["toy-decay"][e] == pytest.approx(w0)
    assert fits["toy-decay"]["params"][0] == {"name": "lam", "value": 4.0, "lo": 3.8,
                                              "hi": 4.2, "se": None, "unit": "d",
                                              "fixed": False}


def test_fluctuation_line_reproduces_mae(built):
    _, out, _ = built
    data = json.loads((out / "report.json").read_text())["sections"]["fluctuations"]["data"]
    for e in data["experiments"]:
        assert e["mae_from_line"] == pytest.approx(e["mae"], rel=1e-6)
        assert "Δr in d" in e["line_source"]


def test_fluctuations_show_the_noise_debiased_mae(built):
    run_dir, out, _ = built
    sec = json.loads((out / "report.json").read_text())["sections"]["fluctuations"]
    results = {p.parent.name: json.loads(p.read_text())["fluctuations"]
               for p in (run_dir / "experiments").glob("*/results.json")}
    assert results
    for e in sec["data"]["experiments"]:
        assert e["mae_debiased"] == results[e["name"]]["mae_debiased"]
        assert e["mae_debiased_sem"] == results[e["name"]]["mae_debiased_sem"]
    assert "| noise-debiased | ± sem |" in (out / "report.md").read_text()


def test_no_clock_in_report(built):
    _, out, _ = built
    text = (out / "report.json").read_text()
    stamps = set(re.findall(r"\d{4}-\d{2}-\d{2}T[\d:]+", text))
    assert stamps == {"2026-01-01T00:00:00"}


def test_third_party_section_rendered(built):
    _, out, _ = built
    html = (out / "report.html").read_text()
    assert "A third-party model" in html
    assert "This section counted <strong>6</strong> experiments." in html
    assert (out / "figures" / "third-party-line.png").is_file()


def test_markdown_to_html_subset():
    html = markdown_to_html("### T\n\n| a | b |\n|---|---|\n| 1 | <x> |\n\n- one\n- `two`\n")
    assert "<h3>T</h3>" in html and "<td>&lt;x&gt;</td>" in html
    assert "<li><code>two</code></li>" in html


def test_comparison_with_reference_run(built, tmp_path):
    run_dir, out, reg = built
    ref_dir = make_run(tmp_path / "truth", seed=11)
    with pytest.warns(RuntimeWarning):
        run_slip(open_run(ref_dir), reg, SlipOptions(model="toy-decay"))
        build_report(ref_dir, reg)
        build_report(run_dir, reg, reference=ref_dir)
    doc = json.loads((out / "report.json").read_text())
    ref = json.loads((ref_dir / "report" / "report.json").read_text())
    rows = {r["path"]: r for r in doc["comparison"]["values"]}
    row = rows["summary.kinematics.v_slip_m_s.SI"]
    assert row["value"] == doc["summary"]["kinematics"]["v_slip_m_s"]["SI"]
    assert row["reference"] == ref["summary"]["kinematics"]["v_slip_m_s"]["SI"]
    assert row["relative"] == pytest.approx(row["value"] / row["reference"] - 1)
    assert "summary.slip.n_walls" in rows
    # model-selection statistics, counts and fractions: by difference, not relative
    by_diff = [r for p, r in rows.items() if p.rsplit(".", 1)[-1] in ("weight", "aic", "n_walls")]
    assert any(p.endswith(".weight") for p in rows) and by_diff
    for r in by_diff:
        assert r["relative"] is None
        assert r["difference"] == pytest.approx(r["value"] - r["reference"])
    rels = [abs(r["relative"]) for r in rows.values() if r["relative"] is not None]
    assert doc["comparison"]["max_abs_relative"] == max(rels)
    assert "Comparison with the reference run" in (out / "report.html").read_text()
    with pytest.warns(RuntimeWarning):
        build_report(run_dir, reg)  # leave the shared fixture as it was



def test_report_command_keeps_the_manifest_reference(built, tmp_path):
    from granlab.core.engine.api import report

    run_dir, _, reg = built
    ref_dir = make_run(tmp_path / "truth", seed=12)
    copy = tmp_path / "image-run"
    shutil.copytree(run_dir, copy)
    manifest_path = copy / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    manifest["reference"] = str(ref_dir)
    manifest_path.write_text(json.dumps(manifest))
    with pytest.warns(RuntimeWarning):
        run_slip(open_run(ref_dir), reg, SlipOptions(model="toy-decay"))
        build_report(ref_dir, reg)
        out = report(copy, reg)  # what `granlab report RUN_DIR` runs
    doc = json.loads((out / "report.json").read_text())
    assert "comparison" in doc and doc["comparison"]["values"]
    shutil.rmtree(ref_dir / "report")  # reference gone: the report renders without it
    with pytest.warns(RuntimeWarning):
        out = report(copy, reg)
    assert "comparison" not in json.loads((out / "report.json").read_text())

def test_small_run_without_models(tmp_path):
    """Two walls and no fitted model: the slip step is skipped, the report still builds."""
    run_dir = make_run(tmp_path / "small", n_walls=2, with_model=False)
    reg = _registry()
    run_slip(open_run(run_dir), reg, None)
    with pytest.warns(RuntimeWarning, match="broken"):
        out = build_report(run_dir, reg)
    doc = json.loads((out / "report.json").read_text())
    assert "models" not in doc["sections"] and doc["sections"]["slip"]["data"]["status"] == (
        "skipped")
    assert "Slip prediction skipped" in (out / "report.md").read_text()
    assert set(doc["errors"]) == {"broken"}


def test_aic_compared_only_within_same_targets():
    from granlab.plugins.report_section.fits import comparison_matrix

    def fit(aic, targets):
        return {"aic": aic, "targets": targets, "per_experiment": {"w": {"aic": aic}}}

    fits = {"a": fit(10.0, ["v_theta"]), "b": fit(14.0, ["v_theta"]), "m": fit(1.0, ["mu"])}
    mat = comparison_matrix(fits, ["w"])
    assert fits["a"]["delta_aic"] == 0 and fits["b"]["delta_aic"] == pytest.approx(4.0)
    assert fits["m"]["delta_aic"] == 0 and fits["m"]["weight"] == 1.0
    assert mat["weight"]["a"]["w"] == pytest.approx(1 / (1 + np.exp(-2.0)))
    assert mat["groups"] == {"mu": ["m"], "v_theta": ["a", "b"]}
