"""``diam bench NAME``: rerun one of the paper's experiments end to end and report it."""

from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import List, Optional

import typer

from diam.cli import options as o
from diam.errors import DiamError


def _sigterm_to_interrupt(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt


def _list_experiments() -> None:
    from rich.table import Table

    from diam.bench.experiments import EXPERIMENTS

    table = Table(title="diam bench experiments")
    for col in ("name", "what", "tasks (paper / small)", "methods"):
        table.add_column(col)
    for e in EXPERIMENTS.values():
        small = e.tasks_for("small")
        table.add_row(e.name, e.description, f"{len(e.tasks)} / {len(small)}", ", ".join(m.label for m in e.methods))
    o.console().print(table)


def bench_command(
    name: Optional[str] = typer.Argument(None, help="Experiment: table1, table2, fig4, fig5, highway, datasets, filtered, estimates, claims, perturbation, reading or critics (see --list)."),
    scale: str = typer.Option("small", "--scale", help="small: every task, 3 seeds, each task's collect recipe, each learner's default steps (hours on 2 cores, resumable); paper: the paper's budgets."),
    data: Optional[List[str]] = typer.Option(
        None, "--data", help="Reuse a dataset instead of collecting one: TASK=PATH.h5 (diam or DSRL HDF5). Repeat per task."
    ),
    backend: str = typer.Option("process", "--backend", help="process: a local process pool; ray: Ray tasks (see --address); serial: in this process."),
    address: Optional[str] = typer.Option(None, "--address", help="Ray cluster to join ('auto', 'ray://host:10001'); without it --backend ray starts a local Ray."),
    workers: int = typer.Option(2, "--workers", help="Parallel jobs (process pool size, or CPUs of a local Ray instance). One torch thread per job."),
    gpus_per_job: float = typer.Option(0.0, "--gpus-per-job", help="Ray only: fraction of a GPU reserved per job (e.g. 0.25 packs 4 jobs on a GPU)."),
    cache: Optional[Path] = typer.Option(None, "--cache", help="Cache folder: one subfolder per job, so a rerun skips finished ones (resume). Shared by all experiments. Default: $DIAM_BENCH_CACHE, else benchmarks/bench_cache (the repository's: its result files are committed, its datasets and models git-ignored).", show_default=False),
    out: Optional[Path] = typer.Option(None, "--out", help="Folder for the report (bench_NAME.md, .json, PNG plots). Default: CACHE/reports."),
    seeds: Optional[int] = typer.Option(None, "--seeds", help="Number of seeds (0..N-1), replacing the scale's."),
    steps: Optional[int] = typer.Option(None, "--steps", help="Gradient steps per training run, replacing the scale's."),
    episodes: Optional[int] = typer.Option(None, "--episodes", help="Evaluation episodes per trained policy, replacing the scale's."),
    collect_steps: Optional[int] = typer.Option(None, "--collect-steps", help="Env steps per collection run (one PPO-Lagrangian agent each), replacing the recipe's."),
    tasks: Optional[List[str]] = typer.Option(None, "--task", help="Run only these tasks (repeat the option); the report still covers every task of the experiment."),
    methods: Optional[List[str]] = typer.Option(None, "--method", help="Run only these methods, by their row label (e.g. DIAM, BCQ-Lag); repeat the option. The report still covers every method."),
    device: str = o.device_option(),
    precision: str = typer.Option("fp32", "--precision", help="Training precision, as `diam train --precision`: fp32, or bf16 (where bfloat16 is native). Part of each train job's cache key (fp32 jobs keep theirs)."),
    report_only: bool = typer.Option(False, "--report-only", help="Write the report from cached results without running anything."),
    files: bool = typer.Option(
        False, "--files", help="Also rebuild the dataset and weights files that cached results name but this cache lacks "
        "(a clean clone holds results only), without retraining: for the weighted-data scatter plot and for experiments "
        "on the bench's data (see --paths).",
    ),
    paths: bool = typer.Option(
        False, "--paths", help="Print, as JSON, the dataset, weights and per-seed model files of each selected task and "
        "method (null where not made yet: run with --files, or without it for the models), for work beside the bench; runs nothing.",
    ),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the jobs by kind, how many are cached and the estimated wall time, then exit."),
    list_: bool = typer.Option(False, "--list", help="List the experiments and exit."),
) -> None:
    """Run experiment NAME end to end: collect (or reuse) datasets, weigh, train every method and
    seed, evaluate, then write a markdown table in the paper's layout and PNG plots.

    Finished jobs are cached under --cache, so an interrupted run resumes where it stopped. It
    prints the jobs by kind, how many are cached and an estimated wall time first (--dry-run: only that).
    """
    if list_:
        _list_experiments()
        return
    if name is None:
        from diam.bench.experiments import EXPERIMENTS

        raise DiamError(f"give an experiment name ({', '.join(EXPERIMENTS)}) or --list")
    from diam.bench.session import execute, prepare, write
    from diam.bench.settings import DEFAULT_CACHE, BenchSettings

    settings = BenchSettings(
        experiment=name, scale=scale, data=tuple(data or ()), backend=backend, address=address, workers=workers,
        gpus_per_job=gpus_per_job, cache=cache if cache is not None else DEFAULT_CACHE, out=out, seeds=seeds,
        steps=steps, episodes=episodes, collect_steps=collect_steps, tasks=tuple(tasks or ()),
        methods=tuple(methods or ()), device=device, precision=precision, report_only=report_only, files=files,
        paths=paths, dry_run=dry_run)
    from rich.text import Text

    from diam.bench.experiments import task_name

    console = o.console(stderr=True)
    run = prepare(settings)
    if run.extra_tasks:  # allowed (a task of your own), but a slip such as `table2 --task Highway-SpeedBand` should be seen
        names = ", ".join(task_name(t) for t in run.extra_tasks)
        console.print(Text.assemble(("note:", "yellow"), f" not among {name}'s tasks, run with its methods and added to its report: {names}"),
                      soft_wrap=True)
    if paths:
        import json

        rows = run.files()
        typer.echo(json.dumps(rows, indent=1))
        if any(None in (r["dataset"], r["weights"], *r["models"].values()) for r in rows):
            console.print(Text.assemble(("note:", "yellow"), " some files are not made yet (null): `--files` makes datasets and "
                                        "weights without retraining, a run without it the models"), soft_wrap=True)
        return
    run_log = None
    if not report_only:
        text = run.estimate_text()
        if dry_run:
            typer.echo(text)
            return
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        previous = signal.signal(signal.SIGTERM, _sigterm_to_interrupt)  # `kill` records the sitting too
        try:
            with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=console) as prog:
                bars: dict[str, int] = {}

                def on_stage(stage: str, n_run: int, n_all: int) -> None:
                    bars[stage] = prog.add_task(f"{stage:8s} ({n_all - n_run} cached)", total=max(n_run, 1) if n_run else 1, completed=0 if n_run else 1)

                def on_done(spec, result) -> None:
                    prog.advance(bars[spec.kind])
                    if result.get("status") == "failed":
                        prog.console.print(Text.assemble(("failed", "red"), f" {spec.describe()}: {result.get('error')}"))
                    elif not console.is_terminal:  # a log file gets no live bars: one line per finished job instead
                        bar = prog.tasks[bars[spec.kind]]
                        took = f" in {result['seconds'] / 60:.1f} min" if isinstance(result.get("seconds"), (int, float)) else ""
                        prog.console.print(f"{time.strftime('%H:%M:%S')} {bar.completed:.0f}/{bar.total:.0f} {spec.describe()} done{took}")

                def on_start() -> None:
                    typer.echo(f"{text}\nStarting: cache {settings.cache}, backend {backend}.", err=True)

                run_log = execute(run, on_stage=on_stage, on_done=on_done, on_start=on_start)
        finally:
            signal.signal(signal.SIGTERM, previous)
    files_written = write(run, run_log)
    md = files_written["markdown"]
    typer.echo(md.read_text())
    console.print(f"report: {md}  plots: {', '.join(str(p) for k, p in files_written.items() if k not in ('markdown', 'json'))}")
    if run_log is not None and run_log.failed:
        console.print(Text.assemble((f"{len(run_log.failed)} job(s) failed", "red"), "; rerun the same command to retry them"))
        raise typer.Exit(2)


def register(app: typer.Typer) -> None:
    app.command(
        "bench",
        help="Rerun a paper experiment end to end (collect/reuse data, weigh, train, evaluate) and write tables and plots.",
    )(bench_command)
