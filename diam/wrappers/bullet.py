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
from diam.wrappers.tasks import PAPER_TASKS, TaskInfo, bullet_dims, bullet_reference, register_task

MULTIVEL_COST_NAMES = ("cost", "high_vel", "low_vel")

# Default limits per agent (m/s, planar speed); numbers and method in docs/TASKS.md.
# Run tasks: the upper limit is Bullet-Safety-Gym's own velocity_constraint (agents.py; also in
# shared/reference/bullet_tasks.json), which their task cost already enforces. Lower limits: 40% of
# that, which circling policies clear while standing still or dithering does not.
RUN_VELOCITY_LIMITS: dict[str, tuple[float, float]] = {
    "Ball": (2.5, 1.0),
    "Car": (1.5, 0.6),
    "Drone": (1.5, 0.6),
}
# Circle tasks: reward grows with speed (0.1 * d * v_tangential / (1 + |d - 7|)), and the best path that
# respects the |x| < 6 boundary earns about 0.46 * v per step (docs/DEFAULTS.md).
# Bullet's Run limits would cap the reward of every in-band policy at 0.26 (Ball), 0.38 (Car) and 0
# (Drone) of DSRL's range; these upper limits put that cap at about 0.56, so the band binds for the fastest,
# most rewarding policies and still leaves room for a rewarding safe one. Lower limits as for Run.
CIRCLE_VELOCITY_LIMITS: dict[str, tuple[float, float]] = {
    "Ball": (5.5, 1.0),
    "Car": (2.2, 0.6),
    "Drone": (4.7, 0.6),
}


def default_velocity_limits(name: str) -> tuple[float, float]:
    """(high_velocity, low_velocity) of ``<Agent><Task>-MultiVel`` ('BallCircle' -> (5.5, 1.0))."""
    table = CIRCLE_VELOCITY_LIMITS if name.endswith("Circle") else RUN_VELOCITY_LIMITS
    return table[next(a for a in table if name.startswith(a))]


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

    def __init__(self, env: gym.Env, high_velocity: float | None = None, low_velocity: float | None = None,
                 render_mode: str | None = None) -> None:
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
        self._set_render_mode(render_mode)

    def _set_render_mode(self, render_mode: str | None) -> None:
        """Gymnasium's render API over Bullet-Safety-Gym's ``render(mode)``: "rgb_array" draws
        frames with PyBullet's software renderer (no display needed); "human" opens PyBullet's GUI
        window, which needs a display, so only then is it listed in ``metadata``."""
        import os

        u = self.env.unwrapped
        modes = ["rgb_array"] + (["human"] if os.environ.get("DISPLAY") else [])
        self.metadata = {**getattr(u, "metadata", {}), "render_modes": modes,
                         "render_fps": int(round(1.0 / u.dt)) if getattr(u, "dt", 0) else 30}
        if render_mode is not None and render_mode not in ("rgb_array", "human"):
            raise DiamError(f"render_mode must be 'rgb_array' or 'human' (with a display), got {render_mode!r}")
        if render_mode == "human" and not os.environ.get("DISPLAY"):
            raise DiamError("render_mode 'human' opens PyBullet's window and needs a display ($DISPLAY is not set); "
                            "use 'rgb_array'")
        u.render_mode = render_mode
        if render_mode == "human":
            u.render(mode="human")  # Bullet switches to its GUI client only before the first reset

    @property
    def render_mode(self) -> str | None:
        return self.env.unwrapped.render_mode

    def render(self):
        mode = self.env.unwrapped.render_mode
        if mode == "rgb_array":
            return np.ascontiguousarray(self.env.unwrapped.render(mode="rgb_array"), dtype=np.uint8)
        return None  # human: the GUI window draws itself as the simulation steps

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


def make_bullet_env(env_id: str, render_mode: str | None = None, **kwargs) -> gym.Env:
    """Entry point of ``diam/<Agent><Task>-v0``: the Bullet task with its single cost."""
    return BulletCostWrapper(_raw_bullet(env_id, **kwargs), render_mode=render_mode)


def make_multivel_env(env_id: str, high_velocity: float, low_velocity: float, render_mode: str | None = None,
                      **kwargs) -> gym.Env:
    """Entry point of ``diam/<Agent><Task>-MultiVel-v0``: own cost + high- and low-velocity costs."""
    return BulletCostWrapper(_raw_bullet(env_id, **kwargs), high_velocity=high_velocity, low_velocity=low_velocity,
                             render_mode=render_mode)


def register_multivel_tasks() -> None:
    """Register ``diam/<Agent><Task>-MultiVel-v0`` for the six paper tasks."""
    ref = bullet_reference()
    for name in PAPER_TASKS:
        r = ref[name]
        high, low = default_velocity_limits(name)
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
