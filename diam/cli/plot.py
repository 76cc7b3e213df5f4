"""``diam plot``: training curves from the SB3 logs of `diam train` and `diam collect` (or any SB3 progress.csv)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def log_folder(path: Path) -> Path:
    """A log folder, a progress.csv, a model.zip or a dataset .h5 whose logs sit beside it."""
    from diam.pipeline.settings import beside

    if path.suffix.lower() in (".zip", ".h5", ".hdf5"):
        return beside(path, "logs")
    return path


def limit_names(folder: Path, limits: list[float]) -> list[str]:
    """Legend names for the limits: the constraint names the first log uses where every limit is
    the same (a log's column order is not the task's), else "#1", "#2", ... in the given order."""
    from diam.evaluation.curves import read_progress

    names = sorted({k.rsplit("/", 1)[1] for k in read_progress(folder) if k.startswith(("eval/cost/", "lagrangian/multiplier/"))})
    if len(names) == len(limits) and len(set(limits)) == 1:
        return names
    return ["cost"] if len(limits) == 1 else [f"#{i + 1}" for i in range(len(limits))]


def plot_command(
    runs: list[Path] = typer.Argument(..., help="Logs: model.zip files from `diam train` or data.h5 files from `diam collect` (their <name>_logs/ is read), log folders or progress.csv files."),
    out: Path = typer.Option(..., "--out", "-o", help="Figure to write (.png, .pdf or .svg); written atomically."),
    label: Optional[list[str]] = typer.Option(None, "--label", help="Legend name per run, in order (default: the file or folder name)."),
    cost_limit: Optional[list[str]] = typer.Option(None, "--cost-limit", "-c", help="Draw the limit on the cost panel: one number for every constraint or '20,5,5'."),
    title: Optional[str] = typer.Option(None, "--title", help="Figure title."),
    force: bool = typer.Option(False, "--force", help="Overwrite --out if it exists."),
) -> None:
    """Plot reward, measured and estimated cost, and the Lagrange multiplier against steps.

    Every diam learner logs `lagrangian/multiplier/<cost>` and `lagrangian/cost_estimate/<cost>`
    (the learner's own estimate of its episode cost), and `diam train`'s periodic evaluations log
    `eval/normalized_reward` and `eval/cost/<cost>`: the estimate is drawn dashed beside the
    measured cost, so a multiplier that never settles shows why. A `diam collect` log (PPOLag,
    against env steps) has no evaluations: its rollout means `rollout/ep_rew_mean` and
    `rollout/ep_cost_mean_<cost>` fill the reward and cost panels.

    Example: diam plot bcq.zip bcq_safe.zip --label DIAM --label Safe --cost-limit 20 --out curves.png
    """
    from diam import checks
    from diam.errors import DiamError
    from diam.evaluation.curves import plot_training_curves

    labels = list(label or [])
    if labels and len(labels) != len(runs):
        raise DiamError(f"got {len(labels)} --label for {len(runs)} runs")
    folders = [log_folder(p) for p in runs]
    for p in folders:
        if not p.exists():
            raise DiamError(f"no training log at {p}")
    checks.output_path(out, force=force, inputs=folders)
    limits = checks.cost_limits(cost_limit) if cost_limit else None
    names = labels or [p.stem if p.suffix.lower() in (".zip", ".h5", ".hdf5") else (p.parent.name if p.name == "progress.csv" else p.name) for p in runs]
    plot_training_curves(dict(zip(names, folders)), out, title=title,
                         cost_limits=None if limits is None else dict(zip(limit_names(folders[0], [float(v) for v in limits]), map(float, limits))))
    typer.echo(f"wrote {out}")


def register(app: typer.Typer) -> None:
    app.command("plot")(plot_command)
