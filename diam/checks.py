"""Value checks shared by every layer: the one home of each rule and its one-line message.

Only the standard library and ``diam.errors`` are imported, so the datasets, the learners, the
pipeline settings and the CLI can all call these without importing each other. Each function
returns the value in its checked, normalized form or raises :class:`DiamError`.
"""

from __future__ import annotations

import math
import os
import tempfile
from numbers import Integral
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from diam.errors import DiamError


def _items(value: Any) -> list[Any]:
    """'20,5' / 20 / [20, '5,5'] / a numpy array -> a flat list of items (strings split on commas)."""
    if value is None:
        return []
    if isinstance(value, str):
        return [p.strip() for p in value.split(",") if p.strip()]
    if hasattr(value, "tolist") and not isinstance(value, (int, float)):
        value = value.tolist()  # numpy arrays and scalars
    if isinstance(value, (list, tuple)):
        return [x for v in value for x in _items(v)]
    return [value]


def numbers(value: Any, what: str, kind: Callable[[Any], Any] = float) -> list:
    """Parse numbers from a string, a number or a list of either; a bad item names itself."""
    out = []
    for item in _items(value):
        if kind is int and isinstance(item, float) and item.is_integer():
            item = int(item)
        if kind is int and isinstance(item, (float, bool)):
            raise DiamError(f"{what} '{item}' is not an integer")
        try:
            out.append(kind(item))
        except (TypeError, ValueError):
            noun = "an integer" if kind is int else "a number"
            raise DiamError(f"{what} '{item}' is not {noun}") from None
    return out


def finite_float(value: Any, what: str, low: float | None = None, high: float | None = None,
                 low_open: bool = True, high_open: bool = False) -> float:
    """A finite number, optionally in a range (by default ``low < x <= high``)."""
    span = ""
    if low is not None and high is not None:
        span = f" in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    elif low is not None:
        span = f" {'>' if low_open else '>='} {low:g}"
    elif high is not None:
        span = f" {'<' if high_open else '<='} {high:g}"
    try:
        if isinstance(value, bool):
            raise TypeError
        x = float(value)
    except (TypeError, ValueError):
        raise DiamError(f"{what} must be a finite number{span}, got {value!r}") from None
    if (not math.isfinite(x) or (low is not None and (x <= low if low_open else x < low))
            or (high is not None and (x >= high if high_open else x > high))):
        raise DiamError(f"{what} must be a finite number{span}, got {x:g}")
    return x


def integer(value: Any, what: str, minimum: int | None = None, maximum: int | None = None) -> int:
    """An integer (not a bool, not 2.5) within ``[minimum, maximum]``."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise DiamError(f"{what} must be an integer, got {value!r}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise DiamError(f"{what} must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise DiamError(f"{what} must be <= {maximum}, got {value}")
    return value


def positive_int(value: Any, what: str) -> int:
    return integer(value, what, minimum=1)


# numpy's seeding takes 32-bit seeds; torch and gymnasium take at least that.
MAX_SEED = 2**32 - 1


def seed(value: Any, what: str = "--seed") -> int:
    return integer(value, what, minimum=0, maximum=MAX_SEED)


def cost_limits(value: Any, n_costs: int | None = None, what: str = "cost limit",
                cost_names: Sequence[str] | None = None, broadcast: bool = True) -> tuple[float, ...]:
    """'20' or '20,5,5', a number or a sequence -> one finite limit > 0 per constraint.

    With ``n_costs`` (or ``cost_names``) a single limit is broadcast to every constraint (unless
    ``broadcast`` is False); any other count must match.
    """
    limits = [finite_float(x, what, 0.0) for x in numbers(value, what)]
    if not limits:
        raise DiamError(f"give at least one {what}")
    if cost_names is not None:
        n_costs = len(cost_names)
    if n_costs is not None:
        if broadcast and len(limits) == 1 and n_costs > 1:
            limits = limits * n_costs
        if len(limits) != n_costs:
            names = f" ({', '.join(cost_names)})" if cost_names else ""
            raise DiamError(f"got {len(limits)} cost limits for {n_costs} constraints{names}")
    return tuple(limits)


def pid_gains(value: Any, what: str = "--pid") -> tuple[float, float, float]:
    """Three PID gains Kp, Ki, Kd of a Lagrange multiplier update, each finite and >= 0."""
    gains = numbers(value, what)
    if len(gains) != 3:
        raise DiamError(f"{what} must be three gains Kp,Ki,Kd, got {len(gains)} value(s)")
    return tuple(finite_float(g, f"{what} {name}", low=0.0, low_open=False)  # type: ignore[return-value]
                 for g, name in zip(gains, ("Kp", "Ki", "Kd")))


# Training precisions (diam.algos.common.precision runs them; here so a check needs no torch).
PRECISIONS = ("fp32", "bf16")


LINEAR_SCHEDULE_PREFIX = "lin_"


def is_names(value: Any) -> bool:
    """Whether ``value`` is a list of strings (cost names and job names as files store them)."""
    return isinstance(value, list) and all(isinstance(x, str) for x in value)

# The largest learning rate a float32 network can take: Adam's first step is the rate / (1 - beta1),
# 10x with the default beta1 0.9, and torch cannot apply a step above float32's largest number
# (3.4e38; learning_rate=1e38 or lin_1e308 was a RuntimeError traceback). A rate below it that
# still diverges is caught where it shows: an offline learner's first non-finite loss, PPOLag's
# update, or its networks after training (pipeline.jobs._finite_model).
FLOAT32_MAX = 3.4028234663852886e38
MAX_LEARNING_RATE = FLOAT32_MAX * (1 - 0.9)


def rate(value: Any, what: str) -> float:
    """A plain learning rate: a finite number in (0, MAX_LEARNING_RATE]."""
    return finite_float(value, what, 0.0, MAX_LEARNING_RATE)


def learning_rate(value: Any, what: str = "learning rate") -> Any:
    """A positive finite number, a callable schedule of the progress remaining (SB3's: 1 at the
    start of ``learn``, 0 at its end), or ``'lin_<start>'``: rl-zoo3's linear decay from
    ``<start>`` to 0. The string comes back stripped (the learner builds the schedule), so a
    settings file or a job key keeps plain JSON."""
    if callable(value):
        return value
    if isinstance(value, str) and value.strip().lower().startswith(LINEAR_SCHEDULE_PREFIX):
        text = value.strip()
        rate(text[len(LINEAR_SCHEDULE_PREFIX):], f"{what} '{text}': its start")
        return text
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            raise DiamError(f"{what} must be a number > 0 or 'lin_<start>' (linear decay to 0), got {value!r}") from None
    return rate(value, what)


def choice(value: str, options: Sequence[str], what: str) -> str:
    if value not in options:
        raise DiamError(f"unknown {what} '{value}'; choose one of: {', '.join(options)}")
    return value


def input_file(path: str | os.PathLike, what: str) -> Path:
    """An existing regular file."""
    path = Path(path)
    if not path.exists():
        raise DiamError(f"{what} {path} does not exist")
    if not path.is_file():
        raise DiamError(f"{what} {path} is not a file")
    return path


def _nearest_existing(folder: Path) -> Path:
    for f in [folder, *folder.parents]:
        if f.exists():
            return f
    return Path(".")


def writable_folder(folder: str | os.PathLike, what: str = "folder", target: Path | None = None) -> Path:
    """``folder`` is (or can be created as) a writable folder. Nothing is created: the nearest
    existing ancestor must be a folder that takes a file, probed by making one (permission bits
    say nothing when running as root). Messages name ``target`` (a file in it) when given."""
    folder = Path(folder) if str(folder) else Path(".")
    base = _nearest_existing(folder)
    name = f"{what} {target or folder}"
    if not base.is_dir():
        raise DiamError(f"cannot write {name}: {base} is not a folder")
    try:
        with tempfile.TemporaryFile(dir=base):
            pass
    except OSError as exc:
        raise DiamError(f"cannot write {name}: {base}: {exc.strerror or exc}") from None
    return folder


def output_path(path: str | os.PathLike, force: bool = False, inputs: Iterable[str | os.PathLike | None] = (),
                what: str = "output") -> Path:
    """A file the run may write: not a folder, not one of its inputs, absent unless ``force``,
    in a folder that takes files. Only a regular file is ever replaced: a symbolic link (whose
    target a write would follow or replace) and a device, pipe or socket are refused."""
    path = Path(path)
    if path.is_symlink():
        raise DiamError(f"{what} {path} is a symbolic link; give the path of a regular file (nothing is written through a link)")
    if path.is_dir():
        raise DiamError(f"{what} {path} is a folder; give a file name")
    if path.exists() and not path.is_file():
        raise DiamError(f"{what} {path} is not a regular file (a device, pipe or socket); give a file name")
    for inp in inputs:
        if inp is not None and same_file(path, inp):
            raise DiamError(f"{what} {path} is also an input; write it to another file")
    if path.exists() and not force:
        raise DiamError(f"{path} already exists; pass --force to overwrite it")
    writable_folder(path.parent, what, target=path)
    return path


def output_folder(path: str | os.PathLike, what: str = "output folder") -> Path:
    """A folder the run may write into: a folder already, or one that can be created."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise DiamError(f"{what} {path} is a file, not a folder")
    return writable_folder(path, what)


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """The same file, through links and relative paths; an absent file compares by resolved path."""
    a, b = Path(a), Path(b)
    try:
        return a.samefile(b)
    except OSError:
        return a.resolve() == b.resolve()
