"""The tanh-Gaussian actor BEAR-Lag, CPQ and COptiDICE share, and the policy that acts with it.

pi(a|s) = tanh(N(mu(s), sigma(s)^2)) on unit actions in [-1, 1]^d (Haarnoja et al. 2018): one MLP
outputs the mean and the log standard deviation (clamped) of the Gaussian before the squashing.
"""

from __future__ import annotations

import math

import torch as th
import torch.nn.functional as F
from stable_baselines3.common.policies import BasePolicy
from torch import nn

from diam.algos.common.networks import mlp

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
# Dataset actions on the box edge would give atanh = inf; log_prob keeps them inside.
ACTION_EDGE = 1.0 - 1e-3


class TanhGaussianActor(nn.Module):
    """Reparameterized samples with their log-probabilities (BEAR-Lag, CPQ), the log-likelihood of
    given actions (COptiDICE's weighted maximum likelihood) and the deterministic tanh mean."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...] = (256, 256)) -> None:
        super().__init__()
        self.act_dim = act_dim
        self.net = mlp(obs_dim, 2 * act_dim, hidden)

    def distribution(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The Gaussian's mean and clamped log standard deviation before the tanh."""
        mean, log_std = self.net(obs).chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    forward = distribution

    def deterministic(self, obs: th.Tensor) -> th.Tensor:
        return th.tanh(self.distribution(obs)[0])

    def act(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        mean, log_std = self.distribution(obs)
        if deterministic:
            return th.tanh(mean)
        return th.tanh(mean + log_std.exp() * th.randn_like(mean))

    def log_prob(self, obs: th.Tensor, unit_actions: th.Tensor) -> th.Tensor:
        """log pi(a|s) of given unit actions, summed over action dimensions, (B,)."""
        mean, log_std = self.distribution(obs)
        a = unit_actions.clamp(-ACTION_EDGE, ACTION_EDGE)
        u = th.atanh(a)
        normal = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        # change of variables a = tanh(u): log |da/du| = log(1 - a^2)
        return (normal - th.log1p(-a.pow(2))).sum(-1)

    def sample(self, obs: th.Tensor, n: int | None = None, with_log_prob: bool = True):
        """Reparameterized unit actions and their log-probabilities.

        ``n`` draws per state give shape (B, n, d) (log-prob (B, n)); without ``n``: (B, d), (B,).
        """
        mean, log_std = self.distribution(obs)
        if n is not None:
            mean, log_std = mean.unsqueeze(1), log_std.unsqueeze(1)
            shape = (*mean.shape[:1], n, mean.shape[-1])
        else:
            shape = mean.shape
        std = log_std.exp()
        noise = th.randn(shape, device=obs.device)
        pre_tanh = mean + std * noise
        action = th.tanh(pre_tanh)
        if not with_log_prob:
            return action, None
        # Gaussian log-density minus the tanh Jacobian, log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)).
        log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - (2 * (math.log(2) - pre_tanh - F.softplus(-2 * pre_tanh))).sum(-1)
        return action, log_prob


class TanhGaussianActorPolicy(BasePolicy):
    """Acts with ``self.actor`` (a TanhGaussianActor) scaled by ``self.scaler``: the tanh mean when
    deterministic, a sample otherwise. Shared by BEAR-Lag and CPQ. Adam defaults to its fused
    kernel (one kernel per optimizer step instead of several per parameter: CPU overhead)."""

    def __init__(self, observation_space, action_space, **kwargs) -> None:
        if kwargs.get("optimizer_class", th.optim.Adam) is th.optim.Adam and not kwargs.get("optimizer_kwargs"):
            kwargs["optimizer_kwargs"] = {"fused": True}
        super().__init__(observation_space, action_space, **kwargs)

    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic)

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:
        obs = observation.float()  # VecEnvs may hand over float64
        unit = self.actor.deterministic(obs) if deterministic else self.actor.sample(obs, with_log_prob=False)[0]
        return self.scaler(unit)
