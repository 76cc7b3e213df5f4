"""Cleanup that a second Ctrl-C must not cut short, and steps that one must not cut in half."""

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


@contextlib.contextmanager
def signals_deferred():
    """SIGINT and SIGTERM that arrive inside the block take effect when it ends (main thread only).

    For steps that must not be cut in half: a Ctrl-C inside ``Connection.recv`` leaves the rest
    of a message in the pipe, and the next ``recv`` reads its middle as a length (seen as a
    collect that never exits, or an EOFError in place of the interrupt)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    old = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        if caught:
            signal.raise_signal(caught[0])  # now handled as it would have been, KeyboardInterrupt included


# prctl(2) option: the signal the kernel sends this process when its parent thread exits.
_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Have the kernel kill this (worker) process when its parent dies, ``kill -9`` included: a
    worker killed that way never reads the EOF that ends it, and each env worker holds ~400 MB.
    Linux only (elsewhere a no-op); a parent already gone (reparented to init) ends it now."""
    import ctypes
    import os
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:
        os._exit(0)
