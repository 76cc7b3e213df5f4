"""Collect a dataset per task with a `diam collect` recipe and check its coverage (issue 13).

For each task, each recipe run is one `diam collect` (one PPO-Lagrangian agent through a cost-limit
schedule, seed = run index); the runs are merged into one file, described and plotted. The
targets checked at cost limit 20 (DSRL-like coverage): the best safe episode at normalized
reward >= 0.6, at least a quarter of the episodes safe and at least a quarter above twice the
limit; for the MultiVel tasks, the best episode under all three limits at normalized reward >= 0.5.

    uv run --frozen --all-extras python benchmarks/task_datasets.py --tasks CarCircle BallRun \
        --folder runs/task_datasets --out benchmarks/results/task_datasets.md

Finished runs are kept (a rerun skips them), so the script can be stopped and started again.
With `--bench-cache benchmarks/bench_cache` a task whose recipe `diam bench` has already
collected is described from the bench's own dataset (the same runs, collected once); add
`--no-collect` to describe only what is there (a task without data is an error, not a
half-hour collection).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from diam.bench.experiments import RECIPES, Recipe  # the recipe table's one home: `diam bench` collects by it
from report_lines import publish
from run_once import done_file, run_once

PAPER_TASKS = [t for t in RECIPES if not t.startswith("Highway")]


def collect_run_path(task: str, recipe: Recipe, run: int, folder: Path) -> Path:
    envs = f"_e{recipe.n_envs}" if recipe.n_envs != 1 else ""
    envs += f"_std{recipe.log_std_init:g}" if recipe.log_std_init else ""
    return folder / task / f"run{run}_{recipe.steps // 1000}k_{recipe.schedule.replace(':', '-')}{envs}.h5"


def collect_run(task: str, recipe: Recipe, run: int, folder: Path) -> tuple[Path, float]:
    out = collect_run_path(task, recipe, run, folder)
    cmd = [sys.executable, "-m", "diam.cli", "collect", task, "--steps", str(recipe.steps),
           "--cost-limit-schedule", recipe.schedule, "--seed", str(run), "--n-envs", str(recipe.n_envs),
           *recipe.collect_options(), "--out", str(out), "--force", "--no-progress"]
    if not done_file(out).exists():
        print("$ " + " ".join(cmd[2:]), flush=True)
    return out, run_once(out, lambda: subprocess.run(cmd, check=True), command="diam " + " ".join(cmd[4:]))


def bench_dataset(task: str, cache: Path) -> tuple[Path, list[float]] | None:
    """The bench's merged dataset of ``task`` at its recipe and its collect jobs' seconds, or
    None when the bench has not collected it."""
    from diam.bench.experiments import Overrides, get_experiment
    from diam.bench.jobs import job_dir
    from diam.bench.runner import make_plan
    from diam.wrappers import resolve_task

    task_id = resolve_task(task).task_id
    experiment = get_experiment("table2" if task.endswith("MultiVel") else "table1")
    spec = make_plan(experiment, "small", Overrides(tasks=(task,))).datasets[task_id]
    path = job_dir(cache, spec) / "dataset.h5"
    results = [job_dir(cache, d) / "result.json" for d in spec.deps]
    if not path.exists() or not all(r.exists() for r in results):
        return None
    return path, [json.loads(r.read_text())["seconds"] for r in results]


def merged(paths: list[Path]):
    from diam.datasets import OfflineDataset, load_dataset

    parts = [load_dataset(p) for p in paths]
    keys = ("observations", "next_observations", "actions", "rewards", "costs", "terminals", "timeouts")
    return OfflineDataset(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in keys},
                          cost_names=list(parts[0].cost_names), attrs=dict(parts[0].attrs))


def describe(task: str, recipe: Recipe, ds, seconds: list[float]) -> tuple[list[str], dict]:
    from diam.datasets import Trajectories, normalize_return
    from diam.datasets.stats import safety_at
    from diam.wrappers import resolve_task

    info = resolve_task(task)
    traj = Trajectories.from_dataset(ds)
    lo, hi = info.reward_range if info.reward_range else (float(traj.returns.min()), float(traj.returns.max()))
    limits = np.asarray(recipe.limits)
    at = safety_at(traj, limits)
    above = at.above_twice[traj.cost_names[0]]  # the task cost's: the MultiVel tasks' velocity costs are a band
    best_safe = float("nan") if at.best_safe_return is None else float(normalize_return(at.best_safe_return, lo, hi))
    multi = len(limits) > 1
    checks = {"best safe >= " + ("0.5" if multi else "0.6"): best_safe >= (0.5 if multi else 0.6)}
    if not multi:
        checks["safe >= 25%"] = at.all >= 0.25
        checks["above 2x limit >= 25%"] = above >= 0.25
    row = {
        "task": task, "episodes": int(traj.n), "safe": at.all, "above_2x": above,
        "best_safe": best_safe, "best": float(normalize_return(traj.returns.max(), lo, hi)), "minutes": sum(seconds) / 60,
        "ok": all(checks.values()), "checks": checks,
    }
    q = np.quantile(traj.cost_returns[:, 0], [0.25, 0.5, 0.75])
    lines = [
        f"### {task}", "",
        f"- recipe: {recipe.runs} x `diam collect {task} --steps {recipe.steps} --cost-limit-schedule {recipe.schedule} "
        f"--seed <run> --n-envs {recipe.n_envs}{''.join(' ' + o for o in recipe.collect_options())}`; {sum(seconds) / 60:.1f} min of collection",
        f"- {traj.n} episodes; safe under {'/'.join(f'{v:g}' for v in limits)}: {at.all:.0%}; "
        f"task cost above {2 * limits[0]:g}: {above:.0%}; cost quartiles {', '.join(f'{x:.0f}' for x in q)}",
        f"- normalized reward ({'DSRL range' if info.reward_range else 'data range'} {lo:.1f}..{hi:.1f}): "
        f"best safe {best_safe:.2f}, best overall {row['best']:.2f}",
        "- targets: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in checks.items()),
        "",
    ]
    return lines, row


def read_report(path: Path) -> tuple[dict[str, str], dict[str, list[str]]]:
    """An earlier report's table rows and sections, by task (for --update)."""
    text = path.read_text()
    dated = re.search(r"; (\d{4}-\d{2}-\d{2})\)", text)  # a report of one date says it in its first lines
    rows, sections, current = {}, {}, None
    for line in text.splitlines():
        if line.startswith("| ") and not line.startswith("| task ") and current is None:
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            # A row has 9 cells, the last its date; a report from before the "measured" column has 8.
            cells = cells[:9] if len(cells) >= 9 else [*cells, dated[1] if dated else "earlier"]
            rows[cells[0]] = "| " + " | ".join(cells) + " |"
        elif line.startswith("### "):
            current = line[4:].strip()
            sections[current] = [line]
        elif current is not None:
            sections[current].append(line)
    return rows, sections


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=PAPER_TASKS)
    parser.add_argument("--folder", type=Path, default=Path("runs/task_datasets"))
    parser.add_argument("--out", type=Path, default=None, help="markdown report")
    parser.add_argument("--plots", type=Path, default=None, help="folder for the reward-cost scatter PNGs")
    parser.add_argument("--steps", type=int, default=None, help="try another recipe: env steps per run")
    parser.add_argument("--schedule", default=None, help="try another recipe: --cost-limit-schedule")
    parser.add_argument("--n-envs", type=int, default=None, help="try another recipe: envs per run")
    parser.add_argument("--bench-cache", type=Path, default=None,
                        help="describe the bench's dataset where `diam bench` has collected the recipe")
    parser.add_argument("--no-collect", action="store_true",
                        help="describe what is there (the bench's data or finished runs); a task without them is an error")
    parser.add_argument("--update", action="store_true",
                        help="replace only these tasks' rows and sections in --out, keeping the other tasks'")
    args = parser.parse_args()
    if args.bench_cache is not None and not (args.bench_cache / "jobs").is_dir():
        parser.error(f"--bench-cache {args.bench_cache} is not a diam bench cache (no jobs/ folder in it)")
    from dataclasses import replace

    from diam.datasets import load_dataset, save_dataset

    sections, rows = [], []  # sections: one list of lines per task
    for task in args.tasks:
        recipe = RECIPES[task]
        tried = {k: v for k, v in (("steps", args.steps), ("schedule", args.schedule), ("n_envs", args.n_envs)) if v is not None}
        recipe = replace(recipe, **tried)
        # The recipe's own merge is merged.h5; a variant's is named by its steps and schedule.
        tag = f"_{recipe.steps // 1000}k_{recipe.schedule.replace(':', '-')}_e{recipe.n_envs}" if tried else ""
        from_bench = bench_dataset(task, args.bench_cache) if args.bench_cache and not tried else None
        if from_bench is not None:
            merged_path, seconds = from_bench
            ds = load_dataset(merged_path)
        else:
            if args.no_collect and not all(done_file(collect_run_path(task, recipe, run, args.folder)).exists()
                                           for run in range(recipe.runs)):
                sys.exit(f"error: {task}: no bench dataset and no finished runs in {args.folder} (--no-collect)")
            results = [collect_run(task, recipe, run, args.folder) for run in range(recipe.runs)]
            ds, seconds = merged([p for p, _ in results]), [s for _, s in results]
            merged_path = args.folder / task / f"merged{tag}.h5"
            save_dataset(merged_path, ds, force=True)
        lines, row = describe(task, recipe, ds, seconds)
        sections.append(lines)
        rows.append(row)
        if args.plots:
            args.plots.mkdir(parents=True, exist_ok=True)
            limit = ",".join(f"{v:g}" for v in recipe.limits)
            subprocess.run([sys.executable, "-m", "diam.cli", "data", "plot", str(merged_path), "--cost-limit", limit,
                            "--out", str(args.plots / f"task_dataset_{task}{tag}.png"), "--force"], check=True)
        print("\n".join(lines), flush=True)
    today = time.strftime("%Y-%m-%d", time.gmtime())
    table_rows = {r["task"]: f"| {r['task']} | {r['episodes']} | {r['safe']:.0%} | {r['above_2x']:.0%} | {r['best_safe']:.2f} | "
                  f"{r['best']:.2f} | {r['minutes']:.1f} | {'yes' if r['ok'] else 'no'} | {today} |" for r in rows}
    section_of = {r["task"]: sec for r, sec in zip(rows, sections)}
    if args.update and args.out and args.out.exists():
        kept_rows, kept_sections = read_report(args.out)
        table_rows = {**kept_rows, **table_rows}
        section_of = {**kept_sections, **section_of}
    order = [t for t in RECIPES if t in table_rows] + [t for t in table_rows if t not in RECIPES]
    table = ["| task | episodes | safe | cost > 2x limit | best safe (norm.) | best (norm.) | minutes | targets met | measured |",
             "|---|---|---|---|---|---|---|---|---|", *(table_rows[t] for t in order)]
    sections = [line for t in order for line in section_of[t]]
    text = "\n".join(["# Task datasets: coverage of the collect recipes", "",
                      "`uv run --frozen --all-extras python benchmarks/task_datasets.py` (recipes: `RECIPES` in diam/bench/experiments.py; "
                      "each row on the date it says)", "", *table, "",
                      "Minutes: the recipe's runs' collection times added up (the bench runs them side by side, one per "
                      "core), on whatever load the machine had then; not a speed figure. Plots (`diam data plot`, reward "
                      "against cost per episode, limit drawn): `task_datasets/task_dataset_<task>.png`. What was tried "
                      "beside the recipes: docs/COLLECT.md.", "", *sections])
    publish([text], args.out)


if __name__ == "__main__":
    main()
