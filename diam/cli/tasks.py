"""``diam tasks``: list every registered task with its costs and sizes."""

from __future__ import annotations

import typer
from rich.console import Console
from rich.table import Table


def tasks_command(
    build: bool = typer.Option(True, help="Build each env to read its observation/action sizes (slower)."),
) -> None:
    """List the tasks diam knows: id, cost names, episode length, obs/action sizes."""
    from diam.wrappers import all_tasks, make_env

    table = Table(title="diam tasks")
    for col in ("task id", "aliases", "costs", "episode steps", "obs", "act", "description"):
        table.add_column(col)
    for info in all_tasks():
        obs = act = "?"
        if build:
            env = make_env(info.task_id)
            obs, act = str(env.observation_space.shape[0]), str(env.action_space.shape[0])
            env.close()
        table.add_row(
            info.task_id, ", ".join(info.aliases), ", ".join(info.cost_names), str(info.max_episode_steps), obs, act, info.description
        )
    Console().print(table)


def register(app: typer.Typer) -> None:
    app.command("tasks")(tasks_command)
