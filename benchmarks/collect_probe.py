"""Short PPO-Lagrangian collections of one task under several agent settings, side by side (issue 13).

Where a recipe's data miss a coverage target (DroneCircle: the drones flip before the episode
ends), this probes what the agent's settings change at a fraction of the recipe's budget: one
`diam collect` per config and seed (the task's recipe schedule, one env, one torch thread), two
at a time, then the coverage of each run's episodes, overall and in its last quarter (what the
agent has learnt by then).

    uv run --frozen --all-extras python benchmarks/collect_probe.py --task DroneCircle --steps 1000000 --seeds 0 1 \
        --config base= --config std-1=log_std_init=-1 --out benchmarks/results/collect_probe_dronecircle.md

A config is NAME=key=value,...: keys that are `diam collect` settings (log_std_init,
learning_rate, rollout_steps, batch_size, n_epochs) set those; `net=256-256` sets both trunks'
widths; any other key goes to PPO as is (gamma, gae_lambda, ent_coef, ...). Each run's dataset
stays under --folder (git-ignored runs/ by default); a finished run is reused.
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from diam.bench.experiments import RECIPES
from diam.bench.jobs import cpu_model
from report_lines import publish
from run_once import done_file, run_once

SETTING_KEYS = {"log_std_init": float, "learning_rate": float, "rollout_steps": int, "batch_size": int, "n_epochs": int}


def parse_config(text: str) -> tuple[str, dict[str, str]]:
    name, _, body = text.partition("=")
    pairs = [kv.split("=", 1) for kv in body.split(",") if kv]
    if not name or any(len(p) != 2 for p in pairs):
        raise SystemExit(f"error: --config {text}: write NAME=key=value,key=value")
    return name, dict(pairs)


def settings_kwargs(params: dict[str, str]) -> dict:
    kwargs, ppo = {}, {}
    for key, value in params.items():
        if key in SETTING_KEYS:
            kwargs[key] = SETTING_KEYS[key](value)
        elif key == "net":
            width = [int(w) for w in value.split("-")]
            ppo["policy_kwargs"] = {"net_arch": {"pi": width, "vf": width}}
        else:
            ppo[key] = float(value)
    return {**kwargs, "ppo_kwargs": ppo}


def collect(task: str, steps: int, name: str, params: dict[str, str], folder: Path, seed: int) -> tuple[Path, float]:
    from diam.pipeline.jobs import collect as run
    from diam.pipeline.settings import CollectSettings

    out = folder / task / f"{name}_{steps // 1000}k_s{seed}.h5"
    settings = CollectSettings(task=task, steps=steps, out=out, schedule=RECIPES[task].schedule, seed=seed,
                               force=True, **settings_kwargs(params))
    return out, run_once(out, lambda: run(settings), params=params)


def row(task: str, label: str, params: dict[str, str], paths: list[Path], seconds: float) -> str:
    """One table row over the episodes of ``paths`` (one run, or a config's runs merged)."""
    from diam.datasets import Trajectories, load_dataset, normalize_return
    from diam.datasets.stats import safety_at
    from diam.wrappers import resolve_task

    parts = [Trajectories.from_dataset(load_dataset(p)) for p in paths]
    traj = Trajectories(*(np.concatenate([getattr(t, k) for t in parts]) for k in ("starts", "lengths", "returns", "cost_returns")),
                        cost_names=parts[0].cost_names)  # only the per-episode columns are read (starts are per run)
    lo, hi = resolve_task(task).reward_range
    nr = normalize_return(traj.returns, lo, hi)
    at = safety_at(traj, RECIPES[task].limits)
    last = np.concatenate([np.arange(t.n) >= 3 * t.n // 4 for t in parts])  # each run's last quarter
    best_safe = float("nan") if at.best_safe_return is None else float(normalize_return(at.best_safe_return, lo, hi))
    shown = ", ".join(f"{k}={v}" for k, v in params.items()) or "recipe's"
    return (f"| {label} | {shown} | {traj.n} | {traj.lengths.mean():.0f} / {traj.lengths[last].mean():.0f} | "
            f"{at.all:.0%} | {at.above_twice[traj.cost_names[0]]:.0%} | {best_safe:.2f} | {nr.max():.2f} | "
            f"{nr[last].mean():.2f} | {seconds / 60:.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # Rows normalize by DSRL's reward range, which highway has none of (highway_collect_noise.py probes it).
    ap.add_argument("--task", default="DroneCircle", choices=sorted(t for t in RECIPES if not t.startswith("Highway")))
    ap.add_argument("--steps", type=int, default=300_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="one run per config and seed (the recipe's runs are seeds 0, 1)")
    ap.add_argument("--config", action="append", required=True)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--folder", type=Path, default=Path("runs/collect_probe"))
    ap.add_argument("--out", type=Path)
    ap.add_argument("--note", default="")
    args = ap.parse_args()
    configs = [parse_config(c) for c in args.config]
    for text, (_, params) in zip(args.config, configs):
        try:  # a bad value fails here, before any run starts
            settings_kwargs(params)
        except ValueError as exc:
            ap.error(f"--config {text}: {exc}")
    runs = [(n, p, seed) for n, p in configs for seed in args.seeds]
    with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(collect, args.task, args.steps, n, p, args.folder, seed) for n, p, seed in runs]
        results = dict(zip([(n, seed) for n, _, seed in runs], (f.result() for f in futures)))
    recipe = RECIPES[args.task]
    command = (f"uv run --frozen --all-extras python benchmarks/collect_probe.py --task {args.task} --steps {args.steps}"
               + (f" --seeds {' '.join(map(str, args.seeds))}" if args.seeds != [0] else "")
               + "".join(f" --config {c}" for c in args.config))
    lines = [
        f"# {args.task} collection: PPO-Lagrangian settings against coverage at {args.steps // 1000}k steps", "",
        f"`{command}` (schedule {recipe.schedule}, one env, one torch thread per run, {args.workers} runs at a time).", "",
        f"Normalized reward over DSRL's range; safe: every cost <= {'/'.join(f'{v:g}' for v in recipe.limits)}; "
        "last quarter: each run's last quarter of episodes; minutes: each run's own wall time (summed for merged rows).", "",
        "| config | settings | episodes | mean length (all / last quarter) | safe | task cost > 2x limit | best safe | best | mean reward, last quarter | minutes |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n, p in configs:
        for seed in args.seeds:
            path, seconds = results[(n, seed)]
            lines.append(row(args.task, f"{n}, seed {seed}" if len(args.seeds) > 1 else n, p, [path], seconds))
        if len(args.seeds) > 1:
            mine = [results[(n, seed)] for seed in args.seeds]
            lines.append(row(args.task, f"**{n}, seeds merged**", p, [m[0] for m in mine], sum(m[1] for m in mine)))
    ended = [time.gmtime(done_file(path).stat().st_mtime) for path, _ in results.values()]
    lines += ["", f"Machine: {cpu_model()}, {os.cpu_count()} cores; runs ended "
              f"{time.strftime('%Y-%m-%d %H:%M', min(ended))} to {time.strftime('%H:%M UTC', max(ended))}. {args.note}"]
    print("\n".join(lines))
    publish(lines, args.out)


if __name__ == "__main__":
    main()
