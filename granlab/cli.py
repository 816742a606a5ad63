"""The ``granlab`` command line.

Exit codes: 0 success, 1 a granlab error (one line ``Error: ...`` on stderr; add
``--debug`` for the traceback), 2 a usage error, 3 ``granlab check`` missed a
threshold. Plugins add commands through the ``register_commands`` hook.
"""

from __future__ import annotations

import json
import signal
import sys
import traceback
from collections.abc import Callable, Sequence
from typing import Any

import click

from granlab import __version__
from granlab.cli_group import LazyGroup
from granlab.core.errors import GranlabError, ThresholdError

#: the steps of ``granlab.core.engine.pipeline.STEPS``, here so that ``--help`` need not import
#: the pipeline (pandas, ...); tests/core/test_cli_help.py keeps the two equal
STEPS = ("detection", "tracking", "kinematics", "forces", "stress", "rheology", "slip", "report")

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_THRESHOLD = 0, 1, 2, 3


class State:
    """What commands share: how to get the registry (built lazily, once)."""

    def __init__(self, registry_factory: Callable[[], Any] | None = None,
                 registry: Any = None, error: BaseException | None = None) -> None:
        self._factory = registry_factory
        self._registry = registry
        self._error = error

    def registry(self) -> Any:
        if self._error is not None:
            raise self._error
        if self._registry is None:
            from granlab.core.engine.api import default_registry

            self._registry = (self._factory or default_registry)()
        return self._registry


def _state(ctx: click.Context) -> State:
    obj = ctx.find_object(State)
    if obj is None:
        obj = ctx.ensure_object(State)
    return obj


def _table(rows: list[dict], cols: Sequence[str]) -> str:
    cells = [[str(r.get(c, "")) if r.get(c) is not None else "" for c in cols] for r in rows]
    widths = [max([len(c)] + [len(row[k]) for row in cells]) for k, c in enumerate(cols)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(cols, widths)).rstrip()]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths)).rstrip() for row in cells]
    return "\n".join(lines)


def _load_plugin_commands(group: click.Group) -> None:
    """Add the plugins' commands to ``group`` (imports the plugins)."""
    ctx = click.get_current_context(silent=True)
    state = ctx.find_object(State) if ctx is not None else None
    (state or State()).registry().commands(group)


WALLS_NOTE = """\
phi is the area fraction of particle_count disks (the paper's 50/50 mix of 9 and 11 mm)
in the area between the inner wall's and this wall's outline: phi = N <pi d^2/4> / A.
target_phi is the packing density the paper states for every wall (0.65); the paper's
particle counts give phi of about 0.77 by this plain definition, so the two differ by
the definition of the area, not by a mistake in the counts. Wall names: the paper's
labels (S.I., S.O., L.I., L.O.) are accepted wherever a wall name is asked for."""


def make_cli() -> click.Group:
    """A fresh ``granlab`` command group (core commands; plugin commands on first need)."""

    @click.group(cls=LazyGroup, load_plugins=_load_plugin_commands,
                 context_settings={"help_option_names": ["-h", "--help"]})
    @click.version_option(__version__, "--version", prog_name="granlab",
                          message="%(prog)s %(version)s")
    @click.option("--debug", is_flag=True, help="Show the full traceback of an error.")
    def cli(debug: bool) -> None:
        """granlab: images of sheared photoelastic disks to granular rheology.

        Start with the demo (a synthetic six-wall experiment, from images to a report
        that compares the rheology models): see the examples below and docs/tutorial.md.
        """

    @cli.command("plugins")
    @click.option("--json", "as_json", is_flag=True, help="Print JSON on stdout.")
    @click.pass_context
    def plugins_cmd(ctx: click.Context, as_json: bool) -> None:
        """List every registered plugin: name, stage family, version, source."""
        from granlab.core.engine.api import plugins

        rows = plugins(_state(ctx).registry())
        if as_json:
            click.echo(json.dumps(rows, indent=2))
        else:
            click.echo(_table(rows, ["family", "name", "version", "source", "description"]))

    @cli.command("walls", epilog=WALLS_NOTE)
    @click.option("--json", "as_json", is_flag=True, help="Print JSON on stdout.")
    def walls_cmd(as_json: bool) -> None:
        """The wall catalogue: features, particle counts, area between walls, phi.

        phi (computed from the geometry) and target_phi (the paper's stated value)
        are explained below the table.
        """
        from granlab.core.engine.api import walls

        rows = walls()
        if as_json:
            click.echo(json.dumps(rows, indent=2))
        else:
            click.echo(_table(rows, ["name", "label", "position", "shape", "features",
                                     "particle_count", "area_between_m2", "phi", "target_phi"]))
            click.echo("\n" + WALLS_NOTE)

    @cli.command("analyze", epilog=ANALYZE_EXAMPLES)
    @click.argument("config", required=False, type=click.Path(dir_okay=False))
    @click.option("--out", "out", type=click.Path(file_okay=False),
                  help="Run directory (default: ./runs/<config name>).")
    @click.option("--until", type=click.Choice(STEPS), default="report", show_default=True,
                  help="Last step to run.")
    @click.option("--executor", type=click.Choice(["serial", "processes", "dask"]),
                  default=None,
                  help="Where per-frame work runs [default: serial; processes with --demo].")
    @click.option("--workers", type=click.IntRange(min=1), help="Workers (default: CPUs).")
    @click.option("--scheduler", metavar="ADDRESS",
                  help="Join an existing dask scheduler (implies --executor dask).")
    @click.option("--json", "as_json", is_flag=True,
                  help="Print a JSON summary on stdout (progress stays on stderr).")
    @click.option("--demo", is_flag=True,
                  help="Analyze the digital-twin demo (no CONFIG): from images into --out "
                       "(default ./demo-run), from the truth tables into OUT/truth-run, and "
                       "compare the two in the report; prints the wall time.")
    @click.option("--quick", is_flag=True, help="With --demo: the reduced (CI) demo.")
    @click.option("--verify", is_flag=True,
                  help="Hash every input file again (ignore the run's hash cache).")
    @click.pass_context
    def analyze_cmd(ctx: click.Context, config: str | None, out: str | None, until: str,
                    executor: str | None, workers: int | None, scheduler: str | None, as_json: bool,
                    demo: bool, quick: bool, verify: bool) -> None:
        """Run the pipeline of CONFIG (a pipeline YAML file) into a run directory.

        CONFIG lists the experiments and the plugin and options of every stage
        (docs/configuration.md); --demo needs no CONFIG. A run directory that holds
        an earlier run is resumed: unchanged steps are reused.
        """
        _check_analyze_usage(config, demo, quick)
        from granlab.core.engine.announce import phase

        with phase("loading the plugins", enabled=True, quiet=True):  # seconds of imports
            registry = _state(ctx).registry()
        from granlab.core.engine.api import analyze
        from granlab.core.engine.api import demo as run_demo

        if executor is None:
            executor = "processes" if demo and not scheduler else "serial"
        kw = {"executor": executor, "workers": workers, "scheduler": scheduler,
              "progress": True, "verify": verify}
        if demo:
            run, truth, wall = run_demo(registry, quick=quick, out=out, until=until, **kw)
        else:
            run = analyze(config, out, until=until, registry=registry, **kw)
        status = run.step_status()
        if as_json:
            summary = {"run_dir": str(run.dir), "status": run.manifest.get("status"),
                       "steps": status, "notes": run.step_notes()}
            if demo:
                summary["demo"] = run.manifest.get("demo", {})
            click.echo(json.dumps(summary, indent=2))
        else:
            click.echo(f"run directory: {run.dir}")
            notes = run.step_notes()
            for step, st in status.items():
                click.echo(f"  {step:<11} {st}")
                for note in notes.get(step, []):
                    click.echo(f"  {'':<11}   {note}")
        if demo:
            if truth is not None:
                click.echo(f"truth-table run: {truth.dir}", err=True)
            click.echo(f"demo wall time: {wall:.1f} s", err=True)
        from granlab.core.engine.announce import closing_block

        click.echo(closing_block(run.dir), err=True)

    @cli.command("report")
    @click.argument("run_dir", type=click.Path(exists=True, file_okay=False))
    @click.pass_context
    def report_cmd(ctx: click.Context, run_dir: str) -> None:
        """Re-render RUN_DIR/report/ from the stored results."""
        from granlab.core.engine.announce import closing_block
        from granlab.core.engine.api import report

        out = report(run_dir, _state(ctx).registry())
        click.echo(str(out))
        click.echo(closing_block(out.parent), err=True)

    @cli.command("check", epilog=CHECK_EXAMPLES)
    @click.argument("run_dir", type=click.Path(exists=True, file_okay=False))
    @click.option("--thresholds", required=True, type=click.Path(exists=True, dir_okay=False),
                  help="YAML file of thresholds on report.json.")
    @click.option("--json", "as_json", is_flag=True, help="Print the checks as JSON.")
    def check_cmd(run_dir: str, thresholds: str, as_json: bool) -> None:
        """Check a run's report.json against thresholds (exit 3 on a miss).

        Prints every check (ok or MISS); with --json the same as a JSON list, also
        when a threshold is missed.
        """
        from granlab.core.engine.api import check
        from granlab.core.engine.check import format_results

        try:
            result = check(run_dir, thresholds)
        except ThresholdError as exc:
            results = getattr(exc, "results", None)
            if results is not None:
                click.echo(json.dumps(results, indent=2, default=str) if as_json
                           else format_results(results))
            raise
        if as_json:
            click.echo(json.dumps(result, indent=2, default=str))
            return
        click.echo(format_results(result))
        click.echo(f"all {len(result)} thresholds met")

    @cli.command("combine", epilog=COMBINE_EXAMPLES)
    @click.argument("run_dirs", nargs=-1, required=True,
                    type=click.Path(exists=True, file_okay=False))
    @click.option("-e", "--experiment", "experiments", multiple=True,
                  help="Experiment to take from each run (repeatable; default: all).")
    @click.option("--out", required=True, type=click.Path(file_okay=False),
                  help="Folder for the combined tables and combined.json.")
    @click.option("--weights", type=click.Choice(["equal", "random-effects"]),
                  default="equal", show_default=True, help="How the runs are weighted.")
    @click.option("--json", "as_json", is_flag=True, help="Print combined.json on stdout.")
    def combine_cmd(run_dirs: tuple[str, ...], experiments: tuple[str, ...], out: str,
                    weights: str, as_json: bool) -> None:
        """Ensemble profiles of several runs of one wall, between-run variance included.

        Each run's errors hold the noise of its own frames (given its packing); the
        combined *_sem hold the scatter between the runs as well (docs/uncertainties.md).
        """
        from granlab.core.engine.combine import combine_runs

        res = combine_runs(run_dirs, experiments or None, out, weights)
        if as_json:
            doc = {k: v for k, v in res.items() if k != "tables"}
            click.echo(json.dumps({**doc, "tables": sorted(res["tables"])}, indent=1))
            return
        rows = [{"scalar": k, "value": f"{v['value']:.4g}", "sem": f"{v['sem']:.2g}",
                 "sem_within": f"{v['sem_within']:.2g}",
                 "between_sd": f"{v['between_sd']:.2g}", "runs": str(v["n_runs"])}
                for k, v in res["scalars"].items()]
        click.echo(f"wall {res['wall']}: {len(res['sources'])} runs, {res['method']}")
        if rows:
            click.echo(_table(rows, ["scalar", "value", "sem", "sem_within", "between_sd",
                                     "runs"]))
        click.echo(f"tables ({', '.join(res['tables'])}) in {out}")

    cli.freeze_core()
    return cli


ANALYZE_EXAMPLES = """\b
Examples:
  granlab analyze --demo --quick --out demo-quick    # reduced demo (3 walls)
  granlab analyze --demo --out demo-run              # full six-wall demo
  granlab analyze pipeline.yaml --out runs/mine
  granlab analyze pipeline.yaml --out runs/mine --until kinematics
  granlab analyze pipeline.yaml --executor processes --workers 4 --json"""

COMBINE_EXAMPLES = """\b
Examples:
  granlab combine runs/si-1 runs/si-2 runs/si-3 --out runs/si-ensemble
  granlab combine runs/campaign -e SI-a -e SI-b --out runs/si-ensemble --json"""

CHECK_EXAMPLES = """\b
Examples:
  granlab check demo-quick --thresholds .ci/thresholds.yaml   # CI gate of the quick demo
  granlab check demo-quick --thresholds .ci/thresholds.yaml --json"""


def _check_analyze_usage(config: str | None, demo: bool, quick: bool) -> None:
    """One message per mistake in the CONFIG / --demo / --quick combination."""
    if config and demo:
        raise click.UsageError(f"give CONFIG ({config}) or --demo, not both")
    if quick and not demo:
        raise click.UsageError("--quick selects the reduced demo: use it with --demo "
                               "(granlab analyze --demo --quick)")
    if not config and not demo:
        raise click.UsageError("missing CONFIG (a pipeline YAML file, see "
                               "docs/configuration.md), or --demo for the demo")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


class Terminated(SystemExit):
    """SIGTERM as an exception, so a run records its state before it ends."""


def _on_sigterm(signum: int, frame: Any) -> None:
    raise Terminated(128 + signum)


def main(argv: Sequence[str] | None = None,
         registry_factory: Callable[[], Any] | None = None) -> int:
    """Entry point of the console script; returns the exit code (also for tests)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if argv is None:  # the console script: SIGTERM unwinds (manifest says "failed")
        signal.signal(signal.SIGTERM, _on_sigterm)
    debug = "--debug" in args
    cli = make_cli()
    state = State(registry_factory)
    try:
        rv = cli.main(args, prog_name="granlab", standalone_mode=False, obj=state)
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.ClickException as exc:
        exc.show()
        return exc.exit_code
    except click.exceptions.Abort:
        click.echo("Aborted!", err=True)
        return EXIT_ERROR
    except Terminated as exc:
        click.echo("Error: terminated by SIGTERM", err=True)
        return int(exc.code)
    except GranlabError as exc:
        if debug:
            traceback.print_exc()
        click.echo(f"Error: {_one_line(exc)}", err=True)
        return EXIT_THRESHOLD if isinstance(exc, ThresholdError) else EXIT_ERROR
    except Exception as exc:  # noqa: BLE001 - a bug: say so on one line
        if debug:
            traceback.print_exc()
        click.echo(f"Error: unexpected {type(exc).__name__}: {_one_line(exc)} "
                   "(run with --debug for the traceback)", err=True)
        return EXIT_ERROR
    return rv if isinstance(rv, int) else EXIT_OK


def run() -> None:
    sys.exit(main())


if __name__ == "__main__":
    run()
