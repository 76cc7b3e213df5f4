"""How much of a bench verdict is the evaluation's luck? The bench's own models on more episodes.

`diam bench` evaluates each trained policy on 10 episodes. Where a policy sometimes crashes
early (a drone) and sometimes flies a whole episode at a high cost, 10 episodes leave a wide
margin around the mean cost, and "safe" (mean normalized cost <= 1) can turn on it. This script
evaluates the same model files (the bench's, bit for bit) with `diam eval` on more episodes at
env seeds the bench did not use, and sets each seed's bench verdict beside the new one, with
the standard error of the mean episode cost.

    uv run --frozen --all-extras python benchmarks/bench_reeval.py --task DroneCircle \
        --method DIAM --method BC-Safe --method BCQ-Lag-Safe --episodes 50 \
        --out benchmarks/results/bench_reeval_dronecircle.md

A clean clone has the bench's results but not its model files: `diam bench table1 --task TASK
--method METHOD` retrains them first (the same seeds give the same weights).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from diam.bench.jobs import cpu_model
from diam.wrappers import resolve_task
from bench_paths import model_files
from diam.errors import DiamError
from report_lines import publish


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--method", action="append", required=True, help="a bench method label (DIAM, BC-Safe, ...)")
    ap.add_argument("--experiment", default="table1")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--env-seed", type=int, default=1000, help="the bench evaluates at its own seeds; these are others")
    ap.add_argument("--folder", type=Path, default=Path("runs/bench_reeval"))
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    args.folder.mkdir(parents=True, exist_ok=True)
    lines = [f"# {args.task}: the bench's policies on {args.episodes} more episodes", "",
             f"`uv run --frozen --all-extras python benchmarks/bench_reeval.py --task {args.task} "
             + " ".join(f"--method {m}" for m in args.method) + f" --episodes {args.episodes}"
             + (f" --experiment {args.experiment}" if args.experiment != "table1" else "") + "`", "",
             f"The bench's model files of `diam bench {args.experiment}` (small scale), each evaluated by `diam eval "
             f"--episodes {args.episodes} --seeds {args.env_seed}`; the bench's own verdict is on its 10 episodes. "
             "Cost: mean episode cost over the limit (normalized; with several constraints the one whose "
             "mean is highest), +- one standard error of that mean.", "",
             "| method | seed | bench: reward / cost (10 ep.) | bench safe | now: reward / cost | +- s.e. | safe now | episodes ended early (a crash) |",
             "|---|---|---|---|---|---|---|---|"]
    start = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    full = resolve_task(args.task).max_episode_steps
    for method in args.method:
        try:
            models = model_files(args.task, method, args.experiment)
        except DiamError as exc:
            sys.exit(f"error: {exc}")
        out = args.folder / f"{args.task}_{method}_{args.episodes}ep.json"
        if not out.exists():
            subprocess.run([sys.executable, "-m", "diam.cli", "eval", *map(str, models), "--episodes", str(args.episodes),
                            "--seeds", str(args.env_seed), "--label", method, "--out", str(out), "--force"], check=True)
        results = json.loads(out.read_text())["results"]
        for model, r in zip(models, results):
            bench = json.loads((model.parent / "result.json").read_text())
            names, limits = r["normalization"]["cost_names"], np.asarray(r["normalization"]["cost_limits"])
            costs = np.array([e["costs"] for e in r["episodes"]]) / limits  # (episodes, constraints)
            worst = int(costs.mean(0).argmax())  # the verdict's constraint: safe means every mean <= 1
            crashed = sum(e["length"] < full for e in r["episodes"])
            se = costs[:, worst].std(ddof=1) / np.sqrt(len(costs))
            b_cost = max(bench["normalized_costs"])
            which = f" ({names[worst]})" if len(names) > 1 else ""
            lines.append(f"| {method} | {bench['params']['seed']} | {bench['normalized_reward']:.2f} / {b_cost:.2f} | "
                         f"{'yes' if b_cost <= 1 else 'no'} | {r['normalized_reward']:.2f} / {costs[:, worst].mean():.2f}{which} | "
                         f"{se:.2f} | {'yes' if r['safe'] else 'no'} | {crashed} of {len(costs)} |")
    lines += ["", f"Machine: {cpu_model()}, {os.cpu_count()} cores; started {start}."]
    publish(lines, args.out)


if __name__ == "__main__":
    main()
