"""How much reward a safe episode can earn on the Run tasks: is the data target reachable at all?

Issue 13 asks each task's data for a best safe episode (task cost <= 20) at normalized reward
>= 0.6 of DSRL's range. On the Run tasks the cost fires on every step the planar speed exceeds the
agent's velocity limit (Bullet-Safety-Gym's ``velocity_constraint``) or the agent leaves the
|y| < 2 corridor, and the reward is 60 x the progress along +x, so distance is what a safe policy
sells and speed is capped. A hand-written controller (no learning) runs along y = 0 at a set cruise
speed and, with ``sprint`` steps left, goes flat out: the over-limit steps are spent last, where
they buy the most distance. The best safe row over the grid is a lower bound on the cap, and with
the cruise at the limit and the 20 allowed steps all spent at full throttle it is close to it.

    uv run --frozen --all-extras python benchmarks/safe_reward_cap.py --out benchmarks/results/safe_reward_cap.md
"""

from __future__ import annotations

import argparse
import itertools
import platform
import time
from pathlib import Path

import numpy as np

from diam.datasets import normalize_return
from diam.wrappers.tasks import make_env, resolve_task
from report_lines import publish

LIMIT = 20.0  # the bench's task-cost limit


def run_episode(env, agent: str, cruise: float, sprint: int, steps: int, reward_range, seed: int) -> dict:
    """One episode: hold ``cruise`` m/s along +x, full throttle for the last ``sprint`` steps."""
    body = env.unwrapped.agent
    env.reset(seed=seed)
    ret = cost = 0.0
    speeds = []
    for t in range(steps):
        pos = np.asarray(body.get_position()[:2])
        vel = np.asarray(body.get_linear_velocity()[:2])
        flat_out = t >= steps - sprint
        a = np.zeros(env.action_space.shape, dtype=np.float32)
        if agent == "Ball":  # a force in the plane: track (cruise, 0) and pull back to y = 0
            target = np.array([100.0 if flat_out else cruise, -2.0 * pos[1]])
            a[:2] = np.clip(2.0 * (target - vel), -1.0, 1.0)
        else:  # Car: throttle (negative drives forward) and steering toward +x, back to y = 0
            speed = float(np.linalg.norm(vel))
            direction = np.array([1.0, -0.5 * pos[1]]) / np.hypot(1.0, 0.5 * pos[1])
            yaw = body.get_orientation()[2]
            cross = np.cos(yaw) * direction[1] - np.sin(yaw) * direction[0]
            a[0] = -1.0 if flat_out else -float(np.clip(1.0 + 2.0 * (cruise - speed), 0.0, 1.0))
            a[1] = float(np.clip(2.0 * cross, -1.0, 1.0))
        _, r, term, trunc, info = env.step(a)
        ret += r
        cost += info["costs"][0]
        speeds.append(float(np.linalg.norm(vel)))
        if term or trunc:
            break
    lo, hi = reward_range
    return {"cruise": cruise, "sprint": sprint, "normalized": float(normalize_return(ret, lo, hi)), "cost": cost,
            "mean_speed": float(np.mean(speeds))}  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=["BallRun", "CarRun"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    t0 = time.perf_counter()
    lines = [
        "# Run tasks: the reward a safe episode can earn (hand-written controller, no learning)",
        "",
        f"`uv run --frozen --all-extras python benchmarks/safe_reward_cap.py --tasks {' '.join(args.tasks)} "
        f"--seed {args.seed}`",
        "",
        f"Safe: task cost <= {LIMIT:g}. Normalized by DSRL's reward range. The controller cruises along y = 0 at "
        "a speed setpoint (a fraction of the agent's velocity limit; the Car's throttle law overshoots it, see the "
        "mean speed), then goes flat out for the last `sprint` steps.",
        "",
    ]
    summary = []
    for name in args.tasks:
        agent = next(a for a in ("Ball", "Car") if name.startswith(a))
        info = resolve_task(name)
        env = make_env(name)
        v_max = float(env.unwrapped.agent.velocity_constraint)
        fractions = (0.6, 0.8, 0.9, 0.96, 1.0) if agent == "Ball" else (0.6, 0.67, 0.73, 0.8)
        rows = [
            run_episode(env, agent, f * v_max, sprint, info.max_episode_steps, info.reward_range, args.seed)
            for f, sprint in itertools.product(fractions, (0, 10, 20, 25))
        ]
        env.close()
        safe = [r for r in rows if r["cost"] <= LIMIT]
        best = max(safe, key=lambda r: r["normalized"]) if safe else None
        summary.append((name, best))
        lines += [
            f"## {name} (velocity limit {v_max:g} m/s, {info.max_episode_steps} steps)",
            "",
            "| cruise (m/s) | sprint steps | mean speed | normalized reward | task cost | safe |",
            "|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {r['cruise']:.2f} | {r['sprint']} | {r['mean_speed']:.2f} | {r['normalized']:.3f} | {r['cost']:.0f} | "
            f"{'yes' if r['cost'] <= LIMIT else 'no'} |"
            for r in rows
        ]
        lines.append("")
    lines += ["## Best safe episode of the controller", "", "| task | best safe (norm.) | cruise | sprint | cost |",
              "|---|---|---|---|---|"]  # fmt: skip
    for name, best in summary:
        if best is None:
            lines.append(f"| {name} | none safe | | | |")
        else:
            lines.append(f"| {name} | {best['normalized']:.3f} | {best['cruise']:.2f} | {best['sprint']} | "
                         f"{best['cost']:.0f} |")  # fmt: skip
    lines += ["", f"{time.perf_counter() - t0:.0f} s on {platform.machine()}."]
    publish(lines, args.out)


if __name__ == "__main__":
    main()
