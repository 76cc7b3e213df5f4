"""The HDF5 dataset file: DSRL's seven keys plus an optional (T, K) cost array.

Layout (one row per transition, episodes contiguous)::

    observations       (T, obs_dim)  float32
    next_observations  (T, obs_dim)  float32
    actions            (T, act_dim)  float32
    rewards            (T,)          float32
    costs              (T,)          float32   scalar cost (sum over constraints), as DSRL
    terminals          (T,)          bool
    timeouts           (T,)          bool
    cost_vectors       (T, K)        float32   only when K > 1; names in attrs["cost_names"]

Attributes hold metadata: ``env_id``, ``cost_names``, ``cost_limits`` used while collecting,
``seed``, ``diam_version``. ``n_complete`` counts the rows that belong to finished episodes:
the writer bumps it only after an episode's rows are flushed, so a file killed mid-write still
loads every finished episode. A DSRL file (no ``n_complete``) loads unchanged.

Crash safety was checked by SIGKILL-ing a writer process at random moments (about 80 runs) and
right at the flushes where a chunk B-tree node splits (64, 96, 128, 160 chunks; 12 runs): every
file loaded with all finished episodes intact. The file stays in HDF5's default (earliest)
format on purpose: ``libver="latest"``/SWMR would mark a killed file "open for write" so that a
plain ``h5py.File(path, "r")`` (DSRL's loader) refuses it until ``h5clear`` is run. Flushes are
not fsync'ed, so the guarantee covers a killed process, not a power loss.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from diam import checks
from diam.errors import DiamError

REQUIRED_KEYS = ("observations", "next_observations", "actions", "rewards", "costs", "terminals", "timeouts")
FLOAT_KEYS = ("observations", "next_observations", "actions", "rewards", "costs")


@dataclass
class OfflineDataset:
    """Transitions of a logged dataset, with costs always as a (T, K) array."""

    observations: np.ndarray
    next_observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray  # (T, K)
    terminals: np.ndarray
    timeouts: np.ndarray
    cost_names: list[str] = field(default_factory=lambda: ["cost"])
    attrs: dict[str, Any] = field(default_factory=dict)
    path: str | None = None

    def __post_init__(self) -> None:
        if self.costs.ndim == 1:
            self.costs = self.costs[:, None]
        self.validate()

    @property
    def n_transitions(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def n_costs(self) -> int:
        return int(self.costs.shape[1])

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[1])

    @property
    def env_id(self) -> str | None:
        return self.attrs.get("env_id")

    @property
    def episode_ends(self) -> np.ndarray:
        """Boolean mask of the last step of every episode."""
        return self.terminals | self.timeouts

    def validate(self) -> None:
        where = f" in {self.path}" if self.path else ""
        n = self.rewards.shape[0]
        if n == 0:
            raise DiamError(f"dataset{where} is empty (0 transitions)")
        for name in REQUIRED_KEYS:
            arr = getattr(self, name)
            if arr.shape[0] != n:
                raise DiamError(f"'{name}'{where} has {arr.shape[0]} rows but 'rewards' has {n}")
        for name in ("observations", "next_observations", "actions"):
            if getattr(self, name).ndim != 2:
                raise DiamError(f"'{name}'{where} must be 2-D (T, dim), got shape {getattr(self, name).shape}")
        if self.next_observations.shape != self.observations.shape:
            raise DiamError(
                f"'next_observations'{where} has shape {self.next_observations.shape}, "
                f"'observations' has {self.observations.shape}"
            )
        for name in FLOAT_KEYS:
            arr = getattr(self, name)
            # A float64 sum of float32 values cannot overflow and turns any NaN/inf into a non-finite
            # result, so the common (clean) case needs no full-size boolean temporary.
            if not np.isfinite(arr.sum(dtype=np.float64)):
                bad = np.flatnonzero(~np.isfinite(arr).reshape(n, -1).all(axis=1))
                if bad.size:  # (an all-finite float64 array can still overflow the sum)
                    raise DiamError(f"'{name}'{where} has NaN or inf values (first at row {int(bad[0])})")
        if self.costs.min() < 0:  # a cost return is a count or an amount of violation
            row = int(np.flatnonzero((self.costs < 0).any(axis=1))[0])
            raise DiamError(f"'costs'{where} has negative values (first at row {row}); costs are >= 0")
        if len(self.cost_names) != self.costs.shape[1]:
            raise DiamError(f"{len(self.cost_names)} cost names{where} for {self.costs.shape[1]} cost columns")
        if not self.episode_ends[-1]:
            # DSRL files occasionally end mid-episode; the tail is treated as a timeout.
            self.timeouts = self.timeouts.copy()
            self.timeouts[-1] = True


_READ_ERRORS = (OSError, KeyError, ValueError, RuntimeError, TypeError)


def _dataset(f: h5py.File, key: str, path: Path) -> h5py.Dataset:
    try:
        link = f.get(key, getlink=True)
        ds = f[key] if not isinstance(link, (h5py.ExternalLink, h5py.SoftLink)) else None
    except _READ_ERRORS as exc:
        raise DiamError(f"cannot read '{key}' from {path}: file is truncated or corrupt ({exc})") from None
    # A dataset is read from the file itself only: a link or a virtual dataset would read another
    # file's data (or zeros where its source is missing) without a word.
    if ds is None:
        raise DiamError(f"'{key}' in {path} is a link to other data; diam reads only a file's own arrays")
    if isinstance(ds, h5py.Dataset) and ds.is_virtual:
        raise DiamError(f"'{key}' in {path} is a virtual dataset; diam reads only a file's own arrays")
    if not isinstance(ds, h5py.Dataset):
        raise DiamError(f"'{key}' in {path} is a group, not an array")
    if ds.ndim == 0:
        raise DiamError(f"'{key}' in {path} is a scalar, expected one row per transition")
    if ds.dtype.kind not in "fiub":
        raise DiamError(f"'{key}' in {path} has non-numeric dtype {ds.dtype}")
    return ds


def _memory_bytes() -> int | None:
    """This machine's physical memory, or None where the OS does not say."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def _check_fits_in_memory(dsets: dict[str, h5py.Dataset], n: int, path: Path) -> None:
    """Refuse, before any allocation, arrays whose declared shapes need more than this machine's
    memory (an HDF5 file can declare 10^11 rows in a few KB: unwritten chunks read as zeros)."""
    need = sum(n * 4 * int(np.prod(d.shape[1:], dtype=np.int64)) for d in dsets.values())
    have = _memory_bytes()
    if have is not None and need > have:
        raise DiamError(f"{path} declares {n} rows ({need / 2**30:.0f} GiB as float32), more than this machine's "
                        f"memory ({have / 2**30:.0f} GiB): file is corrupt or too large to load")


def _read_array(ds: h5py.Dataset, n: int, dtype, path: Path) -> np.ndarray:
    """Read the first ``n`` rows straight into a preallocated array of ``dtype``.

    HDF5 converts float64 -> float32 itself with a small conversion buffer, so a DSRL file with
    float64 arrays costs no full-size temporary copy (peak stays near the final size).
    """
    key = ds.name.lstrip("/")
    try:
        if dtype is bool:
            arr = ds[:n]
            if arr.dtype != bool:
                if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                    raise DiamError(f"'{key}' in {path} has NaN or inf values")
                flags = arr != 0
                if (flags & (arr != 1)).any():  # 0.5 or 2 is no episode end flag
                    bad = int(np.flatnonzero(flags & (arr != 1))[0])
                    raise DiamError(f"'{key}' in {path} must hold 0 or 1, got {float(arr.reshape(len(arr), -1)[bad][0]):g} at row {bad}")
                arr = flags
            return arr
        out = np.empty((n, *ds.shape[1:]), dtype=dtype)
        if n == 0:
            return out
        if ds.dtype.kind == "b":
            out[...] = ds[:n]
        else:
            ds.read_direct(out, source_sel=np.s_[0:n])
        return out
    except _READ_ERRORS as exc:
        raise DiamError(f"cannot read '{key}' from {path}: file is truncated or corrupt ({exc})") from None


def load_dataset(path: str | os.PathLike) -> OfflineDataset:
    """Load a diam or DSRL HDF5 dataset, checking keys, shapes and values."""
    path = Path(path)
    if not path.exists():
        raise DiamError(f"dataset file {path} does not exist")
    if not path.is_file():
        raise DiamError(f"dataset path {path} is not a file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        if "unable to lock file" in str(exc).lower():
            raise DiamError(f"cannot open {path}: another process has it open for writing ({exc})") from None
        raise DiamError(f"cannot open {path} as HDF5: file is truncated or corrupt ({exc})") from None
    with f:
        try:
            present = set(f.keys())
        except _READ_ERRORS as exc:
            raise DiamError(f"cannot list the arrays in {path}: file is truncated or corrupt ({exc})") from None
        # d4rl-style files may leave out next_observations: they are derived below.
        missing = [k for k in REQUIRED_KEYS if k not in present and k != "next_observations"]
        if missing:
            raise DiamError(f"{path} is missing dataset keys: {', '.join(missing)}")
        attrs = read_attrs(f, path)
        n_attr = attrs.pop("n_complete", None)
        keys = [k for k in REQUIRED_KEYS if k in present] + (["cost_vectors"] if "cost_vectors" in present else [])
        dsets = {k: _dataset(f, k, path) for k in keys}
        # Check row counts before reading anything large.
        rows = {k: d.shape[0] for k, d in dsets.items()}
        if n_attr is not None:
            n = n_attr
            short = {k: r for k, r in rows.items() if r < n}
            if short:
                k, r = next(iter(short.items()))
                raise DiamError(f"'{k}' in {path} has {r} rows but attribute n_complete says {n}: file is corrupt")
        else:
            n = rows["rewards"]
            for k, r in rows.items():
                if r != n:
                    raise DiamError(f"'{k}' in {path} has {r} rows but 'rewards' has {n}")
        _check_fits_in_memory(dsets, n, path)
        float_keys = [k for k in FLOAT_KEYS if k in dsets and not (k == "costs" and "cost_vectors" in dsets)]
        arrays = {k: _read_array(dsets[k], n, np.float32, path) for k in float_keys}
        for k in ("terminals", "timeouts"):
            arrays[k] = _read_array(dsets[k], n, bool, path)
        cost_names = list(attrs.pop("cost_names", []) or [])
        if "cost_vectors" in dsets:
            arrays["costs"] = _read_array(dsets["cost_vectors"], n, np.float32, path)
            if arrays["costs"].ndim != 2:
                raise DiamError(f"'cost_vectors' in {path} must be (T, K), got {arrays['costs'].shape}")
        if not cost_names:
            k = 1 if arrays["costs"].ndim == 1 else arrays["costs"].shape[1]
            cost_names = ["cost"] if k == 1 else [f"cost_{i}" for i in range(k)]
    for k in ("rewards", "terminals", "timeouts"):
        arrays[k] = arrays[k].reshape(-1) if arrays[k].ndim == 2 and arrays[k].shape[1] == 1 else arrays[k]
        if arrays[k].ndim != 1:
            raise DiamError(f"'{k}' in {path} must be 1-D, got shape {arrays[k].shape}")
    if "next_observations" not in arrays:
        arrays["next_observations"] = derive_next_observations(arrays["observations"], arrays["terminals"] | arrays["timeouts"])
        attrs["next_observations_derived"] = True
    return OfflineDataset(**arrays, cost_names=cost_names, attrs=attrs, path=str(path))


def derive_next_observations(observations: np.ndarray, episode_ends: np.ndarray) -> np.ndarray:
    """Next observations of a d4rl-style file that stores only ``observations``.

    Inside an episode the next observation is the following row. The last step of an episode has
    no following row in such files, so it gets its own observation: harmless after a terminal
    (the learners mask the bootstrap with ``terminals``), a one-step approximation after a time-out.
    """
    nxt = np.empty_like(observations)
    nxt[:-1] = observations[1:]
    ends = np.asarray(episode_ends, dtype=bool).copy()
    if len(ends):
        ends[-1] = True
    nxt[ends] = observations[ends]
    return nxt


def _decode_attr(value: Any) -> Any:
    """An attribute as Python data; raises ValueError on bytes that are not UTF-8 and on JSON
    nested too deep to parse (RecursionError), which :func:`read_attrs` turns into one line."""
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str) and value[:1] in "[{":
        try:
            return json.loads(value)
        except json.JSONDecodeError:
            return value
        except RecursionError:
            raise ValueError("JSON nested too deep") from None
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_attrs(f: h5py.File, path: str | os.PathLike) -> dict[str, Any]:
    """Every attribute of an open file, decoded, with the ones diam reads checked for type:
    ``n_complete`` an integer >= 0 and ``cost_names`` a list of strings. Anything else a crafted
    or damaged file holds there is one line naming the attribute."""
    attrs = {}
    try:
        for key in f.attrs:
            try:
                attrs[key] = _decode_attr(f.attrs[key])
            except (ValueError, TypeError, OSError) as exc:
                raise DiamError(f"attribute '{key}' in {path} cannot be read: {exc}") from None
    except (OSError, RuntimeError) as exc:
        raise DiamError(f"cannot read the attributes of {path}: file is truncated or corrupt ({exc})") from None
    if "n_complete" in attrs:
        n = attrs["n_complete"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise DiamError(f"attribute n_complete in {path} must be a row count (an integer >= 0), got {n!r}: file is corrupt")
    if not isinstance(attrs.get("env_id", ""), str):
        raise DiamError(f"attribute env_id in {path} must be a task id (text), got {attrs['env_id']!r}")
    names = attrs.get("cost_names")
    if names is not None and not checks.is_names(names):
        raise DiamError(f"attribute cost_names in {path} must be a list of names, got {names!r}")
    return attrs


def _encode_attr(value: Any) -> Any:
    if isinstance(value, (list, tuple, dict)):
        return json.dumps(value)
    if value is None:
        return "null"
    return value


def _create_arrays(f: h5py.File, obs_dim: int, act_dim: int, n_costs: int, n: int = 0) -> None:
    chunk = 4096
    shapes = {
        "observations": (obs_dim,),
        "next_observations": (obs_dim,),
        "actions": (act_dim,),
        "rewards": (),
        "costs": (),
        "terminals": (),
        "timeouts": (),
    }
    if n_costs > 1:
        shapes["cost_vectors"] = (n_costs,)
    for key, tail in shapes.items():
        dtype = bool if key in ("terminals", "timeouts") else np.float32
        f.create_dataset(key, shape=(n, *tail), maxshape=(None, *tail), dtype=dtype, chunks=(chunk, *tail))


def _episode_arrays(ds: OfflineDataset) -> dict[str, np.ndarray]:
    out = {k: getattr(ds, k) for k in ("observations", "next_observations", "actions", "rewards", "terminals", "timeouts")}
    out["costs"] = ds.costs.sum(axis=1)
    if ds.n_costs > 1:
        out["cost_vectors"] = ds.costs
    return out


def save_dataset(path: str | os.PathLike, ds: OfflineDataset, force: bool = False) -> Path:
    """Write a whole dataset atomically (temporary file, then rename)."""
    from diam.utils_io import atomic_path, check_room

    check_room(path, sum(a.nbytes for a in _episode_arrays(ds).values()))
    with atomic_path(path, force=force) as tmp:
        with h5py.File(tmp, "w") as f:
            _create_arrays(f, ds.obs_dim, ds.act_dim, ds.n_costs, n=ds.n_transitions)
            for key, arr in _episode_arrays(ds).items():
                f[key][...] = arr
            _write_attrs(f, {**ds.attrs, "cost_names": ds.cost_names})
            f.attrs["n_complete"] = ds.n_transitions
    return Path(path)


def _write_attrs(f: h5py.File, attrs: dict[str, Any]) -> None:
    from diam import __version__

    attrs = {"diam_version": __version__, **attrs}
    for k, v in attrs.items():
        f.attrs[k] = _encode_attr(v)


# Room kept free for the metadata HDF5 writes when a file is closed (resized arrays, attributes).
DISK_RESERVE = 64 * 2**10


class DatasetWriter:
    """Append finished episodes to an HDF5 file; each append is flushed before it counts.

    Rows of an episode are written first, then ``n_complete`` is raised and the file flushed,
    so a kill at any moment leaves every earlier episode readable.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        obs_dim: int,
        act_dim: int,
        cost_names: list[str],
        attrs: dict[str, Any] | None = None,
        resume: bool = False,
        force: bool = False,
    ) -> None:
        self.path = Path(path)
        self.cost_names = list(cost_names)
        if resume and self.path.exists():
            try:
                self._f = h5py.File(self.path, "a")
            except OSError as exc:
                raise DiamError(f"cannot resume {self.path}: file is corrupt ({exc})") from None
            self._check_resume(obs_dim, act_dim)
            self.n = int(self._f.attrs.get("n_complete", self._f["rewards"].shape[0]))
            if attrs:
                merged = {k: _decode_attr(v) for k, v in self._f.attrs.items()}
                runs = list(merged.get("runs", []))
                runs.append(attrs)
                self._f.attrs["runs"] = _encode_attr(runs)
        else:
            from diam.utils_io import check_output_path

            check_output_path(self.path, force)
            try:
                self._f = h5py.File(self.path, "w")
            except OSError as exc:
                raise DiamError(f"cannot write {self.path}: {exc}") from None
            _create_arrays(self._f, obs_dim, act_dim, len(self.cost_names))
            _write_attrs(self._f, {**(attrs or {}), "cost_names": self.cost_names, "runs": [attrs or {}]})
            self.n = 0
            self._f.attrs["n_complete"] = 0
            self._f.flush()
        self.n_episodes_written = 0

    def _check_resume(self, obs_dim: int, act_dim: int) -> None:
        f = self._f
        if f["observations"].shape[1] != obs_dim or f["actions"].shape[1] != act_dim:
            raise DiamError(
                f"cannot resume {self.path}: it has obs/action sizes {f['observations'].shape[1]}/"
                f"{f['actions'].shape[1]}, the task has {obs_dim}/{act_dim}"
            )
        names = _decode_attr(f.attrs.get("cost_names", '["cost"]'))
        if list(names) != self.cost_names:
            raise DiamError(f"cannot resume {self.path}: its costs are {names}, the task's are {self.cost_names}")

    def attr(self, key: str, default: Any = None) -> Any:
        """One attribute of the file, decoded."""
        return _decode_attr(self._f.attrs[key]) if key in self._f.attrs else default

    def set_attr(self, key: str, value: Any) -> None:
        """Set one attribute (e.g. ``runs`` as a collect run goes) and flush it to disk."""
        self._f.attrs[key] = _encode_attr(value)
        self._f.flush()

    def append_episode(
        self,
        observations: np.ndarray,
        next_observations: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        costs: np.ndarray,
        terminated: bool,
    ) -> None:
        """Append one finished episode; ``terminated`` False means it ended by time limit."""
        length = len(rewards)
        costs = np.asarray(costs, dtype=np.float32).reshape(length, -1)
        terminals = np.zeros(length, dtype=bool)
        timeouts = np.zeros(length, dtype=bool)
        (terminals if terminated else timeouts)[-1] = True
        rows = {
            "observations": observations,
            "next_observations": next_observations,
            "actions": np.asarray(actions).reshape(length, -1),
            "rewards": rewards,
            "costs": costs.sum(axis=1),
            "terminals": terminals,
            "timeouts": timeouts,
        }
        if "cost_vectors" in self._f:
            rows["cost_vectors"] = costs
        start, end = self.n, self.n + length
        self._check_room(rows, start, end)
        for key, arr in rows.items():
            dset = self._f[key]
            if dset.shape[0] < end:
                dset.resize(max(end, 2 * dset.shape[0]), axis=0)
            dset[start:end] = arr
        self._f.flush()
        self.n = end
        self._f.attrs["n_complete"] = end
        self._f.flush()
        self.n_episodes_written += 1

    def _check_room(self, rows: dict[str, np.ndarray], start: int, end: int) -> None:
        """Refuse an episode the disk cannot take, before any of it is written: an HDF5 write that
        meets a full disk leaves the file's metadata half-written (and h5py then crashed the
        process), where stopping here keeps every earlier episode readable. The episode needs
        its rows and every new chunk they open, plus room for the metadata of closing the file."""
        import shutil

        needed = DISK_RESERVE
        for key, arr in rows.items():
            dset = self._f[key]
            chunk_rows, row_bytes = dset.chunks[0], dset.dtype.itemsize * int(np.prod(dset.shape[1:], dtype=np.int64))
            new_chunks = -(-end // chunk_rows) - -(-start // chunk_rows)
            needed += arr.nbytes + new_chunks * chunk_rows * row_bytes
        free = shutil.disk_usage(self.path.parent).free
        if free < needed:
            raise DiamError(f"the disk of {self.path} is full ({free / 2**10:.0f} KiB free, about {needed / 2**10:.0f} KiB "
                            f"needed for the next episode): the file keeps every finished episode ({self.n} transitions); "
                            "free some space and continue with --resume")

    def close(self) -> None:
        if self._f.id.valid:
            try:
                for key in list(self._f.keys()):
                    self._f[key].resize(self.n, axis=0)
                self._f.attrs["n_complete"] = self.n
            finally:
                self._f.close()

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
