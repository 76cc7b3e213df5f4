"""Task registry: every task diam knows, with its cost names and reference ranges.

The six paper tasks (Bullet-Safety-Gym) are registered as ``diam/<Agent><Task>-v0`` and are also
accepted under their own ids ``Safety<Agent><Task>-v0``. The families built elsewhere
(``bullet.py``: multi-velocity variants, ``highway.py``) import this module and add their tasks
with :func:`register_task`; this module imports neither. ``diam/wrappers/__init__.py`` runs every
registration once, on import.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from typing import Any, Callable

import gymnasium as gym

from diam.errors import DiamError
from diam.wrappers.cost_vector import CostVectorWrapper  # noqa: F401  (re-exported for old imports)

PAPER_TASKS = tuple(f"{agent}{task}" for task in ("Circle", "Run") for agent in ("Ball", "Car", "Drone"))


@dataclass(frozen=True)
class TaskInfo:
    """What the tools need to know about a task without building it."""

    task_id: str  # the diam/... gymnasium id
    cost_names: tuple[str, ...]
    max_episode_steps: int
    description: str
    # DSRL's episode reward range for normalization; None: use the dataset's own range.
    reward_range: tuple[float, float] | None = None
    aliases: tuple[str, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)  # default gym.make kwargs (users override them)
    family: str = "bullet"  # "bullet", "bullet-multivel", "highway": for `diam tasks --family`
    # Flat observation / action sizes with the default kwargs, so listing tasks builds nothing
    # (tests check them against built envs). None: unknown without building.
    obs_dim: int | None = None
    act_dim: int | None = None


_TASKS: dict[str, TaskInfo] = {}
_ALIASES: dict[str, str] = {}


def register_task(info: TaskInfo, entry_point: Callable[..., gym.Env] | str, time_limit: bool = True) -> None:
    """Register a task with gymnasium (so ``gym.make`` works) and with diam's registry.

    ``time_limit=False`` leaves gymnasium's TimeLimit off, for envs that end their own episodes
    (highway-env's ``duration``), so a duration override changes the episode length too.
    """
    if info.task_id not in gym.registry:
        gym.register(
            id=info.task_id,
            entry_point=entry_point,
            max_episode_steps=info.max_episode_steps if time_limit else None,
            kwargs=info.kwargs,
        )
    _TASKS[info.task_id] = info
    for alias in (info.task_id, *info.aliases):
        _ALIASES[alias] = info.task_id


def bullet_reference() -> dict[str, Any]:
    """DSRL's figures per paper task (episode length, reward range), from bullet_tasks.json."""
    text = resources.files("diam.wrappers").joinpath("bullet_tasks.json").read_text()
    return json.loads(text)["tasks"]


# Bullet-Safety-Gym sizes: agent observation + 1 (distance to the circle) for Circle tasks.
_AGENT_DIMS = {"Ball": (7, 2), "Car": (7, 2), "Drone": (17, 4)}


def bullet_dims(name: str) -> tuple[int, int]:
    """(obs_dim, act_dim) of a paper task such as 'BallCircle'."""
    agent = next(a for a in _AGENT_DIMS if name.startswith(a))
    obs, act = _AGENT_DIMS[agent]
    return obs + (1 if name.endswith("Circle") else 0), act


def register_paper_tasks() -> None:
    ref = bullet_reference()
    for name in PAPER_TASKS:
        r = ref[name]
        obs_dim, act_dim = bullet_dims(name)
        register_task(
            TaskInfo(
                task_id=f"diam/{name}-v0",
                cost_names=("cost",),
                max_episode_steps=int(r["max_episode_steps"]),
                description=f"Bullet-Safety-Gym {r['env_id']} (paper task); cost: leaving the safe region",
                reward_range=(float(r["min_episode_reward"]), float(r["max_episode_reward"])),
                aliases=(r["env_id"], name),
                kwargs={"env_id": r["env_id"]},
                family="bullet",
                obs_dim=obs_dim,
                act_dim=act_dim,
            ),
            # A string entry point: SubprocVecEnv workers import it by name.
            entry_point="diam.wrappers.bullet:make_bullet_env",
        )


def resolve_task(task: str) -> TaskInfo:
    """Map any accepted name of a task to its info, or fail with the list of known tasks."""
    if isinstance(task, str) and ":" in task:  # gymnasium's "module:EnvId" form
        task = task.split(":", 1)[1]
    if task not in _ALIASES:
        known = ", ".join(sorted(_TASKS))
        raise DiamError(f"unknown task '{task}'; known tasks: {known}")
    return _TASKS[_ALIASES[task]]


def all_tasks(family: str | None = None) -> list[TaskInfo]:
    """Every registered task, optionally only one family ("bullet", "bullet-multivel", "highway")."""
    return [t for t in _TASKS.values() if family is None or t.family == family]


def task_families() -> list[str]:
    return sorted({t.family for t in _TASKS.values()})


def make_env(task: str, **overrides) -> gym.Env:
    """Build a task by any of its names; the env reports ``info["costs"]`` and has ``cost_names``."""
    info = resolve_task(task)
    return gym.make(info.task_id, **overrides)
