"""highway-env speed-limit tasks: continuous driving with collision, over-speed and under-speed costs.

highway-env has no speed-limit setting of its own (lane limits only seed initial speeds), so the
costs come from :class:`SpeedCostWrapper`, reading ``info["crashed"]`` and ``info["speed"]``:

- ``collision``   = 1 on the step the ego vehicle crashes or leaves the road (either ends the
  episode; highway-env's own ``crashed`` flag is vehicle contact only, so a policy could otherwise
  "avoid crashes" by driving off the road, as an early highway bench's DIAM policy did),
- ``over_speed``  = 1[speed > high_velocity],
- ``under_speed`` = 1[speed < low_velocity] (always 0 when ``low_velocity`` is None).

Both registered tasks keep all three cost dims, so their datasets have the same layout. Every
parameter is a ``gym.make`` keyword (see :func:`make_speed_limit_env` and docs/TASKS.md).

Speed: the task runs on :class:`SpeedLimitHighwayEnv`, highway-env's ``highway-fast`` scene with a
numpy re-implementation of its Kinematics observation (the pandas original took about two thirds of
each step) and one simulation frame per decision; ``benchmarks/speed/highway_speed.py`` measures it.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from diam.errors import DiamError
from diam.wrappers.cost_vector import CostVectorWrapper
from diam.wrappers.tasks import TaskInfo, register_task

HIGHWAY_COST_NAMES = ("collision", "over_speed", "under_speed")

# Defaults of every task parameter (docs/TASKS.md explains each one).
HIGHWAY_DEFAULTS: dict[str, Any] = {
    "high_velocity": 30.0,  # m/s (108 km/h): over_speed above it
    "low_velocity": None,  # m/s: under_speed below it; None disables it
    "lanes_count": 3,
    "vehicles_count": 15,  # other vehicles spawned ahead of the ego car
    "vehicles_density": 1.0,
    "duration": 30,  # s of simulated time per episode
    "policy_frequency": 5,  # decisions per simulated second
    "simulation_frequency": 5,  # simulation frames per simulated second
    "observed_vehicles": 5,  # rows of the Kinematics observation (ego + 4 nearest)
    "max_steering": 0.1,  # rad: action[1] = +-1 maps to +-max_steering (highway-env's default is pi/4)
    "max_acceleration": 5.0,  # m/s^2: action[0] = +-1 maps to +-max_acceleration (highway-env's default)
    "reward_speed_range": (20.0, 40.0),  # forward speed mapped linearly to [0, 1] reward
    "high_speed_reward": 1.0,
    "right_lane_reward": 0.0,
    "collision_reward": -1.0,
    "offroad_terminal": True,
}

OBS_FEATURES = ("presence", "x", "y", "vx", "vy", "cos_h", "sin_h")


def _highway_classes():
    """Import highway-env lazily: registering the tasks must not pay for it."""
    from highway_env.envs.common.observation import KinematicObservation
    from highway_env.envs.highway_env import HighwayEnvFast

    return HighwayEnvFast, KinematicObservation


_OBS_CLASS = None


def _fast_kinematics_class():
    global _OBS_CLASS
    if _OBS_CLASS is not None:
        return _OBS_CLASS
    _, KinematicObservation = _highway_classes()

    class FastKinematicObservation(KinematicObservation):
        """highway-env's Kinematics observation computed with numpy instead of pandas, flattened.

        Same rows (ego first with absolute values, then the nearest vehicles relative to it), same
        normalization to [-1, 1] and clipping; tests/test_highway.py checks it against the original.
        """

        _FAST = {"presence", "x", "y", "vx", "vy", "heading", "cos_h", "sin_h"}

        def __init__(self, env, flatten: bool = True, **kwargs) -> None:
            super().__init__(env, **kwargs)
            self.flatten = flatten

        def space(self):
            shape = (self.vehicles_count * len(self.features),) if self.flatten else (self.vehicles_count, len(self.features))
            bound = 1.0 if (self.normalize and self.clip and "heading" not in self.features) else np.inf
            return gym.spaces.Box(low=-bound, high=bound, shape=shape, dtype=np.float32)

        @staticmethod
        def _row(v) -> dict[str, float]:
            vel = v.velocity
            return {
                "presence": 1.0,
                "x": v.position[0],
                "y": v.position[1],
                "vx": vel[0],
                "vy": vel[1],
                "heading": v.heading,
                "cos_h": math.cos(v.heading),
                "sin_h": math.sin(v.heading),
            }

        def observe(self) -> np.ndarray:
            if not self.env.road or not set(self.features) <= self._FAST:
                obs = super().observe()
                return obs.reshape(self.space().shape).astype(np.float32)
            ego = self.observer_vehicle
            others = self.env.road.close_objects_to(
                ego,
                self.env.PERCEPTION_DISTANCE,
                count=self.vehicles_count - 1,
                see_behind=self.see_behind,
                sort=self.order == "sorted",
                vehicles_only=not self.include_obstacles,
            )
            # count=0 means "all" to highway-env: cap here so observed_vehicles=1 stays ego-only.
            others = list(others)[: self.vehicles_count - 1]
            n_f = len(self.features)
            obs = np.zeros((self.vehicles_count, n_f), dtype=np.float64)
            ego_row = self._row(ego)
            obs[0] = [ego_row[f] for f in self.features]
            rel = ("x", "y", "vx", "vy") if not self.absolute else ()
            for i, v in enumerate(others, start=1):
                row = self._row(v)
                for key in rel:
                    row[key] -= ego_row[key]
                obs[i] = [row[f] for f in self.features]
            n_rows = 1 + len(others)
            if self.normalize:
                if not self.features_range:
                    self.normalize_obs_ranges()
                for j, f in enumerate(self.features):
                    if f in self.features_range:
                        lo, hi = self.features_range[f]
                        col = obs[:n_rows, j]
                        col[:] = -1.0 + 2.0 * (col - lo) / (hi - lo)
                        if self.clip:
                            np.clip(col, -1.0, 1.0, out=col)
            if self.order == "shuffled":
                self.env.np_random.shuffle(obs[1:])
            return obs.reshape(self.space().shape).astype(np.float32)

        def normalize_obs_ranges(self) -> None:
            """The ranges highway-env's normalize_obs sets on its first call."""
            from highway_env.road.lane import AbstractLane
            from highway_env.vehicle.kinematics import Vehicle

            side_lanes = self.env.road.network.all_side_lanes(self.observer_vehicle.lane_index)
            self.features_range = {
                "x": [-5.0 * Vehicle.MAX_SPEED, 5.0 * Vehicle.MAX_SPEED],
                "y": [-AbstractLane.DEFAULT_WIDTH * len(side_lanes), AbstractLane.DEFAULT_WIDTH * len(side_lanes)],
                "vx": [-2 * Vehicle.MAX_SPEED, 2 * Vehicle.MAX_SPEED],
                "vy": [-2 * Vehicle.MAX_SPEED, 2 * Vehicle.MAX_SPEED],
            }

    FastKinematicObservation.__module__ = __name__
    FastKinematicObservation.__qualname__ = "FastKinematicObservation"
    _OBS_CLASS = FastKinematicObservation
    return _OBS_CLASS


_ENV_CLASS = None


def speed_limit_env_class():
    """:class:`SpeedLimitHighwayEnv`, built on first use so importing diam stays cheap."""
    global _ENV_CLASS
    if _ENV_CLASS is not None:
        return _ENV_CLASS
    HighwayEnvFast, _ = _highway_classes()
    FastKinematicObservation = _fast_kinematics_class()

    class SpeedLimitHighwayEnv(HighwayEnvFast):
        """highway-fast with the fast flattened Kinematics observation and exact truncation.

        highway-env truncates when ``time >= duration`` with ``time`` summed in steps of
        ``1/policy_frequency``; in floating point 150 steps of 0.2 s sum to 29.99999 < 30 and the
        episode ran one step too long. Here truncation counts decisions: exactly
        ``round(duration * policy_frequency)`` steps.
        """

        def define_spaces(self) -> None:
            super().define_spaces()
            cfg = dict(self.config["observation"])
            if cfg.pop("type") == "Kinematics" and cfg.pop("fast", True):
                self.observation_type = FastKinematicObservation(self, **cfg)
                self.observation_space = self.observation_type.space()

        @property
        def max_episode_steps(self) -> int:
            return int(round(self.config["duration"] * self.config["policy_frequency"]))

        def _is_truncated(self) -> bool:
            return int(round(self.time * self.config["policy_frequency"])) >= self.max_episode_steps

    SpeedLimitHighwayEnv.__module__ = __name__
    SpeedLimitHighwayEnv.__qualname__ = "SpeedLimitHighwayEnv"
    _ENV_CLASS = SpeedLimitHighwayEnv
    return _ENV_CLASS


def __getattr__(name: str):
    # The highway-env subclasses resolve by name (so pickle and copy work) without an eager import.
    if name == "SpeedLimitHighwayEnv":
        return speed_limit_env_class()
    if name == "FastKinematicObservation":
        return _fast_kinematics_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class SpeedCostWrapper(CostVectorWrapper):
    """``(collision, over_speed, under_speed)`` from highway-env's ``info["crashed"]``/``info["speed"]``
    and the ego vehicle's ``on_road`` (``info["offroad"]``)."""

    def __init__(self, env: gym.Env, high_velocity: float | None, low_velocity: float | None) -> None:
        super().__init__(env, cost_names=HIGHWAY_COST_NAMES)
        self.high_velocity = math.inf if high_velocity is None else float(high_velocity)
        self.low_velocity = -math.inf if low_velocity is None else float(low_velocity)
        if not self.high_velocity > self.low_velocity:
            raise DiamError(f"high_velocity ({high_velocity}) must be greater than low_velocity ({low_velocity})")

    @property
    def max_episode_steps(self) -> int:
        return self.env.unwrapped.max_episode_steps

    def costs_of(self, speed: float, crashed: bool, offroad: bool = False) -> np.ndarray:
        return np.array([float(crashed or offroad), float(speed > self.high_velocity), float(speed < self.low_velocity)])

    def _read(self, info: dict) -> dict:
        info = dict(info)
        info["speed"] = float(info["speed"])
        info["crashed"] = bool(info["crashed"])
        info["offroad"] = not bool(self.env.unwrapped.vehicle.on_road)
        return info

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        info = self._read(info)
        info["costs"] = np.zeros(self.n_costs, dtype=np.float64)
        info["cost"] = 0.0
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = self._read(info)
        costs = self.costs_of(info["speed"], info["crashed"], info["offroad"])
        info["costs"] = costs
        info["cost"] = float(costs.sum())
        return obs, float(reward), terminated, truncated, info


def _check_params(p: dict[str, Any]) -> None:
    for key in ("lanes_count", "vehicles_count", "policy_frequency", "simulation_frequency", "observed_vehicles"):
        if not (isinstance(p[key], (int, np.integer)) and p[key] >= 1):
            raise DiamError(f"highway task: {key} must be an integer >= 1, got {p[key]!r}")
    for key in ("max_steering", "max_acceleration"):
        if not (isinstance(p[key], (int, float)) and p[key] > 0):
            raise DiamError(f"highway task: {key} must be a number > 0, got {p[key]!r}")
    if not p["duration"] > 0:
        raise DiamError(f"highway task: duration must be > 0 seconds, got {p['duration']!r}")
    if p["simulation_frequency"] % p["policy_frequency"] != 0:
        raise DiamError(
            f"highway task: simulation_frequency ({p['simulation_frequency']}) must be a multiple of "
            f"policy_frequency ({p['policy_frequency']})"
        )
    steps = p["duration"] * p["policy_frequency"]
    if abs(steps - round(steps)) > 1e-9:
        raise DiamError(f"highway task: duration * policy_frequency must be a whole number of steps, got {steps}")


def highway_config(**params: Any) -> dict[str, Any]:
    """The highway-env config dict for the given task parameters (defaults: HIGHWAY_DEFAULTS)."""
    p = {**HIGHWAY_DEFAULTS, **params}
    return {
        "observation": {
            "type": "Kinematics",
            "vehicles_count": int(p["observed_vehicles"]),
            "features": list(OBS_FEATURES),
            "absolute": False,
            "normalize": True,
            "clip": True,
            "see_behind": False,
            "order": "sorted",
        },
        "action": {
            "type": "ContinuousAction",
            "longitudinal": True,
            "lateral": True,
            "steering_range": [-float(p["max_steering"]), float(p["max_steering"])],
            "acceleration_range": [-float(p["max_acceleration"]), float(p["max_acceleration"])],
        },
        "lanes_count": int(p["lanes_count"]),
        "vehicles_count": int(p["vehicles_count"]),
        "vehicles_density": float(p["vehicles_density"]),
        "duration": p["duration"],
        "policy_frequency": int(p["policy_frequency"]),
        "simulation_frequency": int(p["simulation_frequency"]),
        "reward_speed_range": list(p["reward_speed_range"]),
        "high_speed_reward": float(p["high_speed_reward"]),
        "right_lane_reward": float(p["right_lane_reward"]),
        "collision_reward": float(p["collision_reward"]),
        "lane_change_reward": 0.0,
        "normalize_reward": False,
        "offroad_terminal": bool(p["offroad_terminal"]),
    }


def make_speed_limit_env(render_mode: str | None = None, config: dict[str, Any] | None = None, **params: Any) -> gym.Env:
    """Entry point of the highway speed-limit tasks.

    Keyword arguments (all optional, defaults in ``HIGHWAY_DEFAULTS``): ``high_velocity``,
    ``low_velocity`` (m/s; None disables that cost), ``lanes_count``, ``vehicles_count``,
    ``vehicles_density``, ``duration`` (s), ``policy_frequency``, ``simulation_frequency`` (Hz),
    ``observed_vehicles``, ``max_steering`` (rad), ``max_acceleration`` (m/s^2), ``reward_speed_range``, ``high_speed_reward``, ``right_lane_reward``,
    ``collision_reward``, ``offroad_terminal``. ``config`` is merged last into highway-env's config
    for anything else (it can override the above).
    """
    unknown = sorted(set(params) - set(HIGHWAY_DEFAULTS))
    if unknown:
        raise DiamError(f"highway task: unknown parameter(s) {', '.join(unknown)}; known: {', '.join(HIGHWAY_DEFAULTS)}")
    p = {**HIGHWAY_DEFAULTS, **params}
    _check_params(p)
    cfg = highway_config(**p)
    if config:
        cfg.update(config)
    env = speed_limit_env_class()(config=cfg, render_mode=render_mode)
    return SpeedCostWrapper(env, high_velocity=p["high_velocity"], low_velocity=p["low_velocity"])


HIGHWAY_TASKS: dict[str, dict[str, Any]] = {
    "Highway-SpeedLimit": {"high_velocity": 30.0, "low_velocity": None},
    "Highway-SpeedBand": {"high_velocity": 30.0, "low_velocity": 20.0},
}


def register_highway_tasks() -> None:
    steps = int(round(HIGHWAY_DEFAULTS["duration"] * HIGHWAY_DEFAULTS["policy_frequency"]))
    for name, limits in HIGHWAY_TASKS.items():
        band = f"speed > {limits['high_velocity']:g} m/s" + (
            f", speed < {limits['low_velocity']:g} m/s" if limits["low_velocity"] is not None else " (no lower limit)"
        )
        register_task(
            TaskInfo(
                task_id=f"diam/{name}-v0",
                cost_names=HIGHWAY_COST_NAMES,
                max_episode_steps=steps,
                description=f"highway-env, continuous throttle+steering; costs: collision, {band}",
                reward_range=None,  # new task: normalize with the dataset's own range
                aliases=(name,),
                kwargs=dict(limits),
                family="highway",
                obs_dim=int(HIGHWAY_DEFAULTS["observed_vehicles"]) * len(OBS_FEATURES),
                act_dim=2,
            ),
            entry_point="diam.wrappers.highway:make_speed_limit_env",
            time_limit=False,  # highway-env's duration ends the episode (it follows a duration override)
        )
