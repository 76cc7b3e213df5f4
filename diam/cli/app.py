"""The ``diam`` command line: one module per command, each exposing ``register(app)``."""

from __future__ import annotations

import importlib
import os
import sys
import warnings

import typer

from diam import __version__
from diam.errors import DiamError

app = typer.Typer(
    name="diam",
    help=(
        "Offline safe RL with DIAM trajectory reweighting.\n\n"
        "Pipeline: collect (online PPO-Lagrangian, logs every episode) -> weigh (DIAM or baseline "
        "trajectory weights) -> train (offline learner) -> eval (normalized reward and cost)."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Each module registers its commands; the order is the order in `diam --help`.
COMMAND_MODULES = ("demo", "tasks", "collect", "data", "weigh", "train", "eval", "bench")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"diam {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """Offline safe RL with DIAM trajectory reweighting."""


for _name in COMMAND_MODULES:
    try:
        _module = importlib.import_module(f"diam.cli.{_name}")
    except ModuleNotFoundError as exc:
        if exc.name != f"diam.cli.{_name}":
            raise
        continue
    _module.register(app)


def main() -> None:
    """Console entry point: user errors become one line on stderr and exit code 1."""
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    warnings.filterwarnings("ignore")
    try:
        app()
    except DiamError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(1)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
