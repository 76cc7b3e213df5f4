"""Env steps/s of `diam collect` against plain SB3 PPO, and of --n-envs 2 against 1.

All variants run in one process, interleaved round by round (so a change in machine load hits
them alike), with the same task, PPO settings (SB3 defaults: 2048 steps per update, batch 64,
10 epochs) and one torch thread. Timings cover training only (not env or worker start-up).

    uv run --frozen --all-extras python benchmarks/collect_speed.py --steps 20480 --rounds 3 \
        --out benchmarks/results/collect_speed.md
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def plain_ppo(task: str, steps: int, seed: int, threads: int) -> float:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from diam.wrappers import make_env

    torch.set_num_threads(threads)
    env = DummyVecEnv([lambda: Monitor(make_env(task))])
    model = PPO("MlpPolicy", env, seed=seed, device="cpu")
    t0 = time.perf_counter()
    model.learn(steps)
    dt = time.perf_counter() - t0
    env.close()
    return model.num_timesteps / dt


def diam_collect(task: str, steps: int, seed: int, n_envs: int, threads: int, folder: str) -> float:
    from diam.algos.ppo_lag.collect import CollectConfig, run_collect

    out = Path(folder) / f"bench_{n_envs}_{time.time_ns()}.h5"
    cfg = CollectConfig(task=task, steps=steps, out=str(out), cost_limit=[20.0], n_envs=n_envs, seed=seed,
                        torch_threads=threads, checkpoint_every=0)
    res = run_collect(cfg)
    return res.steps_per_second


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="SafetyBallCircle-v0")
    p.add_argument("--steps", type=int, default=20480)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=1, help="torch threads in the main process")
    p.add_argument("--also-two-threads", action="store_true", help="also time diam collect with 2 torch threads")
    p.add_argument("--out", default=None, help="markdown file for the results")
    args = p.parse_args()

    variants = {
        "SB3 PPO (1 env)": lambda d: plain_ppo(args.task, args.steps, 0, args.threads),
        "diam collect --n-envs 1": lambda d: diam_collect(args.task, args.steps, 0, 1, args.threads, d),
        "diam collect --n-envs 2": lambda d: diam_collect(args.task, args.steps, 0, 2, args.threads, d),
    }
    if args.also_two_threads:
        variants["diam collect --n-envs 1, 2 torch threads"] = lambda d: diam_collect(args.task, args.steps, 0, 1, 2, d)
    rates: dict[str, list[float]] = {k: [] for k in variants}
    load = []
    with tempfile.TemporaryDirectory() as folder:
        for r in range(args.rounds):
            for name, fn in variants.items():
                rate = fn(folder)
                rates[name].append(rate)
                load.append(os.getloadavg()[0])
                print(f"round {r + 1} {name}: {rate:,.0f} env steps/s", flush=True)

    med = {k: statistics.median(v) for k, v in rates.items()}
    base, one, two = med["SB3 PPO (1 env)"], med["diam collect --n-envs 1"], med["diam collect --n-envs 2"]
    # Per-round ratios: both numbers of a ratio come from the same round.
    r1 = [a / b for a, b in zip(rates["diam collect --n-envs 1"], rates["SB3 PPO (1 env)"])]
    r2 = [a / b for a, b in zip(rates["diam collect --n-envs 2"], rates["diam collect --n-envs 1"])]
    lines = [
        "# diam collect speed",
        "",
        f"Command: `uv run --frozen --all-extras python benchmarks/collect_speed.py --task {args.task} "
        f"--steps {args.steps} --rounds {args.rounds} --threads {args.threads}"
        f"{' --also-two-threads' if args.also_two_threads else ''}`",
        "",
        f"Machine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}, load average during the run "
        f"{min(load):.1f} to {max(load):.1f} (other work was running). Run at {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "",
        "| variant | env steps/s per round | median |",
        "|---|---|---|",
    ]
    for k, v in rates.items():
        lines.append(f"| {k} | {', '.join(f'{x:,.0f}' for x in v)} | {med[k]:,.0f} |")
    lines += [
        "",
        f"- diam collect (PPOLag + recorder) / SB3 PPO: {one / base:.2f}x (median of medians); per round "
        f"{', '.join(f'{x:.2f}' for x in r1)}. Target >= 0.85x.",
        f"- --n-envs 2 / --n-envs 1: {two / one:.2f}x; per round {', '.join(f'{x:.2f}' for x in r2)}. Target >= 1.5x.",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
