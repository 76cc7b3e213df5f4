"""typer's rich help formatter, imported without two rich modules it loads for features diam turns off.

``typer.rich_utils`` (every ``--help`` and every usage error goes through it) imports
``rich.markdown`` (markdown-it, for ``rich_markup_mode="markdown"``) and ``rich.traceback``
(pygments, for pretty exceptions) at its top. diam uses neither: its markup mode is typer's
default "rich" and pretty exceptions are off. The two cost about as much CPU as the rest of
``diam --help`` (benchmarks/speed/results/startup_speed.md). While ``typer.rich_utils`` is being
imported, the two names it takes from them are stand-ins that load the real class the first time
they are called or read; afterwards the modules themselves import as usual.
"""

from __future__ import annotations

import importlib
import sys
import types

DEFERRED = {"rich.markdown": "Markdown", "rich.traceback": "Traceback"}


class _LoadOnUse(type):
    """The type of a stand-in class: calling it, or reading any attribute it lacks, uses the real class."""

    def real(cls) -> type:
        return getattr(importlib.import_module(cls.home), cls.__name__)

    def __call__(cls, *args, **kwargs):
        return cls.real()(*args, **kwargs)

    def __getattr__(cls, attr: str):
        return getattr(cls.real(), attr)


def import_typer_rich_utils() -> types.ModuleType:
    """``typer.rich_utils``, with ``Markdown`` and ``Traceback`` loaded on first use (see the module docstring)."""
    if "typer.rich_utils" in sys.modules:
        return sys.modules["typer.rich_utils"]
    placed = {}
    for module, name in DEFERRED.items():
        if module not in sys.modules:
            placeholder = types.ModuleType(module)
            setattr(placeholder, name, _LoadOnUse(name, (), {"home": module}))
            placed[module] = sys.modules[module] = placeholder
    try:
        return importlib.import_module("typer.rich_utils")
    finally:
        for module, placeholder in placed.items():
            if sys.modules.get(module) is placeholder:
                del sys.modules[module]
