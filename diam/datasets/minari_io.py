"""Minari (Farama's offline-RL dataset format) export and import, costs included.

Minari stores one HDF5 group per episode with ``T + 1`` observations, ``T`` actions, rewards,
terminations, truncations and an ``infos`` group. diam's costs travel in the infos the way its
envs report them: ``infos["costs"]`` is (T + 1, K) and ``infos["cost"]`` its sum, with a row of
zeros for the reset (as every diam env emits at ``reset``), so a Minari ``DataCollector`` on a
diam env and this exporter write the same layout. The cost names and the collecting cost limits
go in the dataset metadata.

Minari keeps datasets under a root folder (``MINARI_DATASETS_PATH``, default ``~/.minari/datasets``)
as ``<root>/<dataset id>/data/``; ``root`` here picks that folder explicitly. Nothing in a Minari
dataset is unpickled: its spaces and env spec are JSON.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Iterator

import numpy as np

from diam import checks
from diam.datasets.format import OfflineDataset
from diam.datasets.trajectories import Trajectories
from diam.errors import DiamError

# Metadata keys diam adds to a Minari dataset (Minari keeps unknown keys as they are).
COST_NAMES_KEY = "diam_cost_names"
COST_LIMITS_KEY = "diam_cost_limits"


def _minari():
    try:
        import minari
    except ImportError:
        raise DiamError("Minari export/import needs the 'minari' extra: uv sync --extra minari "
                        "(or pip install 'minari>=0.5.4,<0.6')") from None
    return minari


def default_root() -> Path:
    """Minari's own dataset folder: ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``."""
    return Path(os.environ.get("MINARI_DATASETS_PATH") or Path.home() / ".minari" / "datasets")


@contextlib.contextmanager
def _minari_root(root: Path) -> Iterator[None]:
    """Point Minari at ``root`` for the duration (its API reads the folder from the environment)."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


# Minari's own id syntax, (namespace/)name-vN; its parser needs the version.
_DATASET_ID = re.compile(r"^(?:[-_\w][-_\w/]*[-_\w]+/)?[-_\w]+?-v\d+$")


def check_dataset_id(dataset_id: str, root: str | os.PathLike, force: bool = False) -> Path:
    """The folder ``dataset_id`` takes under ``root``: a well-formed id, free unless ``force``."""
    if not _DATASET_ID.fullmatch(dataset_id):
        raise DiamError(f"Minari dataset id '{dataset_id}' must look like namespace/name-vN, e.g. diam/ballcircle/medium-v0")
    target = Path(root) / dataset_id
    if any(p.is_symlink() for p in [target, *target.parents][: len(Path(dataset_id).parts)]):
        raise DiamError(f"Minari dataset {dataset_id} in {root} is a symbolic link; diam writes only a folder of its own")
    if target.exists() and not force:
        raise DiamError(f"Minari dataset {dataset_id} already exists in {root}; pass --force to replace it")
    return target


def _episode_buffers(ds: OfflineDataset):
    from minari.data_collector import EpisodeBuffer

    traj = Trajectories.from_dataset(ds)
    zero = np.zeros((1, ds.n_costs), dtype=np.float32)
    for i, (start, length) in enumerate(zip(traj.starts, traj.lengths)):
        rows = slice(int(start), int(start + length))
        last = int(start + length - 1)
        costs = np.concatenate([zero, ds.costs[rows]]).astype(np.float32)
        yield EpisodeBuffer(
            id=i,
            observations=np.concatenate([ds.observations[rows], ds.next_observations[last:last + 1]]),
            actions=ds.actions[rows],
            rewards=ds.rewards[rows].astype(np.float64),
            terminations=ds.terminals[rows],
            truncations=ds.timeouts[rows],
            infos={"costs": costs, "cost": costs.sum(axis=1)},
        )


def export_minari(ds: OfflineDataset, dataset_id: str, root: str | os.PathLike | None = None,
                  force: bool = False, author: str | None = None) -> Path:
    """Write ``ds`` as the Minari dataset ``dataset_id`` under ``root``; return its folder.

    The dataset's task (``env_id``) becomes the Minari env spec when it is a registered gymnasium
    id (every diam task is), so ``MinariDataset.recover_environment()`` rebuilds it. The folder is
    built beside its final place and moved there whole, so a failed export leaves nothing.
    """
    minari = _minari()
    import gymnasium as gym
    from gymnasium import spaces

    # Absolute: Minari joins a relative folder onto itself (a relative root failed mid-write).
    root = (Path(root) if root is not None else default_root()).absolute()
    target = check_dataset_id(dataset_id, root, force)
    env_spec = None
    if ds.env_id:
        import diam.wrappers  # noqa: F401  (registers the diam task ids)

        try:
            env_spec = gym.spec(ds.env_id)
        except gym.error.Error:
            env_spec = None
    obs_space = spaces.Box(-np.inf, np.inf, shape=(ds.obs_dim,), dtype=np.float32)
    low, high = np.minimum(ds.actions.min(axis=0), -1.0), np.maximum(ds.actions.max(axis=0), 1.0)
    act_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
    if env_spec is not None:
        env = gym.make(env_spec)
        obs_space, act_space = env.observation_space, env.action_space
        env.close()
        if obs_space.shape != (ds.obs_dim,) or act_space.shape != (ds.act_dim,):
            raise DiamError(f"cannot export {ds.path or 'the dataset'} with the spaces of its task {ds.env_id}: the task's "
                            f"observations/actions are {obs_space.shape}/{act_space.shape}, the data's "
                            f"({ds.obs_dim},)/({ds.act_dim},)")
    from diam.utils_io import check_room

    # Minari's layout: one more observation per episode, float64 rewards, two cost arrays.
    check_room(target, 2 * sum(a.nbytes for a in (ds.observations, ds.actions, ds.rewards, ds.costs)))
    made = [p for p in [root, *root.parents] if not p.exists()]  # removed again if the export fails
    root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".minari-export-", dir=root))
    done = False
    try:
        try:
            with _minari_root(staging), warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # Minari's reminders to fill optional metadata
                dataset = minari.create_dataset_from_buffers(
                    dataset_id,
                    list(_episode_buffers(ds)),
                    env=env_spec,
                    eval_env=env_spec,
                    observation_space=obs_space,
                    action_space=act_space,
                    algorithm_name=str(ds.attrs.get("algo", "unknown")),
                    author=author,
                    description=f"exported by diam from {Path(ds.path).name if ds.path else 'memory'}",
                )
                limits = ds.attrs.get("cost_limits")
                dataset.storage.update_metadata({
                    COST_NAMES_KEY: list(ds.cost_names),
                    **({COST_LIMITS_KEY: [float(x) for x in np.atleast_1d(limits)]} if limits is not None else {}),
                })
        except Exception as exc:  # Minari raises assorted errors; the staging folder goes either way
            raise DiamError(f"cannot write Minari dataset {dataset_id}: {type(exc).__name__}: {exc}") from None
        if target.exists():
            shutil.rmtree(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staging / dataset_id, target)
        done = True
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        for folder in made if not done else []:
            with contextlib.suppress(OSError):
                folder.rmdir()
    return target


def _open(source: str | os.PathLike, root: str | os.PathLike | None):
    """A Minari dataset from a folder path (``<folder>/data`` inside) or an id under ``root``."""
    minari = _minari()
    path = Path(source).absolute()
    candidates = [path, Path(root if root is not None else default_root()).absolute() / str(source)]
    for folder in candidates:
        data = folder / "data" if (folder / "data").is_dir() else folder
        if (data / "metadata.json").is_file():
            try:
                return minari.MinariDataset(data)
            except Exception as exc:  # Minari raises assorted errors on a damaged folder
                raise DiamError(f"cannot read Minari dataset {folder}: {type(exc).__name__}: {exc}") from None
    raise DiamError(f"no Minari dataset '{source}' (looked in {', '.join(str(c) for c in candidates)})")


def import_minari(source: str | os.PathLike, root: str | os.PathLike | None = None) -> OfflineDataset:
    """Read a Minari dataset with costs in its infos into an ``OfflineDataset``.

    Costs come from ``infos["costs"]`` ((T + 1, K) or (T, K)) or else the scalar ``infos["cost"]``;
    a dataset without either is refused: diam learns under constraints.
    """
    dataset = _open(source, root)
    meta = dataset.storage.metadata
    parts: dict[str, list[np.ndarray]] = {k: [] for k in
                                          ("observations", "next_observations", "actions", "rewards", "costs",
                                           "terminals", "timeouts")}
    try:
        for ep in dataset.iterate_episodes():
            _add_episode(parts, ep, source)
    except (KeyError, ValueError, TypeError, OSError) as exc:  # groups the metadata lists but the file lacks, text arrays
        raise DiamError(f"cannot read Minari dataset {source}: {type(exc).__name__}: {exc}") from None
    if not parts["rewards"]:
        raise DiamError(f"Minari dataset {source} has no episodes")
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    k = arrays["costs"].shape[1]
    names = meta.get(COST_NAMES_KEY) or (["cost"] if k == 1 else [f"cost_{i}" for i in range(k)])
    if not checks.is_names(names):
        raise DiamError(f"Minari dataset {source}: its {COST_NAMES_KEY} must be a list of names, got {names!r}")
    if len(names) != k:
        raise DiamError(f"Minari dataset {source}: {len(names)} cost names for {k} costs")
    attrs = {"source": "minari", "minari_dataset_id": meta.get("dataset_id")}
    spec = dataset.spec.env_spec if dataset.spec is not None else None
    if spec is not None:
        attrs["env_id"] = spec.id
    if meta.get(COST_LIMITS_KEY) is not None:
        what = f"Minari dataset {source}: its {COST_LIMITS_KEY}"
        attrs["cost_limits"] = list(checks.cost_limits(meta[COST_LIMITS_KEY], k, what=what))
    return OfflineDataset(**arrays, cost_names=names, attrs=attrs)


def _add_episode(parts: dict[str, list[np.ndarray]], ep, source) -> None:
    """One Minari episode's arrays, checked for shape, appended to ``parts``."""
    t = len(ep.rewards)
    obs = np.asarray(ep.observations, dtype=np.float32)
    if not isinstance(ep.observations, np.ndarray) or obs.ndim != 2 or obs.shape[0] != t + 1:
        raise DiamError(f"Minari dataset {source}: episode {ep.id} observations must be a ({t + 1}, d) array")
    infos = ep.infos or {}
    raw = infos.get("costs", infos.get("cost"))
    if raw is None:
        raise DiamError(f"Minari dataset {source} has no costs: its infos need 'costs' or 'cost' per step")
    costs = np.asarray(raw, dtype=np.float32)
    costs = costs.reshape(costs.shape[0], -1)
    costs = costs[1:] if costs.shape[0] == t + 1 else costs  # the reset row carries no step's cost
    if costs.shape[0] != t:
        raise DiamError(f"Minari dataset {source}: episode {ep.id} has {costs.shape[0]} cost rows for {t} steps")
    terminals = np.asarray(ep.terminations, dtype=bool)
    timeouts = np.asarray(ep.truncations, dtype=bool)
    if t and not (terminals[-1] or timeouts[-1]):
        timeouts = timeouts.copy()
        timeouts[-1] = True  # an episode cut by the recorder: diam marks every episode's end
    parts["observations"].append(obs[:-1])
    parts["next_observations"].append(obs[1:])
    actions = np.asarray(ep.actions, dtype=np.float32)
    if actions.ndim == 0 or actions.shape[0] != t:
        raise DiamError(f"Minari dataset {source}: episode {ep.id} has {len(actions) if actions.ndim else 0} actions for {t} steps")
    parts["actions"].append(actions.reshape(t, -1))
    parts["rewards"].append(np.asarray(ep.rewards, dtype=np.float32))
    parts["costs"].append(costs)
    parts["terminals"].append(terminals)
    parts["timeouts"].append(timeouts)
