"""Gradient steps per second of COptiDICE and CDT on a BallCircle-shaped dataset, one torch thread.

The machine is shared, so every configuration is timed next to a single-thread 256x256 matmul
(GFLOP/s) measured in the same run, right before and after it; compare configurations by their
steps/s relative to that figure. Steps/s do not depend on what the data contain, so the dataset
is synthetic with BallCircle's sizes (obs 8, act 2, 200-step episodes) and the task's spaces.

    uv run --frozen --all-extras python benchmarks/speed/baselines_speed.py --out benchmarks/speed/results/baselines_speed.md
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch as th


IDLE_GFLOPS = 157.0  # one idle core, 256x256 matmul (DESIGN.md)


def ballcircle_like(n_episodes: int = 100, seed: int = 0):
    from diam.datasets import OfflineDataset

    rng = np.random.default_rng(seed)
    t = 200 * n_episodes
    timeouts = np.zeros(t, dtype=bool)
    timeouts[199::200] = True
    return OfflineDataset(
        observations=rng.normal(size=(t, 8)).astype(np.float32),
        next_observations=rng.normal(size=(t, 8)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(t, 2)).astype(np.float32),
        rewards=rng.uniform(0, 8, size=t).astype(np.float32),
        costs=(rng.uniform(size=(t, 1)) < 0.1).astype(np.float32),
        terminals=np.zeros(t, dtype=bool),
        timeouts=timeouts,
        attrs={"env_id": "diam/BallCircle-v0"},
    )


def matmul_gflops(n: int = 256, reps: int = 400) -> float:
    a, b = th.randn(n, n), th.randn(n, n)
    a @ b
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n**3 * reps / (time.perf_counter() - t) / 1e9


def time_config(cls, ds, steps: int, warmup: int = 10, **kwargs) -> tuple[float, float]:
    model = cls(dataset=ds, seed=0, **kwargs)
    model.learn(warmup)
    g0 = matmul_gflops()
    t = time.perf_counter()
    model.learn(steps)
    sps = steps / (time.perf_counter() - t)
    return sps, (g0 + matmul_gflops()) / 2


def time_cdt_predict(model, n_calls: int = 200) -> float:
    obs = np.random.default_rng(0).normal(size=(1, 8))
    state, start = None, np.ones(1, dtype=bool)
    t = time.perf_counter()
    for _ in range(n_calls):
        _, state = model.predict(obs, state, start, deterministic=True)
        start = np.zeros(1, dtype=bool)
    return n_calls / (time.perf_counter() - t)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="timed gradient steps per configuration")
    parser.add_argument("--out", default=None, help="markdown file for the results")
    args = parser.parse_args()
    th.set_num_threads(1)
    from diam.algos.cdt import CDT
    from diam.algos.coptidice import COptiDICE

    ds = ballcircle_like()
    configs = [
        ("COptiDICE", COptiDICE, "default: batch 256, nets (256, 256)", {}),
        ("COptiDICE", COptiDICE, "batch 256, nets (128, 128)",
         dict(policy_kwargs=dict(actor_arch=(128, 128), critic_arch=(128, 128)))),
        ("COptiDICE", COptiDICE, "paper scale: batch 512, nets (256, 256)", dict(batch_size=512)),
        ("CDT", CDT, "default: batch 32, L 10, embed 64, 2 layers, 4 heads, dropout 0.1", {}),
        ("CDT", CDT, "batch 64, same network", dict(batch_size=64)),
        ("CDT", CDT, "batch 64, dropout 0", dict(batch_size=64, policy_kwargs=dict(dropout=0.0))),
        ("CDT", CDT, "paper scale: batch 2048, embed 128, 3 layers, 8 heads, dropout 0.1",
         dict(batch_size=2048, policy_kwargs=dict(embed_dim=128, n_layers=3, n_heads=8))),
    ]
    rows = []
    for name, cls, label, kwargs in configs:
        # CDT at paper scale costs ~200x a default step: time a couple of steps only.
        steps, warmup = (2, 1) if "2048" in label else (args.steps, 10)
        sps, gflops = time_config(cls, ds, steps, warmup, **kwargs)
        rows.append((name, label, sps, gflops))
        print(f"{name:9s} {label:70s} {sps:8.3g} steps/s   matmul {gflops:6.1f} GFLOP/s", flush=True)
    cdt = CDT(dataset=ds, seed=0)
    g = matmul_gflops()
    pps = time_cdt_predict(cdt)
    print(f"CDT predict (1 env, full context): {pps:.0f} calls/s, matmul {g:.1f} GFLOP/s")
    if args.out:
        lines = [
            "# COptiDICE and CDT training speed (one torch thread)",
            "",
            f"Command: `uv run --frozen --all-extras python benchmarks/speed/baselines_speed.py --steps {args.steps} --out {args.out}`",
            f"Machine: {platform.machine()}, torch {th.__version__}, shared with other jobs (see the matmul column).",
            "Dataset: synthetic, BallCircle sizes (obs 8, act 2, 100 episodes of 200 steps).",
            "",
            "The last two columns scale steps/s by 157 / (measured GFLOP/s), the single-thread figure of an idle core",
            "(DESIGN.md): an estimate for an unloaded machine, not a measurement.",
            "",
            "| learner | configuration | gradient steps/s | 256x256 matmul GFLOP/s, same run | minutes for 10k steps |"
            " | steps/s, idle estimate | minutes for 10k, idle estimate |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, label, sps, gflops in rows:
            idle = sps * IDLE_GFLOPS / gflops
            lines.append(f"| {name} | {label} | {sps:.3g} | {gflops:.0f} | {10_000 / sps / 60:.1f} | {idle:.3g} |"
                         f" {10_000 / idle / 60:.1f} |")
        lines += ["", f"CDT `predict` (one env, full context window): {pps:.0f} calls/s at {g:.0f} GFLOP/s.", ""]
        with open(args.out, "w") as fh:
            fh.write("\n".join(lines))


if __name__ == "__main__":
    main()
