"""Actor-critic policy with one extra value output per constraint."""

from __future__ import annotations

import math
from functools import partial

import numpy as np
import torch as th
from gymnasium import spaces as gym_spaces
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn
from torch.nn import functional as F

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
    def _plain_mlp(self):
        """(policy layers, value layers) as (Linear, activation) pairs when both trunks are
        plain Linear/Tanh/ReLU stacks, else None. Calling the functions directly skips the
        nn.Module call machinery (about 5% of a PPO minibatch here); same ops, same numbers."""
        if not hasattr(self, "_plain_layers"):
            acts = {nn.Tanh: th.tanh, nn.ReLU: th.relu}
            out = []
            for net in (self.mlp_extractor.policy_net, self.mlp_extractor.value_net):
                mods = list(net) if isinstance(net, nn.Sequential) else None
                if mods is None or len(mods) % 2 or not all(
                    isinstance(lin, nn.Linear) and type(act) in acts for lin, act in zip(mods[::2], mods[1::2])
                ):
                    out = None
                    break
                out.append([(lin, acts[type(act)]) for lin, act in zip(mods[::2], mods[1::2])])
            self._plain_layers = tuple(out) if out is not None else None
        return self._plain_layers

    def _latents(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        features = self.extract_features(obs)
        if self.share_features_extractor:
            plain = self._plain_mlp()
            if plain is None:
                return self.mlp_extractor(features)
            h = v = features
            for lin, act in plain[0]:
                h = act(F.linear(h, lin.weight, lin.bias))
            for lin, act in plain[1]:
                v = act(F.linear(v, lin.weight, lin.bias))
            return h, v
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


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0)


def is_plain_gaussian_mlp(policy) -> bool:
    """A diagonal-Gaussian policy on flat observations with no gSDE or squashing: what the numpy
    actor and the hand-written update (fast_update.py) both handle."""
    from stable_baselines3.common.torch_layers import FlattenExtractor

    return (
        isinstance(policy.action_dist, DiagGaussianDistribution)
        and not policy.use_sde
        and not policy.squash_output
        and policy.share_features_extractor
        and isinstance(policy.features_extractor, FlattenExtractor)
    )


class NumpyMlpActor:
    """A numpy copy of a plain MLP :class:`PPOLagPolicy` for acting during rollouts.

    With 64-unit layers and a batch of one or two observations, each torch op costs more in
    dispatch than in arithmetic; the same forward pass in numpy takes a fraction of the time.
    It is rebuilt from the torch weights before every rollout (they only change in ``train``),
    so the maths and the weights are the policy's; only the sampling noise comes from numpy's
    global generator (seeded by SB3's ``set_random_seed``). :meth:`from_policy` returns None
    for anything but flattened Box observations, MLP extractors and diagonal-Gaussian actions.
    """

    _ACTS = {nn.Tanh: np.tanh, nn.ReLU: _relu}  # module-level functions: the actor pickles

    def __init__(self, pi_layers, vf_layers, action, value, cost, log_std) -> None:
        self.pi_layers, self.vf_layers = pi_layers, vf_layers
        self.action_w, self.action_b = action
        self.value_w, self.value_b = value
        self.cost_w, self.cost_b = cost
        self.log_std = log_std
        self.std = np.exp(log_std)
        self.log_prob_const = float(-(log_std.sum() + log_std.size * _LOG_SQRT_2PI))

    @classmethod
    def from_policy(cls, policy: "PPOLagPolicy") -> "NumpyMlpActor | None":
        if not (
            is_plain_gaussian_mlp(policy)
            and policy.normalize_images is not None
            and isinstance(policy.observation_space, gym_spaces.Box)
            and len(policy.observation_space.shape) == 1  # images would need SB3's /255 scaling
        ):
            return None
        layers = []
        for net in (policy.mlp_extractor.policy_net, policy.mlp_extractor.value_net):
            out = []
            mods = list(net)
            i = 0
            while i < len(mods):
                lin = mods[i]
                act = mods[i + 1] if i + 1 < len(mods) else None
                if not isinstance(lin, nn.Linear) or type(act) not in cls._ACTS:
                    return None
                out.append((_np(lin.weight).T.copy(), _np(lin.bias), cls._ACTS[type(act)]))
                i += 2
            layers.append(out)

        def lin(m):
            return _np(m.weight).T.copy(), _np(m.bias)

        return cls(layers[0], layers[1], lin(policy.action_net), lin(policy.value_net), lin(policy.cost_value_net), _np(policy.log_std))

    def __call__(self, obs: np.ndarray, noise: np.ndarray | None = None):
        """Sampled actions (N, A), values (N,), cost values (N, K), log-probabilities (N,).

        ``noise`` (N, A) float32 standard-normal draws; by default drawn from numpy's global
        generator (a segment worker gets its share of the main process's draws instead).
        """
        x = np.asarray(obs, dtype=np.float32).reshape(len(obs), -1)
        h = x
        for w, b, act in self.pi_layers:
            h = act(h @ w + b)
        mean = h @ self.action_w + self.action_b
        v = x
        for w, b, act in self.vf_layers:
            v = act(v @ w + b)
        values = (v @ self.value_w + self.value_b).reshape(-1)
        cost_values = v @ self.cost_w + self.cost_b
        if noise is None:
            noise = np.random.standard_normal(mean.shape).astype(np.float32)
        actions = mean + self.std * noise
        log_prob = self.log_prob_const - 0.5 * np.square(noise).sum(axis=1)
        return actions, values, cost_values, log_prob


def _np(t: th.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy().astype(np.float32, copy=True)
