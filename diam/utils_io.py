"""Atomic file output: write to a temporary sibling, then rename over the target.

The temporary file is ``.<name>.<pid>.<random>.tmp`` beside the target. A run killed before the
rename leaves one behind; the next write to the same target removes those whose process is gone
(a live writer's file is left alone).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

from diam.checks import output_path as check_output_path  # noqa: F401  (the one check, re-exported)
from diam.errors import DiamError

# Room kept free beyond an HDF5 file's arrays for its metadata (headers, chunk indexes, closing).
HDF5_RESERVE = 64 * 2**10


def _umask() -> int:
    """The process umask. Linux reports it in /proc (read-only); elsewhere it is set and restored,
    which another thread creating a file at that instant could notice."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_stale_temps(path: Path) -> list[Path]:
    """Delete temporary files of ``path`` left by writers that no longer run; return them."""
    removed = []
    prefix = f".{path.name}."
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        pid = tmp.name[len(prefix):].split(".", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            with contextlib.suppress(OSError):
                tmp.unlink()
                removed.append(tmp)
    return removed


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, force: bool = False) -> Iterator[Path]:
    """Yield a temporary path in the target folder; move it onto ``path`` only on success.

    The file gets the permissions a plain ``open()`` would give (0o666 less the umask), not
    mkstemp's 0o600.
    """
    path = check_output_path(path, force)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent)
    os.fchmod(fd, 0o666 & ~_umask())
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def _outermost_missing(path: Path) -> Path | None:
    """The outermost folder that making ``path`` creates (``path`` itself, or a missing parent of
    it), or None when ``path`` already exists."""
    missing = None
    for p in (path, *path.parents):
        if os.path.lexists(p):
            break
        missing = p
    return missing


@contextlib.contextmanager
def removed_on_failure(*folders: str | os.PathLike | None) -> Iterator[None]:
    """Remove the folders among ``folders`` that the block creates when it raises, so a failed
    command leaves nothing new (train's <out>_logs of a diverged run). A folder that existed
    before is never removed; for one created with missing parents the outermost new parent goes.
    Ctrl-C keeps them: a stopped run's checkpoints and logs are what it goes on from."""
    new = [m for f in folders if f is not None and (m := _outermost_missing(Path(f))) is not None]
    try:
        yield
    except Exception:
        for folder in new:
            if folder.is_dir() and not folder.is_symlink():
                shutil.rmtree(folder, ignore_errors=True)
        raise


def check_room(path: str | os.PathLike, nbytes: int) -> None:
    """Refuse, before a file is opened, a write the disk of ``path`` cannot take: an HDF5 write
    that meets a full disk leaves h5py's metadata half-written, and h5py then crashed the process
    (weigh: exit 139) or raised a RuntimeError naming nothing."""
    folder = Path(path).parent
    free = shutil.disk_usage(next((f for f in (folder, *folder.parents) if f.exists()), Path("."))).free
    need = nbytes + HDF5_RESERVE
    if free < need:
        raise DiamError(f"the disk of {path} is full ({free / 2**10:.0f} KiB free, about {need / 2**10:.0f} KiB needed); "
                        "free some space and run the command again")

