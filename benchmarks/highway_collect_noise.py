"""Does a smaller initial action noise let PPO-Lagrangian collect collision-free highway episodes?

The bench's highway recipe (2 x 100k steps, PPO's initial log-std 0, i.e. std 1 on actions in
[-1, 1]) leaves 13 of 7,454 episodes without a collision: a steering noise of std 1 leaves the
road within a few steps, so the agent rarely sees what driving on looks like. This script runs
the recipe's first agent (seed 0, the recipe's schedule) at a shorter budget for each initial
log-std and counts, in the episodes it logs, how many end without a collision, overall and in
the last quarter of the run (what the agent has learnt by then).

    uv run --frozen --all-extras python benchmarks/highway_collect_noise.py --steps 50000 \
        --log-std 0 -1 -2 --out benchmarks/results/highway_collect_noise.md

Each run's dataset stays under --folder (git-ignored runs/ by default); a finished run is reused.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from diam.bench.experiments import RECIPES
from diam.bench.jobs import cpu_model
from diam.datasets import Trajectories, load_dataset
from diam.pipeline.settings import CollectSettings
from report_lines import publish
from run_once import run_once

TASK = "Highway-SpeedBand"


def collect(log_std: float, steps: int, folder: Path) -> tuple[Path, float]:
    from diam.pipeline.jobs import collect as run

    out = folder / f"logstd{log_std:g}_{steps // 1000}k.h5"
    settings = CollectSettings(task=TASK, steps=steps, out=out, schedule=RECIPES[TASK].schedule, seed=0,
                               force=True, log_std_init=log_std)
    return out, run_once(out, lambda: run(settings))


def row(log_std: float, path: Path, seconds: float) -> str:
    ds = load_dataset(path)
    traj = Trajectories.from_dataset(ds)
    crash = traj.cost_returns[:, list(traj.cost_names).index("collision")]
    free = crash <= 0
    safe = free & np.all(traj.cost_returns <= np.array(RECIPES[TASK].limits), axis=1)
    last = slice(3 * traj.n // 4, None)
    return (f"| {log_std:g} | {np.exp(log_std):.2f} | {traj.n} | {free.sum()} ({free.mean():.1%}) | "
            f"{free[last].sum()} of {free[last].size} ({free[last].mean():.1%}) | {safe.sum()} | "
            f"{traj.lengths.mean():.0f} / {traj.lengths[last].mean():.0f} | {seconds / 60:.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50_000)
    ap.add_argument("--log-std", type=float, nargs="+", default=[0.0, -1.0, -2.0])
    ap.add_argument("--folder", type=Path, default=Path("runs/highway_collect_noise"))
    ap.add_argument("--out", type=Path)
    ap.add_argument("--note", default="")
    args = ap.parse_args()
    args.folder.mkdir(parents=True, exist_ok=True)
    lines = [
        "# Highway collection: PPO-Lagrangian's initial action noise against collision-free episodes", "",
        f"`uv run --frozen --all-extras python benchmarks/highway_collect_noise.py --steps {args.steps} --log-std "
        f"{' '.join(f'{v:g}' for v in args.log_std)}` (seed 0, schedule {RECIPES[TASK].schedule}, one env).", "",
        "| initial log-std | std | episodes | without a collision | ... in the last quarter | safe on all limits | mean length (all / last quarter) | minutes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for v in args.log_std:
        path, seconds = collect(v, args.steps, args.folder)
        lines.append(row(v, path, seconds))
        print(lines[-1], flush=True)
    lines += ["", f"Machine: {cpu_model()}, {os.cpu_count()} cores; ended {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. {args.note}"]
    publish(lines, args.out)


if __name__ == "__main__":
    main()
