"""Actor-critic policy with one extra value output per constraint."""

from __future__ import annotations

import math
from functools import partial

import torch as th
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


class PPOLagPolicy(ActorCriticPolicy):
    """SB3's ``MlpPolicy`` plus a cost value head ``cost_value_net`` with ``n_costs`` outputs.

    The cost head reads the critic's latent features (the value trunk is shared by the reward
    and cost critics): one extra small linear layer per step keeps collection as fast as plain
    PPO. Diagonal-Gaussian actions take a fused path that skips building a
    ``torch.distributions.Normal`` (argument validation dominated the per-step cost).
    """

    def __init__(self, *args, n_costs: int = 1, **kwargs) -> None:
        self.n_costs = int(n_costs)
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data["n_costs"] = self.n_costs
        return data

    def _build(self, lr_schedule) -> None:
        # Built before super()._build so the optimizer it creates covers the cost head too.
        latent_dim_vf = self._latent_dim_vf()
        self.cost_value_net = nn.Linear(latent_dim_vf, self.n_costs)
        super()._build(lr_schedule)
        if self.ortho_init:
            self.cost_value_net.apply(partial(self.init_weights, gain=1.0))

    def _latent_dim_vf(self) -> int:
        self._build_mlp_extractor()
        return self.mlp_extractor.latent_dim_vf

    # -- fused passes -------------------------------------------------------------------
    def _latents(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        features = self.extract_features(obs)
        if self.share_features_extractor:
            return self.mlp_extractor(features)
        pi_features, vf_features = features
        return self.mlp_extractor.forward_actor(pi_features), self.mlp_extractor.forward_critic(vf_features)

    def _gaussian(self) -> bool:
        return isinstance(self.action_dist, DiagGaussianDistribution)

    def forward_with_costs(self, obs: th.Tensor, deterministic: bool = False):
        """Actions, values (N, 1), cost values (N, K) and log-probabilities, in one pass."""
        latent_pi, latent_vf = self._latents(obs)
        values = self.value_net(latent_vf)
        cost_values = self.cost_value_net(latent_vf)
        if self._gaussian():
            mean = self.action_net(latent_pi)
            log_std = self.log_std.expand_as(mean)
            if deterministic:
                actions = mean
                log_prob = (-log_std - _LOG_SQRT_2PI).sum(dim=1)
            else:
                noise = th.randn_like(mean)
                actions = mean + log_std.exp() * noise
                log_prob = (-0.5 * noise.pow(2) - log_std - _LOG_SQRT_2PI).sum(dim=1)
        else:
            distribution = self._get_action_dist_from_latent(latent_pi)
            actions = distribution.get_actions(deterministic=deterministic)
            log_prob = distribution.log_prob(actions)
        actions = actions.reshape((-1, *self.action_space.shape))  # type: ignore[misc]
        return actions, values, cost_values, log_prob

    def evaluate_actions_with_costs(self, obs: th.Tensor, actions: th.Tensor):
        """Values (N, 1), cost values (N, K), log-probabilities and entropy of ``actions``."""
        latent_pi, latent_vf = self._latents(obs)
        values = self.value_net(latent_vf)
        cost_values = self.cost_value_net(latent_vf)
        if self._gaussian():
            mean = self.action_net(latent_pi)
            log_std = self.log_std.expand_as(mean)
            z = (actions - mean) * th.exp(-log_std)
            log_prob = (-0.5 * z.pow(2) - log_std - _LOG_SQRT_2PI).sum(dim=1)
            entropy = (0.5 + _LOG_SQRT_2PI + log_std).sum(dim=1)
        else:
            distribution = self._get_action_dist_from_latent(latent_pi)
            log_prob = distribution.log_prob(actions)
            entropy = distribution.entropy()
        return values, cost_values, log_prob, entropy

    def predict_values_with_costs(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        features = super(ActorCriticPolicy, self).extract_features(obs, self.vf_features_extractor)
        latent_vf = self.mlp_extractor.forward_critic(features)
        return self.value_net(latent_vf), self.cost_value_net(latent_vf)

    def predict_cost_values(self, obs: th.Tensor) -> th.Tensor:
        return self.predict_values_with_costs(obs)[1]


MlpPolicy = PPOLagPolicy
