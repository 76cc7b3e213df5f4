"""The ``diam`` command line: one module per command, each exposing ``register(app)``."""

from __future__ import annotations

import errno
import functools
import importlib
import os
import sys
import warnings

import typer

from diam import __version__
from diam.cli.help_imports import import_typer_rich_utils
from diam.errors import DiamError

import_typer_rich_utils()  # before anything formats help: see diam/cli/help_imports.py

app = typer.Typer(
    name="diam",
    help=(
        "Offline safe RL with DIAM trajectory reweighting.\n\n"
        "Pipeline: collect (online PPO-Lagrangian, logs every episode) -> weigh (DIAM or baseline "
        "trajectory weights) -> train (offline learner) -> eval (normalized reward and cost)."
    ),
    no_args_is_help=True,
    add_completion=True,  # --install-completion / --show-completion (bash, zsh, fish, PowerShell)
    pretty_exceptions_enable=False,
)

# Each module registers its commands; the order is the order in `diam --help`.
COMMAND_MODULES = ("demo", "tasks", "collect", "drive", "data", "weigh", "train", "eval", "plot", "bench")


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


def _one_line_errors(callback):
    """A DiamError becomes one ``error: ...`` line and exit code 1, however the command is invoked."""

    @functools.wraps(callback)
    def wrapper(*args, **kwargs):
        try:
            return callback(*args, **kwargs)
        except DiamError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None
        except OSError as exc:
            if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
                raise
            where = f" writing {exc.filename}" if exc.filename else ""
            typer.echo(f"error: no space left on the disk{where}; free some space and run the command again", err=True)
            raise typer.Exit(1) from None

    return wrapper


def _wrap_commands(typer_app: typer.Typer) -> None:
    for info in typer_app.registered_commands:
        info.callback = _one_line_errors(info.callback)
    for group in typer_app.registered_groups:
        _wrap_commands(group.typer_instance)


_wrap_commands(app)


def main() -> None:
    """Console entry point: user errors become one line on stderr and exit code 1."""
    from typer import Abort

    try:  # typer >= 0.20 carries its own copy of click
        from typer._click.exceptions import ClickException, NoArgsIsHelpError, UsageError
    except ImportError:  # pragma: no cover - older typer on click
        from click.exceptions import ClickException, NoArgsIsHelpError, UsageError

    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    warnings.filterwarnings("ignore")
    try:
        # Not standalone: click's usage errors (a missing option, '--steps 1e3') come here as
        # exceptions and print as one line, like every other user error, instead of a box.
        code = app(standalone_mode=False)
    except DiamError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(1)
    except NoArgsIsHelpError as exc:  # `diam` or `diam data` alone: the help, as before
        exc.show()
        sys.exit(2)
    except UsageError as exc:
        path = exc.ctx.command_path if exc.ctx is not None else "diam"
        typer.echo(f"error: {exc.format_message()} (see {path} --help)", err=True)
        sys.exit(1)
    except ClickException as exc:
        typer.echo(f"error: {exc.format_message()}", err=True)
        sys.exit(1)
    except (KeyboardInterrupt, Abort):
        typer.echo("interrupted", err=True)
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
