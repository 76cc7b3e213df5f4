"""``diam train``: fit an offline learner on a dataset (optionally weighted) and save model.zip."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from diam.cli import options as o


def train_command(
    data: Optional[Path] = o.data_argument(),
    algo: str = typer.Option(..., "--algo", help="Learner: bc, bc-safe (BC on the Safe trajectories), bcq-lag, bear-lag, cpq, coptidice, cdt."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="Trajectory weights made for this dataset by `diam weigh` (.h5 or .npy); default: uniform over transitions."),
    cost_limit: list[str] = typer.Option(["20"], "--cost-limit", "-c", help="Episode cost limit: one number for every constraint, or '20,5,5' with one per constraint."),
    task: Optional[str] = typer.Option(None, "--task", help="The dataset's task, for a file that records none (DSRL files); saved in the model, so `diam eval` needs no --task. Its observation/action sizes must match the data."),
    steps: int = typer.Option(0, "--steps", help="Gradient steps to train for (0: the learner's default, sized to a few minutes on one core: BCQ-Lag 6000, BEAR-Lag and CPQ 5000, others 10000)."),
    seed: int = typer.Option(0, "--seed", help="Random seed (networks, batch sampling, eval envs)."),
    out: Path = typer.Option(Path("model.zip"), "--out", "-o", help="Where to write the trained model (written atomically)."),
    config: Optional[Path] = typer.Option(
        None, "--config", help="Hyperparameter file (YAML, rl-zoo3 style): a block per task (or 'default'), a block per "
        "learner, e.g. 'BallCircle: {bcq-lag: {batch_size: 128}}'; --param overrides it. Every run writes its resolved "
        "hyperparameters as <log dir>/config.yaml, which --config reads back."),
    param: Optional[list[str]] = typer.Option(None, "--param", help="Learner hyperparameter key=value, repeatable, e.g. --param batch_size=256 --param policy_kwargs.net_arch=[64,64]; --param learning_rate=lin_1e-3 decays the rate linearly to 0 (rl-zoo3's notation)."),
    eval_freq: int = typer.Option(0, "--eval-freq", help="Evaluate on the dataset's task every N steps, logging eval/ figures (0: every steps/5; -1: never)."),
    eval_episodes: int = typer.Option(5, "--eval-episodes", help="Episodes per periodic evaluation."),
    checkpoint_freq: int = typer.Option(0, "--checkpoint-freq", help="Save a checkpoint every N steps into <out>_checkpoints/ (0: every steps/5; -1: never)."),
    log_dir: Optional[Path] = typer.Option(None, "--log-dir", help="Folder for the SB3 logger's CSV and TensorBoard files, and with periodic evaluations curves.png (reward, cost, cost estimate and multiplier against steps; default: <out>_logs/)."),
    log_interval: int = typer.Option(1000, "--log-interval", help="Steps between training-log rows."),
    threads: int = o.threads_option(help=o.THREADS_HELP + " 2 pays on an otherwise idle machine."),
    device: str = o.device_option(),
    precision: str = typer.Option("fp32", "--precision", help="fp32, or bf16: the gradient steps' matmuls in bfloat16 (weights, optimizer and predict stay float32); faster where the CPU has AMX or the GPU bfloat16 units, refused where bfloat16 is not native."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the rich progress bar."),
    as_json: bool = o.json_option(),
    force: bool = typer.Option(False, "--force", help="Overwrite --out if it exists."),
    data_alias: Optional[Path] = o.data_alias(),
) -> None:
    """Train an offline learner from a dataset and save it as model.zip.

    Example: diam train data.h5 --algo bcq-lag --weights w.h5 --cost-limit 20 --steps 10000 --out model.zip
    """
    from diam.pipeline import TrainSettings, train
    from diam.pipeline.settings import beside, parse_params

    console = o.console(stderr=True)
    s = TrainSettings(algo=algo, data=o.one_input(data, data_alias), out=out, weights=weights, cost_limits=cost_limit,
                      steps=steps or None, seed=seed, params=parse_params(param), eval_freq=eval_freq,
                      eval_episodes=eval_episodes, checkpoint_freq=checkpoint_freq,
                      log_dir=log_dir or beside(out, "logs"), log_interval=log_interval, threads=threads,
                      device=device, precision=precision, task=task, config=config, force=force)
    if as_json:
        result = train(s, progress=False)
        o.print_json(result.summary())
        return
    result = train(s, progress=progress, notify=console.print, log_stdout=True)
    if result.last_eval is not None:
        from diam.evaluation import summarize

        console.print(f"last evaluation: {summarize(result.last_eval)}; normalization: {result.last_eval.normalization.describe()}")
    curves = f", curves {result.curves}" if result.curves else ""
    console.print(f"saved {out} (logs in {s.log_dir}{curves}; {result.seconds:.1f} s on {result.model.device})", markup=False)


def register(app: typer.Typer) -> None:
    app.command("train")(train_command)
