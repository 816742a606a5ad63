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
from granlab.core.errors import GranlabError, ThresholdError
from granlab.core.pipeline import STEPS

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
            from granlab.core.api import default_registry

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


def make_cli() -> click.Group:
    """A fresh ``granlab`` command group (core commands only; no global state)."""

    @click.group(context_settings={"help_option_names": ["-h", "--help"]})
    @click.version_option(__version__, "--version", prog_name="granlab",
                          message="%(prog)s %(version)s")
    @click.option("--debug", is_flag=True, help="Show the full traceback of an error.")
    def cli(debug: bool) -> None:
        """granlab: images of sheared photoelastic disks to granular rheology."""

    @cli.command("plugins")
    @click.option("--json", "as_json", is_flag=True, help="Print JSON on stdout.")
    @click.pass_context
    def plugins_cmd(ctx: click.Context, as_json: bool) -> None:
        """List every registered plugin: name, stage family, version, source."""
        from granlab.core.api import plugins

        rows = plugins(_state(ctx).registry())
        if as_json:
            click.echo(json.dumps(rows, indent=2))
        else:
            click.echo(_table(rows, ["family", "name", "version", "source", "description"]))

    @cli.command("walls")
    @click.option("--json", "as_json", is_flag=True, help="Print JSON on stdout.")
    def walls_cmd(as_json: bool) -> None:
        """The wall catalogue: features, particle counts, area between walls, phi.

        phi = N <pi d^2/4> / A, A the area between the inner wall's and this wall's
        outline polygons, for the paper's 50/50 mix of 9 and 11 mm disks.
        """
        from granlab.core.api import walls

        rows = walls()
        if as_json:
            click.echo(json.dumps(rows, indent=2))
        else:
            click.echo(_table(rows, ["name", "label", "position", "shape", "features",
                                     "particle_count", "area_between_m2", "phi", "target_phi"]))

    @cli.command("analyze")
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
        """Run the pipeline of CONFIG into a run directory."""
        from granlab.core.api import analyze
        from granlab.core.api import demo as run_demo

        if demo == bool(config):
            raise click.UsageError("give either CONFIG or --demo")
        if quick and not demo:
            raise click.UsageError("--quick only goes with --demo")
        registry = _state(ctx).registry()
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
                       "steps": status}
            if demo:
                summary["demo"] = run.manifest.get("demo", {})
            click.echo(json.dumps(summary, indent=2))
        else:
            click.echo(f"run directory: {run.dir}")
            for step, st in status.items():
                click.echo(f"  {step:<11} {st}")
        if demo:
            if truth is not None:
                click.echo(f"truth-table run: {truth.dir}", err=True)
            click.echo(f"demo wall time: {wall:.1f} s", err=True)

    @cli.command("report")
    @click.argument("run_dir", type=click.Path(exists=True, file_okay=False))
    @click.pass_context
    def report_cmd(ctx: click.Context, run_dir: str) -> None:
        """Re-render RUN_DIR/report/ from the stored results."""
        from granlab.core.api import report

        click.echo(str(report(run_dir, _state(ctx).registry())))

    @cli.command("check")
    @click.argument("run_dir", type=click.Path(exists=True, file_okay=False))
    @click.option("--thresholds", required=True, type=click.Path(exists=True, dir_okay=False),
                  help="YAML file of thresholds on report.json.")
    @click.option("--json", "as_json", is_flag=True, help="Print the checks as JSON.")
    def check_cmd(run_dir: str, thresholds: str, as_json: bool) -> None:
        """Check a run's report.json against thresholds (exit 3 on a miss)."""
        from granlab.core.api import check

        result = check(run_dir, thresholds)
        if as_json:
            click.echo(json.dumps(result, indent=2, default=str))
            return
        import granlab.core.check as checks

        fmt = getattr(checks, "format_results", None)
        if fmt is not None and isinstance(result, list):
            click.echo(fmt(result))
        click.echo(f"all {len(result) if isinstance(result, list) else ''} thresholds met"
                   .replace("all  ", "all "))

    return cli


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
    if not set(args) & {"--version", "walls"}:
        try:  # plugin commands need the registry up front
            state.registry().commands(cli)
        except GranlabError as exc:
            state = State(error=exc)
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
