"""Packages whose public names load on first use (PEP 562), so importing them stays free of torch."""

from __future__ import annotations

import importlib
from typing import Callable


def lazy_exports(package: str, exports: dict[str, str]) -> tuple[Callable[[str], object], list[str]]:
    """``__getattr__`` and ``__all__`` for ``package``: each name is imported from its module when
    first asked for. Use as ``__getattr__, __all__ = lazy_exports(__name__, {"Name": "module"})``."""

    def __getattr__(name: str):
        if name in exports:
            return getattr(importlib.import_module(exports[name]), name)
        raise AttributeError(f"module '{package}' has no attribute '{name}'")

    return __getattr__, sorted(exports)
