"""Where `diam bench` keeps a task's dataset and a method's weights, for experiments beside it.

    python benchmarks/bench_paths.py DroneRun DIAM     # -> --data .../dataset.h5 --weights .../weights.h5
    python benchmarks/bench_paths.py BallCircle-MultiVel Safe table2
    python benchmarks/bench_paths.py DroneCircle DIAM table1 --models   # -> the trained seeds' model.zip files

Prints `--data PATH --weights PATH` (or with --models the method's model files, one per seed)
relative to the repository, for
the small scale of the experiment (Table 1 unless named); exits non-zero when the bench has not
made them yet or a clean clone holds only their results (run `diam bench EXPERIMENT --task TASK
--method METHOD --files` first: it makes the files without retraining).
"""

from __future__ import annotations

import sys
from pathlib import Path

from diam.bench.experiments import Overrides, get_experiment
from diam.bench.jobs import job_dir
from diam.bench.runner import DEFAULT_CACHE, make_plan
from diam.errors import DiamError
from diam.wrappers import resolve_task


def _plan(task: str, method: str, experiment: str):
    return resolve_task(task).task_id, make_plan(get_experiment(experiment), "small", Overrides(tasks=(task,), methods=(method,)))


def data_and_weights(task: str, method: str, experiment: str = "table1") -> tuple[Path, Path]:
    """The bench's dataset of ``task`` and ``method``'s weights file; DiamError where not made yet."""
    task_id, plan = _plan(task, method, experiment)
    data = job_dir(DEFAULT_CACHE, plan.datasets[task_id]) / "dataset.h5"
    weights = job_dir(DEFAULT_CACHE, plan.weighs[(task_id, method)]) / "weights.h5"
    for path in (data, weights):
        if not path.exists():
            raise DiamError(f"not made yet: {path} (run `diam bench {experiment} --task {task} --method {method} --files`)")
    return data, weights


def model_files(task: str, method: str, experiment: str = "table1") -> list[Path]:
    """The bench's trained model of ``method`` on ``task`` for each seed, in seed order."""
    task_id, plan = _plan(task, method, experiment)
    files = [job_dir(DEFAULT_CACHE, spec) / "model.zip" for (t, _, _), spec in sorted(plan.trains.items()) if t == task_id]
    missing = [f for f in files if not f.exists()]
    if missing or not files:
        raise DiamError(f"not trained yet: {missing[0] if missing else method} (run `diam bench {experiment} --task {task} --method {method}`)")
    return files


def main(task: str, method: str, experiment: str = "table1", models: bool = False) -> int:
    if models:
        print(" ".join(str(f) for f in model_files(task, method, experiment)))
    else:
        data, weights = data_and_weights(task, method, experiment)
        print(f"--data {data} --weights {weights}")
    return 0


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--models"]
    if len(args) not in (2, 3):
        sys.exit(__doc__)
    try:
        sys.exit(main(*args, models="--models" in sys.argv))
    except DiamError as exc:
        sys.exit(f"error: {exc}")
