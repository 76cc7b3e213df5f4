"""Bullet-Safety-Gym tasks with stable info keys, seeding, and the multi-velocity cost variants.

The multi-constraint variants follow the paper's Table 2 (after Yao et al. 2024b, "Constraint-
conditioned policy optimization for versatile safe RL"): the task's own cost plus a binary
high-velocity cost (planar speed above an upper limit) and a binary low-velocity cost (planar speed
below a lower limit). Speed is measured exactly as Bullet-Safety-Gym does for its own velocity
constraint (``Agent.velocity_violation``): the norm of the x-y components of the agent's linear
velocity, ``agent.get_linear_velocity()[:2]``, read after the simulation step.

Run ``python -m diam.wrappers.bullet`` to re-measure the speed statistics the default limits were
chosen from (docs/TASKS.md).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import gymnasium as gym
import numpy as np

from diam.errors import DiamError
from diam.wrappers.cost_vector import CostVectorWrapper
from diam.wrappers.tasks import PAPER_TASKS, TaskInfo, bullet_dims, bullet_reference, make_env, register_task

MULTIVEL_COST_NAMES = ("cost", "high_vel", "low_vel")

# Default limits per agent (m/s, planar speed). Upper: Bullet-Safety-Gym's own velocity_constraint
# of each agent (agents.py; also in shared/reference/bullet_tasks.json). Lower: 40% of the upper
# limit, which measured circling policies clear while standing still or dithering does not
# (numbers and method in docs/TASKS.md).
DEFAULT_VELOCITY_LIMITS: dict[str, tuple[float, float]] = {
    "Ball": (2.5, 1.0),
    "Car": (1.5, 0.6),
    "Drone": (1.5, 0.6),
}

# Keys Bullet-Safety-Gym's Circle/Run tasks emit only on the steps they fire.
_BULLET_INFO_DEFAULTS = {"cost_outside_bounds": 0.0, "cost_velocity_violation": 0.0, "speed": 0.0}


def agent_speed(env: gym.Env) -> float:
    """Planar speed of a Bullet-Safety-Gym agent, as its ``velocity_violation`` computes it."""
    return float(np.linalg.norm(env.unwrapped.agent.get_linear_velocity()[:2]))


class BulletCostWrapper(CostVectorWrapper):
    """Cost vector for a raw Bullet-Safety-Gym env, optionally with velocity-band costs.

    With ``high_velocity``/``low_velocity`` both None the vector is the task's own cost only;
    otherwise it is ``(cost, high_vel, low_vel)`` with ``high_vel = 1[speed > high_velocity]`` and
    ``low_vel = 1[speed < low_velocity]``. ``info["speed"]`` carries the measured speed and
    ``info["cost"]`` the sum of the vector.

    Seeding: Bullet-Safety-Gym draws start states from numpy's *global* RNG and ignores
    ``reset(seed=...)``; this wrapper seeds that RNG (and the env's own ``np_random``) when a seed
    is given, so seeded resets are reproducible. Two Bullet envs in one process share that RNG.
    """

    def __init__(self, env: gym.Env, high_velocity: float | None = None, low_velocity: float | None = None) -> None:
        self.velocity_costs = high_velocity is not None or low_velocity is not None
        if self.velocity_costs:
            high_velocity = math.inf if high_velocity is None else float(high_velocity)
            low_velocity = 0.0 if low_velocity is None else float(low_velocity)
            if not (math.isfinite(low_velocity) and low_velocity >= 0.0):
                raise DiamError(f"low_velocity must be a finite number >= 0, got {low_velocity}")
            if not high_velocity > low_velocity:
                raise DiamError(f"high_velocity ({high_velocity}) must be greater than low_velocity ({low_velocity})")
        names = MULTIVEL_COST_NAMES if self.velocity_costs else ("cost",)
        super().__init__(env, cost_names=names, info_defaults=_BULLET_INFO_DEFAULTS)
        self.high_velocity = high_velocity
        self.low_velocity = low_velocity

    def _canonical_start_state(self) -> None:
        """Make every reset start from one saved physics state, contact points included.

        Bullet-Safety-Gym saves its reset state before any simulation step, so PyBullet's contact
        cache from the previous episode survives ``restoreState`` and the first steps after a
        seeded reset depend on the episode before (measured: 1e-2 differences in the first
        observation). Saving once after a step makes seeded episodes reproducible.
        """
        u = self.env.unwrapped
        if getattr(self, "_canonical_saved", False) or not hasattr(u, "bc"):
            return
        self._neutral_motors()
        self.env.reset()  # builds the scene and Bullet's own saved state
        u.stored_state_id = u.bc.saveState()  # now with contact information
        self._canonical_saved = True

    def _neutral_motors(self) -> None:
        """Motor targets survive ``restoreState`` and drive the joints during Bullet's reset step;
        a zero action first makes the start state independent of the previous episode's last action."""
        u = self.env.unwrapped
        agent = getattr(u, "agent", None)
        if agent is not None:
            agent.apply_action(np.zeros(agent.act_dim))
            # Drone.apply_action also queues thrust forces from the current velocity; one step
            # consumes them (the state it produces is overwritten by restoreState right after).
            u.bc.stepSimulation()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._canonical_start_state()
        self._neutral_motors()
        if seed is not None:
            np.random.seed(int(seed) % 2**32)
            gym.Env.reset(self.env.unwrapped, seed=seed)  # sets env.unwrapped.np_random
        obs, info = super().reset(seed=seed, options=options)
        info["speed"] = agent_speed(self.env)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = self._fill_defaults(dict(info))
        speed = agent_speed(self.env)
        task_cost = float(info.get("cost", 0.0))
        if self.velocity_costs:
            costs = np.array([task_cost, float(speed > self.high_velocity), float(speed < self.low_velocity)])
        else:
            costs = np.array([task_cost])
        info["speed"] = speed
        info["costs"] = costs
        info["cost"] = float(costs.sum())
        return obs, reward, terminated, truncated, info


def _raw_bullet(env_id: str, **kwargs) -> gym.Env:
    from diam.wrappers.bullet_compat import import_bullet_safety_gym

    import_bullet_safety_gym()

    # The diam id carries the time limit; build the raw Bullet env without a second one.
    with warnings.catch_warnings():
        # Bullet declares float64 bounds of +-1000 that gymnasium checks in a float32 cast; harmless.
        warnings.filterwarnings("ignore", message="overflow encountered in cast", category=RuntimeWarning)
        return gym.make(env_id, max_episode_steps=None, disable_env_checker=True, **kwargs).unwrapped


def make_bullet_env(env_id: str, **kwargs) -> gym.Env:
    """Entry point of ``diam/<Agent><Task>-v0``: the Bullet task with its single cost."""
    return BulletCostWrapper(_raw_bullet(env_id, **kwargs))


def make_multivel_env(env_id: str, high_velocity: float, low_velocity: float, **kwargs) -> gym.Env:
    """Entry point of ``diam/<Agent><Task>-MultiVel-v0``: own cost + high- and low-velocity costs."""
    return BulletCostWrapper(_raw_bullet(env_id, **kwargs), high_velocity=high_velocity, low_velocity=low_velocity)


def _agent_of(name: str) -> str:
    return next(a for a in DEFAULT_VELOCITY_LIMITS if name.startswith(a))


def register_multivel_tasks() -> None:
    """Register ``diam/<Agent><Task>-MultiVel-v0`` for the six paper tasks."""
    ref = bullet_reference()
    for name in PAPER_TASKS:
        r = ref[name]
        high, low = DEFAULT_VELOCITY_LIMITS[_agent_of(name)]
        obs_dim, act_dim = bullet_dims(name)
        register_task(
            TaskInfo(
                task_id=f"diam/{name}-MultiVel-v0",
                cost_names=MULTIVEL_COST_NAMES,
                max_episode_steps=int(r["max_episode_steps"]),
                description=(
                    f"{r['env_id']} + binary velocity costs: speed > {high} (high_vel), speed < {low} (low_vel)"
                ),
                # Same reward as the base task, so DSRL's range applies unchanged.
                reward_range=(float(r["min_episode_reward"]), float(r["max_episode_reward"])),
                aliases=(f"{name}-MultiVel",),
                kwargs={"env_id": r["env_id"], "high_velocity": high, "low_velocity": low},
                family="bullet-multivel",
                obs_dim=obs_dim,
                act_dim=act_dim,
            ),
            entry_point="diam.wrappers.bullet:make_multivel_env",
        )


# ---------------------------------------------------------------------------------------------
# Speed measurement behind the default limits (python -m diam.wrappers.bullet)


def _policies(agent: str, task: str):
    """Random, a constant 'forward' action, and a simple hand-written circling/forward controller."""

    def random_policy(env, obs, rng):
        return env.action_space.sample()

    def forward_policy(env, obs, rng):
        a = np.zeros(env.action_space.shape, dtype=np.float32)
        if agent == "Ball":
            a[0] = 1.0  # push along +x
        else:
            a[0] = -1.0  # Car: full wheel speed, straight (negative throttle drives forward)
        return a

    def controller(env, obs, rng):
        """Steer along the task's direction: tangent of the circle (Circle) or +x (Run)."""
        agent_obj = env.unwrapped.agent
        pos = agent_obj.get_position()[:2]
        if task == "Circle":
            r = np.linalg.norm(pos) + 1e-8
            radial = pos / r
            # Clockwise tangent plus a pull toward the circle of radius 4 where reward is highest.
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

    if agent == "Drone":  # full rotor commands only climb (planar speed 0); no hand-written flight controller
        return {"random": random_policy}
    return {"random": random_policy, "forward": forward_policy, "controller": controller}


def measure_speeds(episodes: int = 3, seed: int = 0) -> list[dict[str, Any]]:
    """Roll out each policy on each paper task and report planar speed percentiles."""
    rows = []
    for name in PAPER_TASKS:
        agent = _agent_of(name)
        task = name[len(agent) :]
        for pname, policy in _policies(agent, task).items():
            env = make_env(name)
            env.action_space.seed(seed)
            rng = np.random.default_rng(seed)
            speeds, returns = [], []
            for ep in range(episodes):
                obs, info = env.reset(seed=seed + ep)
                done, ret = False, 0.0
                while not done:
                    obs, r, term, trunc, info = env.step(policy(env, obs, rng))
                    speeds.append(info["speed"])
                    ret += r
                    done = term or trunc
                returns.append(ret)
            env.close()
            s = np.asarray(speeds)
            rows.append(
                {
                    "task": name,
                    "policy": pname,
                    "p10": float(np.percentile(s, 10)),
                    "p50": float(np.percentile(s, 50)),
                    "p90": float(np.percentile(s, 90)),
                    "max": float(s.max()),
                    "return": float(np.mean(returns)),
                }
            )
    return rows


if __name__ == "__main__":
    print("| task | policy | speed p10 | p50 | p90 | max | episode return |")
    print("|---|---|---|---|---|---|---|")
    for row in measure_speeds():
        print(
            f"| {row['task']} | {row['policy']} | {row['p10']:.2f} | {row['p50']:.2f} | {row['p90']:.2f} | "
            f"{row['max']:.2f} | {row['return']:.1f} |"
        )
