"""Read-only access to a run directory for the slip and report steps.

:func:`open_run` returns :class:`granlab.core.results.Run` when that module is
available, else :class:`RunView`, a minimal reader of the same documented layout
(``config.yaml``, ``manifest.json``, ``experiments/<name>/{<table>.parquet,
results.json, experiment.yaml}``, ``models/<model>/{fit.json, predictions.parquet}``,
``slip/slip.json``) with the same interface.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from .errors import ConfigError
from .experiment import Experiment, load_experiment


def open_run(run_dir: str | Path) -> Any:
    """A run-results object (``Run`` of :mod:`granlab.core.results` if present)."""
    p = Path(run_dir)
    if not p.is_dir():
        raise ConfigError(f"no run directory at {p}", path=str(p))
    try:
        from .results import Run
    except ImportError:
        return RunView(p)
    return Run(p)


class RunView:
    """The ``Run`` interface over a run directory (read-only)."""

    def __init__(self, run_dir: str | Path) -> None:
        self.dir = Path(run_dir).resolve()
        cfg = self.dir / "config.yaml"
        self.config: dict[str, Any] = yaml.safe_load(cfg.read_text()) if cfg.is_file() else {}
        man = self.dir / "manifest.json"
        self.manifest: dict[str, Any] = json.loads(man.read_text()) if man.is_file() else {}

    @property
    def experiments(self) -> list[str]:
        names = [e["name"] for e in (self.config.get("experiments") or [])]
        if names:
            return names
        d = self.dir / "experiments"
        return sorted(p.name for p in d.iterdir() if p.is_dir()) if d.is_dir() else []

    def experiment(self, name: str) -> Experiment:
        local = self.dir / "experiments" / name / "experiment.yaml"
        if local.is_file():
            return load_experiment(local)
        for e in self.config.get("experiments") or []:
            if e["name"] == name:
                return load_experiment(e["path"])
        raise ConfigError(f"run has no experiment {name!r}", path=str(self.dir))

    def table(self, exp: str, name: str) -> pd.DataFrame | None:
        p = self.dir / "experiments" / exp / f"{name}.parquet"
        return pd.read_parquet(p) if p.is_file() else None

    def results(self, exp: str) -> dict[str, Any]:
        p = self.dir / "experiments" / exp / "results.json"
        return json.loads(p.read_text()) if p.is_file() else {}

    def models(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        d = self.dir / "models"
        if not d.is_dir():
            return out
        for m in sorted(p for p in d.iterdir() if (p / "fit.json").is_file()):
            pred = m / "predictions.parquet"
            out[m.name] = {"fit": json.loads((m / "fit.json").read_text()),
                           "predictions": pd.read_parquet(pred) if pred.is_file() else None}
        return out

    def slip(self) -> dict[str, Any] | None:
        p = self.dir / "slip" / "slip.json"
        return json.loads(p.read_text()) if p.is_file() else None
