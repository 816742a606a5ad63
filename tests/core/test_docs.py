"""Generated docs are current; every hook is documented and exercised by a test."""

from __future__ import annotations

import importlib.util
import inspect
from pathlib import Path

from granlab.core import hookspecs

ROOT = Path(__file__).resolve().parents[2]


def _generator():
    spec = importlib.util.spec_from_file_location("gen_cli_docs", ROOT / "docs" / "gen_cli_docs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _check(name):
    path, text = next((p, t) for p, t in _generator().generated().items() if p.name == name)
    assert path.exists(), f"{name} missing: run python docs/gen_cli_docs.py"
    assert path.read_text() == text, f"{name} is stale: run python docs/gen_cli_docs.py"


def test_cli_md_is_not_stale():
    _check("cli.md")


def test_plugins_md_hook_reference_is_not_stale():
    _check("plugins.md")


def test_configuration_md_is_not_stale():
    _check("configuration.md")


def test_cli_doc_covers_every_core_command():
    text = (ROOT / "docs" / "cli.md").read_text()
    for cmd in ("analyze", "plugins", "walls", "report", "check"):
        assert f"## granlab {cmd}" in text


def _hooks():
    return [(n, f) for n, f in inspect.getmembers(hookspecs, inspect.isfunction)
            if hasattr(f, "granlab_spec")]


def test_every_hook_is_documented_and_tested():
    hooks = _hooks()
    assert {n for n, _ in hooks} >= set(hookspecs.REGISTRATION_HOOKS)
    tests = "\n".join(p.read_text() for p in (ROOT / "tests").rglob("*.py"))
    reference = (ROOT / "docs" / "plugins.md").read_text()
    for name, fn in hooks:
        assert fn.__doc__ and len(inspect.cleandoc(fn.__doc__)) > 20, f"{name} lacks a docstring"
        assert f"### `{name}(" in reference, f"{name} missing from docs/plugins.md"
        assert f"def {name}(" in tests, f"no test implements the hook {name}"
