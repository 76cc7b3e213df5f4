"""``diam collect``: online PPO-Lagrangian that logs every finished episode to a dataset file."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Optional

import typer

from diam.cli import options as o


def _sigterm_to_interrupt(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt


def collect_command(
    task: str = typer.Argument(..., help="Task id or alias, e.g. BallCircle, SafetyBallCircle-v0 or diam/BallCircle-v0 (see `diam tasks`)."),
    steps: int = typer.Option(..., "--steps", help="Env steps to train for (over all envs and all schedule stages; with --resume, earlier runs included)."),
    out: Path = typer.Option(..., "--out", "-o", help="Dataset file to write (.h5). The agent is saved beside it as <name>.agent.zip."),
    cost_limit: Optional[list[str]] = typer.Option(
        None, "--cost-limit", "-c", help="Episode-cost limit: one number for every constraint, or one per constraint in the task's cost order, e.g. 20 or 20,5,5. Each > 0."
    ),
    cost_limit_schedule: Optional[str] = typer.Option(
        None,
        "--cost-limit-schedule",
        help="Cost limits over training stages of equal length, e.g. 5,20,40,80 (for K costs: 5:1:1,80:10:10). "
        "Spreads the dataset from conservative to tempting (high reward, high cost) episodes; tight first, loose last "
        "makes the high-cost episodes the most rewarding (docs/COLLECT.md). Replaces --cost-limit.",
    ),
    schedule_mode: str = typer.Option(
        "continue", "--schedule-mode", help="continue: one agent sees the schedule's limits in turn; restart: a fresh agent per stage (several runs in one file)."
    ),
    n_envs: int = typer.Option(1, "--n-envs", help="Parallel envs; more than 1 runs each in a worker process that steps a whole rollout segment at a time, to use more cores (see docs/COLLECT.md)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the agent and the envs (stage i of a restart schedule uses seed + i)."),
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted or killed collect into the same --out file: its saved agent trains the steps still owed, with new seeds (no episode repeats)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing --out file and agent."),
    rollout_steps: int = typer.Option(2048, "--rollout-steps", help="Env steps per PPO update, over all envs (n_steps = rollout_steps / n_envs)."),
    batch_size: int = typer.Option(64, "--batch-size", help="PPO minibatch size."),
    n_epochs: int = typer.Option(10, "--epochs", help="PPO epochs per update."),
    learning_rate: float = typer.Option(3e-4, "--lr", help="Adam learning rate."),
    pid: str = typer.Option("0.05,0.01,0.05", "--pid", help="PID gains Kp,Ki,Kd of the Lagrange multiplier update (Stooke et al. 2020)."),
    log_std_init: float = typer.Option(
        0.0, "--log-std-init", help="PPO's initial log standard deviation of its Gaussian actions (SB3's log_std_init): "
        "0 is noise of std 1 on actions in [-1, 1]; -1 (std 0.37) keeps a Bullet drone from flipping, -2 (std 0.14) a highway car longer on the road while it learns (docs/COLLECT.md)."
    ),
    threads: int = o.threads_option(help="Torch threads in the main process (1 is fastest for these small networks)."),
    device: str = typer.Option("cpu", "--device", help=o.DEVICE_HELP + " PPO's small networks step fastest on the CPU."),
    log_dir: Optional[Path] = typer.Option(None, "--log-dir", help="Folder for the SB3 logger's CSV and TensorBoard files (default: <out stem>_logs/; `diam plot` draws it)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the progress bar."),
    as_json: bool = o.json_option(),
    torch_threads: Optional[int] = o.torch_threads_alias(),
) -> None:
    """Train PPO-Lagrangian on TASK and record every finished episode into a dataset file.

    Each episode is flushed as it ends: Ctrl-C or a kill keeps every finished episode, and
    --resume continues into the same file.
    """
    from diam.pipeline import CollectSettings, collect
    from diam.pipeline.settings import beside, resolved_device

    s = CollectSettings(task=task, steps=steps, out=out, cost_limits=cost_limit or None, schedule=cost_limit_schedule,
                        schedule_mode=schedule_mode, n_envs=n_envs, seed=seed, resume=resume, force=force,
                        rollout_steps=rollout_steps, batch_size=batch_size, n_epochs=n_epochs,
                        learning_rate=learning_rate, pid=pid, log_std_init=log_std_init,
                        torch_threads=threads if torch_threads is None else torch_threads, device=device,
                        log_dir=log_dir or beside(out, "logs"))
    previous = signal.signal(signal.SIGTERM, _sigterm_to_interrupt)
    try:
        result = collect(s, progress=progress and not as_json)
    finally:
        signal.signal(signal.SIGTERM, previous)
    if as_json:
        from dataclasses import asdict

        o.print_json({**asdict(result), "steps_per_second": result.steps_per_second, "device": resolved_device(s.device),
                      "log_dir": None if s.log_dir is None else str(s.log_dir)})
        if result.interrupted:
            raise typer.Exit(130)
        return
    console = o.console(stderr=True)
    lam = ", ".join(f"{n}={m:.3g}" for n, m in zip(result.cost_names, result.multipliers))
    console.print(
        f"{'interrupted: kept' if result.interrupted else 'wrote'} {result.n_episodes} episodes "
        f"({result.n_transitions} transitions) to {result.out}; agent {result.agent_path}; "
        f"{result.env_steps} env steps in {result.seconds:.1f} s ({result.steps_per_second:,.0f}/s) on {resolved_device(s.device)}; multipliers {lam}; logs in {s.log_dir}"
    )
    if result.interrupted:
        raise typer.Exit(130)


def register(app: typer.Typer) -> None:
    app.command("collect")(collect_command)
