"""Cleanup that a second Ctrl-C must not cut short."""

from __future__ import annotations

import contextlib
import signal
import threading


@contextlib.contextmanager
def signals_ignored():
    """SIGINT and SIGTERM are ignored inside the block (main thread only; elsewhere a no-op)."""
    old = None
    if threading.current_thread() is threading.main_thread():
        old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in (old or {}).items():
            signal.signal(s, handler)
