"""Options shared by several commands: one spelling and one help text per concept.

Every command that takes a dataset takes it as its first argument (``DATA``); ``--data`` still
works as a hidden alias. Torch runs with ``--threads`` and ``--device``; results a script reads
come as one JSON document on stdout with ``--json``; cost limits are ``--cost-limit`` / ``-c``
and output files ``--out`` / ``-o``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from diam.errors import DiamError

DATA_HELP = "Dataset file (HDF5: a diam dataset or a DSRL file)."
THREADS_HELP = "Torch CPU threads. 1 is robust when anything else runs (these networks are small)."
DEVICE_HELP = "Torch device: auto (the GPU when present), cpu, cuda or cuda:N."
JSON_HELP = "Print the result as one JSON document on stdout (the human output is then off)."
TASK_HELP = "Task id or alias (see `diam tasks`)."


def data_argument() -> Any:
    return typer.Argument(None, help=DATA_HELP, metavar="DATA", show_default=False)


def data_alias() -> Any:
    return typer.Option(None, "--data", hidden=True, help="Same as the DATA argument.")


def threads_option(default: int = 1, help: str = THREADS_HELP) -> Any:
    # --torch-threads was collect's spelling: still accepted, not shown.
    return typer.Option(default, "--threads", help=help)


def torch_threads_alias() -> Any:
    return typer.Option(None, "--torch-threads", hidden=True, help="Same as --threads.")


def device_option(default: str = "auto") -> Any:
    return typer.Option(default, "--device", help=DEVICE_HELP)


def json_option() -> Any:
    return typer.Option(False, "--json", help=JSON_HELP)


def one_input(argument: Path | None, alias: Path | None, what: str = "dataset file") -> Path:
    """The DATA argument or its hidden ``--data`` alias: exactly one of them."""
    if argument is not None and alias is not None and Path(argument) != Path(alias):
        raise DiamError(f"give the {what} once (as DATA or --data, not both)")
    value = argument if argument is not None else alias
    if value is None:
        raise DiamError(f"give the {what} (DATA)")
    return Path(value)


def console(stderr: bool = False):
    """The rich console of command output: no markup and no highlighting, so paths, labels and cost
    names from files print as they are; not a terminal (a pipe, a log file), a fixed 200 columns
    so tables and lines do not wrap at 80."""
    import sys

    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    tty = hasattr(stream, "isatty") and stream.isatty()
    return Console(stderr=stderr, markup=False, highlight=False, width=None if tty else 200)


def print_json(payload: Any) -> None:
    """One JSON document on stdout (numpy numbers and paths as plain values)."""
    typer.echo(json.dumps(payload, indent=2, default=_plain))


def _plain(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    return str(value)
