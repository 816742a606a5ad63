"""The ``granlab`` command group: help without importing a plugin.

Plugins add commands through the ``register_commands`` hook, and importing the
plugins costs seconds (numpy, pandas, numba, opencv ...). ``granlab --help`` should
not pay that, so the group knows the commands of the *built-in* plugins by name and
summary (:data:`BUILTIN_PLUGIN_COMMANDS`; ``tests/core/test_cli_help.py`` checks the
table against what the plugins register) and loads the plugins only when a command
that is not a core one is asked for, or when ``granlab COMMAND --help`` needs it.
"""

from __future__ import annotations

import importlib.metadata as md
from collections.abc import Callable
from typing import Any

import click

#: command name -> its one-line summary, for the commands the built-in plugins add
BUILTIN_PLUGIN_COMMANDS: dict[str, str] = {
    "calibrate": "Fit f_sigma and the G2-to-force constant per disk size from known loads.",
    "calibrate-camera": ("Calibrate the camera lens from checkerboard (or ChArUco) images "
                         "in FOLDER."),
    "flat-from-disks": ("Fit a flat field to the brightness of the disks (no flat image "
                        "needed)."),
    "register-channels": ("Measure the fringe channel's shift and scale against the "
                          "particle channel."),
    "synth": "Generate a synthetic annular-shear experiment with complete ground truth.",
}

ENTRY_POINT_GROUP = "granlab"

EXAMPLES = """\
Examples:

  granlab analyze --demo --quick --out demo-quick   # reduced demo, a few minutes
  granlab analyze --demo --out demo-run             # the six-wall demo, see docs/tutorial.md
  granlab analyze pipeline.yaml --out runs/mine     # your own experiments
  granlab analyze pipeline.yaml --until kinematics  # stop after the velocity profiles
  granlab walls                                     # the wall catalogue (S.I., S.O., ...)
  granlab check demo-quick --thresholds .ci/thresholds.yaml
  granlab COMMAND --help                            # options of one command
"""


def third_party_plugins() -> list[str]:
    """Names of installed distributions that register granlab plugins (not imported)."""
    try:
        eps = md.entry_points(group=ENTRY_POINT_GROUP)
    except Exception:  # noqa: BLE001 - a broken metadata file must not break --help
        return []
    names = set()
    for ep in eps:
        dist = getattr(ep, "dist", None)
        names.add(getattr(dist, "name", None) or ep.name)
    return sorted(names)


class LazyGroup(click.Group):
    """A group whose plugin commands are added on first need.

    ``load_plugins`` is called with the group; it registers the plugin commands
    (``Registry.commands``). It is called at most once.
    """

    def __init__(self, *args: Any, load_plugins: Callable[[click.Group], None] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._load_plugins = load_plugins
        self._core = set()
        self._loaded = load_plugins is None

    def freeze_core(self) -> None:
        """Mark the commands defined so far as core commands (need no plugin)."""
        self._core = set(self.commands)

    def load(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        assert self._load_plugins is not None
        self._load_plugins(self)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in self._core:
            self.load()
        return self.commands.get(cmd_name)

    def list_commands(self, ctx: click.Context) -> list[str]:
        names = set(self.commands)
        if not self._loaded:
            names |= set(BUILTIN_PLUGIN_COMMANDS)
        return sorted(names)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """Every command with its full summary (no truncation), plugins not imported."""
        rows = []
        for name in self.list_commands(ctx):
            cmd = self.commands.get(name)
            if cmd is None:
                rows.append((name, BUILTIN_PLUGIN_COMMANDS[name]))
            elif not cmd.hidden:
                rows.append((name, summary(cmd)))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)
        extra = [] if self._loaded else third_party_plugins()
        if extra:
            formatter.write_paragraph()
            formatter.write_text("Installed plugin distributions (may add commands; "
                                 f"`granlab plugins` lists them): {', '.join(extra)}")

    def format_epilog(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        formatter.write_paragraph()
        for line in EXAMPLES.splitlines():
            formatter.write(f"  {line}\n" if line else "\n")


def summary(cmd: click.Command) -> str:
    """The first paragraph of a command's help, unwrapped and never cut."""
    if cmd.short_help:
        return cmd.short_help
    text = (cmd.help or "").strip().split("\n\n")[0]
    return " ".join(text.split())
