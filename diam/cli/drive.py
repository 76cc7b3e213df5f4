"""``diam drive``: record a car-following driver's episodes on a highway task."""

from __future__ import annotations

from pathlib import Path

import typer

from diam.cli import options as o


def drive_command(
    task: str = typer.Argument(..., help="A highway task id or alias, e.g. Highway-SpeedBand (see `diam tasks`)."),
    steps: int = typer.Option(..., "--steps", help="Env steps to record (the last episode runs to its end)."),
    out: Path = typer.Option(..., "--out", "-o", help="Dataset file to write (.h5), one episode flushed at a time."),
    cruise: str = typer.Option(
        "20,40", "--cruise", help="Cruise speed range LOW,HIGH in m/s, one draw per episode (or one speed). Above the "
        "task's speed limit (30 m/s) the driver gives tempting over-speed episodes."),
    action_noise: float = typer.Option(0.1, "--action-noise", help="Std of the Gaussian noise on each action in [-1, 1] (0: the rule exactly)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the cruise draws and the noise; episode i's env seed is seed + i."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing --out file."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the progress bar."),
    as_json: bool = o.json_option(),
) -> None:
    """Record episodes of a car-following driver (keep the lane, cruise, brake for the car ahead).

    PPO-Lagrangian's highway episodes are nearly all crashes; this behaviour drives without one,
    so merged with them (`diam data merge`) the data hold driving a safe learner can imitate.
    """
    from diam.pipeline import DriveSettings, drive

    s = DriveSettings(task=task, steps=steps, out=out, cruise=cruise, action_noise=action_noise, seed=seed, force=force)
    if progress and not as_json:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        with Progress(TextColumn("drive"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[episodes]} episodes"),
                      TimeElapsedColumn(), TimeRemainingColumn()) as bar:
            job = bar.add_task("drive", total=s.steps, episodes=0)
            result = drive(s, on_episode=lambda done, n: bar.update(job, completed=min(done, s.steps), episodes=n))
    else:
        result = drive(s)
    if as_json:
        from dataclasses import asdict

        o.print_json(asdict(result))
    else:
        typer.echo(f"{'interrupted: kept' if result.interrupted else 'wrote'} {result.n_episodes} episodes "
                   f"({result.n_transitions} transitions, {result.collision_free} without a collision) to {result.out} "
                   f"in {result.seconds:.1f} s")
    if result.interrupted:
        raise typer.Exit(130)


def register(app: typer.Typer) -> None:
    app.command("drive")(drive_command)
