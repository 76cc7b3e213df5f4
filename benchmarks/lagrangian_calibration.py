"""Does the multiplier settle where the constraint binds? Cost estimate vs measured cost (issue 12).

Trains a learner with `diam train` under several configurations (``--config name=key=value,...``,
each key a learner parameter passed as --param, or one of the `diam train` options
``precision``, ``steps`` and ``threads``), with periodic evaluations on the task, and
writes for each run the SB3 log, a final `diam eval` (20 episodes by default) and one plot per
configuration of multiplier, estimated and measured episode cost, and reward against steps.

    uv run --frozen --all-extras python benchmarks/lagrangian_calibration.py \
        --data runs/task_datasets/BallCircle/merged.h5 --weights runs/calib/diam.h5 --algo bcq-lag \
        --config relative=cost_estimate=relative --config critic=cost_estimate=critic \
        --seeds 0 --folder runs/calib --out benchmarks/results/lagrangian_calibration.md

Finished runs are kept (rerunning skips them).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from report_lines import publish


def diam(*args: str) -> None:
    cmd = [sys.executable, "-m", "diam.cli", *args]
    print("$ diam " + " ".join(args), flush=True)
    subprocess.run(cmd, check=True)


# Config keys that are `diam train` options rather than learner parameters (--param).
TRAIN_OPTIONS = ("precision", "steps", "threads")


def train_args(params: list[str], default_steps: int) -> list[str]:
    """A config's key=value list as `diam train` arguments."""
    options = {"steps": str(default_steps)} if default_steps else {}
    out = []
    for p in params:
        key, _, value = p.partition("=")
        if key in TRAIN_OPTIONS:
            options[key] = value
        else:
            out += ["--param", p]
    return [x for k, v in options.items() for x in (f"--{k}", v)] + out


def run(algo: str, data: Path, weights: Path | None, name: str, params: list[str], seed: int, args) -> dict:
    folder = args.folder / f"{algo}_{name}_s{seed}"
    result = folder / "eval.json"
    if not result.exists():
        folder.mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        diam("train", "--algo", algo, "--data", str(data), *(["--weights", str(weights)] if weights else []),
             "--cost-limit", str(args.cost_limit), "--seed", str(seed),
             "--eval-freq", str(args.eval_freq), "--eval-episodes", str(args.eval_episodes), "--checkpoint-freq", "-1",
             "--log-dir", str(folder / "logs"), "--out", str(folder / "model.zip"), "--no-progress", "--force",
             *train_args(params, args.steps))
        train_seconds = time.perf_counter() - start
        diam("eval", str(folder / "model.zip"), "--episodes", str(args.final_episodes), "--seeds", str(seed),
             "--out", str(folder / "final.json"), "--force")
        final = json.loads((folder / "final.json").read_text())["results"][0]
        result.write_text(json.dumps({"train_seconds": train_seconds, "final": final}))
    return {"folder": folder, **json.loads(result.read_text())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--weights", type=Path, default=None)
    parser.add_argument("--algo", default="bcq-lag")
    parser.add_argument("--config", action="append", required=True, help="name=key=value,key=value")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--steps", type=int, default=0, help="0: the learner's default")
    parser.add_argument("--cost-limit", default="20", help="one limit, or one per cost in the task's order: 20,20,20")
    parser.add_argument("--eval-freq", type=int, default=1000)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--final-episodes", type=int, default=20)
    parser.add_argument("--folder", type=Path, default=Path("runs/calib"))
    parser.add_argument("--out", type=Path, default=None, help="markdown report (appended)")
    parser.add_argument("--plots", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args()
    from diam.datasets import load_dataset
    from diam.evaluation.curves import plot_training_curves

    cost_names = list(load_dataset(args.data).cost_names)
    limit_list = [float(x) for x in args.cost_limit.split(",")]
    limits = dict(zip(cost_names, limit_list * len(cost_names) if len(limit_list) == 1 else limit_list))

    lines = [f"### {args.algo} on {args.data.name}" + (f" with {args.weights.name}" if args.weights else "") + f": {', '.join(c.split('=')[0] for c in args.config)}", "",
             f"`benchmarks/lagrangian_calibration.py --data {args.data} {'--weights ' + str(args.weights) + ' ' if args.weights else ''}--algo {args.algo} "
             + " ".join(f"--config {c}" for c in args.config) + f" --seeds {' '.join(map(str, args.seeds))}`", "",
             f"Seeds {args.seeds}, {args.steps or 'default'} steps, evaluations every {args.eval_freq} steps "
             f"({args.eval_episodes} episodes), final `diam eval` {args.final_episodes} episodes; cost limit {args.cost_limit}; multiplier and estimate per cost ({', '.join(cost_names)}).",
             "", "| config | params | seed | reward (norm.) | cost (norm.) | safe | final multiplier | final estimate | train s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for spec in args.config:
        name, _, rest = spec.partition("=")
        params = [p for p in rest.split(",") if p]
        results = [run(args.algo, args.data, args.weights, name, params, s, args) for s in args.seeds]
        for s, r in zip(args.seeds, results):
            from diam.evaluation.curves import read_progress

            logs = read_progress(r["folder"] / "logs")
            last = lambda key: logs[key][-1][1] if logs.get(key) else float("nan")  # noqa: E731
            per_cost = lambda key, fmt: " / ".join(format(last(f"{key}/{c}"), fmt) for c in cost_names)  # noqa: E731
            f = r["final"]
            worst_cost = max(dict(f["normalized_costs"]).values())
            lines.append(f"| {name} | {' '.join(params) or '-'} | {s} | {f['normalized_reward']:.3f} | "
                         f"{worst_cost:.2f} | {'yes' if f['safe'] else 'no'} | "
                         f"{per_cost('lagrangian/multiplier', '.2f')} | {per_cost('lagrangian/cost_estimate', '.1f')} | "
                         f"{r['train_seconds']:.0f} |")
        if len(results) > 1:
            rewards = [r["final"]["normalized_reward"] for r in results]
            costs = [max(dict(r["final"]["normalized_costs"]).values()) for r in results]
            lines.append(f"| {name} | mean ± std | | {statistics.mean(rewards):.3f} ± {statistics.stdev(rewards):.3f} | "
                         f"{statistics.mean(costs):.2f} ± {statistics.stdev(costs):.2f} | "
                         f"{sum(r['final']['safe'] for r in results)}/{len(results)} | | | |")
        png = args.plots / f"lagrangian_{args.algo}_{name}.png"
        plot_training_curves({f"seed {s}": r["folder"] / "logs" for s, r in zip(args.seeds, results)}, png,
                             cost_limits=limits, title=f"{args.algo} {name}: {' '.join(params)}")
        lines.append("")
        link = os.path.relpath(png, args.out.parent) if args.out else png.name
        lines.append(f"![{name}]({link})")
        lines.append("")
    publish(lines, args.out, append=True)


if __name__ == "__main__":
    main()
