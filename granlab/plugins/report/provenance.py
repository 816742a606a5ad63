"""Report section ``provenance``: versions, plugins, options and input hashes.

Everything comes from the run's ``manifest.json`` and ``config.yaml``; the section reads
no clock, so the report holds only the manifest's own timestamps.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from granlab.core.stages import ReportSection

from .common import md_table


def _flat_hashes(inputs: Any, prefix: str = "") -> list[tuple[str, str]]:
    rows: list[tuple[str, str]] = []
    if isinstance(inputs, Mapping):
        for k in sorted(inputs):
            rows += _flat_hashes(inputs[k], f"{prefix}{k}/" if prefix or k else "")
    elif isinstance(inputs, str):
        rows.append((prefix.rstrip("/"), inputs))
    return rows


class ProvenanceSection(ReportSection):
    """Versions, plugins, options and input hashes of the run."""

    name = "provenance"
    version = "1"
    order = 1000
    title = "Provenance"
    description = "granlab and dependency versions, plugins, options, input hashes"

    def build(self, results: Any) -> dict[str, Any] | None:
        man = dict(results.manifest or {})
        cfg = dict(results.config or {})
        inputs = man.get("inputs") or man.get("input_hashes") or {}
        return {"manifest": man, "config": {"stages": cfg.get("stages", {}),
                                            "models": cfg.get("models", [])},
                "input_hashes": [{"file": f, "blake2b": h} for f, h in _flat_hashes(inputs)]}

    def markdown(self, data: Mapping[str, Any]) -> str:
        man = data["manifest"]
        parts = []
        scalars = [(k, v) for k, v in sorted(man.items())
                   if isinstance(v, (str, int, float, bool)) or v is None]
        if scalars:
            parts.append(md_table(["field", "value"], scalars))
        versions = man.get("versions") or man.get("dependencies") or {}
        if isinstance(versions, Mapping) and versions:
            parts += ["### Versions", md_table(["package", "version"], sorted(versions.items()))]
        stages = data["config"]["stages"]
        if stages:
            rows = [(k, (b or {}).get("plugin", "(core)"),
                     ", ".join(f"{o}={v}" for o, v in sorted(((b or {}).get("options")
                                                              or {}).items())) or "defaults")
                    for k, b in sorted(stages.items())]
            parts += ["### Stages and options", md_table(["stage", "plugin", "options"], rows)]
        models = [m["name"] if isinstance(m, Mapping) else str(m)
                  for m in data["config"]["models"]]
        if models:
            parts.append("Models: " + ", ".join(f"`{m}`" for m in models) + ".")
        plugins = man.get("plugins")
        if isinstance(plugins, list) and plugins and isinstance(plugins[0], Mapping):
            rows = [(p.get("name"), p.get("family"), p.get("version"), p.get("source"))
                    for p in plugins]
            parts += ["### Plugins", md_table(["name", "family", "version", "source"], rows)]
        elif isinstance(plugins, Mapping) and plugins:
            parts += ["### Plugins", md_table(["key", "value"],
                                              [(k, str(v)) for k, v in sorted(plugins.items())])]
        if data["input_hashes"]:
            parts += ["### Input files (BLAKE2b-256 of the bytes, first 16 hex digits; "
                      "full hashes in report.json)", md_table(["file", "blake2b"], [
                          (h["file"], h["blake2b"][:16]) for h in data["input_hashes"]])]
        return "\n\n".join(parts)
