"""Where `diam bench` keeps a task's dataset and a method's weights, for experiments beside it.

    python benchmarks/bench_paths.py DroneRun DIAM     # -> --data .../dataset.h5 --weights .../weights.h5

Prints `--data PATH --weights PATH` relative to the repository, for
the small scale of Table 1; exits non-zero when the bench has not made them yet (run
`diam bench table1 --task TASK --method METHOD` first).
"""

from __future__ import annotations

import sys

from diam.bench.experiments import Overrides, get_experiment
from diam.bench.jobs import job_dir
from diam.bench.runner import DEFAULT_CACHE, make_plan
from diam.errors import DiamError
from diam.wrappers import resolve_task


def main(task: str, method: str) -> int:
    task_id = resolve_task(task).task_id
    plan = make_plan(get_experiment("table1"), "small", Overrides(tasks=(task,), methods=(method,)))
    data = job_dir(DEFAULT_CACHE, plan.datasets[task_id]) / "dataset.h5"
    weights = job_dir(DEFAULT_CACHE, plan.weighs[(task_id, method)]) / "weights.h5"
    if not data.exists() or not weights.exists():
        print(f"not made yet: {data if not data.exists() else weights} (run `diam bench table1 --task {task} --method {method}`)", file=sys.stderr)
        return 1
    print(f"--data {data} --weights {weights}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    try:
        sys.exit(main(sys.argv[1], sys.argv[2]))
    except DiamError as exc:
        sys.exit(f"error: {exc}")
