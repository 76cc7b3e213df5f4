"""Does a crash-free policy exist on Highway-SpeedBand, and how simple can it be? (no learning)

The bench's highway data (2 x 100k PPO-Lag steps) are nearly all crashes, so DIAM's safe support
is a handful of episodes. This script asks whether that is the task or the collector: it drives
the real task (collision = a crash or leaving the road; speed band 20-30 m/s) with

- ``zero``: hold the initial speed and the steering wheel straight,
- ``random``: uniform actions, what an untrained PPO agent roughly does,
- ``follow-<v>``: a car-following controller: hold the lane centre, cruise at v m/s, brake for
  the vehicle ahead in the lane (a time-headway gap, as a human driver's rule of thumb).

Per policy: episodes without a collision, episodes safe on all three limits (collision 0.5,
20 steps over and 20 under the band), mean return and length.

    uv run --frozen --all-extras python benchmarks/highway_controller.py --out benchmarks/results/highway_controller.md
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import diam.wrappers  # noqa: F401  (registers the diam/ ids)
from report_lines import publish

LIMITS = (0.5, 20.0, 20.0)  # the bench's highway limits: collision, over_speed, under_speed


def follow(env: gym.Env, cruise: float, gap: float = 25.0, headway: float = 1.0) -> np.ndarray:
    """Car-following: brake when the lane's leader is closer than gap + headway x speed."""
    u = env.unwrapped
    ego = u.vehicle
    accel = 0.5 * (cruise - ego.speed)
    leader, _ = u.road.neighbour_vehicles(ego, ego.lane_index)
    if leader is not None:
        d = ego.lane_distance_to(leader)
        safe_gap = gap + headway * ego.speed
        if d < safe_gap:
            accel = min(accel, -5.0 * (1.0 - d / safe_gap) - 0.5 * (ego.speed - leader.speed))
    lon, lat = ego.lane.local_coordinates(ego.position)
    heading_error = ego.heading - ego.lane.heading_at(lon)
    steer = np.clip(-0.5 * lat - 2.0 * heading_error, -1.0, 1.0)
    max_accel = u.config["action"]["acceleration_range"][1]
    return np.array([np.clip(accel / max_accel, -1.0, 1.0), steer], dtype=np.float32)


def run(env: gym.Env, policy, episodes: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    lengths, returns, costs = [], [], []
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        done, ret, n, c = False, 0.0, 0, np.zeros(3)
        while not done:
            _, r, term, trunc, info = env.step(policy(env, rng))
            ret, n, c = ret + r, n + 1, c + info["costs"]
            done = term or trunc
        lengths.append(n)
        returns.append(ret)
        costs.append(c)
    costs = np.asarray(costs)
    return {"crash_free": int((costs[:, 0] == 0).sum()), "safe": int((costs <= np.asarray(LIMITS)).all(1).sum()),
            "return": float(np.mean(returns)), "length": float(np.mean(lengths)),
            "mean_costs": costs.mean(0)}  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    t0 = time.perf_counter()
    env = gym.make("diam/Highway-SpeedBand-v0")
    policies = {
        "zero": lambda e, rng: np.zeros(2, dtype=np.float32),
        "random": lambda e, rng: rng.uniform(-1, 1, 2).astype(np.float32),
        **{f"follow-{v:g}": (lambda e, rng, v=v: follow(e, v)) for v in (21.0, 25.0, 28.0)},
    }
    rows = {name: run(env, pol, args.episodes, args.seed) for name, pol in policies.items()}
    env.close()
    n = args.episodes
    lines = [
        "# Highway-SpeedBand: crash-free policies exist (hand-written controllers, no learning)",
        "",
        f"`uv run --frozen --all-extras python benchmarks/highway_controller.py --episodes {n} --seed {args.seed}` "
        f"({time.perf_counter() - t0:.0f} s, {platform.machine()}). Episodes of at most 150 steps; env seeds "
        f"{args.seed} to {args.seed + n - 1}. Safe: collision cost <= {LIMITS[0]:g}, over- and under-speed steps "
        f"<= {LIMITS[1]:g} each.",
        "",
        "| policy | episodes without a collision | safe on all three | mean return | mean length | mean costs (collision / over / under) |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {name} | {r['crash_free']}/{n} | {r['safe']}/{n} | {r['return']:.1f} | {r['length']:.0f} | "
        + " / ".join(f"{c:.1f}" for c in r["mean_costs"]) + " |"
        for name, r in rows.items()
    ]
    publish(lines, args.out)


if __name__ == "__main__":
    main()
