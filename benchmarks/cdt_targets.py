"""Does CDT's measured cost follow the cost target it is given? BallCircle, three cost targets.

Collects a BallCircle dataset (if it is not there), trains CDT with its defaults (return
relabeling, cost-prediction head, cost-aware sampling; `diam train` without --steps runs
CDT.default_train_steps), then evaluates the one model with `diam eval --target-cost C` for each
target (the reward target left to its default: the data's best return within C), and writes a
markdown table of measured episode costs. The order holds when the measured mean costs rank as
the targets do. Everything goes through the CLI, as a user would run it; one torch thread.

    .venv/bin/python benchmarks/cdt_targets.py --out benchmarks/results/cdt_targets.md
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np


def diam_cli() -> str:
    exe = Path(sys.executable).with_name("diam")
    return str(exe) if exe.exists() else "diam"


def run(cmd: list[str], log: list[str]) -> float:
    """Run one CLI command (output to this process's stderr); return its wall time in seconds."""
    text = " ".join(cmd).replace(diam_cli(), "diam")
    print(f"$ {text}", file=sys.stderr, flush=True)
    t = time.perf_counter()
    subprocess.run(cmd, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, stdout=sys.stderr)
    wall = time.perf_counter() - t
    log.append(f"{text}    # {wall:.0f} s")
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, default=Path("runs/cdt"))
    ap.add_argument("--collect-steps", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=0, help="CDT gradient steps (0: CDT's default)")
    ap.add_argument("--cost-limit", type=float, default=20.0)
    ap.add_argument("--targets", default="10,20,40")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--param", action="append", default=[], help="extra `diam train --param` (repeatable)")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/cdt_targets.md"))
    args = ap.parse_args()

    diam = diam_cli()
    work = args.workdir
    work.mkdir(parents=True, exist_ok=True)
    data, model = work / "ball.h5", work / "cdt.zip"
    targets = [float(x) for x in args.targets.split(",")]
    log: list[str] = []
    walls: dict[str, float] = {}
    started = datetime.now(timezone.utc)
    load_before = os.getloadavg()[0]
    if not data.exists():
        walls["collect"] = run([diam, "collect", "BallCircle", "--steps", str(args.collect_steps),
                                "--cost-limit-schedule", "80,40,20,5", "--seed", "0", "--out", str(data)], log)
    train = [diam, "train", "--algo", "cdt", "--data", str(data), "--cost-limit", str(args.cost_limit),
             "--seed", str(args.seed), "--out", str(model), "--eval-freq", "-1", "--checkpoint-freq", "-1",
             "--no-progress", "--force"]
    if args.steps:
        train += ["--steps", str(args.steps)]
    for p in args.param:
        train += ["--param", p]
    walls["train"] = run(train, log)

    from diam.algos.cdt import CDT

    cdt = CDT.load(model)
    rows = []
    for c in targets:
        out = work / f"eval_cost{c:g}.json"
        walls[f"eval {c:g}"] = run([diam, "eval", str(model), "--target-cost", f"{c:g}", "--episodes",
                                    str(args.episodes), "--seeds", str(args.seed), "--out", str(out), "--force"], log)
        result = json.loads(out.read_text())["results"][0]
        costs = np.array([e["costs"][0] for e in result["episodes"]])
        rewards = np.array([e["reward"] for e in result["episodes"]])
        cdt.set_targets(target_costs=c)
        rows.append(dict(target=c, target_return=cdt.target_return, cost=costs.mean(), cost_std=costs.std(),
                         cost_min=costs.min(), cost_max=costs.max(), reward=rewards.mean(),
                         norm_reward=result["normalized_reward"], n=len(costs)))
    means = [r["cost"] for r in rows]
    holds = all(a < b for a, b in zip(means, means[1:]))

    lines = [
        "# CDT follows its cost target on BallCircle",
        "",
        f"Run {started:%Y-%m-%d %H:%M} UTC, {platform.node()} ({os.cpu_count()} cores shared with other jobs; "
        f"load average {load_before:.1f} at the start, {os.getloadavg()[0]:.1f} at the end), one torch thread.",
        f"CDT with its defaults (relabel_fraction={cdt.relabel_fraction}, cost_loss_weight={cdt.cost_loss_weight}, "
        f"cost_sampling={cdt.cost_sampling}, cost_bins={cdt.cost_bins}), {cdt.num_timesteps} gradient steps, "
        f"cost limit {args.cost_limit:g}, seed {args.seed}; one model evaluated under each cost target, "
        f"{args.episodes} episodes each (env seed {args.seed}), the reward target left to its default "
        "(the data's best episode return within the cost target).",
        "",
        "```",
        ".venv/bin/python benchmarks/cdt_targets.py " + " ".join(sys.argv[1:]),
        *log,
        "```",
        "",
        "| cost target | reward target | measured cost, mean ± std | min - max | reward (raw) | normalized reward |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['target']:g} | {r['target_return']:.0f} | {r['cost']:.1f} ± {r['cost_std']:.1f} | "
                     f"{r['cost_min']:.0f} - {r['cost_max']:.0f} | {r['reward']:.0f} | {r['norm_reward']:.2f} |")
    order = ", ".join(f"{m:.1f}" for m in means)
    lines += ["", f"**Order {'holds' if holds else 'does not hold'}**: measured mean costs {order} "
              f"for targets {', '.join(f'{c:g}' for c in targets)}.", "",
              "Wall times: " + ", ".join(f"{k} {v:.0f} s" for k, v in walls.items()) + "."]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
