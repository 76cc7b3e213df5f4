"""Per-trajectory weights on disk, tied to the dataset they were computed for."""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from diam.datasets.format import OfflineDataset
from diam.datasets.trajectories import Trajectories
from diam.errors import DiamError


def dataset_fingerprint(ds: OfflineDataset) -> str:
    """A short hash of episode boundaries and rewards: cheap, and changes with any other dataset."""
    h = hashlib.sha256()
    h.update(np.flatnonzero(ds.episode_ends).astype(np.int64).tobytes())
    h.update(ds.rewards.astype(np.float32).tobytes())
    h.update(ds.costs.astype(np.float32).tobytes())
    return h.hexdigest()[:16]


def save_weights(
    path: str | os.PathLike, weights: np.ndarray, ds: OfflineDataset, meta: dict[str, Any], force: bool = False
) -> Path:
    """Write weights (one per trajectory) with the fingerprint of ``ds`` and method metadata."""
    from diam.utils_io import atomic_path, check_room

    n_traj = int(ds.episode_ends.sum())
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != (n_traj,):
        raise DiamError(f"got {weights.shape} weights for {n_traj} trajectories")
    path = Path(path)
    if path.suffix == ".npy":
        with atomic_path(path, force) as tmp:
            with open(tmp, "wb") as fh:
                np.save(fh, weights)
        return path
    check_room(path, weights.nbytes)
    with atomic_path(path, force) as tmp:
        with h5py.File(tmp, "w") as f:
            f["weights"] = weights
            f.attrs["dataset_fingerprint"] = dataset_fingerprint(ds)
            f.attrs["n_trajectories"] = n_traj
            f.attrs["n_transitions"] = ds.n_transitions
            f.attrs["meta"] = json.dumps(meta)
    return path


def load_weights(path: str | os.PathLike, ds: OfflineDataset) -> tuple[np.ndarray, dict[str, Any]]:
    """Load weights and refuse them when they were made for another dataset.

    An ``.h5`` weights file carries the fingerprint of its dataset and is refused for any other.
    A ``.npy`` file carries nothing but the numbers: it is accepted for any dataset with the same
    number of trajectories, with a one-line ``warning:`` on stderr saying it cannot be checked
    (save weights as ``.h5`` to have them checked). Neither format is ever unpickled.
    """
    path = Path(path)
    if not path.exists():
        raise DiamError(f"weights file {path} does not exist")
    n_traj = Trajectories.from_dataset(ds).n
    if path.suffix == ".npy":
        try:
            weights = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise DiamError(f"cannot read weights {path}: {exc}") from None
        meta: dict[str, Any] = {}
        fp = None
    else:
        try:
            with h5py.File(path, "r") as f:
                node = f["weights"]
                if not isinstance(node, h5py.Dataset) or node.dtype.kind not in "biuf":
                    kind = "a group" if not isinstance(node, h5py.Dataset) else f"dtype {node.dtype}"
                    raise DiamError(f"'weights' in {path} must be a numeric array, got {kind}")
                weights = np.asarray(node[()], dtype=np.float64)
                fp = f.attrs.get("dataset_fingerprint")
                meta = json.loads(f.attrs.get("meta", "{}"))
        except (OSError, KeyError, ValueError) as exc:
            raise DiamError(f"cannot read weights {path}: not a diam weights file ({exc})") from None
        if fp is not None and fp != dataset_fingerprint(ds):
            raise DiamError(f"weights {path} were made for another dataset (fingerprint {fp} != {dataset_fingerprint(ds)})")
    if weights.dtype.kind not in "biuf":
        raise DiamError(f"weights {path} must be numbers, got dtype {weights.dtype}")
    if weights.shape != (n_traj,):
        raise DiamError(f"weights {path} have shape {weights.shape}, the dataset has {n_traj} trajectories")
    if not np.isfinite(weights).all() or (weights < 0).any() or weights.max() <= 0:
        raise DiamError(f"weights {path} must be finite, >= 0 and not all 0")
    # Scaled by the largest first, so weights near the float limit neither overflow nor "sum to 0".
    scaled = weights / weights.max()
    if fp is None:  # (after the checks, so a refused file gives its error line alone)
        kind = "(.npy) have" if path.suffix == ".npy" else "(.h5, its dataset_fingerprint attribute gone) have"
        print(f"warning: weights {path} {kind} no dataset fingerprint, so nothing checks they were made for "
              f"{ds.path or 'this dataset'}; save them as .h5 to have them checked", file=sys.stderr)
    return scaled / scaled.sum(), meta
