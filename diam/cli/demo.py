"""``diam demo``: the whole pipeline on a small built-in default, through ``diam.pipeline``."""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.rule import Rule

from diam.cli import options as o

# One fresh agent per limit, DSRL's way of filling the reward-cost plane (Liu et al. 2023): the
# agent at 10 gives conservative episodes, the one at 40 tempting ones, the one at 20 the frontier
# between them. On 40k steps of one agent (60,30,10) the best safe episode reached 0.33 normalized
# and every learner stood still; these 240k steps reach 0.68 (docs/RESULTS.md, the demo).
SCHEDULE = "10,20,40"
SCHEDULE_MODE = "restart"
N_ENVS = 2


def demo_command(
    task: str = typer.Option("BallCircle", help="Task to run the demo on (see `diam tasks`)."),
    out: Path = typer.Option(Path("demo_out"), "--out", "-o", help="Folder for the dataset, weights, model and results."),
    steps: int = typer.Option(240_000, help="Environment steps of online PPO-Lagrangian data collection, over all three agents."),
    algo: str = typer.Option("bcq-lag", "--algo", help="Offline learner trained on the DIAM weights (any `diam train --algo`)."),
    train_steps: int = typer.Option(0, help="Gradient steps of offline training (0: the learner's `diam train` default, BCQ-Lag 6,000)."),
    cost_limit: float = typer.Option(20.0, "--cost-limit", "-c", help="Episode cost threshold kappa."),
    beta: float = typer.Option(0.4, help="DIAM entropy temperature."),
    episodes: int = typer.Option(20, help="Evaluation episodes (20: a safe/unsafe verdict outside the evaluation noise)."),
    seed: int = typer.Option(0, help="Seed for every step."),
    threads: int = o.threads_option(2, help="Torch CPU threads for training: the demo runs alone, so 2 uses both cores of a small machine (1: the bench's setting)."),
    device: str = typer.Option("auto", "--device", help=o.DEVICE_HELP + " Used by training and evaluation; collection's PPO stays on the CPU."),
    force: bool = typer.Option(False, "--force", help="Overwrite earlier demo outputs."),
) -> None:
    """Collect a small dataset, weigh it with DIAM, train BCQ-Lag on it and evaluate (about 5 minutes on 2 cores; the README says how its policy came out)."""
    from diam.checks import output_folder
    from diam.cli.weigh import print_report
    from diam.evaluation import markdown_table
    from diam.pipeline import CollectSettings, EvalSettings, TrainSettings, WeighSettings, collect, evaluate, train, weigh

    output_folder(out, "demo folder")
    # Every job's settings are built (and so checked) before the first job starts.
    c = CollectSettings(task=task, steps=steps, schedule=SCHEDULE, schedule_mode=SCHEDULE_MODE, n_envs=N_ENVS, seed=seed,
                        out=out / "data.h5", force=force)
    w = WeighSettings(data=c, method="diam", beta=beta, cost_limits=cost_limit, out=out / "weights.h5",
                      plot=out / "weights.png", force=force)
    t = TrainSettings(algo=algo, data=c, weights=w, cost_limits=cost_limit, steps=train_steps or None, seed=seed,
                      out=out / "model.zip", threads=threads, device=device, force=force)
    e = EvalSettings(models=(t,), episodes=episodes, seeds=(seed,), out=out / "results.json",
                     device="cpu" if device == "auto" else device, force=force)
    console = o.console()
    start = time.time()
    console.print(Rule(f"collect: PPO-Lagrangian on {task}, {steps} env steps, one agent per cost limit {SCHEDULE}"))
    res = collect(c, progress=True)
    if res.interrupted:
        raise typer.Exit(130)
    console.print(f"wrote {res.n_episodes} episodes ({res.n_transitions} transitions) to {res.out}")
    console.print(Rule(f"weigh: DIAM, beta {beta:g}, cost limit {cost_limit:g}"))
    print_report(weigh(w).weighting, c.out, w.out)
    console.print(Rule(f"train: {t.label} for {t.steps} steps on the DIAM weights"))
    trained = train(t, progress=True, notify=console.print)
    console.print(Rule(f"eval: {episodes} episodes"))
    evaluation = evaluate(e)
    console.print(markdown_table(evaluation.aggregates))
    if trained.multipliers is not None and trained.cost_estimates is not None:
        # What the multiplier read beside what the policy did: an estimate far from the measured
        # cost is why a multiplier holds the policy too much or too little.
        clip = trained.model.lagrangian.max_multiplier
        for name, mult, read, measured in zip(trained.model.cost_names, trained.multipliers, trained.cost_estimates,
                                              evaluation.results[0].cost):
            console.print(f"{name}: the multiplier ended at {mult:.3g} (range 0-{clip:g}); the episode cost it read "
                          f"{read:.1f}, the evaluation measured {measured:.1f}")
    console.print(Rule())
    console.print(f"demo finished in {time.time() - start:.0f} s; outputs in {out}/")


def register(app: typer.Typer) -> None:
    app.command("demo")(demo_command)
