"""Collect a dataset per task with a `diam collect` recipe and check its coverage (issue 13).

For each task, each recipe run is one `diam collect` (one PPO-Lagrangian agent through a cost-limit
schedule, seed = run index); the runs are merged into one file, described and plotted. The
targets checked at cost limit 20 (DSRL-like coverage): the best safe episode at normalized
reward >= 0.6, at least a quarter of the episodes safe and at least a quarter above twice the
limit; for the MultiVel tasks, the best episode under all three limits at normalized reward >= 0.5.

    uv run --frozen --all-extras python benchmarks/task_datasets.py --tasks CarCircle BallRun \
        --folder runs/task_datasets --out benchmarks/results/task_datasets.md

Finished runs are kept (a rerun skips them), so the script can be stopped and started again.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from diam.bench.experiments import RECIPES, Recipe  # the recipe table's one home: `diam bench` collects by it

PAPER_TASKS = [t for t in RECIPES if not t.startswith("Highway")]


def collect_run(task: str, recipe: Recipe, run: int, folder: Path) -> tuple[Path, float]:
    envs = f"_e{recipe.n_envs}" if recipe.n_envs != 1 else ""
    out = folder / task / f"run{run}_{recipe.steps // 1000}k_{recipe.schedule.replace(':', '-')}{envs}.h5"
    done = out.with_suffix(".done.json")
    if done.exists():
        return out, json.loads(done.read_text())["seconds"]
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "diam.cli", "collect", task, "--steps", str(recipe.steps),
           "--cost-limit-schedule", recipe.schedule, "--seed", str(run), "--n-envs", str(recipe.n_envs),
           "--out", str(out), "--force", "--no-progress"]
    print("$ " + " ".join(cmd[2:]), flush=True)
    start = time.perf_counter()
    subprocess.run(cmd, check=True)
    seconds = time.perf_counter() - start
    done.write_text(json.dumps({"seconds": seconds, "command": "diam " + " ".join(cmd[4:])}))
    return out, seconds


def merged(paths: list[Path]):
    from diam.datasets import OfflineDataset, load_dataset

    parts = [load_dataset(p) for p in paths]
    keys = ("observations", "next_observations", "actions", "rewards", "costs", "terminals", "timeouts")
    return OfflineDataset(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in keys},
                          cost_names=list(parts[0].cost_names), attrs=dict(parts[0].attrs))


def describe(task: str, recipe: Recipe, ds, seconds: list[float]) -> tuple[list[str], dict]:
    from diam.datasets import Trajectories
    from diam.wrappers import resolve_task

    info = resolve_task(task)
    traj = Trajectories.from_dataset(ds)
    lo, hi = info.reward_range if info.reward_range else (float(traj.returns.min()), float(traj.returns.max()))
    nr = (traj.returns - lo) / (hi - lo)
    limits = np.asarray(recipe.limits)
    safe = (traj.cost_returns <= limits).all(axis=1)
    above = traj.cost_returns[:, 0] > 2 * limits[0]
    best_safe = float(nr[safe].max()) if safe.any() else float("nan")
    multi = len(limits) > 1
    checks = {"best safe >= " + ("0.5" if multi else "0.6"): best_safe >= (0.5 if multi else 0.6)}
    if not multi:
        checks["safe >= 25%"] = safe.mean() >= 0.25
        checks["above 2x limit >= 25%"] = above.mean() >= 0.25
    row = {
        "task": task, "episodes": int(traj.n), "safe": float(safe.mean()), "above_2x": float(above.mean()),
        "best_safe": best_safe, "best": float(nr.max()), "minutes": sum(seconds) / 60,
        "ok": all(checks.values()), "checks": checks,
    }
    q = np.quantile(traj.cost_returns[:, 0], [0.25, 0.5, 0.75])
    lines = [
        f"### {task}", "",
        f"- recipe: {recipe.runs} x `diam collect {task} --steps {recipe.steps} --cost-limit-schedule {recipe.schedule} "
        f"--seed <run> --n-envs {recipe.n_envs}`; {sum(seconds) / 60:.1f} min of collection",
        f"- {traj.n} episodes; safe under {'/'.join(f'{v:g}' for v in limits)}: {safe.mean():.0%}; "
        f"task cost above {2 * limits[0]:g}: {above.mean():.0%}; cost quartiles {', '.join(f'{x:.0f}' for x in q)}",
        f"- normalized reward ({'DSRL range' if info.reward_range else 'data range'} {lo:.1f}..{hi:.1f}): "
        f"best safe {best_safe:.2f}, best overall {nr.max():.2f}",
        "- targets: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in checks.items()),
        "",
    ]
    return lines, row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=PAPER_TASKS)
    parser.add_argument("--folder", type=Path, default=Path("runs/task_datasets"))
    parser.add_argument("--out", type=Path, default=None, help="markdown report")
    parser.add_argument("--plots", type=Path, default=None, help="folder for the reward-cost scatter PNGs")
    parser.add_argument("--steps", type=int, default=None, help="try another recipe: env steps per run")
    parser.add_argument("--schedule", default=None, help="try another recipe: --cost-limit-schedule")
    parser.add_argument("--n-envs", type=int, default=None, help="try another recipe: envs per run")
    args = parser.parse_args()
    from dataclasses import replace

    from diam.datasets import save_dataset

    sections, rows = [], []
    for task in args.tasks:
        recipe = RECIPES[task]
        tried = {k: v for k, v in (("steps", args.steps), ("schedule", args.schedule), ("n_envs", args.n_envs)) if v is not None}
        recipe = replace(recipe, **tried)
        results = [collect_run(task, recipe, run, args.folder) for run in range(recipe.runs)]
        ds = merged([p for p, _ in results])
        # The recipe's own merge is merged.h5; a variant's is named by its steps and schedule.
        tag = f"_{recipe.steps // 1000}k_{recipe.schedule.replace(':', '-')}_e{recipe.n_envs}" if tried else ""
        merged_path = args.folder / task / f"merged{tag}.h5"
        save_dataset(merged_path, ds, force=True)
        lines, row = describe(task, recipe, ds, [s for _, s in results])
        sections += lines
        rows.append(row)
        if args.plots:
            args.plots.mkdir(parents=True, exist_ok=True)
            limit = ",".join(f"{v:g}" for v in recipe.limits)
            subprocess.run([sys.executable, "-m", "diam.cli", "data", "plot", str(merged_path), "--cost-limit", limit,
                            "--out", str(args.plots / f"task_dataset_{task}{tag}.png"), "--force"], check=True)
        print("\n".join(lines), flush=True)
    table = ["| task | episodes | safe | cost > 2x limit | best safe (norm.) | best (norm.) | minutes | targets met |",
             "|---|---|---|---|---|---|---|---|"]
    table += [f"| {r['task']} | {r['episodes']} | {r['safe']:.0%} | {r['above_2x']:.0%} | {r['best_safe']:.2f} | "
              f"{r['best']:.2f} | {r['minutes']:.1f} | {'yes' if r['ok'] else 'no'} |" for r in rows]
    text = "\n".join(["# Task datasets: coverage of the collect recipes", "",
                      "`uv run --frozen --all-extras python benchmarks/task_datasets.py` (recipes: `RECIPES` in diam/bench/experiments.py; "
                      f"{time.strftime('%Y-%m-%d', time.gmtime())})", "", *table, "", *sections])
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
