"""Plan an experiment as jobs, run them stage by stage on an executor, collect the rows for reports."""

from __future__ import annotations

import fcntl
import json
import math
import os
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from diam.bench.executors import Executor, iter_specs
from diam.bench.experiments import Experiment, Overrides, Scale, learner_default
from diam.bench.jobs import MODEL_FILE, JobSpec, artifacts_present, cached_result, earlier_build, job_dir, parse_json, warn_damaged
from diam.bench.keys import learner_key_params, weigh_key_params
from diam.bench.settings import DEFAULT_CACHE  # noqa: F401  (the one home, re-exported)
from diam.checks import is_names
from diam.errors import DiamError
from diam.utils_io import atomic_path


@dataclass
class Plan:
    experiment: Experiment
    scale_name: str
    scale: Scale
    tasks: tuple[str, ...]
    methods: tuple
    limits: dict[str, list[float]]
    cost_names: dict[str, tuple[str, ...]]
    stages: list[list[JobSpec]]  # collect, dataset, weigh, train, eval
    overrides: Overrides = field(default_factory=Overrides)
    data: dict[str, str] = field(default_factory=dict)  # task -> the user's --data file
    datasets: dict[str, JobSpec] = field(default_factory=dict)
    weighs: dict[tuple[str, str], JobSpec] = field(default_factory=dict)  # (task, method label)
    trains: dict[tuple[str, str, int], JobSpec] = field(default_factory=dict)  # (task, label, seed): its train or eval job
    rebuild_files: bool = False  # `--files`: rerun cached dataset and weigh jobs whose files are gone

    @property
    def n_jobs(self) -> int:
        return sum(len(s) for s in self.stages)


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
    from diam.evaluation.evaluate import task_for_dataset

    ds = load_dataset(path)
    task_for_dataset(task, ds, f"--data {path}")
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
    precision: str = "fp32",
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
    collect_specs, dataset_specs, weigh_specs, train_specs, eval_specs = [], [], [], [], []
    plan = Plan(exp, scale_name, scale, tasks, methods, {}, {}, [], overrides, dict(data))
    for task in tasks:
        info = resolve_task(task)
        k = len(info.cost_names)
        limits = exp.limits(k, task)
        plan.limits[task] = limits
        plan.cost_names[task] = info.cost_names
        if task in data:
            st = os.stat(data[task])
            ds_spec = JobSpec.make(
                "dataset",
                {"task": task, "source": "file", "data_path": data[task], "size": st.st_size, "mtime_ns": st.st_mtime_ns, "limits": limits},
            )
        else:
            # Run i of the recipe is `diam collect TASK --steps .. --cost-limit-schedule .. --seed i --n-envs ..`.
            recipe = exp.recipe(task)
            stage_specs = tuple(
                JobSpec.make("collect", {"task": task, "run": i, "schedule": recipe.run_schedule(i), "n_envs": recipe.n_envs,
                                         "steps": scale.collect_steps_per_run or recipe.steps, "seed": i,
                                         **recipe.collect_params()})
                for i in range(recipe.runs)
            )
            if (driver := recipe.driver_params()) is not None:
                stage_specs += (JobSpec.make("collect", {"task": task, "run": recipe.runs, **driver}),)
            collect_specs.extend(stage_specs)
            ds_spec = JobSpec.make("dataset", {"task": task, "source": "collect", "limits": limits, **recipe.dataset_params()},
                                   deps=stage_specs)
        dataset_specs.append(ds_spec)
        plan.datasets[task] = ds_spec
        for m in methods:
            w_spec = JobSpec.make(
                "weigh", {"task": task, "weighting": m.weighting, "wparams": weigh_key_params(m.weighting, m.wparams), "limits": limits},
                deps=(ds_spec,),
            )
            weigh_specs.append(w_spec)
            plan.weighs[(task, m.label)] = w_spec
        # Seed-major order: an interrupted or partly finished sweep has every method at its first seeds.
        for seed in scale.seeds:
            for m in methods:
                # The row label stays out of the key, so experiments that train the same thing
                # (table1's DIAM and fig4's BCQ-Lag+DIAM) share one job.
                aparams, revision = learner_key_params(m.algo, m.aparams)
                t_spec = JobSpec.make(
                    "train",
                    {
                        "task": task,
                        "algo": m.algo,
                        "aparams": aparams,
                        "weighting": m.weighting,
                        "steps": round(m.steps_factor * (scale.train_steps or learner_default(m.algo, "default_train_steps"))),
                        "batch_size": scale.batch_size,
                        "episodes": scale.episodes(task),
                        "seed": seed,
                        "limits": limits,
                        "device": device,
                        # Only a non-default precision enters the key, so fp32 jobs keep their cached results.
                        **({"precision": precision} if precision != "fp32" else {}),
                        **({"revision": revision} if revision else {}),
                    },
                    deps=(ds_spec, plan.weighs[(task, m.label)]),
                )
                train_specs.append(t_spec)
                if m.eval_params:  # the row is the trained model evaluated again
                    t_spec = JobSpec.make("eval", {"task": task, "seed": seed, "episodes": scale.episodes(task), **dict(m.eval_params)},
                                          deps=(ds_spec, t_spec))
                    eval_specs.append(t_spec)
                plan.trains[(task, m.label, seed)] = t_spec
    plan.stages = [iter_specs(s) for s in (collect_specs, dataset_specs, weigh_specs, train_specs, eval_specs)]
    return plan


def method_files(plan: Plan, cache: str | os.PathLike) -> list[dict[str, Any]]:
    """For each (task, method) of ``plan``: the dataset, weights and per-seed model files the bench
    keeps, None where not made yet, so work beside the bench (a probe, `diam eval`) can use them
    (`diam bench NAME --paths`)."""

    def made(path: Path) -> str | None:
        return str(path) if path.is_file() else None

    rows = []
    for task in plan.tasks:
        data = Path(plan.data[task]) if task in plan.data else job_dir(cache, plan.datasets[task]) / "dataset.h5"
        for m in plan.methods:
            models = [job_dir(cache, trained(plan.trains[(task, m.label, seed)])) / MODEL_FILE for seed in plan.scale.seeds]
            rows.append({"task": task, "method": m.label, "dataset": made(data),
                         "weights": made(job_dir(cache, plan.weighs[(task, m.label)]) / "weights.h5"),
                         "models": {seed: made(f) for seed, f in zip(plan.scale.seeds, models)}})
    return rows


def trained(spec: JobSpec) -> JobSpec:
    """The train job behind a row's job (an eval job re-evaluates its second dependency)."""
    return spec.deps[1] if spec.kind == "eval" else spec


STAGE_NAMES = ("collect", "dataset", "weigh", "train", "eval")


@dataclass
class RunLog:
    stage_seconds: dict[str, float] = field(default_factory=dict)
    ran: int = 0
    cached: int = 0
    failed: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    ran_jobs: list[str] = field(default_factory=list)  # names of the jobs this run did
    # Its line in sittings.jsonl: each record_sitting call of this run replaces the last one.
    sitting: str = field(default_factory=lambda: uuid.uuid4().hex[:12])
    started: float = field(default_factory=time.perf_counter)


def to_run(plan: Plan, cache: str | os.PathLike) -> dict[str, str]:
    """The jobs a run must do, key -> why: "new" (no stored result), "files missing" (a stored
    result whose dataset or weights file is gone, e.g. in a clean clone, that a job which runs
    needs) or "earlier build" (a weigh or train result made on another build of its dataset).
    A stored result whose files nobody needs counts as done, unless the plan rebuilds
    files (``rebuild_files``): then every dataset and weights file is wanted, none retrained."""
    need: dict[str, str] = {}
    wanted: set[str] = set()  # jobs whose files a job that runs reads
    if plan.rebuild_files:
        wanted.update(s.key for s in (*plan.datasets.values(), *plan.weighs.values()))
    for specs in reversed(plan.stages):  # a job's dependencies are in earlier stages
        for s in specs:
            r = cached_result(cache, s)
            if r is None:
                need[s.key] = "new"
            elif earlier_build(cache, s, r):
                need[s.key] = "earlier build"
            elif s.key in wanted and not artifacts_present(cache, r):
                need[s.key] = "files missing"
            else:
                continue
            wanted.update(d.key for d in s.deps)
    return need


def run_plan(
    plan: Plan,
    executor: Executor,
    cache: str | os.PathLike,
    on_done: Callable[[JobSpec, dict], None] | None = None,
    on_stage: Callable[[str, int, int], None] | None = None,
    log: RunLog | None = None,
) -> RunLog:
    """Run the jobs of :func:`to_run`, stage by stage; jobs within a stage run in parallel. ``log``
    (filled as jobs finish) stays readable when the run is interrupted."""
    cache = str(Path(cache).resolve())
    log = log if log is not None else RunLog()
    t0 = time.perf_counter()
    try:
        _run_stages(plan, executor, cache, log, on_done, on_stage)
    finally:
        log.seconds = time.perf_counter() - t0
    return log


def _run_stages(plan, executor, cache, log, on_done, on_stage) -> None:
    failed_keys: set[str] = set()
    for name, specs in zip(STAGE_NAMES, plan.stages):
        # Asked again at every stage: a dataset rebuilt by this run makes the results of its
        # earlier build stale.
        need = to_run(plan, cache)
        todo = [s for s in specs if s.key in need]
        log.cached += len(specs) - len(todo)
        # A job whose dependency failed cannot run; report it, don't submit it.
        runnable = []
        for s in todo:
            if any(d.key in failed_keys for d in s.deps):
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
                log.ran_jobs.append(spec.name)
            if on_done:
                on_done(spec, result)

        executor.run(runnable, cache, done)
        log.stage_seconds[name] = time.perf_counter() - ts


def record_sitting(cache: str | os.PathLike, plan: Plan, log: RunLog, workers: int, backend: str, machine: str,
                   interrupted: bool = False, estimated_seconds: float | None = None) -> None:
    """Write this run's line in <cache>/sittings.jsonl, committed with the results, so a report
    rebuilt from a clean clone still gives the wall time the sweep took. A run that did no work
    (and was not stopped) writes none. Called again for the same run (``log.sitting``) it replaces
    that run's line in place: `diam bench` calls it as each job ends, marked interrupted, so a run
    killed outright (``kill -9``, a power cut) still leaves the line of its last finished job.
    ``estimated_seconds`` is the estimate printed at its start, so the report can set the two side by side."""
    if not log.ran and not log.failed and not interrupted:
        return
    seconds = log.seconds or time.perf_counter() - log.started  # log.seconds is set once the run stops
    line = {"experiment": plan.experiment.name, "scale": plan.scale_name, "tasks": list(plan.tasks),
            "ended_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "wall_seconds": round(seconds, 1),
            "ran": log.ran, "cached": log.cached, "failed": len(log.failed), "workers": workers, "backend": backend,
            "machine": machine, "interrupted": interrupted, "ran_jobs": sorted(log.ran_jobs), "sitting": log.sitting,
            **({"estimated_seconds": round(estimated_seconds, 1)} if estimated_seconds is not None else {})}
    text = json.dumps(line, sort_keys=True)
    path = Path(cache) / "sittings.jsonl"
    path.parent.mkdir(parents=True, exist_ok=True)
    # Two runs on one cache may write at once: the lock keeps either from dropping the other's line.
    with open(path.parent / ".sittings.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        # surrogateescape: a damaged line (bytes that are not UTF-8) is written back as it was
        lines = path.read_bytes().decode("utf-8", "surrogateescape").splitlines() if path.exists() else []
        mine = [k for k, ln in enumerate(lines) if f'"sitting": "{log.sitting}"' in ln]
        if mine:
            lines[mine[0]] = text
        else:
            lines.append(text)
        with atomic_path(path, force=True) as tmp:
            tmp.write_bytes(("\n".join(lines) + "\n").encode("utf-8", "surrogateescape"))


# The fields of a sittings line the report reads, with their form; the first six every line since
# the first has (record_sitting), the others later lines only.
_SITTING_FIELDS = {"experiment": str, "scale": str, "ended_utc": str, "wall_seconds": float, "ran": int, "workers": int}
_SITTING_LATER = {"machine": str, "interrupted": bool, "estimated_seconds": float, "ran_jobs": list}


_FORM_NAMES = {str: "text", bool: "true or false", int: "a whole number >= 0", float: "a number >= 0",
               list: "a list of job names"}


def _of_form(value: Any, kind: type) -> bool:
    if kind is bool or isinstance(value, bool):
        return kind is bool and isinstance(value, bool)
    if kind is float:
        return isinstance(value, (int, float)) and math.isfinite(value) and value >= 0
    if kind is int:
        return isinstance(value, int) and value >= 0
    if kind is list:
        return is_names(value)
    return isinstance(value, kind)


def _sitting_problem(d: Any) -> str | None:
    """Why a parsed sittings line cannot be counted, or None."""
    if not isinstance(d, dict):
        return f"a JSON {type(d).__name__}, not an object"
    for key, kind in {**_SITTING_FIELDS, **_SITTING_LATER}.items():
        if key not in d:
            if key in _SITTING_FIELDS:
                return f"no {key}"
        elif not _of_form(d[key], kind):
            return f"{key} {d[key]!r} is not {_FORM_NAMES[kind]}"
    return None


def read_sittings(cache: str | os.PathLike, experiment: str, scale: str, jobs: set[str] | None = None) -> list[dict]:
    """The sittings of one experiment and scale; given the plan's job names, only those that ran
    one of them (a sitting whose jobs a later change of task or defaults replaced does not count).
    Lines written before sittings recorded their jobs count unless marked ``superseded``."""
    path = Path(cache) / "sittings.jsonl"
    if not path.exists():
        return []
    out = []
    for k, raw in enumerate(path.read_bytes().splitlines(), 1):
        if not raw.strip():
            continue
        d, problem = parse_json(raw)
        if problem is None:
            problem = _sitting_problem(d)
        if problem is not None:  # a damaged line is left out of every report, and said once
            warn_damaged(path, f"line {k}: {problem}; skipped")
            continue
        if d.get("experiment") != experiment or d.get("scale") != scale or d.get("superseded"):
            continue
        if jobs is None or "ran_jobs" not in d or jobs.intersection(d["ran_jobs"]):
            out.append(d)
    return out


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
                "multipliers": r.get("multipliers"),
                "cost_estimates": r.get("cost_estimates"),
                "multipliers_at_clip": r.get("multipliers_at_clip"),
            }
        )
    return rows
