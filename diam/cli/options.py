"""Parsing shared by the commands' list options."""

from __future__ import annotations

from typing import Callable, TypeVar

from diam.errors import DiamError

T = TypeVar("T", int, float)


def parse_numbers(values: list[str] | None, what: str, kind: Callable[[str], T] = float) -> list[T]:
    """'20' or '20,5,5', or the option repeated -> numbers; a bad item is a one-line error naming it."""
    out: list[T] = []
    for text in values or ():
        for part in str(text).split(","):
            part = part.strip()
            if not part:
                continue
            try:
                out.append(kind(part))
            except ValueError:
                noun = "an integer" if kind is int else "a number"
                raise DiamError(f"{what} '{part}' is not {noun}") from None
    return out
