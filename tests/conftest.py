"""Shared test set-up: no plugin strictness or demo cache leaks in from the environment."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _clean_granlab_env(monkeypatch, tmp_path_factory):
    monkeypatch.delenv("GRANLAB_STRICT_PLUGINS", raising=False)
    monkeypatch.delenv("GRANLAB_WALLS", raising=False)
    monkeypatch.setenv("GRANLAB_DEMO_DIR", str(tmp_path_factory.mktemp("demo-cache")))
