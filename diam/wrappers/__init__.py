"""Gymnasium cost wrappers and diam's task registry."""

from diam.wrappers.cost_vector import CostVectorWrapper
from diam.wrappers.tasks import PAPER_TASKS, TaskInfo, all_tasks, make_env, register_task, resolve_task

__all__ = ["PAPER_TASKS", "CostVectorWrapper", "TaskInfo", "all_tasks", "make_env", "register_task", "resolve_task"]
