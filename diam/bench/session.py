"""One `diam bench` run as a library function: plan, run what is missing, write the report.

    from diam.bench import BenchSettings, prepare, execute, write
    run = prepare(BenchSettings("fig5", tasks=("BallCircle",)))
    print(run.estimate_text())
    log = execute(run, on_done=lambda spec, result: print(spec.describe()))
    files = write(run, log)

The CLI (``diam bench``) is a thin caller that adds progress bars and signal handling.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Callable

from diam.bench.experiments import Experiment, Overrides, get_experiment
from diam.bench.runner import Plan, RunLog, check_data_file, make_plan, method_files, parse_data_args, record_sitting, run_plan
from diam.bench.settings import BenchSettings


@dataclass
class BenchRun:
    """What one run does (``plan``: the selected tasks and methods) and what its report covers
    (``report_plan``: every task of the scale, any extra task selected, every method)."""

    settings: BenchSettings
    experiment: Experiment
    plan: Plan
    report_plan: Plan
    extra_tasks: tuple[str, ...]  # selected tasks that are not the experiment's own

    @cached_property
    def estimate(self):
        """The jobs still to run and their estimated wall time (read once from the cache, before any
        job runs: the estimate printed and the one a sitting records are the same)."""
        from diam.bench.estimate import estimate

        return estimate(self.plan, self.settings.cache, self.settings.workers)

    def estimate_text(self) -> str:
        """The jobs by kind, how many are cached and the estimated wall time."""
        from diam.bench.estimate import format_estimate

        p, r, s = self.plan, self.report_plan, self.settings
        scope = "" if (p.tasks, p.methods) == (r.tasks, r.methods) else f", {len(p.tasks)} task(s) x {len(p.methods)} method(s) of it"
        return format_estimate(f"{self.experiment.title} ({s.scale} scale{scope})", self.estimate)

    def files(self) -> list[dict[str, Any]]:
        """The dataset, weights and model files of each selected task and method (``--paths``)."""
        return method_files(self.plan, self.settings.cache)


def prepare(settings: BenchSettings) -> BenchRun:
    """Plan the run and check the user's data files against the tasks, before anything runs."""
    s = settings
    exp = get_experiment(s.experiment)
    budget = dict(seeds=s.seeds, train_steps=s.steps, eval_episodes=s.episodes, collect_steps=s.collect_steps)
    ov = Overrides(**budget, tasks=s.tasks or None, methods=s.methods or None)
    hw = dict(device=s.device, precision=s.precision)
    # The report covers every task of the scale (and any other one selected) and every method, so a
    # sitting that runs a few tasks does not shrink the experiment's report to them.
    selected = make_plan(exp, s.scale, ov, **hw).tasks  # task names resolved
    extra = tuple(t for t in selected if t not in exp.tasks_for(s.scale))
    report_ov = Overrides(**budget, tasks=exp.tasks_for(s.scale) + extra if extra else None)
    every_task = make_plan(exp, s.scale, report_ov, **hw)
    data = parse_data_args(list(s.data), every_task.tasks)
    for task, path in data.items():
        check_data_file(path, task, every_task.cost_names[task])
    plan = make_plan(exp, s.scale, ov, data=data, **hw)
    plan.rebuild_files = s.files
    return BenchRun(s, exp, plan, make_plan(exp, s.scale, report_ov, data=data, **hw), extra)


def execute(run: BenchRun, on_stage: Callable[[str, int, int], None] | None = None,
            on_done: Callable[[Any, dict], None] | None = None, on_start: Callable[[], None] | None = None) -> RunLog:
    """Run the plan's jobs that have no result; ``on_start`` is called once the executor is up (a
    Ray cluster that cannot be reached fails before it). The sitting (wall time, jobs, machine) is
    recorded as each job ends and once more at the end, so a stopped run (Ctrl-C, an exception) keeps it."""
    from diam.bench.executors import make_executor
    from diam.bench.report import machine_line

    s = run.settings
    expected = run.estimate.seconds  # what was printed at the start, kept beside the wall time
    executor = make_executor(s.backend, workers=s.workers, address=s.address, gpus_per_job=s.gpus_per_job)
    log, machine, finished = RunLog(), machine_line(), False
    if on_start is not None:
        on_start()

    def sitting(interrupted: bool) -> None:
        record_sitting(s.cache, run.plan, log, s.workers, s.backend, machine, interrupted=interrupted, estimated_seconds=expected)

    def done(spec, result) -> None:
        sitting(interrupted=True)  # final unless it goes on
        if on_done is not None:
            on_done(spec, result)

    try:
        run_plan(run.plan, executor, s.cache, on_done=done, on_stage=on_stage, log=log)
        finished = True
    finally:
        executor.close(interrupted=not finished)
        sitting(interrupted=not finished)
    return log


def write(run: BenchRun, run_log: RunLog | None = None) -> dict[str, Path]:
    """The report (markdown, JSON, plots) from the cache, into ``--out`` or CACHE/reports."""
    from diam.bench.report import write_report

    s = run.settings
    return write_report(run.report_plan, s.cache, s.out or s.cache / "reports", run_log=run_log)
