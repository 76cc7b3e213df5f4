"""``diam train``: fit an offline learner on a dataset (optionally weighted) and save model.zip."""

from __future__ import annotations

import inspect
import json
import os
from pathlib import Path
from typing import Any, Optional

import typer

from diam.algos.registry import DISPLAY_NAMES
from diam.cli.options import parse_numbers
from diam.errors import DiamError

def parse_value(text: str) -> Any:
    """'3' -> 3, '1e-3' -> 0.001, 'true' -> True, '[64,64]' -> [64, 64], 'none' -> None, else the text."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_params(items: list[str] | None, cls: type, algo: str) -> dict[str, Any]:
    """``key=value`` strings -> constructor kwargs; ``policy_kwargs.key=value`` goes to the policy."""
    allowed = set(inspect.signature(cls.__init__).parameters) - {"self", "policy", "env", "dataset", "weights",
                                                                 "cost_limit", "seed", "_init_setup_model"}
    out: dict[str, Any] = {}
    for item in items or ():
        if "=" not in item:
            raise DiamError(f"--param expects key=value, got '{item}'")
        key, value = (s.strip() for s in item.split("=", 1))
        if key.startswith("policy_kwargs."):
            out.setdefault("policy_kwargs", {})[key.split(".", 1)[1]] = parse_value(value)
            continue
        if key not in allowed:
            raise DiamError(f"unknown parameter '{key}' for {algo}; known: {', '.join(sorted(allowed))}")
        out[key] = parse_value(value)
    return out


def parse_cost_limits(values: list[str]) -> list[float]:
    """'20' or '20,5,5' (or the option repeated) -> floats, each > 0."""
    limits = parse_numbers(values, "cost limit")
    if not limits:
        raise DiamError("give at least one cost limit")
    bad = [x for x in limits if not x > 0 or x == float("inf")]
    if bad:
        raise DiamError(f"cost limits must be finite and > 0, got {bad[0]:g}")
    return limits


def build_model(algo: str, data: str | os.PathLike, weights: str | os.PathLike | None, cost_limits: list[float],
                seed: int, params: dict[str, Any], tensorboard_log: str | None = None, verbose: int = 0):
    """Construct a registered learner on a dataset; ``bc-safe`` builds its Safe weights itself."""
    from diam.algos.registry import algorithm_class
    from diam.datasets import Trajectories, check_cost_limits, load_dataset, safe_mask

    cls = algorithm_class(algo)
    ds = load_dataset(data)
    limits = check_cost_limits(cost_limits, ds.n_costs)
    w: Any = str(weights) if weights is not None else None
    if algo == "bc-safe":
        if weights is not None:
            raise DiamError("bc-safe builds its own Safe weights; drop --weights (or use --algo bc)")
        mask = safe_mask(Trajectories.from_dataset(ds), limits)
        if not mask.any():
            raise DiamError(f"no trajectory in {data} is within the cost limits {limits.tolist()}: the Safe set is empty")
        w = mask.astype(float)
    kwargs = dict(params)
    try:
        model = cls("MlpPolicy", dataset=ds, weights=w, cost_limit=limits.tolist(), seed=seed,
                    tensorboard_log=tensorboard_log, verbose=verbose, **kwargs)
    except TypeError as exc:
        raise DiamError(f"cannot build {algo} with these parameters: {exc}") from None
    model.algo_name = algo
    model.algo_label = DISPLAY_NAMES.get(algo, algo)
    return model


def _save_atomic(model, out: Path, force: bool) -> None:
    from diam.utils_io import atomic_path

    with atomic_path(out, force=force) as tmp:
        with open(tmp, "wb") as fh:
            model.save(fh)


def register(app: typer.Typer) -> None:
    @app.command("train")
    def train(
        algo: str = typer.Option(..., "--algo", help="Learner: bc, bc-safe (BC on the Safe trajectories), bcq-lag, bear-lag, cpq, coptidice, cdt."),
        data: Path = typer.Option(..., "--data", help="Dataset file (HDF5, diam or DSRL format)."),
        weights: Optional[Path] = typer.Option(None, "--weights", help="Trajectory weights made for this dataset by `diam weigh` (.h5 or .npy); default: uniform over transitions."),
        cost_limit: list[str] = typer.Option(["20"], "--cost-limit", help="Episode cost limit: one number for every constraint, or '20,5,5' with one per constraint."),
        steps: int = typer.Option(0, "--steps", help="Gradient steps to train for (0: the learner's default, sized to a few minutes on one core: BCQ-Lag 6000, BEAR-Lag and CPQ 5000, others 10000)."),
        seed: int = typer.Option(0, "--seed", help="Random seed (networks, batch sampling, eval envs)."),
        out: Path = typer.Option(Path("model.zip"), "--out", help="Where to write the trained model (written atomically)."),
        param: Optional[list[str]] = typer.Option(None, "--param", help="Learner hyperparameter key=value, repeatable, e.g. --param batch_size=256 --param policy_kwargs.net_arch=[64,64]."),
        eval_freq: int = typer.Option(0, "--eval-freq", help="Evaluate on the dataset's task every N steps, logging eval/ figures (0: every steps/5; -1: never)."),
        eval_episodes: int = typer.Option(5, "--eval-episodes", help="Episodes per periodic evaluation."),
        checkpoint_freq: int = typer.Option(0, "--checkpoint-freq", help="Save a checkpoint every N steps into <out>_checkpoints/ (0: every steps/5; -1: never)."),
        log_dir: Optional[Path] = typer.Option(None, "--log-dir", help="Folder for the SB3 logger's CSV and TensorBoard files (default: <out>_logs/)."),
        log_interval: int = typer.Option(1000, "--log-interval", help="Steps between training-log rows."),
        threads: int = typer.Option(1, "--threads", help="Torch CPU threads. 1 is robust when anything else runs; on an otherwise idle 2-core machine 2 was 1.5x faster for BCQ-Lag (benchmarks/results/bcq_lag_speed.md)."),
        progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the rich progress bar."),
        force: bool = typer.Option(False, "--force", help="Overwrite --out if it exists."),
    ) -> None:
        """Train an offline learner from a dataset and save it as model.zip.

        Example: diam train --algo bcq-lag --data data.h5 --weights w.h5 --cost-limit 20 --steps 10000 --out model.zip
        """
        from rich.console import Console

        from diam.algos.registry import algorithm_class
        from diam.utils_io import check_output_path

        console = Console(stderr=True)
        if steps == 0:
            steps = int(algorithm_class(algo).default_train_steps)
        if steps < 1:
            raise DiamError(f"--steps must be >= 1, got {steps}")
        if eval_episodes < 1:
            raise DiamError(f"--eval-episodes must be >= 1, got {eval_episodes}")
        if threads < 1:
            raise DiamError(f"--threads must be >= 1, got {threads}")
        limits = parse_cost_limits(cost_limit)
        cls = algorithm_class(algo)  # unknown algorithm -> one line, before any file is read
        kwargs = parse_params(param, cls, algo)
        if "torch_threads" in inspect.signature(cls.__init__).parameters:
            kwargs.setdefault("torch_threads", threads)
        check_output_path(out, force)
        if not data.exists():
            raise DiamError(f"dataset file {data} does not exist")
        if weights is not None and not weights.exists():
            raise DiamError(f"weights file {weights} does not exist")
        stem = out.with_suffix("") if out.suffix == ".zip" else out
        log_dir = log_dir or Path(f"{stem}_logs")

        from stable_baselines3.common.callbacks import CheckpointCallback
        from stable_baselines3.common.logger import configure

        model = build_model(algo.lower(), data, weights, limits, seed, kwargs)
        model.train_info = {"data": str(data), "weights": str(weights) if weights else None, "steps": steps, "seed": seed,
                            "cost_limits": list(map(float, model.cost_limits)), "params": param or []}
        model.set_logger(configure(str(log_dir), ["stdout", "csv", "tensorboard"]))
        callbacks = []
        every = lambda f: max(1, steps // 5) if f == 0 else f  # noqa: E731
        if checkpoint_freq >= 0:
            callbacks.append(CheckpointCallback(every(checkpoint_freq), str(Path(f"{stem}_checkpoints")), name_prefix=stem.name))
        eval_cb = None
        if eval_freq >= 0:
            from diam.evaluation import CostEvalCallback, make_eval_env, normalization_for_model

            if model.env_id:
                # Build the env (Bullet redirects stdout while building) before the progress bar starts.
                try:
                    env = make_eval_env(model.env_id)
                except DiamError as exc:
                    console.print(f"[yellow]no periodic evaluation: {exc}[/yellow]")
                else:
                    eval_cb = CostEvalCallback(env, every(eval_freq), eval_episodes, seed=seed + 10_000,
                                               normalization=normalization_for_model(model))
                    callbacks.append(eval_cb)
            else:
                console.print("[yellow]no periodic evaluation: the dataset names no task (env_id)[/yellow]")
        console.print(f"training {model.algo_label} on {data} ({model.dataset.n_transitions} transitions, "
                      f"{len(model.cost_names)} constraint(s), limits {model.cost_limits.tolist()}) for {steps} steps")
        model.learn(steps, callback=callbacks, progress_bar=progress, log_interval=log_interval)
        if eval_cb is not None and eval_cb.last is not None:
            from diam.evaluation import summarize

            console.print(f"last evaluation: {summarize(eval_cb.last)}; normalization: {eval_cb.last.normalization.describe()}")
        _save_atomic(model, out, force)
        console.print(f"saved {out} (logs in {log_dir})")
