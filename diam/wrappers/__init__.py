"""Gymnasium cost wrappers and diam's task registry.

Importing this package registers every diam task with gymnasium (cheap: nothing is built), so
``gym.make("diam/BallCircle-MultiVel-v0")`` works after ``import diam.wrappers``, and
``gym.make("diam.wrappers:diam/Highway-SpeedLimit-v0")`` works in a fresh process (e.g. a
SubprocVecEnv worker) without any import.
"""

from diam.wrappers.bullet import register_multivel_tasks
from diam.wrappers.cost_vector import CostVectorWrapper
from diam.wrappers.highway import register_highway_tasks
from diam.wrappers.tasks import (
    PAPER_TASKS,
    TaskInfo,
    all_tasks,
    make_env,
    register_paper_tasks,
    register_task,
    resolve_task,
    task_families,
)

_registered = False


def ensure_registered() -> None:
    """Register every task family once (cheap: nothing is built; bullet and highway load lazily)."""
    global _registered
    if not _registered:
        _registered = True
        register_paper_tasks()
        register_multivel_tasks()
        register_highway_tasks()


ensure_registered()

__all__ = [
    "PAPER_TASKS",
    "CostVectorWrapper",
    "TaskInfo",
    "all_tasks",
    "ensure_registered",
    "make_env",
    "register_task",
    "resolve_task",
    "task_families",
]
