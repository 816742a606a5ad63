"""Generate the reference parts of the docs from the code.

- ``docs/cli.md``: every core ``granlab`` command's help, from the click commands;
- ``docs/plugins.md``: the hook reference section, from ``granlab.core.hookspecs``;
- ``docs/configuration.md``: the config reference, from the ``Options`` models of the
  built-in plugins and of the core option blocks.

Run ``python docs/gen_cli_docs.py`` after changing a command, a hook or an option;
``--check`` exits 1 when a file is stale (``tests/core/test_docs.py`` does the same).
"""

from __future__ import annotations

import inspect
import sys
from pathlib import Path

import click

DOCS = Path(__file__).resolve().parent
BEGIN = "<!-- BEGIN GENERATED: hook reference (python docs/gen_cli_docs.py) -->"
END = "<!-- END GENERATED: hook reference -->"
WIDTH = 96


# -- cli.md --------------------------------------------------------------------------
def _help(cmd: click.Command, name: str, parent: click.Context | None) -> str:
    settings = {} if parent is not None else dict(cmd.context_settings)
    ctx = click.Context(cmd, info_name=name, parent=parent, terminal_width=WIDTH,
                        max_content_width=WIDTH, **settings)
    return cmd.get_help(ctx)


def cli_markdown() -> str:
    import granlab.cli_group
    from granlab.cli import make_cli

    granlab.cli_group.third_party_plugins = lambda: []  # the page must not depend on them
    cli = make_cli()
    root = click.Context(cli, info_name="granlab", terminal_width=WIDTH, max_content_width=WIDTH,
                         **cli.context_settings)
    out = [
        "# Command-line reference",
        "",
        "Generated from the click commands by `python docs/gen_cli_docs.py`; do not edit.",
        "",
        "Exit codes: `0` success, `1` a granlab error (one line `Error: ...` on stderr; "
        "`granlab --debug ...` prints the traceback), `2` a usage error, `3` "
        "`granlab check` missed a threshold.",
        "Plugins may add commands (hook `register_commands`, e.g. `granlab synth` from the "
        "digital twin); `granlab --help` lists those installed.",
        "",
        "## granlab",
        "",
        "```text",
        _help(cli, "granlab", None),
        "```",
    ]
    for name in sorted(cli.commands):  # the core commands (plugins document their own)
        cmd = cli.commands[name]
        out += ["", f"## granlab {name}", "", "```text", _help(cmd, name, root), "```"]
    return "\n".join(out) + "\n"


# -- plugins.md hook reference ----------------------------------------------------------
def hook_reference() -> str:
    from granlab.core import hookspecs

    lines = [BEGIN, "", "## Hook reference", "",
             "Generated from `granlab/core/hookspecs.py`.", ""]
    for name, fn in inspect.getmembers(hookspecs, inspect.isfunction):
        if not hasattr(fn, "granlab_spec"):
            continue
        sig = str(inspect.signature(fn)).replace("'", "")
        doc = inspect.cleandoc(fn.__doc__ or "")
        family = hookspecs.REGISTRATION_HOOKS.get(name)
        lines += [f"### `{name}{sig}`", ""]
        if family:
            lines += [f"Stage family: `{family}`.", ""]
        opts = fn.granlab_spec.get("firstresult") if isinstance(fn.granlab_spec, dict) else None
        if opts:
            lines += ["The first plugin that returns a value wins (`firstresult`).", ""]
        lines += [doc, ""]
    lines.append(END)
    return "\n".join(lines)


def plugins_markdown(current: str) -> str:
    if BEGIN in current and END in current:
        head, rest = current.split(BEGIN, 1)
        tail = rest.split(END, 1)[1]
        return head + hook_reference() + tail
    return current.rstrip("\n") + "\n\n" + hook_reference() + "\n"


# -- configuration.md ------------------------------------------------------------------
def _options_table(model) -> list[str]:
    from granlab.core.options import describe_options

    rows = describe_options(model)
    if not rows:
        return ["(no options)", ""]
    out = ["| option | type | default | unit | description |", "|---|---|---|---|---|"]
    for r in rows:
        desc = " ".join(str(r["description"]).split()).replace("|", "\\|")
        default = repr(r["default"]).replace("|", "\\|")
        typ = str(r["type"]).replace("|", "\\|")
        out.append(f"| `{r['name']}` | {typ} | `{default}` | {r['unit']} | {desc} |")
    return out + [""]


def configuration_markdown() -> str:
    from granlab.core.engine.config import (
        FRAME_STEP_BLOCKS,
        OPTION_BLOCKS,
        PLUGIN_BLOCKS,
        RUN_KEYS,
        option_model,
    )
    from granlab.core.engine.registry import Registry, make_plugin_manager

    reg = Registry(make_plugin_manager(load_entry_points=False))
    out = [
        "# Configuration reference",
        "",
        "Generated from the `Options` models of the built-in plugins and the core by",
        "`python docs/gen_cli_docs.py`; do not edit. Third-party plugins document their",
        "own options the same way (`granlab plugins` lists what is installed).",
        "",
        "A pipeline config is YAML with four top-level keys:",
        "",
        "```yaml",
        "experiments:                 # required: name + path of an experiment directory",
        "  - {name: smooth, path: data/smooth}",
        "stages:                      # optional blocks; a block left out = built-in default",
        "  detector: {plugin: hough, options: {}}",
        "  kinematics: {options: {}}",
        "models: [nonlocal-kk, local] # rheology models to fit (default: every registered)",
        "run: {chunk_size: 8, skip_bad_frames: false, figures: true}",
        "```",
        "",
        "Paths of experiments are relative to the config file. Names of experiments use",
        "letters, digits, `.`, `_`, `-` (they become folder names inside the run directory).",
        "Every error names the YAML path of the offending field, e.g.",
        "`stages.detector.options.min_radius: unknown option (known options: ...)`.",
        "",
        "## `run:`",
        "",
        "| key | type | default | description |",
        "|---|---|---|---|",
        f"| `chunk_size` | {RUN_KEYS['chunk_size'].__name__} | `8` | most frames per unit "
        "of per-frame work (and per resumable cache chunk): a stage's frames are cut into "
        "the fewest such chunks, equal to within one frame (10 frames: 5 + 5); with W "
        "workers into at least W chunks, except for a warm-starting force solver |",
        f"| `skip_bad_frames` | {RUN_KEYS['skip_bad_frames'].__name__} | `false` | an "
        "undecodable or invalid frame is listed in `manifest.json` (`bad_frames`) and "
        "skipped, instead of stopping the run |",
        f"| `figures` | {RUN_KEYS['figures'].__name__} | `true` | write each step's "
        "figures (PNG) into `RUN_DIR/experiments/<name>/figures/` and "
        "`RUN_DIR/models/figures/` |",
        "",
        "## `frame_step` (per-frame blocks)",
        "",
        "The blocks " + ", ".join(f"`stages.{k}`" for k in FRAME_STEP_BLOCKS)
        + " also take `frame_step: N` (default 1): the stage processes every N-th frame "
        "only. Tracking needs every frame; the force solve and the fluctuation statistics "
        "want decorrelated frames (the paper solves 2000 frames of 10^4). The coarse-grainer "
        "averages over the frames that have solved contacts.",
        "",
    ]
    for key, (family, default) in PLUGIN_BLOCKS.items():
        out += [f"## `stages.{key}`", "", f"Stage family `{family}`; default plugin "
                f"`{default}`. Registered built-ins: "
                + ", ".join(f"`{n}`" for n in reg.names(family)) + ".", ""]
        for name in reg.names(family):
            cls = reg.get(family, name)
            out += [f"### `{key}: {{plugin: {name}}}` (version {cls.version})", "",
                    " ".join((cls.description or "").split()), ""]
            out += _options_table(cls.Options)
    for key in OPTION_BLOCKS:
        model = option_model(key)
        out += [f"## `stages.{key}`", "", f"Core options (`{model.__module__}."
                f"{model.__qualname__}`), no plugin.", ""]
        out += _options_table(model)
    out += ["## `models:`", "", "A list of rheology model names, or `{name, options}` "
            "mappings. Registered built-ins:", ""]
    for name in reg.names("rheology_model"):
        cls = reg.get("rheology_model", name)
        params = ", ".join(f"`{p.name}` [{p.lower}, {p.upper}] {p.unit}".rstrip()
                           for p in cls.parameters)
        out += [f"### `{name}` (version {cls.version})", "",
                " ".join((cls.description or "").split()), "",
                f"Parameters: {params or 'none'}.", ""]
        out += _options_table(cls.Options)
    return "\n".join(out).rstrip() + "\n"


# -- driver ------------------------------------------------------------------------------
def generated() -> dict[Path, str]:
    plugins = DOCS / "plugins.md"
    current = plugins.read_text() if plugins.exists() else "# Writing plugins\n"
    return {
        DOCS / "cli.md": cli_markdown(),
        plugins: plugins_markdown(current),
        DOCS / "configuration.md": configuration_markdown(),
    }


def main(argv: list[str]) -> int:
    stale = []
    for path, text in generated().items():
        if not path.exists() or path.read_text() != text:
            stale.append(path.name)
            if "--check" not in argv:
                path.write_text(text)
    if "--check" in argv and stale:
        print(f"stale: {', '.join(stale)}; run python docs/gen_cli_docs.py", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
