"""Where `diam bench` keeps a task's dataset and a method's weights, for experiments beside it.

    python benchmarks/bench_paths.py DroneRun DIAM     # -> --data .../dataset.h5 --weights .../weights.h5
    python benchmarks/bench_paths.py BallCircle-MultiVel Safe table2

Prints `--data PATH --weights PATH` relative to the repository, for
the small scale of the experiment (Table 1 unless named); exits non-zero when the bench has not
made them yet or a clean clone holds only their results (run `diam bench EXPERIMENT --task TASK
--method METHOD --files` first: it makes the files without retraining).
"""

from __future__ import annotations

import sys

from diam.bench.experiments import Overrides, get_experiment
from diam.bench.jobs import job_dir
from diam.bench.runner import DEFAULT_CACHE, make_plan
from diam.errors import DiamError
from diam.wrappers import resolve_task


def main(task: str, method: str, experiment: str = "table1") -> int:
    task_id = resolve_task(task).task_id
    plan = make_plan(get_experiment(experiment), "small", Overrides(tasks=(task,), methods=(method,)))
    data = job_dir(DEFAULT_CACHE, plan.datasets[task_id]) / "dataset.h5"
    weights = job_dir(DEFAULT_CACHE, plan.weighs[(task_id, method)]) / "weights.h5"
    if not data.exists() or not weights.exists():
        print(f"not made yet: {data if not data.exists() else weights} (run `diam bench {experiment} --task {task} --method {method} --files`)", file=sys.stderr)
        return 1
    print(f"--data {data} --weights {weights}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    try:
        sys.exit(main(*sys.argv[1:]))
    except DiamError as exc:
        sys.exit(f"error: {exc}")
