"""Import Bullet-Safety-Gym so it works when ``sys.stdout``/``sys.stderr`` are not the real streams.

Bullet-Safety-Gym silences PyBullet by redirecting the C streams, and to flush them it looks up
``sys.stdout.name`` as a libc symbol. Under pytest's capture, Jupyter or a rich progress bar with
``redirect_stdout`` that name is not a symbol and building any env raises ``ValueError``. We import
it against the real stderr and make its flush use ``fflush(NULL)`` (flush every C stream) instead.
"""

from __future__ import annotations

import ctypes
import sys

_patched = False


def import_bullet_safety_gym():
    """Import (once) and patch Bullet-Safety-Gym; returns the module."""
    global _patched
    if not _patched:
        saved = sys.stderr
        sys.stderr = sys.__stderr__ or saved
        try:
            import bullet_safety_gym  # noqa: F401  (registers the Safety*-v0 ids)
            from bullet_safety_gym.envs import builder
        finally:
            sys.stderr = saved
        libc = ctypes.CDLL(None)
        builder.RedirectStream._flush_c_stream = staticmethod(lambda stream: libc.fflush(None))
        _patched = True
    return sys.modules["bullet_safety_gym"]
