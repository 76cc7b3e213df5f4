"""BC's policy: a deterministic MLP actor with a tanh head scaled to the action box."""

from __future__ import annotations

import torch as th
from stable_baselines3.common.policies import BasePolicy

from diam.algos.common.networks import ActionScaler, mlp


class BCPolicy(BasePolicy):
    def __init__(self, observation_space, action_space, lr_schedule, net_arch: tuple[int, ...] = (256, 256), **kwargs) -> None:
        super().__init__(observation_space, action_space, **kwargs)
        self.net_arch = tuple(net_arch)
        obs_dim = observation_space.shape[0]
        act_dim = action_space.shape[0]
        self.actor = mlp(obs_dim, act_dim, self.net_arch, squash_output=True)
        self.scaler = ActionScaler(action_space.low, action_space.high)
        self.optimizer = self.optimizer_class(self.actor.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        return self.scaler(self.actor(obs.float()))

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self(observation)

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data.update(net_arch=self.net_arch)
        return data
