"""Plan an experiment as jobs, run them stage by stage on an executor, collect the rows for reports."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from diam.bench.executors import Executor, iter_specs
from diam.bench.experiments import Experiment, Overrides, Scale
from diam.bench.jobs import JobSpec, cached_result
from diam.errors import DiamError


@dataclass
class Plan:
    experiment: Experiment
    scale_name: str
    scale: Scale
    tasks: tuple[str, ...]
    methods: tuple
    limits: dict[str, list[float]]
    cost_names: dict[str, tuple[str, ...]]
    stages: list[list[JobSpec]]  # collect, dataset, weigh, train
    datasets: dict[str, JobSpec] = field(default_factory=dict)
    weighs: dict[tuple[str, str], JobSpec] = field(default_factory=dict)  # (task, method label)
    trains: dict[tuple[str, str, int], JobSpec] = field(default_factory=dict)  # (task, label, seed)

    @property
    def n_jobs(self) -> int:
        return sum(len(s) for s in self.stages)


def _default_train_steps(algo: str) -> int:
    from diam.algos.registry import algorithm_class

    return int(algorithm_class(algo).default_train_steps)


def parse_data_args(items: list[str] | None, tasks: tuple[str, ...]) -> dict[str, str]:
    """``--data TASK=PATH`` items -> {task id: absolute path}; TASK must be one of the experiment's."""
    from diam.wrappers import resolve_task

    out: dict[str, str] = {}
    for item in items or ():
        if "=" not in item:
            raise DiamError(f"--data '{item}' must look like TASK=PATH.h5 (e.g. BallCircle=data/ballcircle.h5)")
        name, path = (s.strip() for s in item.split("=", 1))
        if not name or not path:
            raise DiamError(f"--data '{item}' must look like TASK=PATH.h5 (e.g. BallCircle=data/ballcircle.h5)")
        task = resolve_task(name).task_id
        if task not in tasks:
            raise DiamError(f"--data task '{name}' ({task}) is not in this run; its tasks are: {', '.join(tasks)}")
        p = Path(path).expanduser()
        if not p.is_file():
            raise DiamError(f"--data file {p} for {name} does not exist")
        if p.suffix.lower() not in (".h5", ".hdf5"):
            raise DiamError(f"--data file {p} must be an HDF5 dataset (.h5 or .hdf5)")
        out[task] = str(p.resolve())
    return out


def check_data_file(path: str, task: str, cost_names: tuple[str, ...]) -> None:
    """Fail early, in one line, on a dataset that cannot serve ``task``."""
    from diam.datasets import load_dataset

    ds = load_dataset(path)
    if ds.n_costs != len(cost_names):
        raise DiamError(
            f"--data {path} has {ds.n_costs} cost column(s) ({', '.join(ds.cost_names)}) but {task} has "
            f"{len(cost_names)} ({', '.join(cost_names)})"
        )


def make_plan(
    exp: Experiment,
    scale_name: str = "small",
    overrides: Overrides | None = None,
    data: dict[str, str] | None = None,
    device: str = "auto",
) -> Plan:
    from diam.wrappers import resolve_task

    overrides = overrides or Overrides()
    scale = overrides.apply(exp.scale(scale_name))
    tasks = tuple(resolve_task(t).task_id for t in (overrides.tasks or exp.tasks_for(scale_name)))
    methods = exp.methods
    if overrides.methods:
        known = {m.label.lower(): m for m in exp.methods}
        bad = [m for m in overrides.methods if m.lower() not in known]
        if bad:
            raise DiamError(f"unknown method '{bad[0]}' for {exp.name}; its methods are: {', '.join(m.label for m in exp.methods)}")
        methods = tuple(known[m.lower()] for m in overrides.methods)
    data = data or {}
    collect_specs, dataset_specs, weigh_specs, train_specs = [], [], [], []
    plan = Plan(exp, scale_name, scale, tasks, methods, {}, {}, [])
    for task in tasks:
        info = resolve_task(task)
        k = len(info.cost_names)
        limits = exp.limits(k)
        plan.limits[task] = limits
        plan.cost_names[task] = info.cost_names
        if task in data:
            st = os.stat(data[task])
            ds_spec = JobSpec.make(
                "dataset",
                {"task": task, "source": "file", "path": data[task], "size": st.st_size, "mtime_ns": st.st_mtime_ns, "limits": limits},
            )
        else:
            recipe = exp.recipe(scale_name, k)
            recipe = type(recipe)(recipe.runs, scale.collect_steps_per_run)  # --collect-steps applies
            stage_specs = tuple(
                JobSpec.make("collect", {"task": task, "run": i, "schedule": [list(st) for st in sched], "steps": recipe.steps_per_run, "seed": i})
                for i, sched in enumerate(recipe.runs)
            )
            collect_specs.extend(stage_specs)
            ds_spec = JobSpec.make("dataset", {"task": task, "source": "collect", "limits": limits}, deps=stage_specs)
        dataset_specs.append(ds_spec)
        plan.datasets[task] = ds_spec
        for m in methods:
            w_spec = JobSpec.make(
                "weigh", {"task": task, "weighting": m.weighting, "wparams": m.wparams, "limits": limits}, deps=(ds_spec,)
            )
            weigh_specs.append(w_spec)
            plan.weighs[(task, m.label)] = w_spec
        # Seed-major order: an interrupted or partly finished sweep has every method at its first seeds.
        for seed in scale.seeds:
            for m in methods:
                # The row label stays out of the key, so experiments that train the same thing
                # (table1's DIAM and fig4's BCQ-Lag+DIAM) share one job.
                t_spec = JobSpec.make(
                    "train",
                    {
                        "task": task,
                        "algo": m.algo,
                        "aparams": m.aparams,
                        "weighting": m.weighting,
                        "steps": scale.train_steps or _default_train_steps(m.algo),
                        "batch_size": scale.batch_size,
                        "episodes": scale.eval_episodes,
                        "seed": seed,
                        "limits": limits,
                        "device": device,
                    },
                    deps=(ds_spec, plan.weighs[(task, m.label)]),
                )
                train_specs.append(t_spec)
                plan.trains[(task, m.label, seed)] = t_spec
    plan.stages = [iter_specs(s) for s in (collect_specs, dataset_specs, weigh_specs, train_specs)]
    return plan


STAGE_NAMES = ("collect", "dataset", "weigh", "train")


@dataclass
class RunLog:
    stage_seconds: dict[str, float] = field(default_factory=dict)
    ran: int = 0
    cached: int = 0
    failed: list[dict] = field(default_factory=list)
    seconds: float = 0.0


def run_plan(
    plan: Plan,
    executor: Executor,
    cache: str | os.PathLike,
    on_done: Callable[[JobSpec, dict], None] | None = None,
    on_stage: Callable[[str, int, int], None] | None = None,
) -> RunLog:
    """Run every stage whose jobs have no result yet; jobs within a stage run in parallel."""
    cache = str(Path(cache).resolve())
    log = RunLog()
    t0 = time.perf_counter()
    failed_keys: set[str] = set()
    for name, specs in zip(STAGE_NAMES, plan.stages):
        todo = [s for s in specs if cached_result(cache, s) is None]
        log.cached += len(specs) - len(todo)
        # A job whose dependency failed cannot run; report it, don't submit it.
        runnable = []
        for s in todo:
            if any(d.key in failed_keys or cached_result(cache, d) is None for d in s.deps):
                failed_keys.add(s.key)
                log.failed.append({"job": s.name, "what": s.describe(), "error": "a job it depends on failed"})
            else:
                runnable.append(s)
        if on_stage:
            on_stage(name, len(runnable), len(specs))
        ts = time.perf_counter()

        def done(spec: JobSpec, result: dict) -> None:
            if result.get("status") == "failed":
                failed_keys.add(spec.key)
                log.failed.append({"job": spec.name, "what": spec.describe(), "error": result.get("error", "?")})
            else:
                log.ran += 1
            if on_done:
                on_done(spec, result)

        executor.run(runnable, cache, done)
        log.stage_seconds[name] = time.perf_counter() - ts
    log.seconds = time.perf_counter() - t0
    return log


def collect_rows(plan: Plan, cache: str | os.PathLike) -> list[dict[str, Any]]:
    """One row per (task, method, seed) with the job's metrics (missing jobs as status 'missing')."""
    rows = []
    for (task, label, seed), spec in plan.trains.items():
        r = cached_result(cache, spec) or {"status": "missing"}
        rows.append(
            {
                "task": task,
                "method": label,
                "seed": seed,
                "status": r.get("status"),
                "reason": r.get("reason"),
                "normalized_reward": r.get("normalized_reward"),
                "normalized_costs": r.get("normalized_costs"),
                "eval": r.get("eval"),
                "cost_names": list(plan.cost_names[task]),
                "seconds": r.get("seconds"),
                "device": r.get("device"),
            }
        )
    return rows
