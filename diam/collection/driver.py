"""A scripted car-following driver for the highway tasks, recorded like ``diam collect``'s episodes.

PPO-Lagrangian on highway-env crashes in nearly every episode of a short collection, so its data
hold almost no collision-free driving to imitate. A human driver's rule of thumb does better:
keep the lane centre, cruise at a chosen speed, brake when the car ahead is closer than a
distance gap plus a time headway. It reads only what a driver sees (its own speed and lane
position, the gap to and speed of the car ahead in its lane), through highway-env's own vehicle
model. Each episode draws its cruise speed from a range, so the data spread across the speed
band (cruising above the band's top gives tempting over-speed episodes), and Gaussian noise on
the actions spreads the behaviour around the rule.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from diam.errors import DiamError


@dataclass(frozen=True)
class CarFollowing:
    """Throttle toward ``cruise`` m/s, brake below ``gap`` + ``headway`` x speed to the leader, steer
    back to the lane centre; actions in [-1, 1] as the task's ContinuousAction expects."""

    cruise: float
    # A closer gap than a cautious driver keeps: at 25 m + 1 s the driver fell back from every
    # leader and 11% of its episodes went over 30 m/s; at 10 m + 0.8 s, 3 of 8 (none crashed).
    gap: float = 10.0  # m
    headway: float = 0.8  # s
    speed_gain: float = 0.5  # (m/s^2) per (m/s) of speed error
    brake: float = 5.0  # m/s^2 at zero gap

    def action(self, env) -> np.ndarray:
        u = env.unwrapped
        ego = u.vehicle
        accel = self.speed_gain * (self.cruise - ego.speed)
        leader, _ = u.road.neighbour_vehicles(ego, ego.lane_index)
        if leader is not None:
            distance = ego.lane_distance_to(leader)
            safe_gap = self.gap + self.headway * ego.speed
            if distance < safe_gap:
                accel = min(accel, -self.brake * (1.0 - distance / safe_gap) - self.speed_gain * (ego.speed - leader.speed))
        lon, lat = ego.lane.local_coordinates(ego.position)
        heading_error = ego.heading - ego.lane.heading_at(lon)
        steer = -0.5 * lat - 2.0 * heading_error
        max_accel = u.config["action"]["acceleration_range"][1]
        return np.clip(np.array([accel / max_accel, steer], dtype=np.float64), -1.0, 1.0)


@dataclass
class DriveResult:
    out: Path
    n_episodes: int
    n_transitions: int
    collision_free: int
    seconds: float
    interrupted: bool


def drive(task: str, steps: int, out: Path, cruise: tuple[float, float], action_noise: float, seed: int,
          force: bool = False, on_episode: Callable[[int, int], None] | None = None) -> DriveResult:
    """Record whole episodes of :class:`CarFollowing` on ``task`` until ``steps`` env steps are done
    (the last episode runs to its end). Each episode: cruise ~ U(cruise), env seed ``seed + i``,
    action noise N(0, action_noise) clipped to [-1, 1]. Every episode is flushed as it ends, so
    Ctrl-C keeps every finished one."""
    import gymnasium as gym

    import diam.wrappers  # noqa: F401  (registers the ids)
    from diam.datasets.format import DatasetWriter
    from diam.wrappers import resolve_task

    info = resolve_task(task)
    if info.family != "highway":
        raise DiamError(f"the car-following driver drives highway tasks only, not {info.task_id}")
    env = gym.make(info.task_id)
    rng = np.random.default_rng(seed)
    attrs: dict[str, Any] = {
        "env_id": info.task_id, "algo": "CarFollowing", "seed": seed, "steps": steps,
        "driver": {"cruise": list(cruise), "action_noise": action_noise},
        "collected_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    obs_dim = int(np.prod(env.observation_space.shape))
    act_dim = int(np.prod(env.action_space.shape))
    writer = DatasetWriter(out, obs_dim, act_dim, list(info.cost_names), attrs=attrs, force=force)
    n_episodes = done_steps = clean = 0
    interrupted = False
    t0 = time.perf_counter()
    try:
        while done_steps < steps:
            driver = CarFollowing(cruise=float(rng.uniform(*cruise)))
            obs, _ = env.reset(seed=seed + n_episodes)
            rows: dict[str, list] = {"obs": [], "act": [], "rew": [], "cost": []}
            while True:
                action = driver.action(env)
                if action_noise > 0:
                    action = np.clip(action + rng.normal(0.0, action_noise, action.shape), -1.0, 1.0)
                action = action.astype(np.float32)
                next_obs, reward, terminated, truncated, step_info = env.step(action)
                rows["obs"].append(np.asarray(obs, dtype=np.float32).reshape(-1))
                rows["act"].append(action)
                rows["rew"].append(reward)
                rows["cost"].append(step_info["costs"])
                obs = next_obs
                if terminated or truncated:
                    break
            observations = np.stack(rows["obs"])
            next_observations = np.concatenate([observations[1:], np.asarray(obs, dtype=np.float32).reshape(1, -1)])
            costs = np.asarray(rows["cost"], dtype=np.float32)
            writer.append_episode(observations, next_observations, np.stack(rows["act"]),
                                  np.asarray(rows["rew"], dtype=np.float32), costs, bool(terminated))
            n_episodes += 1
            done_steps += len(rows["rew"])
            clean += int(costs[:, 0].sum() == 0)
            if on_episode is not None:
                on_episode(done_steps, n_episodes)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        runs = writer.attr("runs", [{}])
        runs[-1] = {**runs[-1], "episodes": n_episodes, "transitions": writer.n, "env_steps": done_steps,
                    "end": "interrupted" if interrupted else "finished"}
        writer.set_attr("runs", runs)
        writer.close()
        env.close()
    return DriveResult(Path(out), n_episodes, writer.n, clean, time.perf_counter() - t0, interrupted)
