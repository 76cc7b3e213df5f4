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
    name: Optional[str] = typer.Argument(None, help="Experiment: table1, table2, fig4, fig5, highway or datasets (see --list)."),
    scale: str = typer.Option("small", "--scale", help="small: every task, 3 seeds, each task's collect recipe, each learner's default steps (hours on 2 cores, resumable); paper: the paper's budgets."),
    data: Optional[List[str]] = typer.Option(
        None, "--data", help="Reuse a dataset instead of collecting one: TASK=PATH.h5 (diam or DSRL HDF5). Repeat per task."
    ),
    backend: str = typer.Option("process", "--backend", help="process: a local process pool; ray: Ray tasks (see --address); serial: in this process."),
    address: Optional[str] = typer.Option(None, "--address", help="Ray cluster to join ('auto', 'ray://host:10001'); without it --backend ray starts a local Ray."),
    workers: int = typer.Option(2, "--workers", help="Parallel jobs (process pool size, or CPUs of a local Ray instance). One torch thread per job."),
    gpus_per_job: float = typer.Option(0.0, "--gpus-per-job", help="Ray only: fraction of a GPU reserved per job (e.g. 0.25 packs 4 jobs on a GPU)."),
    cache: Path = typer.Option(Path("benchmarks/bench_cache"), "--cache", help="Cache folder: one subfolder per job, so a rerun skips finished ones (resume). Shared by all experiments; the default's result files are committed, its datasets and models git-ignored."),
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
        raise DiamError("give an experiment name (table1, table2, fig4, fig5, highway, datasets) or --list")
    from diam.bench.executors import BACKENDS
    from diam.bench.experiments import SCALES, Overrides, get_experiment

    exp = get_experiment(name)
    if scale not in SCALES:
        raise DiamError(f"unknown --scale '{scale}'; choose one of: {', '.join(SCALES)}")
    if backend not in BACKENDS:
        raise DiamError(f"unknown --backend '{backend}'; choose one of: {', '.join(BACKENDS)}")
    if address and backend != "ray":
        raise DiamError("--address is for --backend ray")
    if dry_run and report_only:
        raise DiamError("--dry-run and --report-only do not go together")
    if paths and (dry_run or report_only or files):
        raise DiamError("--paths runs nothing: leave out --dry-run, --report-only and --files")
    if files and report_only:
        raise DiamError("--files and --report-only do not go together: --files runs the jobs that rebuild the files")
    if report_only and not (cache / "jobs").is_dir():  # nothing to report; write no folders
        raise DiamError(f"--report-only: {cache} holds no job results (no jobs/ folder); give the cache a bench run used")
    from diam import checks
    from diam.pipeline.settings import checked_device, checked_precision

    checked_device(device)  # train's rule: a CUDA device this machine lacks is refused here
    checks.choice(precision, checks.PRECISIONS, "--precision")
    if precision != "fp32":  # hardware support too, before any job starts (torch only then)
        checked_precision(precision, device)
    # Each worker is a process and each seed a column of jobs: more than these is a typo, not a plan.
    checks.integer(workers, "--workers", minimum=1, maximum=1024)
    if seeds is not None:
        checks.integer(seeds, "--seeds", minimum=1, maximum=1000)
    checks.finite_float(gpus_per_job, "--gpus-per-job", 0.0, low_open=False)
    checks.output_folder(cache, "--cache")
    if out is not None:
        checks.output_folder(out, "--out")

    from rich.text import Text

    from diam.bench.report import task_base
    from diam.bench.runner import RunLog, check_data_file, make_plan, parse_data_args, record_sitting, run_plan

    console = o.console(stderr=True)
    budget = dict(seeds=seeds, train_steps=steps, eval_episodes=episodes, collect_steps=collect_steps)
    ov = Overrides(**budget, tasks=tuple(tasks) if tasks else None, methods=tuple(methods) if methods else None)
    # The report covers every task of the scale (and any other one selected) and every method, so a
    # sitting that runs a few tasks does not shrink the experiment's report to them.
    hw = dict(device=device, precision=precision)
    selected = make_plan(exp, scale, ov, **hw).tasks  # --task names resolved
    extra = tuple(t for t in selected if t not in exp.tasks_for(scale))
    report_ov = Overrides(**budget, tasks=exp.tasks_for(scale) + extra if extra else None)
    if extra:  # allowed (a task of your own), but a slip such as `table2 --task Highway-SpeedBand` should be seen
        names = ", ".join(task_base(t) for t in extra)
        console.print(Text.assemble(("note:", "yellow"), f" not among {exp.name}'s tasks, run with its methods and added to its report: {names}"),
                      soft_wrap=True)
    every_task = make_plan(exp, scale, report_ov, **hw)
    data_paths = parse_data_args(data, every_task.tasks)
    for t, p in data_paths.items():
        check_data_file(p, t, every_task.cost_names[t])
    plan = make_plan(exp, scale, ov, data=data_paths, **hw)  # what this run does
    plan.rebuild_files = files
    if paths:
        import json

        from diam.bench.runner import method_files

        rows = method_files(plan, cache)
        typer.echo(json.dumps(rows, indent=1))
        if any(None in (r["dataset"], r["weights"], *r["models"].values()) for r in rows):
            console.print(Text.assemble(("note:", "yellow"), " some files are not made yet (null): `--files` makes datasets and "
                                        "weights without retraining, a run without it the models"), soft_wrap=True)
        return
    report_plan = make_plan(exp, scale, report_ov, data=data_paths, **hw)
    out_dir = out or cache / "reports"

    run_log = None
    if not report_only:
        from diam.bench.estimate import estimate, format_estimate

        scope = "" if (plan.tasks, plan.methods) == (report_plan.tasks, report_plan.methods) else f", {len(plan.tasks)} task(s) x {len(plan.methods)} method(s) of it"
        text = format_estimate(f"{exp.title} ({scale} scale{scope})", estimate(plan, cache, workers))
        if dry_run:
            typer.echo(text)
            return

        from diam.bench.executors import make_executor
        from diam.bench.report import machine_line
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        executor = make_executor(backend, workers=workers, address=address, gpus_per_job=gpus_per_job)  # a bad --address: one line
        typer.echo(f"{text}\nStarting: cache {cache}, backend {backend}.", err=True)
        log = RunLog()
        machine = machine_line()
        finished = False
        previous = signal.signal(signal.SIGTERM, _sigterm_to_interrupt)  # `kill` records the sitting too
        try:
            with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=console) as prog:
                bars: dict[str, int] = {}

                def on_stage(stage: str, n_run: int, n_all: int) -> None:
                    bars[stage] = prog.add_task(f"{stage:8s} ({n_all - n_run} cached)", total=max(n_run, 1) if n_run else 1, completed=0 if n_run else 1)

                def on_done(spec, result) -> None:
                    record_sitting(cache, plan, log, workers, backend, machine, interrupted=True)  # final unless the run goes on
                    prog.advance(bars[spec.kind])
                    if result.get("status") == "failed":
                        prog.console.print(Text.assemble(("failed", "red"), f" {spec.describe()}: {result.get('error')}"))
                    elif not console.is_terminal:  # a log file gets no live bars: one line per finished job instead
                        bar = prog.tasks[bars[spec.kind]]
                        took = f" in {result['seconds'] / 60:.1f} min" if isinstance(result.get("seconds"), (int, float)) else ""
                        prog.console.print(f"{time.strftime('%H:%M:%S')} {bar.completed:.0f}/{bar.total:.0f} {spec.describe()} done{took}")

                run_log = run_plan(plan, executor, cache, on_done=on_done, on_stage=on_stage, log=log)
            finished = True
        finally:
            signal.signal(signal.SIGTERM, previous)
            executor.close()
            record_sitting(cache, plan, log, workers, backend, machine, interrupted=not finished)

    from diam.bench.report import write_report

    files = write_report(report_plan, cache, out_dir, run_log=run_log)
    md = files["markdown"]
    typer.echo(md.read_text())
    console.print(f"report: {md}  plots: {', '.join(str(p) for k, p in files.items() if k not in ('markdown', 'json'))}")
    if run_log is not None and run_log.failed:
        console.print(Text.assemble((f"{len(run_log.failed)} job(s) failed", "red"), "; rerun the same command to retry them"))
        raise typer.Exit(2)


def register(app: typer.Typer) -> None:
    app.command(
        "bench",
        help="Rerun a paper experiment end to end (collect/reuse data, weigh, train, evaluate) and write tables and plots.",
    )(bench_command)
