"""``diam demo``: the whole pipeline on a small built-in default, through the real commands."""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.console import Console
from rich.rule import Rule


def _run(app: typer.Typer, args: list[str]) -> None:
    """Run one diam command exactly as a user would type it (same options, same checks)."""
    command = typer.main.get_command(app)
    # Without standalone mode a failed step returns its exit code instead of exiting: stop there.
    code = command.main(args=args, prog_name="diam", standalone_mode=False)
    if isinstance(code, int) and code != 0:
        raise typer.Exit(code)


def demo_command(
    task: str = typer.Option("BallCircle", help="Task to run the demo on (see `diam tasks`)."),
    out: Path = typer.Option(Path("demo_out"), help="Folder for the dataset, weights, model and results."),
    steps: int = typer.Option(40_000, help="Environment steps of online PPO-Lagrangian data collection."),
    train_steps: int = typer.Option(6_000, help="Gradient steps of offline BCQ-Lag training (its `diam train` default)."),
    cost_limit: float = typer.Option(20.0, help="Episode cost threshold kappa."),
    beta: float = typer.Option(0.4, help="DIAM entropy temperature."),
    episodes: int = typer.Option(5, help="Evaluation episodes."),
    seed: int = typer.Option(0, help="Seed for every step."),
    force: bool = typer.Option(False, "--force", help="Overwrite earlier demo outputs."),
) -> None:
    """Collect a small dataset, weigh it with DIAM, train BCQ-Lag on it and evaluate (about 3.5 minutes on 2 cores; at the defaults the policy comes out safe, see README)."""
    from diam.cli.app import app

    console = Console()
    out.mkdir(parents=True, exist_ok=True)
    data, weights, model, results = (out / n for n in ("data.h5", "weights.h5", "model.zip", "results.json"))
    limit = str(cost_limit)
    again = ["--force"] if force else []
    # A schedule from tempting to conservative limits gives both kinds of trajectory to reweigh.
    stages = [
        ("collect", ["collect", task, "--steps", str(steps), "--cost-limit-schedule", "60,30,10",
                     "--seed", str(seed), "--out", str(data), *again]),
        ("data info", ["data", "info", str(data), "--cost-limit", limit]),
        ("weigh", ["weigh", str(data), "--method", "diam", "--beta", str(beta), "--cost-limit", limit,
                   "--out", str(weights), "--plot", str(out / "weights.png"), *again]),
        ("train", ["train", "--algo", "bcq-lag", "--data", str(data), "--weights", str(weights), "--cost-limit", limit,
                   "--steps", str(train_steps), "--seed", str(seed), "--out", str(model), *again]),
        ("eval", ["eval", str(model), "--episodes", str(episodes), "--seeds", str(seed), "--out", str(results), *again]),
    ]
    start = time.time()
    for name, args in stages:
        console.print(Rule(f"diam {' '.join(args[:1])}  ({name})"))
        console.print("[dim]$ diam " + " ".join(args) + "[/dim]")
        _run(app, args)
    console.print(Rule())
    console.print(f"demo finished in {time.time() - start:.0f} s; outputs in {out}/")


def register(app: typer.Typer) -> None:
    app.command("demo")(demo_command)
