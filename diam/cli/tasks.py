"""``diam tasks``: list every registered task with its costs and sizes."""

from __future__ import annotations

from typing import Optional

import typer
from rich.table import Table

from diam.cli import options as o


def tasks_command(
    family: Optional[str] = typer.Option(
        None, "--family", "-f", help="Only this family: bullet, bullet-multivel or highway."
    ),
    build: bool = typer.Option(
        False,
        "--build/--no-build",
        help="Build each env and read its observation/action sizes instead of the registered ones (slow: seconds per task).",
    ),
    details: bool = typer.Option(
        False, "--details", "-d", help="Add aliases, default gym.make keyword arguments and a description per task."
    ),
    as_json: bool = o.json_option(),
) -> None:
    """List the tasks diam knows: id, family, cost names, episode length, obs/action sizes.

    Any id or alias shown works wherever a command takes --task, and with gym.make after
    `import diam.wrappers`. Parameters are overridden with gym.make keywords (docs/TASKS.md).
    """
    from diam.errors import DiamError
    from diam.wrappers import all_tasks, make_env, task_families

    families = task_families()
    if family is not None and family not in families:
        raise DiamError(f"unknown task family '{family}'; known families: {', '.join(families)}")
    if as_json:  # every field, details included
        rows = []
        for info in all_tasks(family):
            obs, act = info.obs_dim, info.act_dim
            if build:
                env = make_env(info.task_id)
                obs, act = int(env.observation_space.shape[0]), int(env.action_space.shape[0])
                env.close()
            rows.append({"task_id": info.task_id, "family": info.family, "cost_names": list(info.cost_names),
                         "max_episode_steps": info.max_episode_steps, "obs_dim": obs, "act_dim": act,
                         "reward_range": None if info.reward_range is None else list(info.reward_range),
                         "aliases": list(info.aliases), "kwargs": dict(info.kwargs), "description": info.description})
        o.print_json(rows)
        return
    table = Table(title="diam tasks" + (f" (family {family})" if family else ""))
    columns = ["task id", "family", "costs", "episode steps", "obs", "act", "reward range"]
    if details:
        columns += ["aliases", "default kwargs", "description"]
    for col in columns:
        # Ids stay on one line so they can be copied; other columns wrap on narrow terminals.
        table.add_column(col, no_wrap=col == "task id", overflow="fold")
    for info in all_tasks(family):
        obs = "?" if info.obs_dim is None else str(info.obs_dim)
        act = "?" if info.act_dim is None else str(info.act_dim)
        if build:
            env = make_env(info.task_id)
            obs, act = str(env.observation_space.shape[0]), str(env.action_space.shape[0])
            env.close()
        rr = "dataset" if info.reward_range is None else f"{info.reward_range[0]:.1f} .. {info.reward_range[1]:.1f}"
        row = [info.task_id, info.family, ", ".join(info.cost_names), str(info.max_episode_steps), obs, act, rr]
        if details:
            row += [", ".join(info.aliases), ", ".join(f"{k}={v}" for k, v in info.kwargs.items()), info.description]
        table.add_row(*row)
    o.console().print(table)


def register(app: typer.Typer) -> None:
    app.command("tasks")(tasks_command)
