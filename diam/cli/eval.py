"""``diam eval``: run saved models on their dataset's task; normalized reward and cost per constraint."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from diam.checks import numbers
from diam.cli import options as o
from diam.errors import DiamError


def split_models_and_seeds(models: list[str], seeds: list[str] | None) -> tuple[list[str], list[int]]:
    """Accept ``--seeds 0 1 2`` as well as ``--seeds 0,1,2`` or a repeated ``--seeds``.

    Click gives an option one value, so in ``--seeds 0 1 2`` the 1 and 2 land among the model
    paths; integers that are not existing files are taken back as seeds (only when --seeds is used).
    """
    parsed = numbers(seeds, "seed", int)
    paths: list[str] = []
    for m in models:
        if seeds and m.lstrip("-").isdigit() and not Path(m).exists():
            parsed.append(int(m))
        else:
            paths.append(m)
    if not paths:
        raise DiamError("give at least one model file")
    return paths, parsed or [0]


def eval_command(
    models: list[str] = typer.Argument(..., help="Model files from `diam train` (one per training seed aggregates into mean ± std)."),
    episodes: int = typer.Option(20, "--episodes", help="Episodes per model and env seed."),
    seeds: Optional[list[str]] = typer.Option(None, "--seeds", help="Env seeds: '--seeds 0 1 2' or '--seeds 0,1,2' (default 0). Each model runs --episodes episodes per seed."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Results JSON (default: <first model>_eval.json); written atomically."),
    markdown: Optional[Path] = typer.Option(None, "--markdown", help="Also write the table as markdown (paper layout)."),
    label: Optional[str] = typer.Option(None, "--label", help="Row name for these models in the table (default: the algorithm's name)."),
    n_envs: int = typer.Option(1, "--n-envs", help="Envs stepped together in one VecEnv."),
    target_return: Optional[float] = typer.Option(None, "--target-return", help="CDT only: episode reward target (default: the best return among the dataset's trajectories within every cost limit)."),
    target_cost: Optional[list[str]] = typer.Option(None, "--target-cost", help="CDT only: episode cost target per constraint, '20' or '20,5,5' (default: the cost limits)."),
    task: Optional[str] = typer.Option(None, "--task", help="Run the models on this task instead of the one they record (needed for models trained on a file that names none, e.g. DSRL's); its observation/action sizes must match the models'."),
    device: str = o.device_option("cpu"),
    video: Optional[Path] = typer.Option(
        None, "--video", help="Folder to record each model's first --video-episodes episodes into as MP4 "
        "(gymnasium's RecordVideo on the task's rgb_array frames, headless; needs the video extra)."),
    video_episodes: int = typer.Option(1, "--video-episodes", help="Episodes recorded per model with --video (env seeds from the first --seeds)."),
    as_json: bool = o.json_option(),
    force: bool = typer.Option(False, "--force", help="Overwrite --out / --markdown if they exist."),
) -> None:
    """Evaluate models on their task: raw and normalized reward, normalized cost per constraint, safe or not.

    Normalized reward uses DSRL's reference range for the Bullet paper tasks and the training
    dataset's own min/max episode reward elsewhere (the output says which). Normalized cost is
    episode cost / cost limit; safe means every normalized cost <= 1. Several models of the same
    algorithm and task are aggregated as mean ± std (the paper's table layout).
    """
    from diam.evaluation import rich_table, summarize
    from diam.pipeline import EvalSettings, evaluate

    paths, seed_list = split_models_and_seeds(models, seeds)
    first = Path(paths[0]).with_suffix("")
    # With --json the document goes to stdout; a results file only where --out asks for one, so a
    # script can run the same command twice.
    default_out = None if as_json else first.with_name(first.name + "_eval.json")
    s = EvalSettings(models=tuple(paths), episodes=episodes, seeds=tuple(seed_list),
                     out=out or default_out, markdown=markdown, label=label,
                     n_envs=n_envs, target_return=target_return, target_costs=target_cost, task=task,
                     device=device, video=video, video_episodes=video_episodes, force=force)
    if as_json:
        outcome = evaluate(s)
        o.print_json({**outcome.to_dict(s), "out": None if s.out is None else str(s.out),
                      "videos": [str(v) for v in outcome.videos]})
        return
    console = o.console()
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    # One step per (model, env seed), each --episodes episodes; each result prints above the bar.
    with Progress(TextColumn("eval"), BarColumn(bar_width=24), MofNCompleteColumn(), TextColumn(f"x {s.episodes} episodes"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=True,
                  disable=not console.is_terminal) as bar:
        job = bar.add_task("eval", total=len(s.models) * len(s.seeds))

        def done(r) -> None:
            bar.console.print(f"{Path(r.model_path).name} seed {r.seed}: {summarize(r)}")
            bar.advance(job)

        result = evaluate(s, on_result=done)
    console.print(rich_table(result.aggregates, title="normalized reward and cost (mean ± std)"))
    for task, text in sorted({(r.task, r.normalization.describe()) for r in result.results}):
        console.print(f"normalized reward for {task}: {text}")
    from diam.pipeline.settings import resolved_device

    console.print(f"wrote {s.out} (policies ran on {resolved_device(s.device)})")
    if result.videos:
        console.print(f"recorded {len(result.videos)} video(s) in {s.video}")


def register(app: typer.Typer) -> None:
    app.command("eval")(eval_command)
