"""A rollout buffer with per-constraint cost rewards, values, GAE advantages and returns."""

from __future__ import annotations

from typing import Generator, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer


class CostRolloutBufferSamples(NamedTuple):
    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    old_cost_values: th.Tensor  # (B, K)
    cost_advantages: th.Tensor  # (B, K)
    cost_returns: th.Tensor  # (B, K)


class CostRolloutBuffer(RolloutBuffer):
    """SB3's :class:`RolloutBuffer` plus (n_steps, n_envs, K) cost arrays.

    Reward and cost GAE (Schulman et al. 2016) run in one backward pass over a stacked
    (n_steps, n_envs, 1 + K) array: the Python loop over steps is the expensive part.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        gae_lambda: float = 1,
        gamma: float = 0.99,
        n_envs: int = 1,
        n_costs: int = 1,
        cost_gamma: float | None = None,
        cost_gae_lambda: float | None = None,
    ):
        self.n_costs = int(n_costs)
        self.cost_gamma = gamma if cost_gamma is None else cost_gamma
        self.cost_gae_lambda = gae_lambda if cost_gae_lambda is None else cost_gae_lambda
        super().__init__(buffer_size, observation_space, action_space, device, gae_lambda, gamma, n_envs)

    def reset(self) -> None:
        shape = (self.buffer_size, self.n_envs, self.n_costs)
        self.cost_rewards = np.zeros(shape, dtype=np.float32)
        self.cost_values = np.zeros(shape, dtype=np.float32)
        self.cost_advantages = np.zeros(shape, dtype=np.float32)
        self.cost_returns = np.zeros(shape, dtype=np.float32)
        super().reset()

    def add_costs(self, cost_rewards: np.ndarray, cost_values: th.Tensor) -> None:
        """Store the step's costs (n_envs, K) and cost values; call right before :meth:`add`."""
        self.cost_rewards[self.pos] = cost_rewards
        self.cost_values[self.pos] = cost_values.cpu().numpy().reshape(self.n_envs, self.n_costs)

    def add_numpy(self, obs, action, reward, episode_start, value, log_prob, cost_rewards, cost_values) -> None:
        """:meth:`add` plus :meth:`add_costs` for values already in numpy (the fast actor)."""
        pos = self.pos
        self.observations[pos] = np.asarray(obs).reshape(self.n_envs, *self.obs_shape)
        self.actions[pos] = np.asarray(action).reshape(self.n_envs, self.action_dim)
        self.rewards[pos] = reward
        self.episode_starts[pos] = episode_start
        self.values[pos] = value
        self.log_probs[pos] = log_prob
        self.cost_rewards[pos] = cost_rewards
        self.cost_values[pos] = np.asarray(cost_values).reshape(self.n_envs, self.n_costs)
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True

    def compute_returns_and_advantage(
        self, last_values: th.Tensor, dones: np.ndarray, last_cost_values: th.Tensor | None = None
    ) -> None:
        k = self.n_costs
        last = np.zeros((self.n_envs, 1 + k), dtype=np.float32)
        last[:, 0] = last_values.clone().cpu().numpy().reshape(-1)
        if last_cost_values is not None:
            last[:, 1:] = last_cost_values.cpu().numpy().reshape(self.n_envs, k)
        rewards = np.concatenate([self.rewards[..., None], self.cost_rewards], axis=2)
        values = np.concatenate([self.values[..., None], self.cost_values], axis=2)
        gammas = np.array([self.gamma] + [self.cost_gamma] * k, dtype=np.float32)
        lambdas = np.array([self.gae_lambda] + [self.cost_gae_lambda] * k, dtype=np.float32)
        advantages = np.zeros_like(rewards)
        last_gae = np.zeros((self.n_envs, 1 + k), dtype=np.float32)
        for step in reversed(range(self.buffer_size)):
            if step == self.buffer_size - 1:
                non_terminal = (1.0 - dones.astype(np.float32))[:, None]
                next_values = last
            else:
                non_terminal = (1.0 - self.episode_starts[step + 1])[:, None]
                next_values = values[step + 1]
            delta = rewards[step] + gammas * next_values * non_terminal - values[step]
            last_gae = delta + gammas * lambdas * non_terminal * last_gae
            advantages[step] = last_gae
        returns = advantages + values
        self.advantages = np.ascontiguousarray(advantages[..., 0])
        self.returns = np.ascontiguousarray(returns[..., 0])
        self.cost_advantages = np.ascontiguousarray(advantages[..., 1:])
        self.cost_returns = np.ascontiguousarray(returns[..., 1:])

    def get(self, batch_size: int | None = None) -> Generator[CostRolloutBufferSamples, None, None]:
        assert self.full, "the rollout buffer is not full"
        indices = np.random.permutation(self.buffer_size * self.n_envs)
        if not self.generator_ready:
            for name in ("observations", "actions", "values", "log_probs", "advantages", "returns",
                         "cost_values", "cost_advantages", "cost_returns"):
                self.__dict__[name] = self.swap_and_flatten(self.__dict__[name])
            self.generator_ready = True
        if batch_size is None:
            batch_size = self.buffer_size * self.n_envs
        start = 0
        while start < self.buffer_size * self.n_envs:
            yield self._get_samples(indices[start : start + batch_size])
            start += batch_size

    def _get_samples(self, batch_inds: np.ndarray, env=None) -> CostRolloutBufferSamples:  # type: ignore[override]
        data = (
            self.observations[batch_inds],
            self.actions[batch_inds].astype(np.float32, copy=False),
            self.values[batch_inds].flatten(),
            self.log_probs[batch_inds].flatten(),
            self.advantages[batch_inds].flatten(),
            self.returns[batch_inds].flatten(),
            self.cost_values[batch_inds].reshape(-1, self.n_costs),
            self.cost_advantages[batch_inds].reshape(-1, self.n_costs),
            self.cost_returns[batch_inds].reshape(-1, self.n_costs),
        )
        return CostRolloutBufferSamples(*tuple(map(self.to_torch, data)))
