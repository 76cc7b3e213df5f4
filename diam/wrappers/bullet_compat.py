"""Import Bullet-Safety-Gym so it works when ``sys.stdout``/``sys.stderr`` are not the real streams.

Bullet-Safety-Gym silences PyBullet by redirecting the C streams, and to flush them it looks up
``sys.stdout.name`` as a libc symbol and duplicates ``sys.stdout.fileno()``. Under pytest's capture,
Jupyter, Typer's test runner (also in forked SubprocVecEnv workers) or a rich progress bar with
``redirect_stdout`` neither works and building any env raises. The redirect is about file
descriptors, so we point it at the interpreter's original streams and make its flush use
``fflush(NULL)`` (flush every C stream).
"""

from __future__ import annotations

import ctypes
import os
import sys

from diam.errors import DiamError

_patched = False
# The second step of a pip install (README): the package's own pins cannot resolve beside highway-env.
BULLET_INSTALL = "pip install --no-deps bullet-safety-gym==1.4.0"


def import_bullet_safety_gym():
    """Import (once) and patch Bullet-Safety-Gym; returns the module."""
    global _patched
    if not _patched:
        saved = sys.stderr
        sys.stderr = sys.__stderr__ or saved
        try:
            import bullet_safety_gym  # noqa: F401  (registers the Safety*-v0 ids)
            from bullet_safety_gym.envs import builder
        except ImportError as exc:
            if exc.name is None or not exc.name.startswith("bullet_safety_gym"):
                raise
            raise DiamError(f"the Bullet tasks need Bullet-Safety-Gym, which is not installed: {BULLET_INSTALL} "
                            "(--no-deps: its gymnasium~=0.28 pin is stricter than it needs; README, 'Install with pip')") from None
        finally:
            sys.stderr = saved
        libc = ctypes.CDLL(None)
        redirect = builder.RedirectStream
        redirect._flush_c_stream = staticmethod(lambda stream: libc.fflush(None))
        original_init = redirect.__init__

        def init_on_real_stream(self, stream=None, file=os.devnull):
            wants_stderr = stream is sys.stderr or stream is sys.__stderr__
            real = sys.__stderr__ if wants_stderr else sys.__stdout__
            original_init(self, real if real is not None else stream, file)

        redirect.__init__ = init_on_real_stream
        _patched = True
    return sys.modules["bullet_safety_gym"]
