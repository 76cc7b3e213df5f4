"""BEAR-Lag's networks: tanh-Gaussian actor, one critic ensemble (reward and cost members), VAE.

Everything the learner trains lives in this one ``BasePolicy`` module, so SB3's ``save``/``load``
round trip restores it through the policy's state dict.
"""

from __future__ import annotations

import torch as th
from torch import nn

from diam.algos.common.actors import TanhGaussianActor, TanhGaussianActorPolicy
from diam.algos.common.networks import VAE, ActionScaler, EnsembleCritic


class BEARLagPolicy(TanhGaussianActorPolicy):
    """Actor, target actor, critic ensemble (+ target), behaviour VAE and the MMD dual variable.

    The critic ensemble holds ``n_reward_critics`` reward members followed by
    ``n_cost_critics`` members per constraint (constraint i owns members
    ``n_reward_critics + i * n_cost_critics ...``), so one batched forward serves all of them.

    :param net_arch: actor hidden sizes
    :param critic_arch: hidden sizes of every critic member
    :param vae_arch: VAE encoder/decoder hidden sizes
    :param n_costs: number of constraints K
    """

    def __init__(self, observation_space, action_space, lr_schedule, net_arch: tuple[int, ...] = (256, 256),
                 critic_arch: tuple[int, ...] = (256, 256), vae_arch: tuple[int, ...] = (256, 256), n_costs: int = 1,
                 n_reward_critics: int = 2, n_cost_critics: int = 2, actor_lr: float = 1e-4, vae_lr: float = 1e-3,
                 alpha_lr: float = 1e-2, init_log_alpha: float = 0.0, **kwargs) -> None:
        super().__init__(observation_space, action_space, **kwargs)
        self.net_arch, self.critic_arch, self.vae_arch = tuple(net_arch), tuple(critic_arch), tuple(vae_arch)
        self.n_costs, self.n_reward_critics, self.n_cost_critics = int(n_costs), int(n_reward_critics), int(n_cost_critics)
        self.actor_lr, self.vae_lr, self.alpha_lr, self.init_log_alpha = actor_lr, vae_lr, alpha_lr, init_log_alpha
        obs_dim, act_dim = observation_space.shape[0], action_space.shape[0]
        self.scaler = ActionScaler(action_space.low, action_space.high)
        self.actor = TanhGaussianActor(obs_dim, act_dim, self.net_arch)
        self.actor_target = TanhGaussianActor(obs_dim, act_dim, self.net_arch)
        n_members = self.n_reward_critics + self.n_costs * self.n_cost_critics
        self.critic = EnsembleCritic(obs_dim, act_dim, n_members, self.critic_arch)
        self.critic_target = EnsembleCritic(obs_dim, act_dim, n_members, self.critic_arch)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        for p in (*self.actor_target.parameters(), *self.critic_target.parameters()):
            p.requires_grad_(False)
        self.vae = VAE(obs_dim, act_dim, hidden=self.vae_arch)
        # Dual variable of the MMD constraint (BEAR's alpha), kept as log for positivity.
        self.log_alpha = nn.Parameter(th.tensor(float(init_log_alpha)))
        opt = self.optimizer_class
        self.critic_optimizer = opt(self.critic.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)
        self.actor_optimizer = opt(self.actor.parameters(), lr=actor_lr, **self.optimizer_kwargs)
        self.vae_optimizer = opt(self.vae.parameters(), lr=vae_lr, **self.optimizer_kwargs)
        self.alpha_optimizer = opt([self.log_alpha], lr=alpha_lr, **self.optimizer_kwargs)
        self.optimizer = self.actor_optimizer

    def split(self, q: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """(n, B, 1) ensemble output -> reward (n_r, B) and cost (K, n_c, B) values."""
        q = q.squeeze(-1)
        nr = self.n_reward_critics
        return q[:nr], q[nr:].reshape(self.n_costs, self.n_cost_critics, -1)

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data.update(net_arch=self.net_arch, critic_arch=self.critic_arch, vae_arch=self.vae_arch, n_costs=self.n_costs,
                    n_reward_critics=self.n_reward_critics, n_cost_critics=self.n_cost_critics, actor_lr=self.actor_lr,
                    vae_lr=self.vae_lr, alpha_lr=self.alpha_lr, init_log_alpha=self.init_log_alpha)
        return data
