"""Actor-critic policy with one extra value output per constraint."""

from __future__ import annotations

from functools import partial

import numpy as np
import torch as th
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from diam.algos.ppo_lag.mlp_view import NUMPY, TORCH, MlpView, apply, forward, gaussian_entropy, gaussian_log_prob, mlp_view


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
    def mlp_view(self) -> MlpView | None:
        """The policy's layers (:func:`~diam.algos.ppo_lag.mlp_view.mlp_view`), or None when it is
        not a plain MLP. Read once per set of parameters: its entries are the parameters
        themselves, which SB3's ``load_state_dict`` and ``to`` update in place."""
        cached = self.__dict__.get("_mlp_view", False)
        if cached is False or (cached is not None and cached.log_std is not self.log_std):
            cached = self.__dict__["_mlp_view"] = mlp_view(self)
        return cached

    def _latents(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        features = self.extract_features(obs)
        view = self.mlp_view()
        if view is not None:
            # The layers as functions: skips the nn.Module call machinery (about 5% of a PPO
            # minibatch here); same ops, same numbers.
            return forward(view.pi, features, TORCH)[-1], forward(view.vf, features, TORCH)[-1]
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
            noise = th.zeros_like(mean) if deterministic else th.randn_like(mean)
            actions = mean + log_std.exp() * noise
            log_prob = gaussian_log_prob(noise, log_std)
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
            log_prob = gaussian_log_prob((actions - mean) * th.exp(-log_std), log_std)
            entropy = gaussian_entropy(log_std)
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


class NumpyMlpActor:
    """A numpy copy of a plain MLP :class:`PPOLagPolicy` for acting during rollouts.

    With 64-unit layers and a batch of one or two observations, each torch op costs more in
    dispatch than in arithmetic; the same forward pass in numpy takes a fraction of the time.
    It is rebuilt from the torch weights before every rollout (they only change in ``train``),
    so the maths and the weights are the policy's; only the sampling noise comes from numpy's
    global generator (seeded by SB3's ``set_random_seed``). :meth:`from_policy` returns None
    unless the policy is a plain MLP (:meth:`PPOLagPolicy.mlp_view`). It pickles (segment
    workers get one per rollout): the layers are numpy arrays and activation names.
    """

    def __init__(self, view: MlpView) -> None:
        self.view = view
        self.std = np.exp(view.log_std)

    @classmethod
    def from_policy(cls, policy: "PPOLagPolicy") -> "NumpyMlpActor | None":
        view = policy.mlp_view()
        return None if view is None else cls(view.map(_np))

    def __call__(self, obs: np.ndarray, noise: np.ndarray | None = None):
        """Sampled actions (N, A), values (N,), cost values (N, K), log-probabilities (N,).

        ``noise`` (N, A) float32 standard-normal draws; by default drawn from numpy's global
        generator (a segment worker gets its share of the main process's draws instead).
        """
        view = self.view
        x = np.asarray(obs, dtype=np.float32).reshape(len(obs), -1)
        mean = apply(view.action, forward(view.pi, x, NUMPY)[-1], NUMPY)
        latent_vf = forward(view.vf, x, NUMPY)[-1]
        values = apply(view.value, latent_vf, NUMPY).reshape(-1)
        cost_values = apply(view.cost, latent_vf, NUMPY)
        if noise is None:
            noise = np.random.standard_normal(mean.shape).astype(np.float32)
        actions = mean + self.std * noise
        return actions, values, cost_values, gaussian_log_prob(noise, view.log_std)


def _np(t: th.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy().astype(np.float32, copy=True)
