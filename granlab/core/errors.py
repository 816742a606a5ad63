"""One error hierarchy for granlab.

Every error raised on purpose by granlab derives from :class:`GranlabError` and
carries structured, picklable fields (``stage``, ``plugin``, ``frame``,
``path``, ``field`` …) so that an error raised in a worker process or on a dask
worker arrives intact, and the CLI can print one precise line.
"""

from __future__ import annotations

from typing import Any


class GranlabError(Exception):
    """Root of every granlab error.

    Parameters
    ----------
    message
        Human-readable description (one line).
    **fields
        Structured context: ``stage``, ``plugin``, ``frame``, ``path`` (a file),
        ``field`` (a YAML path or table column), ``table`` …  ``None`` values are
        dropped.
    """

    def __init__(self, message: str, **fields: Any) -> None:
        self.message = message
        self.fields = {k: v for k, v in fields.items() if v is not None}
        super().__init__(message)

    def __getattr__(self, name: str) -> Any:
        fields = self.__dict__.get("fields", {})
        if name in fields:
            return fields[name]
        if name in {"stage", "plugin", "frame", "path", "field", "table", "column"}:
            return None
        raise AttributeError(name)

    def __reduce__(self):  # picklable across processes
        return (_rebuild, (type(self), self.message, self.fields))

    def __str__(self) -> str:
        # a field the message already names (a path in "file not found: X") is not repeated
        ctx = ", ".join(f"{k}={v}" for k, v in self.fields.items()
                        if k != "hint" and not _named(v, self.message))
        text = f"{self.message} ({ctx})" if ctx else self.message
        if "hint" in self.fields:
            text += f"; {self.fields['hint']}"
        return text


def _named(value: Any, message: str) -> bool:
    """True when ``message`` already contains the text ``value`` (a path, a name)."""
    return isinstance(value, str) and len(value) > 2 and value in message


def _rebuild(cls: type[GranlabError], message: str, fields: dict[str, Any]) -> GranlabError:
    return cls(message, **fields)


class ConfigError(GranlabError):
    """Invalid configuration: a YAML field, an option, an experiment description."""


class PluginError(GranlabError):
    """A plugin that cannot be found, loaded, or does not honour its interface."""


class StageError(GranlabError):
    """A stage failed while running (not a bad input: a bug or an impossible state)."""


class DataError(GranlabError):
    """Bad input data: an undecodable frame, a table with a wrong column, NaN …"""


class RunLockedError(GranlabError):
    """The run directory is in use by another ``granlab analyze``."""


class ThresholdError(GranlabError):
    """``granlab check``: a run missed one of its thresholds."""
