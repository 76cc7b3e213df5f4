"""``diam data``: inspect a dataset file (``info``) and plot its episodes (``plot``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from diam.cli import options as o
from diam.errors import DiamError


data_app = typer.Typer(
    help="Inspect offline datasets (sizes, reward/cost quantiles, safe fractions, reward-cost plots) and reshape them with DSRL's filters.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

COST_LIMIT_HELP = (
    "Cost threshold(s) for the safe fraction. One number applies to every constraint; "
    "'20,5,5' gives one per constraint. Repeat the option for several threshold sets."
)


def _load(path: Path):
    from diam.datasets import Trajectories, load_dataset

    ds = load_dataset(path)
    return ds, Trajectories.from_dataset(ds)


def _fmt(x: float) -> str:
    return f"{x:.4g}" if abs(x) < 1e5 else f"{x:.3e}"


def _task_range(task: str | None, env_id: str | None) -> tuple[str | None, tuple[float, float] | None]:
    """Reward range for normalization: from --task (must exist), else from the file's env id if known."""
    if task is not None:
        from diam.wrappers import resolve_task

        info = resolve_task(task)
        return info.task_id, info.reward_range
    if env_id:
        try:
            from diam.wrappers import resolve_task

            info = resolve_task(str(env_id))
        except Exception:  # an env id diam does not know (or cannot load) only loses the normalized row
            return None, None
        return info.task_id, info.reward_range
    return None, None


@data_app.command("info")
def info_command(
    data: Optional[Path] = o.data_argument(),
    cost_limit: Optional[list[str]] = typer.Option(None, "--cost-limit", "-c", help=COST_LIMIT_HELP),
    task: Optional[str] = typer.Option(
        None, "--task", help="Task id whose DSRL reward range normalizes the returns (default: the file's env id, if known)."
    ),
    as_json: bool = o.json_option(),
    data_alias: Optional[Path] = o.data_alias(),
) -> None:
    """Show sizes, env id, cost names, reward / cost-return quantiles, episode lengths and safe fractions."""
    from diam.datasets import normalize_return
    from diam.checks import cost_limits
    from diam.datasets.stats import dataset_stats

    file = o.one_input(data, data_alias)
    for text in cost_limit or ():
        cost_limits(text)  # a bad threshold fails before a possibly large read (the count after it)
    if task is not None:
        _task_range(task, None)  # unknown task: fail before reading the file
    ds, traj = _load(file)
    stats = dataset_stats(ds, cost_limit, traj=traj)
    task_id, reward_range = _task_range(task, ds.env_id)
    normalized = None
    if reward_range is not None and reward_range[1] > reward_range[0]:
        def normalized(x: float) -> float:
            return float(normalize_return(x, *reward_range))

    if as_json:
        out = stats.to_dict()
        out["task_id"] = task_id
        out["reward_range"] = list(reward_range) if reward_range else None
        out["normalized_return_quantiles"] = [normalized(x) for x in stats.episode_return.quantiles()] if normalized else None
        typer.echo(json.dumps(out, indent=2, default=str))
        return

    console = o.console()
    head = Table(title=f"dataset {file}", show_header=False)
    head.add_column("field", style="bold")
    head.add_column("value")
    head.add_row("env id", str(stats.env_id) if stats.env_id else "(not recorded)")
    if task_id:
        head.add_row("task", f"{task_id}" + (f"  (reward range {reward_range[0]:.4g} to {reward_range[1]:.4g})" if reward_range else ""))
    head.add_row("transitions", f"{stats.n_transitions:,}")
    head.add_row("episodes", f"{stats.n_episodes:,}  ({stats.n_terminals:,} terminated, {stats.n_timeouts:,} timed out)")
    head.add_row("obs / act dims", f"{stats.obs_dim} / {stats.act_dim}")
    head.add_row("costs", ", ".join(stats.cost_names))
    schedule = stats.attrs.get("cost_limit_schedule")
    if isinstance(schedule, list) and len(schedule) > 1:  # a scheduled collect: every stage's limits
        head.add_row("cost limits", " -> ".join("/".join(f"{v:g}" for v in (st if isinstance(st, list) else [st]))
                                                       for st in schedule) + f" ({stats.attrs.get('schedule_mode', 'continue')})")
    elif "cost_limits" in stats.attrs:
        head.add_row("cost_limits", str(stats.attrs["cost_limits"]))
    for key in ("seed", "diam_version"):
        if key in stats.attrs:
            head.add_row(key, str(stats.attrs[key]))
    src = stats.attrs.get("filtered_from")
    if isinstance(src, dict):  # written by `diam data filter`
        head.add_row("filtered from", f"{src.get('file')} (fingerprint {src.get('fingerprint')}): "
                                      f"{src.get('kept')} of {src.get('episodes')} episodes kept")
        head.add_row("filter", json.dumps(stats.attrs.get("filter"), default=str))
    console.print(head)

    q = Table(title="per-episode returns and lengths")
    q.add_column("quantity")
    for name in ("min", "25%", "50%", "75%", "max", "mean", "std"):
        q.add_column(name, justify="right")

    def row(label, s):
        q.add_row(label, *(_fmt(x) for x in (*s.quantiles(), s.mean, s.std)))

    def reward_rows(label, s):
        row(label, s)
        if normalized is not None:
            q.add_row(f"{label} (norm.)", *(_fmt(normalized(x)) for x in s.quantiles()), "", "")

    reward_rows("reward", stats.episode_return)
    for s in stats.safety:  # the safe episodes' rewards: what a policy as safe as its data can imitate
        if s.safe_return is not None:
            reward_rows("reward, safe at " + ", ".join(f"{x:g}" for x in s.cost_limits), s.safe_return)
    for name, s in stats.episode_cost.items():
        row(f"cost {name}", s)
    row("length", stats.episode_length)
    console.print(q)

    if stats.safety:
        t = Table(title="safe episodes (cost return <= threshold)")
        t.add_column("thresholds")
        for name in stats.cost_names:
            t.add_column(name, justify="right")
        t.add_column("all", justify="right")
        t.add_column("n safe", justify="right")
        t.add_column("best safe reward" + (" (norm.)" if normalized is not None else ""), justify="right")
        for s in stats.safety:
            best = "none safe" if s.best_safe_return is None else _fmt(s.best_safe_return)
            if s.best_safe_return is not None and normalized is not None:
                best += f" ({_fmt(normalized(s.best_safe_return))})"
            t.add_row(
                ", ".join(f"{x:g}" for x in s.cost_limits),
                *(f"{s.per_constraint[n]:.1%}" for n in stats.cost_names),
                f"{s.all:.1%}",
                f"{s.n_safe:,} / {stats.n_episodes:,}",
                best,
            )
            # The data that tempt: an unconstrained learner imitates these (docs/COLLECT.md's targets).
            t.add_row("  above 2x", *(f"{s.above_twice[n]:.1%}" for n in stats.cost_names), "", "", "", style="dim")
        console.print(t)
    else:
        console.print("pass --cost-limit to see the fraction of safe episodes", style="dim")


@data_app.command("plot")
def plot_command(
    data: Optional[Path] = o.data_argument(),
    out: Path = typer.Option(..., "--out", "-o", help="Figure to write (.png, .pdf or .svg); written atomically."),
    cost_limit: Optional[list[str]] = typer.Option(
        None, "--cost-limit", "-c", help="Threshold line(s): one number for every constraint or 'k1,k2,...' one per constraint (one set: the figure draws one)."
    ),
    title: Optional[str] = typer.Option(None, "--title", help="Figure title (default: the file name and env id)."),
    force: bool = typer.Option(False, "--force", help="Overwrite OUT if it exists."),
    data_alias: Optional[Path] = o.data_alias(),
) -> None:
    """Scatter episode reward against episode cost, one panel per constraint, with the threshold line."""
    from diam.datasets.plots import plot_format, save_reward_cost_plot
    from diam.checks import cost_limits, output_path

    # Everything that can be refused is refused before the (possibly long) load.
    file = o.one_input(data, data_alias)
    if cost_limit and len(cost_limit) > 1:
        raise DiamError(f"data plot draws one threshold set, got {len(cost_limit)} --cost-limit (give 'k1,k2,...' once; "
                        "`diam data info` takes several)")
    cost_limit = cost_limit[0] if cost_limit else None
    plot_format(out)
    output_path(out, force, inputs=[file], what="figure")
    if cost_limit is not None:
        cost_limits(cost_limit)  # before the load; the count is checked against the file's costs in the plot
    ds, traj = _load(file)
    if title is None:
        title = f"{file.name}" + (f" ({ds.env_id})" if ds.env_id else "") + f": {traj.n:,} episodes"
    path = save_reward_cost_plot(traj, out, cost_limit, title=title, force=force)
    typer.echo(f"wrote {path} ({traj.n:,} episodes, {traj.n_costs} panel{'s' if traj.n_costs > 1 else ''})")


@data_app.command("filter")
def filter_command(
    data: Optional[Path] = o.data_argument(),
    out: Path = typer.Option(..., "--out", "-o", help="Filtered dataset file to write (.h5); written atomically, the input is only read."),
    skip_steps: int = typer.Option(
        0, "--skip-steps", help="Drop the episodes that start within each collect run's first N env steps (rows): "
        "a fresh agent's near-random episodes. Runs are the file's `runs` entries (row 0 for a file without them)."),
    outlier_z: Optional[float] = typer.Option(
        None, "--outlier-z", help="Drop episodes whose cost or reward return lies more than Z robust standard deviations "
        "(1.4826 x the median absolute deviation) from the median."),
    inpaint: Optional[list[str]] = typer.Option(
        None, "--inpaint", help="Drop every episode inside the box COST_LO,COST_HI,REWARD_LO,REWARD_HI of the "
        "reward-cost plane (DSRL's in-painting: a hole to generalize across). Repeat for several boxes."),
    frontier_below: Optional[float] = typer.Option(
        None, "--frontier-below", help="Drop episodes whose reward lies more than this fraction of the reward range below "
        "the frontier at their cost (the best reward at no higher cost): the poor bulk a regularized learner would imitate."),
    frontier_near: Optional[float] = typer.Option(
        None, "--frontier-near", help="DSRL's epsilon: drop episodes within this fraction of the reward range of the "
        "frontier, for a harder dataset."),
    bins: Optional[str] = typer.Option(
        None, "--bins", help="Density grid over (cost return, reward return): N, or COST_BINS,REWARD_BINS; "
        "with --max-per-bin and/or --min-per-bin."),
    max_per_bin: Optional[int] = typer.Option(None, "--max-per-bin", help="Density grid: a cell with more episodes keeps this many, drawn with --seed."),
    min_per_bin: int = typer.Option(1, "--min-per-bin", help="Density grid: a cell with fewer episodes loses them all."),
    cost: Optional[str] = typer.Option(None, "--cost", help="The constraint whose return is the x axis (default: the sum over constraints)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the density grid's subsample."),
    cost_limit: Optional[str] = typer.Option(
        None, "--cost-limit", "-c", help="Threshold(s) for the safe counts before and after and the plot's line: one number, or one per constraint."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Figure of the kept over the dropped episodes (.png, .pdf or .svg)."),
    force: bool = typer.Option(False, "--force", help="Overwrite --out and --plot if they exist."),
    as_json: bool = o.json_option(),
    data_alias: Optional[Path] = o.data_alias(),
) -> None:
    """Reshape a dataset in the reward-cost plane with DSRL's post-processing filters.

    The steps run in this order, each on what the earlier ones kept: --skip-steps, --outlier-z,
    --inpaint, --frontier-below, --frontier-near, the density grid. The output is a dataset
    (not weights) that records the filter and the source's fingerprint (`diam data info` shows
    them); any diam or DSRL file is accepted.
    """
    from diam.datasets.plane_filters import PlaneFilter
    from diam.pipeline import FilterSettings, filter_data

    file = o.one_input(data, data_alias)
    flt = PlaneFilter(cost=cost, skip_steps=skip_steps, outlier_z=outlier_z, regions=tuple(inpaint or ()),
                      frontier_below=frontier_below, frontier_near=frontier_near, bins=bins,
                      max_per_bin=max_per_bin, min_per_bin=min_per_bin, seed=seed)
    s = FilterSettings(data=file, out=out, filter=flt, cost_limits=cost_limit, plot=plot, force=force)
    res = filter_data(s)
    before, after = _plane_summary(res.source, res.result.keep, s.cost_limits)
    if as_json:
        o.print_json({"out": str(res.out), "plot": None if res.plot is None else str(res.plot), "filter": flt.to_dict(),
                      "steps": [st.__dict__ for st in res.result.steps], "before": before, "after": after})
        return
    console = o.console()
    t = Table(title="filter steps")
    for col in ("step", "dropped", "kept"):
        t.add_column(col, justify="left" if col == "step" else "right")
    for st in res.result.steps:
        t.add_row(st.name, f"{st.dropped:,}", f"{st.kept:,}")
    console.print(t)
    t = Table(title="before and after")
    t.add_column("")
    keys = [k for k in before if k != "episodes"]
    for col in ("episodes", *keys):
        t.add_column(col.replace("_", " "), justify="right")
    for label, d in (("before", before), ("after", after)):
        t.add_row(label, f"{d['episodes']:,}", *(_fmt(d[k]) if d[k] is not None else "-" for k in keys))
    console.print(t)
    typer.echo(f"wrote {res.out} ({res.result.n_kept:,} of {res.source.n:,} episodes)" + (f" and {res.plot}" if res.plot else ""))


@data_app.command("merge")
def merge_command(
    data: list[Path] = typer.Argument(..., help="Two or more dataset files of one task (same sizes and costs), merged in order.", metavar="DATA..."),
    out: Path = typer.Option(..., "--out", "-o", help="Merged dataset file to write (.h5); written atomically, the inputs are only read."),
    force: bool = typer.Option(False, "--force", help="Overwrite --out if it exists."),
) -> None:
    """Put the episodes of several datasets into one (e.g. PPO-Lagrangian's and `diam drive`'s);
    each source's fingerprint is recorded in the output."""
    from diam.pipeline import MergeSettings, merge

    s = MergeSettings(data=tuple(data), out=out, force=force)
    merged = merge(s)
    typer.echo(f"wrote {s.out} ({int(merged.episode_ends.sum()):,} episodes, {merged.n_transitions:,} transitions from {len(s.data)} files)")


def _plane_summary(traj, keep, cost_limits) -> tuple[dict, dict]:
    """Episodes, median reward, and with limits the safe count and the safe episodes' median and best reward."""
    import numpy as np

    from diam.datasets import safe_mask

    safe = safe_mask(traj, cost_limits) if cost_limits is not None else None

    def one(mask):
        d = {"episodes": int(mask.sum()), "median_reward": float(np.median(traj.returns[mask]))}
        if safe is not None:
            sm = mask & safe
            d["safe"] = int(sm.sum())
            d["safe_median_reward"] = float(np.median(traj.returns[sm])) if sm.any() else None
            d["best_safe_reward"] = float(traj.returns[sm].max()) if sm.any() else None
        return d

    return one(np.ones(traj.n, dtype=bool)), one(keep)


ROOT_HELP = "Minari's dataset folder (default: $MINARI_DATASETS_PATH, else ~/.minari/datasets)."


@data_app.command("export-minari")
def export_minari_command(
    data: Optional[Path] = o.data_argument(),
    dataset_id: str = typer.Option(..., "--id", help="Minari dataset id, e.g. diam/ballcircle/medium-v0 (namespace/name-vN)."),
    root: Optional[Path] = typer.Option(None, "--root", help=ROOT_HELP),
    force: bool = typer.Option(False, "--force", help="Replace a Minari dataset of the same id."),
    data_alias: Optional[Path] = o.data_alias(),
) -> None:
    """Write a dataset as a Minari dataset, costs included (infos["costs"], cost names in the metadata)."""
    from diam.checks import input_file, output_folder
    from diam.datasets import load_dataset
    from diam.datasets.minari_io import check_dataset_id, default_root, export_minari

    file = o.one_input(data, data_alias)
    folder = output_folder(root if root is not None else default_root(), "Minari root")
    check_dataset_id(dataset_id, folder, force)
    ds = load_dataset(input_file(file, "dataset file"))
    target = export_minari(ds, dataset_id, root=folder, force=force)
    typer.echo(f"wrote Minari dataset {dataset_id} ({ds.n_transitions:,} transitions, costs {', '.join(ds.cost_names)}) to {target}")


@data_app.command("import-minari")
def import_minari_command(
    source: str = typer.Argument(..., help="A Minari dataset id (looked up under --root) or the path of a Minari dataset folder."),
    out: Path = typer.Option(..., "--out", "-o", help="Dataset file to write (.h5); written atomically."),
    root: Optional[Path] = typer.Option(None, "--root", help=ROOT_HELP),
    force: bool = typer.Option(False, "--force", help="Overwrite --out if it exists."),
) -> None:
    """Read a Minari dataset whose infos carry costs ("costs" or "cost") into a diam dataset file."""
    from diam.checks import output_path
    from diam.datasets import save_dataset
    from diam.datasets.minari_io import import_minari

    if out.suffix.lower() not in (".h5", ".hdf5"):
        raise DiamError(f"dataset file {out} must end in .h5 or .hdf5")
    output_path(out, force, what="dataset file")
    ds = import_minari(source, root=root)
    save_dataset(out, ds, force=force)
    typer.echo(f"wrote {out} ({ds.n_transitions:,} transitions, costs {', '.join(ds.cost_names)}"
               + (f", task {ds.env_id}" if ds.env_id else "") + ")")


def register(app: typer.Typer) -> None:
    app.add_typer(data_app, name="data", help="Inspect a dataset (info, plot), reshape it (filter) and move it to and from Minari (export-minari, import-minari).")
