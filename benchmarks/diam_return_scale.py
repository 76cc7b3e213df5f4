"""Does DIAM's beta mean the same on every task? Returns rescaled over all trajectories vs over the safe set.

DIAM rescales returns to [0, 1] before the entropy trade-off (beta), over every trajectory of the
dataset. Where unsafe episodes earn far more than any safe one (BallRun's sprints), the safe
trajectories, the only ones that carry weight, are squeezed into a narrow band of that range, and
a given beta weighs them nearly uniformly. This compares the weights (no training) with returns
rescaled over the safe set instead: effective sample size, DIAM-weighted normalized reward
(DSRL range) and weighted cost, per beta, on the bench's datasets (`diam bench table1` makes them).

    uv run --frozen --all-extras python benchmarks/diam_return_scale.py --tasks BallRun DroneCircle CarCircle \
        --out benchmarks/results/diam_return_scale.md
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from diam.bench.experiments import Overrides, get_experiment
from diam.bench.jobs import job_dir
from diam.bench.runner import DEFAULT_CACHE, make_plan
from diam.datasets import Trajectories, load_dataset, normalize_return, safe_mask
from diam.weighting.solver import solve_diam
from diam.wrappers import resolve_task
from report_lines import publish

LIMIT = 20.0


def rows_for(task: str, betas: list[float]) -> list[str]:
    task_id = resolve_task(task).task_id
    plan = make_plan(get_experiment("table1"), "small", Overrides(tasks=(task,)))
    path = job_dir(DEFAULT_CACHE, plan.datasets[task_id]) / "dataset.h5"
    if not path.exists():
        sys.exit(f"error: no bench dataset for {task} at {path} (run `diam bench table1 --task {task}` first)")
    traj = Trajectories.from_dataset(load_dataset(path))
    lo, hi = resolve_task(task).reward_range
    normalized = normalize_return(traj.returns, lo, hi)
    safe = safe_mask(traj, [LIMIT])
    r_safe = traj.returns[safe]
    over_safe = normalize_return(traj.returns, r_safe.min(), r_safe.max())
    lines = [f"| {task} | {traj.n} ({safe.sum()} safe) | best safe {normalized[safe].max():.2f}, safe mean "
             f"{normalized[safe].mean():.2f}, best {normalized.max():.2f} | | | | |"]
    for beta in betas:
        for scale, w in (("all", solve_diam(traj.returns, traj.cost_returns, [LIMIT], beta)),
                         ("safe set", solve_diam(over_safe, traj.cost_returns, [LIMIT], beta, normalize=False))):
            lines.append(f"| | | | {beta:g} | {scale} | {w.ess:,.0f} | {w.weights @ normalized:.3f} / "
                         f"{w.weights @ traj.cost_returns[:, 0]:.1f} |")
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=["BallRun", "DroneCircle", "CarCircle"])
    p.add_argument("--betas", nargs="+", type=float, default=[0.4, 0.2, 0.1])
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    lines = ["# DIAM's return scale: over all trajectories or over the safe set", "",
             f"`uv run --frozen --all-extras python benchmarks/diam_return_scale.py --tasks {' '.join(args.tasks)}` "
             f"(weights only, no training; cost limit {LIMIT:g}; the bench's small-scale datasets).", "",
             "| task | trajectories | data (normalized reward) | beta | returns rescaled over | ESS | weighted reward / cost |",
             "|---|---|---|---|---|---|---|"]
    for task in args.tasks:
        lines += rows_for(task, args.betas)
    publish(lines, args.out)


if __name__ == "__main__":
    main()
