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

__version__ = "0.3.0"

_LAZY: dict[str, str] = {
    "analyze": "granlab.core.engine.api",
    "plugins": "granlab.core.engine.api",
    "walls": "granlab.core.engine.api",
    "report": "granlab.core.engine.api",
    "check": "granlab.core.engine.api",
    "combine_runs": "granlab.core.engine.combine",
    "demo_config": "granlab.core.engine.api",
    "default_registry": "granlab.core.engine.api",
    "Run": "granlab.core.engine.results",
    "load_config": "granlab.core.engine.config",
    "PipelineConfig": "granlab.core.engine.config",
    "load_experiment": "granlab.core.experiment",
    "save_experiment": "granlab.core.experiment",
    "Experiment": "granlab.core.experiment",
    "make_plugin_manager": "granlab.core.engine.registry",
    "Registry": "granlab.core.engine.registry",
    "validate_table": "granlab.core.schemas",
    "SCHEMAS": "granlab.core.schemas",
    "make_executor": "granlab.core.engine.executors",
    "STEPS": "granlab.core.engine.pipeline",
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
