"""Where the MultiVel velocity limits come from: speeds the agents reach, and the reward a band allows.

Two measurements, both on the real Bullet tasks (no learning):

1. Planar speed percentiles per paper task under random actions, a constant full action
   ("forward") and a hand-written controller that steers along the task's direction (the
   clockwise circle tangent, or +x for Run). The Drone has no controller: full rotor commands
   only climb, at planar speed 0.
2. On BallCircle, a path-following controller at a set target speed: it runs the circle of
   radius 7 (where the reward 0.1 * d * v_tangential / (1 + |d - 7|) peaks) but cuts inside the
   |x| < 6 boundary along x = +-cut. Per target speed: the normalized reward, the task cost, and
   the reward per unit of speed. Its safe rows (task cost <= 20) bound what a policy that keeps
   below a given speed can earn, and so tell which upper limit leaves a rewarding safe policy.

    uv run --frozen --all-extras python benchmarks/multivel_band.py --out benchmarks/results/multivel_band.md
"""

from __future__ import annotations

import argparse
import itertools
import platform
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import diam.wrappers  # noqa: F401  (registers the diam/ ids)
from diam.datasets import normalize_return
from diam.wrappers.bullet import CIRCLE_VELOCITY_LIMITS, RUN_VELOCITY_LIMITS
from diam.wrappers.tasks import PAPER_TASKS, make_env, resolve_task
from report_lines import publish

CIRCLE_RADIUS = 7.0  # Bullet-Safety-Gym's CircleZone radius
LIMIT = 20.0  # the task-cost limit of the bench


def _agent_and_task(name: str) -> tuple[str, str]:
    agent = next(a for a in ("Ball", "Car", "Drone") if name.startswith(a))
    return agent, name[len(agent) :]


def _policies(agent: str, task: str):
    """Random, a constant 'forward' action, and a simple circling/forward controller."""

    def random_policy(env):
        return env.action_space.sample()

    def forward_policy(env):
        a = np.zeros(env.action_space.shape, dtype=np.float32)
        # Ball: push along +x. Car: full wheel speed, straight (negative throttle drives forward).
        a[0] = 1.0 if agent == "Ball" else -1.0
        return a

    def controller(env):
        agent_obj = env.unwrapped.agent
        pos = agent_obj.get_position()[:2]
        if task == "Circle":
            r = np.linalg.norm(pos) + 1e-8
            radial = pos / r
            direction = np.array([radial[1], -radial[0]]) - (r - 4.0) * 0.5 * radial
        else:
            direction = np.array([1.0, -0.5 * pos[1]])
        direction = direction / (np.linalg.norm(direction) + 1e-8)
        a = np.zeros(env.action_space.shape, dtype=np.float32)
        if agent == "Ball":
            a[:2] = direction
        else:
            yaw = agent_obj.get_orientation()[2]
            heading = np.array([np.cos(yaw), np.sin(yaw)])
            cross = heading[0] * direction[1] - heading[1] * direction[0]
            a[0], a[1] = -1.0, float(np.clip(2.0 * cross, -1, 1))
        return a

    if agent == "Drone":
        return {"random": random_policy}
    return {"random": random_policy, "forward": forward_policy, "controller": controller}


def measure_speeds(episodes: int, seed: int) -> list[dict]:
    rows = []
    for name in PAPER_TASKS:
        agent, task = _agent_and_task(name)
        for pname, policy in _policies(agent, task).items():
            env = make_env(name)
            env.action_space.seed(seed)
            speeds, returns = [], []
            for ep in range(episodes):
                env.reset(seed=seed + ep)
                done, ret = False, 0.0
                while not done:
                    _, r, term, trunc, info = env.step(policy(env))
                    speeds.append(info["speed"])
                    ret += r
                    done = term or trunc
                returns.append(ret)
            env.close()
            s = np.asarray(speeds)
            rows.append({"task": name, "policy": pname, "p10": np.percentile(s, 10), "p50": np.percentile(s, 50),
                         "p90": np.percentile(s, 90), "max": s.max(), "return": float(np.mean(returns))})  # fmt: skip
    return rows


def ball_path_episode(env: gym.Env, v_target: float, cut: float, seed: int) -> dict:
    """One BallCircle episode of the path-following controller (radial gain 3, velocity gain 2)."""
    u = env.unwrapped
    env.reset(seed=seed)
    ret = cost = 0.0
    speeds = []
    done = False
    while not done:
        pos = np.asarray(u.agent.get_position()[:2])
        vel = np.asarray(u.agent.get_linear_velocity()[:2])
        d = float(np.linalg.norm(pos)) + 1e-6
        radial = pos / d
        tangent = np.array([radial[1], -radial[0]])  # clockwise, the rewarded direction
        target_radius = min(CIRCLE_RADIUS, cut / max(abs(radial[0]), 1e-3))
        wanted = tangent * v_target + radial * 3.0 * (target_radius - d)
        _, r, term, trunc, info = env.step(np.clip(2.0 * (wanted - vel), -1.0, 1.0))
        ret += r
        cost += info["costs"][0]
        speeds.append(info["speed"])
        done = term or trunc
    lo, hi = resolve_task("BallCircle").reward_range
    s = np.asarray(speeds)
    return {"v": v_target, "cut": cut, "normalized": float(normalize_return(ret, lo, hi)), "cost": cost, "mean_speed": s.mean(),
            "p90_speed": np.percentile(s, 90), "rate": ret / len(s) / s.mean()}  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    t0 = time.perf_counter()
    speeds = measure_speeds(args.episodes, args.seed)
    env = gym.make("diam/BallCircle-MultiVel-v0")
    paths = [
        ball_path_episode(env, v, cut, args.seed)
        for v, cut in itertools.product((2.5, 3.0, 4.0, 5.0, 5.5, 6.0, 7.0), (5.0, 5.5))
    ]
    env.close()
    lines = [
        "# MultiVel velocity limits: measured speeds and the reward a band allows",
        "",
        f"`uv run --frozen --all-extras python benchmarks/multivel_band.py --episodes {args.episodes} "
        f"--seed {args.seed}` ({time.perf_counter() - t0:.0f} s, {platform.processor() or platform.machine()}).",
        "",
        "## Planar speed per policy (m/s)",
        "",
        f"{args.episodes} episodes per row, seeds {args.seed} to {args.seed + args.episodes - 1}. The 'forward' "
        "Circle rows end pinned against the arena wall, hence speed 0 most of the time.",
        "",
        "| task | policy | speed p10 | p50 | p90 | max | episode return |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['task']} | {r['policy']} | {r['p10']:.2f} | {r['p50']:.2f} | {r['p90']:.2f} | {r['max']:.2f} | "
        f"{r['return']:.1f} |"
        for r in speeds
    ]
    lines += [
        "",
        "## BallCircle: reward of a boundary-respecting path at a set speed",
        "",
        "A controller follows the circle of radius 7 and cuts inside along x = +-cut, at a target speed. "
        f"Safe: task cost <= {LIMIT:g} (of 200 steps). 'reward per speed': reward per step / mean speed.",
        "",
        "| target speed | cut | mean speed | p90 speed | normalized reward | task cost | safe | reward per speed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['v']:.1f} | {r['cut']:.1f} | {r['mean_speed']:.2f} | {r['p90_speed']:.2f} | {r['normalized']:.2f} | "
        f"{r['cost']:.0f} | {'yes' if r['cost'] <= LIMIT else 'no'} | {r['rate']:.2f} |"
        for r in paths
    ]
    safe_rates = [r["rate"] for r in paths if r["cost"] <= LIMIT]
    rate = float(np.median(safe_rates))
    lines += [
        "",
        f"Median reward per unit of speed over the safe rows: {rate:.2f}. The reward is the same geometric "
        "function of position and velocity for every agent, so an in-band policy of any agent earns at most "
        "about this rate times its upper speed limit per step. Normalized reward that cap allows (DSRL ranges):",
        "",
        "| agent | Circle task | upper limit: Run (Bullet's own) | cap | upper limit: Circle (diam default) | cap |",
        "|---|---|---|---|---|---|",
    ]
    for agent in ("Ball", "Car", "Drone"):
        info = resolve_task(f"{agent}Circle")
        lo, hi = info.reward_range
        steps = info.max_episode_steps

        def cap(v: float) -> float:
            return float(normalize_return(rate * v * steps, lo, hi))

        run_v, circle_v = RUN_VELOCITY_LIMITS[agent][0], CIRCLE_VELOCITY_LIMITS[agent][0]
        lines.append(
            f"| {agent} | {agent}Circle | {run_v:g} | {cap(run_v):.2f} | {circle_v:g} | {cap(circle_v):.2f} |"
        )
    publish(lines, args.out)


if __name__ == "__main__":
    main()
