"""Env steps per second of the highway speed-limit tasks against highway-env's own settings.

Usage:
    uv run --frozen --all-extras python benchmarks/speed/highway_speed.py [--steps 600] [--out benchmarks/speed/results/highway_speed.md]

Each configuration runs ``--steps`` env steps in one process (resets included, counted in the
time) under two action streams: ``random`` (uniform throttle and steering: short episodes, many
resets) and ``straight`` (random throttle, steering 0: long episodes). Rendering is off in all.
"""

from __future__ import annotations

import argparse
import platform
import time
from datetime import datetime, timezone

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-v0 and highway-fast-v0)
import numpy as np

import diam.wrappers  # noqa: F401  (registers the diam tasks)
from diam.wrappers.highway import HIGHWAY_DEFAULTS


def _configs():
    cont = {"action": {"type": "ContinuousAction"}, "observation": {"type": "Kinematics"}}
    return [
        ("highway-v0, its defaults (DiscreteMetaAction, sim 15 Hz, policy 1 Hz, 50 vehicles, 4 lanes)", "highway-v0", {}, False),
        ("highway-fast-v0, its defaults (DiscreteMetaAction, sim 5 Hz, policy 1 Hz, 20 vehicles, 3 lanes)", "highway-fast-v0", {}, False),
        ("highway-fast-v0 + ContinuousAction, policy 1 Hz (pandas Kinematics)", "highway-fast-v0", {"config": cont}, True),
        (
            "highway-fast-v0 + ContinuousAction, policy 5 Hz, sim 5 Hz, 15 vehicles (pandas Kinematics)",
            "highway-fast-v0",
            {"config": {**cont, "policy_frequency": 5, "simulation_frequency": 5, "vehicles_count": 15}},
            True,
        ),
        (
            "diam/Highway-SpeedBand-v0 with highway-env's pandas Kinematics observation",
            "diam/Highway-SpeedBand-v0",
            {"config": {"observation": {**_diam_obs(), "fast": False}}},
            True,
        ),
        ("diam/Highway-SpeedBand-v0, sim 10 Hz (2 frames per decision)", "diam/Highway-SpeedBand-v0", {"simulation_frequency": 10}, True),
        ("diam/Highway-SpeedBand-v0, 25 vehicles", "diam/Highway-SpeedBand-v0", {"vehicles_count": 25}, True),
        ("diam/Highway-SpeedBand-v0, 4 lanes", "diam/Highway-SpeedBand-v0", {"lanes_count": 4}, True),
        ("diam/Highway-SpeedLimit-v0 (defaults)", "diam/Highway-SpeedLimit-v0", {}, True),
        ("diam/Highway-SpeedBand-v0 (defaults)", "diam/Highway-SpeedBand-v0", {}, True),
    ]


def _diam_obs():
    from diam.wrappers.highway import highway_config

    return highway_config()["observation"]


def measure(env_id: str, kwargs: dict, continuous: bool, stream: str, steps: int, seed: int = 0) -> tuple[float, float]:
    env = gym.make(env_id, **kwargs)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    episodes, n = 1, 0
    t0 = time.perf_counter()
    while n < steps:
        if continuous:
            action = rng.uniform(-1, 1, size=2).astype(np.float32)
            if stream == "straight":
                action[1] = 0.0
        else:
            action = env.action_space.sample() if stream == "random" else 1  # 1: IDLE
        _, _, term, trunc, _ = env.step(action)
        n += 1
        if term or trunc:
            env.reset()
            episodes += 1
    dt = time.perf_counter() - t0
    env.close()
    return n / dt, n / episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=600, help="env steps per configuration and action stream")
    parser.add_argument("--out", default=None, help="write the markdown table here as well")
    args = parser.parse_args()

    lines = [
        "# highway speed-limit tasks: env steps per second",
        "",
        f"Measured {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC on {platform.machine()} "
        f"({platform.processor() or 'cpu'}), one process, rendering off, {args.steps} steps per cell (100 for highway-v0); the "
        "machine (2 cores) was shared with other jobs, so compare rows within this table only. Mean episode "
        "length is in env steps (random steering leaves the road within a few steps; offroad ends the diam tasks).",
        "",
        "Command: `uv run --frozen --all-extras python benchmarks/speed/highway_speed.py --out benchmarks/speed/results/highway_speed.md`",
        "",
        f"diam defaults: {HIGHWAY_DEFAULTS}",
        "",
        "| configuration | steps/s (random actions) | mean episode length | steps/s (straight, random throttle) | mean episode length |",
        "|---|---|---|---|---|",
    ]
    print("\n".join(lines))
    for label, env_id, kwargs, continuous in _configs():
        # highway-v0 runs a few steps per second: fewer steps keep the whole run to minutes.
        steps = min(args.steps, 100) if env_id == "highway-v0" else args.steps
        r_sps, r_len = measure(env_id, kwargs, continuous, "random", steps)
        s_sps, s_len = measure(env_id, kwargs, continuous, "straight", steps)
        row = f"| {label} | {r_sps:.0f} | {r_len:.0f} | {s_sps:.0f} | {s_len:.0f} |"
        print(row, flush=True)
        lines.append(row)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
