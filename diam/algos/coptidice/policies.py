"""COptiDICE's networks: nu(s), chi_i(s) per constraint, the multipliers and a tanh-Gaussian actor."""

from __future__ import annotations

import math

import torch as th
import torch.nn.functional as F
from stable_baselines3.common.policies import BasePolicy
from torch import nn

from diam.algos.common.actors import TanhGaussianActor
from diam.algos.common.networks import ActionScaler, mlp

class COptiDICEPolicy(BasePolicy):
    """All COptiDICE parameters, so one state dict saves them.

    ``nu`` is the Lagrange multiplier of the Bellman flow constraint, ``chi`` (one output per
    constraint) the one of the cost upper bound's flow constraint; ``lambda_raw`` and ``tau_raw``
    are the cost multipliers and the upper bound's temperatures before a softplus (so both stay
    >= 0). Observations are standardized with the dataset's mean and std (buffers).
    """

    def __init__(self, observation_space, action_space, lr_schedule, n_costs: int = 1,
                 actor_arch: tuple[int, ...] = (256, 256), critic_arch: tuple[int, ...] = (256, 256),
                 init_multiplier: float = 1.0, **kwargs) -> None:
        super().__init__(observation_space, action_space, **kwargs)
        self.n_costs = int(n_costs)
        self.actor_arch = tuple(actor_arch)
        self.critic_arch = tuple(critic_arch)
        self.init_multiplier = float(init_multiplier)
        obs_dim = observation_space.shape[0]
        act_dim = action_space.shape[0]
        self.actor = TanhGaussianActor(obs_dim, act_dim, self.actor_arch)
        self.nu = mlp(obs_dim, 1, self.critic_arch)
        self.chi = mlp(obs_dim, self.n_costs, self.critic_arch)
        raw = math.log(math.expm1(self.init_multiplier))  # softplus^-1
        self.lambda_raw = nn.Parameter(th.full((self.n_costs,), raw))
        self.tau_raw = nn.Parameter(th.full((self.n_costs,), raw))
        self.scaler = ActionScaler(action_space.low, action_space.high)
        self.register_buffer("obs_mean", th.zeros(obs_dim))
        self.register_buffer("obs_std", th.ones(obs_dim))
        self.optimizer = self.optimizer_class(self.actor.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def set_obs_stats(self, mean, std) -> None:
        self.obs_mean.copy_(th.as_tensor(mean, dtype=th.float32))
        self.obs_std.copy_(th.as_tensor(std, dtype=th.float32).clamp_min(1e-3))

    def normalize(self, obs: th.Tensor) -> th.Tensor:
        return (obs.float() - self.obs_mean) / self.obs_std

    @property
    def multipliers(self) -> th.Tensor:
        return F.softplus(self.lambda_raw)

    @property
    def temperatures(self) -> th.Tensor:
        return F.softplus(self.tau_raw)

    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self.scaler(self.actor.act(self.normalize(obs), deterministic))

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self(observation, deterministic)

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data.update(n_costs=self.n_costs, actor_arch=self.actor_arch, critic_arch=self.critic_arch,
                    init_multiplier=self.init_multiplier)
        return data
