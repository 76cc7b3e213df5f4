"""CPQ's networks: tanh-Gaussian actor, one critic ensemble (2 reward + 1 cost member per
constraint) with its target, the behaviour CVAE that flags out-of-distribution actions, and the
learned coefficients (OOD penalty per constraint, entropy temperature)."""

from __future__ import annotations

import torch as th
from torch import nn

from diam.algos.common.actors import TanhGaussianActor, TanhGaussianActorPolicy
from diam.algos.common.networks import VAE, ActionScaler, EnsembleCritic


class CPQPolicy(TanhGaussianActorPolicy):
    """Members ``0 .. n_reward_critics-1`` of ``critic`` are reward critics, member
    ``n_reward_critics + i`` the conservative cost critic of constraint i.

    :param net_arch: actor hidden sizes
    :param critic_arch: hidden sizes of every critic member
    :param vae_arch: VAE encoder/decoder hidden sizes
    :param n_costs: number of constraints K
    :param init_ent_coef: starting entropy temperature
    """

    def __init__(self, observation_space, action_space, lr_schedule, net_arch: tuple[int, ...] = (256, 256),
                 critic_arch: tuple[int, ...] = (256, 256), vae_arch: tuple[int, ...] = (256, 256), n_costs: int = 1,
                 n_reward_critics: int = 2, actor_lr: float = 1e-4, vae_lr: float = 1e-3, alpha_lr: float = 1e-3,
                 ent_lr: float = 3e-4, init_ent_coef: float = 0.1, **kwargs) -> None:
        super().__init__(observation_space, action_space, **kwargs)
        self.net_arch, self.critic_arch, self.vae_arch = tuple(net_arch), tuple(critic_arch), tuple(vae_arch)
        self.n_costs, self.n_reward_critics = int(n_costs), int(n_reward_critics)
        self.actor_lr, self.vae_lr, self.alpha_lr, self.ent_lr = actor_lr, vae_lr, alpha_lr, ent_lr
        self.init_ent_coef = init_ent_coef
        obs_dim, act_dim = observation_space.shape[0], action_space.shape[0]
        self.scaler = ActionScaler(action_space.low, action_space.high)
        self.actor = TanhGaussianActor(obs_dim, act_dim, self.net_arch)
        n_members = self.n_reward_critics + self.n_costs
        self.critic = EnsembleCritic(obs_dim, act_dim, n_members, self.critic_arch)
        self.critic_target = EnsembleCritic(obs_dim, act_dim, n_members, self.critic_arch)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.vae = VAE(obs_dim, act_dim, hidden=self.vae_arch)
        # OOD-penalty multiplier per constraint (CQL-style dual) and SAC's entropy temperature.
        self.log_alpha = nn.Parameter(th.zeros(self.n_costs))
        self.log_ent_coef = nn.Parameter(th.tensor(float(init_ent_coef)).log())
        opt = self.optimizer_class
        self.critic_optimizer = opt(self.critic.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)
        self.actor_optimizer = opt(self.actor.parameters(), lr=actor_lr, **self.optimizer_kwargs)
        self.vae_optimizer = opt(self.vae.parameters(), lr=vae_lr, **self.optimizer_kwargs)
        self.alpha_optimizer = opt([self.log_alpha], lr=alpha_lr, **self.optimizer_kwargs)
        self.ent_optimizer = opt([self.log_ent_coef], lr=ent_lr, **self.optimizer_kwargs)
        self.optimizer = self.actor_optimizer

    def split(self, q: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """(n, B, 1) ensemble output -> reward (n_r, B) and cost (K, B) values."""
        q = q.squeeze(-1)
        return q[: self.n_reward_critics], q[self.n_reward_critics :]

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data.update(net_arch=self.net_arch, critic_arch=self.critic_arch, vae_arch=self.vae_arch, n_costs=self.n_costs,
                    n_reward_critics=self.n_reward_critics, actor_lr=self.actor_lr, vae_lr=self.vae_lr,
                    alpha_lr=self.alpha_lr, ent_lr=self.ent_lr, init_ent_coef=self.init_ent_coef)
        return data
