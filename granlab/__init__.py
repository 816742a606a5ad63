"""granlab: images of sheared photoelastic disks to granular rheology.

The Python API has the CLI's names::

    import granlab
    run = granlab.analyze("pipeline.yaml", "runs/smooth", until="kinematics")
    run.table("smooth", "velocity_profile")
    granlab.plugins(), granlab.walls(), granlab.report(run.dir)

Names are imported lazily, so ``import granlab`` stays cheap (worker processes
import it too).
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.2.0"

_LAZY: dict[str, str] = {
    "analyze": "granlab.core.api",
    "plugins": "granlab.core.api",
    "walls": "granlab.core.api",
    "report": "granlab.core.api",
    "check": "granlab.core.api",
    "demo_config": "granlab.core.api",
    "default_registry": "granlab.core.api",
    "Run": "granlab.core.results",
    "load_config": "granlab.core.config",
    "PipelineConfig": "granlab.core.config",
    "load_experiment": "granlab.core.experiment",
    "save_experiment": "granlab.core.experiment",
    "Experiment": "granlab.core.experiment",
    "make_plugin_manager": "granlab.core.plugins",
    "Registry": "granlab.core.plugins",
    "validate_table": "granlab.core.schemas",
    "SCHEMAS": "granlab.core.schemas",
    "make_executor": "granlab.core.executors",
    "STEPS": "granlab.core.pipeline",
    "GranlabError": "granlab.core.errors",
    "ConfigError": "granlab.core.errors",
    "PluginError": "granlab.core.errors",
    "StageError": "granlab.core.errors",
    "DataError": "granlab.core.errors",
    "RunLockedError": "granlab.core.errors",
    "ThresholdError": "granlab.core.errors",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'granlab' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
