"""The Python API behind every CLI command, under the same names.

``granlab.analyze``, ``granlab.plugins``, ``granlab.walls``, ``granlab.report``,
``granlab.check`` do what ``granlab analyze|plugins|walls|report|check`` do, and
return Python objects (a :class:`~granlab.core.engine.results.Run`, lists of dicts, paths).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from granlab.core.engine.announce import note, phase
from granlab.core.engine.check import check_run
from granlab.core.engine.config import STEPS, load_config
from granlab.core.engine.pipeline import analyze
from granlab.core.engine.registry import Registry, make_plugin_manager
from granlab.core.engine.report import build_report
from granlab.core.engine.results import Run
from granlab.core.engine.runner import compile_solver_ahead
from granlab.core.engine.runstore import RunLock, atomic_write_json
from granlab.core.errors import ConfigError, GranlabError, PluginError
from granlab.core.experiment import load_experiment
from granlab.core.slip.walls import catalogue_summary

__all__ = ["analyze", "plugins", "walls", "report", "check", "demo_config", "demo",
           "default_registry"]

TRUTH_CONFIG = "truth_config.yaml"  # written by the demo plugin beside its config
TRUTH_RUN = "truth-run"


def default_registry() -> Registry:
    """The registry of the built-in and installed plugins.

    A built-in plugin module that fails to import is a bug of this granlab and raises
    :class:`PluginError`; a broken third-party plugin is named in a warning and skipped
    (``GRANLAB_STRICT_PLUGINS=1``: an error).
    """
    try:
        pm = make_plugin_manager()
    except ImportError as exc:
        raise PluginError(f"a built-in plugin module failed to import: {exc!r}",
                          hint="reinstall granlab or report a bug") from exc
    return Registry(pm)


def plugins(registry: Registry | None = None) -> list[dict[str, Any]]:
    """Every registration: name, family, version, source (built-in or distribution)."""
    reg = registry or default_registry()
    return [r.as_dict() for r in reg.registrations()]


def walls() -> list[dict[str, Any]]:
    """The wall catalogue with computed outline area, area between walls and phi."""

    return catalogue_summary()


def _run_dir(run_dir: str | Path) -> Path:
    p = Path(run_dir).resolve()
    if not (p / "manifest.json").is_file():
        raise ConfigError(f"{p} is not a granlab run directory (no manifest.json)", path=str(p))
    return p


def report(run_dir: str | Path, registry: Registry | None = None) -> Path:
    """Re-render ``RUN_DIR/report/`` from the stored results (locks the run directory)."""
    p = _run_dir(run_dir)
    if Run(p).manifest.get("status") == "interrupted":  # killed before it set aside
        raise ConfigError(f"the last analyze of {p} was interrupted, so its results may "
                          "mix two configurations", path=str(p),
                          hint="run granlab analyze on it again (finished work is reused)")
    reg = registry or default_registry()
    reference = _manifest_reference(p)
    with RunLock(p):
        return Path(build_report(p, reg, reference=reference))


def _manifest_reference(run_dir: Path) -> Path | None:
    """The reference run recorded in the manifest by ``analyze`` (None when absent)."""
    try:
        ref = json.loads((run_dir / "manifest.json").read_text()).get("reference")
    except (OSError, ValueError):
        return None
    if not ref or not (Path(ref) / "report" / "report.json").is_file():
        return None
    return Path(ref)


def check(run_dir: str | Path, thresholds: str | Path) -> Any:
    """Compare a run's ``report.json`` with a thresholds file; ThresholdError on a miss."""
    p = _run_dir(run_dir)
    if not Path(thresholds).is_file():
        raise ConfigError(f"no thresholds file {thresholds}", path=str(thresholds))
    return check_run(p, Path(thresholds))


def demo_data_dir() -> Path:
    """Where ``--demo`` keeps generated data: ``$GRANLAB_DEMO_DIR`` or the user cache."""
    env = os.environ.get("GRANLAB_DEMO_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "granlab" / "demo"


def demo_config(registry: Registry | None = None, quick: bool = False,
                work_dir: str | Path | None = None) -> Path:
    """The demo pipeline config from the plugin that provides one (the digital twin)."""
    reg = registry or default_registry()
    work = Path(work_dir) if work_dir else demo_data_dir()
    work.mkdir(parents=True, exist_ok=True)
    path = reg.demo_config(work, quick)
    if path is None:
        raise PluginError("no installed plugin provides a demo (the demo_config hook)",
                          hint="the digital twin plugin granlab.plugins.twin provides it")
    return Path(path)


def until_reaches(until: str, step: str) -> bool:
    """Whether a run ``until`` a step runs ``step``."""
    return until in STEPS and STEPS.index(until) >= STEPS.index(step)


def compile_forces_ahead(config: str | Path, registry: Registry) -> bool:
    """Start compiling the force solver of the pipeline ``config`` in a background
    process for its first experiment (:func:`granlab.core.engine.runner.compile_solver_ahead`);
    returns whether it started. A config or experiment that does not load starts
    nothing: the run itself then reports it."""
    try:
        cfg = load_config(config, registry)
        if not cfg.experiments:
            return False
        return compile_solver_ahead(cfg, registry, load_experiment(cfg.experiments[0].path))
    except GranlabError:
        return False


def demo(registry: Registry | None = None, quick: bool = False,
         out: str | Path | None = None, work_dir: str | Path | None = None,
         until: str = "report", **analyze_kw: Any) -> tuple[Any, Any, float]:
    """The demo: the image-based pipeline of the demo config into ``out`` and the same
    pipeline from the twin's truth tables into ``out/truth-run``; the report of the
    image run compares it with the truth run (``reference``).

    Returns ``(image_run, truth_run or None, wall seconds)``; the wall time of both
    runs together is stored in the image run's ``manifest.json`` under ``demo``.
    """


    t0 = time.perf_counter()
    show = bool(analyze_kw.get("progress"))
    which = "reduced (quick)" if quick else "full"
    with phase(f"demo 1/3: the {which} demo data", enabled=show,
               detail=f"the digital twin's synthetic experiments, kept under "
                      f"{Path(work_dir) if work_dir else demo_data_dir()}"):
        reg = registry or default_registry()
        config = demo_config(reg, quick=quick, work_dir=work_dir)
    out_dir = Path(out or "demo-run").resolve()
    truth_cfg = config.parent / TRUTH_CONFIG
    truth = None
    if truth_cfg.is_file():
        if until_reaches(until, "forces") and compile_forces_ahead(config, reg):
            note("the force solver's numba kernels compile in a background process while "
                 "the truth-table run goes on (it leaves a core idle)", show)
        with phase("demo 2/3: the truth-table run", enabled=show,
                   detail=f"the pipeline from the twin's exact trajectories and contacts "
                          f"(no image steps) into {out_dir / TRUTH_RUN}"):
            truth = analyze(truth_cfg, out_dir / TRUTH_RUN, until=until, registry=reg,
                            **analyze_kw)
    reference = truth.dir if truth is not None and until == "report" else None
    with phase("demo 3/3: the image run", enabled=show,
               detail=f"the pipeline from the rendered images into {out_dir}"
                      + (", compared with the truth-table run" if reference else "")):
        run = analyze(config, out_dir, until=until, registry=reg, reference=reference,
                      **analyze_kw)
    wall = time.perf_counter() - t0
    with RunLock(run.dir):
        path = run.dir / "manifest.json"
        manifest = json.loads(path.read_text())
        manifest["demo"] = {"wall_s": round(wall, 3), "quick": bool(quick),
                            "config": str(config),
                            "truth_run": str(truth.dir) if truth is not None else None}
        atomic_write_json(path, manifest)

    return Run(run.dir), truth, wall
