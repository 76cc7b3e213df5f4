"""Expose every task's costs as a vector: ``info["costs"]`` (K,), ``info["cost"]`` their sum."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np


class CostVectorWrapper(gym.Wrapper):
    """Turn the scalar ``info["cost"]`` of an env into the (K,) vector every diam tool reads.

    ``reset`` emits the same keys as ``step`` (zeros for the costs): SB3's VecEnv and recorders
    expect a stable info structure. ``info_defaults`` names extra keys an env only sometimes
    emits (Bullet-Safety-Gym adds ``cost_outside_bounds`` only on the steps it fires); they are
    filled with their default whenever missing, at reset and at every step.
    """

    def __init__(
        self, env: gym.Env, cost_names: Sequence[str] = ("cost",), info_defaults: Mapping[str, Any] | None = None
    ) -> None:
        super().__init__(env)
        self.cost_names = list(cost_names)
        self.info_defaults = dict(info_defaults or {})

    @property
    def n_costs(self) -> int:
        return len(self.cost_names)

    def _costs_from_info(self, info: dict[str, Any]) -> np.ndarray:
        if "costs" in info:
            costs = np.asarray(info["costs"], dtype=np.float64).reshape(-1)
        else:
            costs = np.array([float(info.get("cost", 0.0))])
        return costs

    def _fill_defaults(self, info: dict[str, Any]) -> dict[str, Any]:
        for key, value in self.info_defaults.items():
            info.setdefault(key, value)
        return info

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        info = self._fill_defaults(dict(info))
        info["costs"] = np.zeros(self.n_costs, dtype=np.float64)
        info["cost"] = 0.0
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        costs = self._costs_from_info(info)
        info["costs"] = costs
        info["cost"] = float(costs.sum())
        return obs, reward, terminated, truncated, self._fill_defaults(info)
