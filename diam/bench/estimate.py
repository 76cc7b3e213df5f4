"""How long a plan's remaining jobs will take: measured durations from the cache, else defaults.

Each job's estimate comes from the stored results of the same kind in the cache (any
experiment's), the closest that exist: collect jobs of the same recipe, else of the same task
and initial action noise, else of the same robot and noise (a drone that flips under PPO's
initial noise resets every few dozen steps, which doubles the seconds per env step), else of
the same task, else of the same robot (seconds per env step); train jobs of the same learner
on the same task, else with as many constraints (a MultiVel task trains three pairs of cost critics: about twice a one-cost task's
time), each first with the same learner settings (``aparams``), else any (seconds per gradient step); weigh and dataset jobs of their kind. Where the
cache has none, the defaults below apply. The stages run one after another and the jobs of a stage share
the workers, so a stage takes its jobs' summed time over the workers, or its longest job.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from diam.bench.experiments import learner_default
from diam.bench.jobs import JobSpec, read_result

# Defaults, measured on the 2-core machine with one job per core (docs/RESULTS.md, "Estimates").
# Seconds per PPO-Lagrangian env step of one collect job on one core, by the task's first word:
# the bench's 1M-step collect jobs (BallRun 370 s, DroneCircle 540 s, CarCircle 950 s);
# highway-env simulates at about 100 env steps/s.
COLLECT_SECONDS_PER_STEP = {"Ball": 0.38e-3, "Drone": 0.56e-3, "Car": 1.05e-3, "Highway": 0.01}
COLLECT_SECONDS_PER_STEP_OTHER = 1.05e-3
# Training at the learner's default steps (Table 1's small run on BallCircle).
TRAIN_SECONDS = {"bc": 45, "bcq-lag": 240, "bear-lag": 285, "cpq": 240, "coptidice": 135, "cdt": 380}
TRAIN_SECONDS_OTHER = 240
EVAL_SECONDS_PER_EPISODE = 0.5  # 20 episodes of a Bullet task in about 10 s
# highway-env's episodes: its BCQ-Lag train jobs took a median 426 s at 10 evaluation episodes and
# 676 s at 50 (the bench's cache, 2026-12-25, 2 workers), 6.2 s per episode.
EVAL_SECONDS_PER_EPISODE_BY_ROBOT = {"Highway": 6.0}
DATASET_SECONDS = 5  # merging two collected runs and summarizing them
WEIGH_SECONDS = 5  # one weighting (DIAM's solver included) on about 1,000 trajectories


def measured(cache: str | os.PathLike) -> list[dict]:
    """Every stored result in the cache (params and seconds are what the estimate reads)."""
    out = []
    for path in sorted(Path(cache).glob("jobs/*/result.json")):
        r = read_result(path)
        if r is None:
            continue
        if isinstance(r.get("seconds"), (int, float)) and r.get("kind") and r.get("status") == "ok":
            out.append(r)
    return out


def _robot(task: str) -> str:
    """'diam/BallCircle-MultiVel-v0' -> 'Ball' (the keys of COLLECT_SECONDS_PER_STEP), else ''."""
    name = task.split("/")[-1]
    return next((robot for robot in COLLECT_SECONDS_PER_STEP if name.startswith(robot)), "")


def _closest(results: list[dict], *matches) -> list[dict]:
    """The results that pass the first of ``matches`` (tried in order) that any passes."""
    for match in matches:
        hits = [r for r in results if match(r)]
        if hits:
            return hits
    return []


def eval_seconds_per_episode(task: str, results: list[dict]) -> float:
    """Seconds per evaluation episode on ``task``: measured where results time their evaluation
    (train results record ``eval_seconds``; an eval job is all evaluation), else the robot's default."""
    timed = [(r["eval_seconds"] if "eval_seconds" in r else r["seconds"], r["params"]["episodes"]) for r in results
             if r["kind"] in ("train", "eval") and r["params"].get("task") == task and r["params"].get("episodes")
             and (r["kind"] == "eval" or "eval_seconds" in r)]
    if timed:
        return sum(t for t, _ in timed) / sum(n for _, n in timed)
    return EVAL_SECONDS_PER_EPISODE_BY_ROBOT.get(_robot(task), EVAL_SECONDS_PER_EPISODE)


def job_seconds(spec: JobSpec, results: list[dict]) -> tuple[float, bool]:
    """(estimated seconds, whether it came from measured results)."""
    p = spec.params
    if spec.kind == "collect":
        robot = _robot(p["task"])

        def recipe(params: dict) -> dict:
            return {k: v for k, v in params.items() if k not in ("seed", "run")}

        def noise(r: dict) -> bool:  # the initial action noise sets how often a drone crashes and resets
            return r["params"].get("log_std_init") == p.get("log_std_init")

        same = _closest([r for r in results if r["kind"] == "collect"],
                        lambda r: recipe(r["params"]) == recipe(p),
                        lambda r: r["params"].get("task") == p["task"] and noise(r),
                        lambda r: _robot(r["params"].get("task", "")) == robot and noise(r),
                        lambda r: r["params"].get("task") == p["task"], lambda r: _robot(r["params"].get("task", "")) == robot)
        if same:
            rate = sum(r["seconds"] for r in same) / sum(r["params"]["steps"] for r in same)
            return rate * p["steps"], True
        rate = COLLECT_SECONDS_PER_STEP.get(robot, COLLECT_SECONDS_PER_STEP_OTHER)
        return rate * p["steps"], False
    if spec.kind == "train":
        n_costs = len(p.get("limits") or ())

        def settings(r: dict) -> bool:  # learner settings change the cost (critics on all data: about 2x)
            return (r["params"].get("aparams") or {}) == (p.get("aparams") or {})

        def costs(r: dict) -> bool:
            return len(r["params"].get("limits") or ()) == n_costs

        same = _closest([r for r in results if r["kind"] == "train" and r["params"].get("algo") == p["algo"]],
                        lambda r: r["params"].get("task") == p["task"] and settings(r), lambda r: costs(r) and settings(r),
                        lambda r: r["params"].get("task") == p["task"], costs, lambda r: True)
        per_episode = eval_seconds_per_episode(p["task"], results)
        episodes = p.get("episodes", 0)
        if same:
            # A measured job's training scales with the gradient steps, its evaluation with the episodes.
            def scaled(r: dict) -> float:
                evaluation = r.get("eval_seconds", per_episode * r["params"].get("episodes", episodes))
                return (r["seconds"] - evaluation) * p["steps"] / r["params"]["steps"] + per_episode * episodes

            return sum(scaled(r) for r in same) / len(same), True
        base = TRAIN_SECONDS.get(p["algo"], TRAIN_SECONDS_OTHER)
        return base * p["steps"] / learner_default(p["algo"], "default_train_steps") + per_episode * episodes, False
    if spec.kind == "eval":  # seconds per episode of the task's evaluations (a train job's run-time is mostly training)
        same = [r for r in results if r["kind"] == "eval" and r["params"].get("task") == p["task"]]
        if same:
            return sum(r["seconds"] for r in same) / sum(r["params"]["episodes"] for r in same) * p["episodes"], True
        return EVAL_SECONDS_PER_EPISODE * p["episodes"], False
    same = [r["seconds"] for r in results if r["kind"] == spec.kind]
    if same:
        return sum(same) / len(same), True
    return float(DATASET_SECONDS if spec.kind == "dataset" else WEIGH_SECONDS), False


@dataclass
class KindLine:
    kind: str
    jobs: int
    done: int  # stored results that need not run
    to_run: int
    files_missing: int  # of to_run: stored results rerun for their files
    seconds: float  # wall time of this stage over the workers
    measured: int  # of to_run: estimates from measured results
    earlier_build: int = 0  # of to_run: stored results made on another build of their dataset


@dataclass
class Estimate:
    lines: list[KindLine]
    workers: int

    @property
    def seconds(self) -> float:
        return sum(k.seconds for k in self.lines)

    @property
    def jobs(self) -> int:
        return sum(k.jobs for k in self.lines)

    @property
    def to_run(self) -> int:
        return sum(k.to_run for k in self.lines)


def estimate(plan, cache: str | os.PathLike, workers: int) -> Estimate:
    from diam.bench.runner import STAGE_NAMES, to_run

    need = to_run(plan, cache)
    results = measured(cache)
    lines = []
    for kind, specs in zip(STAGE_NAMES, plan.stages):
        todo = [s for s in specs if s.key in need]
        est = [job_seconds(s, results) for s in todo]
        secs = [e for e, _ in est]
        wall = max(sum(secs) / workers, max(secs)) if secs else 0.0
        lines.append(KindLine(kind, len(specs), len(specs) - len(todo), len(todo),
                              sum(need[s.key] == "files missing" for s in todo), wall, sum(m for _, m in est),
                              sum(need[s.key] == "earlier build" for s in todo)))
    return Estimate(lines, workers)


def clock(seconds: float) -> str:
    """'4 h 05 min', '12 min', '40 s'."""
    if seconds < 60:
        return f"{seconds:.0f} s"
    minutes = round(seconds / 60)
    return f"{minutes // 60} h {minutes % 60:02d} min" if minutes >= 60 else f"{minutes} min"


def duration(seconds: float) -> str:
    """An estimate: 'about 4 h 05 min'."""
    return f"about {clock(seconds)}"


def format_estimate(title: str, est: Estimate) -> str:
    out = [f"{title}: {est.jobs} jobs, {est.jobs - est.to_run} cached, {est.to_run} to run on {est.workers} worker(s)"]
    for k in (k for k in est.lines if k.jobs):  # (a plan without re-evaluation rows has no eval stage)
        extra = f" ({k.files_missing} cached but rerun for their missing files)" if k.files_missing else ""
        if k.earlier_build:
            extra += f" ({k.earlier_build} cached but made on an earlier build of their dataset)"
        source = "" if not k.to_run else (" from measured results" if k.measured == k.to_run else
                                           " from the defaults" if not k.measured else f" ({k.measured} measured, {k.to_run - k.measured} defaults)")
        out.append(f"  {k.kind:8s} {k.jobs:4d} jobs, {k.done:4d} cached, {k.to_run:4d} to run{extra}: {duration(k.seconds)}{source}")
    out.append(f"Estimated wall time: {duration(est.seconds)} (the stages run in turn, each stage's jobs over {est.workers} worker(s))")
    return "\n".join(out)
