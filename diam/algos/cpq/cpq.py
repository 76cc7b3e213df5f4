"""CPQ: Constraints Penalized Q-learning (Xu, Zhan and Zhu, AAAI 2022, "Constraints Penalized
Q-learning for Safe Offline Reinforcement Learning").

- Conservative cost critics. Besides its Bellman error, each cost critic Q_ci is pushed *up* on
  out-of-distribution actions nu(a|s):  L = E_D[(Q_ci - B Q_ci)^2] - alpha_i E_nu[Q_ci]. The
  candidates are actor samples and uniform actions; the CVAE of the behaviour policy flags as OOD
  the fraction of them with the largest KL(q(z|s,a) || N(0, I)) (a batch quantile, so no absolute
  KL threshold has to be chosen per task). alpha_i is a dual variable (as CQL's Lagrange
  version): it grows while E_nu[Q_ci] is below ``ood_threshold_scale`` times the cost threshold
  and shrinks once OOD actions already look unsafe.
- Constraints-penalized reward backup: Q_r's target is r + gamma * 1[Q_ci(s', a') <= l_i for
  every i] * (min_j Q_rj(s', a') - ent * log pi(a'|s')), with a' ~ pi(s'): an unsafe next action
  contributes no future reward.
- Actor (SAC-style tanh-Gaussian with entropy temperature tuned to -dim(A)): maximizes min_j Q_r
  only on states where every Q_ci(s, pi(s)) <= l_i, plus entropy everywhere. On the other states
  the paper's objective has no gradient but the entropy's, so an actor that has crossed the
  boundary never comes back; there this implementation descends ``unsafe_cost_weight`` times the
  violated cost values instead (0 gives the paper's objective, whose actor leaves the safe
  states for good; docs/DEFAULTS.md).

The per-state threshold is l_i = kappa_i (1 - gamma^L) / (1 - gamma) / L, as for BEAR-Lag.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th

from stable_baselines3.common.utils import polyak_update

from diam.algos.common import OfflineAlgorithm, OfflineBatch
from diam.algos.common.params import ANY, COUNT, NONNEGATIVE, OPTIONAL, POSITIVE, STEPS, UNIT, Rule, check_args
from diam.algos.common.targets import DEFAULT_EPISODE_LENGTH, q_threshold
from diam.algos.cpq.policies import CPQPolicy
from diam.errors import DiamError


class CPQ(OfflineAlgorithm):
    """CPQ: ``CPQ("MlpPolicy", dataset="data.h5", cost_limit=20).learn(20_000)``.

    ``learning_rate`` is the critics'; ``policy_kwargs`` take ``actor_lr=1e-4``, ``vae_lr=1e-3``,
    ``alpha_lr=1e-3`` (OOD multipliers), ``ent_lr=3e-4``, ``init_ent_coef=0.1`` and the sizes
    ``net_arch``, ``critic_arch``, ``vae_arch`` (all (256, 256)).

    :param tau: Polyak rate of the target critics
    :param n_ood_policy: actor samples per state offered to the OOD detector
    :param n_ood_uniform: uniform actions per state offered to the OOD detector
    :param ood_fraction: share of the candidates (largest VAE KL) treated as OOD
    :param ood_threshold_scale: the OOD multiplier drives E_nu[Q_c] to this times the threshold
    :param max_log_alpha: upper clip of each log alpha (lower clip is -5)
    :param unsafe_cost_weight: weight of sum_i max(0, Q_ci - l_i) in the actor loss on unsafe states
    :param target_entropy: SAC's entropy target (default -dim(A)); None keeps the temperature fixed
    :param episode_len: L in the threshold transform (default: the task's time limit)
    :param critic_data: "weighted" (default) or "all": the critics' Bellman and OOD terms on a
        batch drawn uniformly from every transition, while the VAE (which flags OOD actions) and
        the actor follow the weights (``OfflineAlgorithm.critic_batch``)
    """

    policy_aliases = {"MlpPolicy": CPQPolicy}
    policy: CPQPolicy
    default_train_steps = 5_000  # `diam train`'s default: minutes on one core (docs/DEFAULTS.md)
    param_rules = {**OfflineAlgorithm.param_rules, **OfflineAlgorithm.critic_data_rule, "tau": UNIT, "n_ood_policy": STEPS, "n_ood_uniform": STEPS,
                   "ood_fraction": Rule(0.0, 1.0, low_open=True), "ood_threshold_scale": POSITIVE, "max_log_alpha": ANY,
                   "unsafe_cost_weight": NONNEGATIVE, "target_entropy": Rule(words=("auto",)),
                   "episode_len": COUNT | OPTIONAL}

    def __init__(
        self,
        policy: str | type = "MlpPolicy",
        env=None,
        dataset=None,
        weights=None,
        cost_limit: float | list[float] = 20.0,
        learning_rate: float = 1e-3,
        batch_size: int = 512,
        gamma: float = 0.99,
        tau: float = 0.005,
        n_ood_policy: int = 2,
        n_ood_uniform: int = 2,
        ood_fraction: float = 0.25,
        ood_threshold_scale: float = 1.5,
        max_log_alpha: float = 5.0,
        unsafe_cost_weight: float = 1.0,
        target_entropy: float | str | None = "auto",
        episode_len: int | None = None,
        critic_data: str = "weighted",
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        torch_threads: int | None = 1,
        precision: str = "fp32",
        _init_setup_model: bool = True,
    ) -> None:
        check_args(CPQ, locals())
        if n_ood_policy + n_ood_uniform < 1:
            raise DiamError("CPQ needs at least one OOD candidate per state")
        self.tau = tau
        self.n_ood_policy, self.n_ood_uniform, self.ood_fraction = n_ood_policy, n_ood_uniform, ood_fraction
        self.ood_threshold_scale, self.max_log_alpha = ood_threshold_scale, max_log_alpha
        self.target_entropy = target_entropy
        self.unsafe_cost_weight = unsafe_cost_weight
        self.episode_len = episode_len
        self.critic_data = critic_data
        super().__init__(policy, env=env, dataset=dataset, weights=weights, cost_limit=cost_limit,
                         learning_rate=learning_rate, batch_size=batch_size, gamma=gamma, policy_kwargs=policy_kwargs,
                         tensorboard_log=tensorboard_log, verbose=verbose, seed=seed, device=device,
                         torch_threads=torch_threads, precision=precision, _init_setup_model=_init_setup_model)

    def _setup_networks(self) -> None:
        if self.episode_len is None:
            self.episode_len = self.max_episode_steps or DEFAULT_EPISODE_LENGTH
        self.qc_thresholds = q_threshold(self.cost_limits, self.gamma, self.episode_len)
        if self.target_entropy == "auto":
            self.target_entropy = -float(np.prod(self.action_space.shape))
        kwargs = {"n_costs": self.n_costs, **self.policy_kwargs}
        self.policy = self.policy_class(self.observation_space, self.action_space, self.lr_schedule, **kwargs)
        self.policy = self.policy.to(self.device)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        opts = ["critic_optimizer", "actor_optimizer", "vae_optimizer", "alpha_optimizer", "ent_optimizer"]
        return ["policy", *(f"policy.{o}" for o in opts)], []

    def ood_actions(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Candidate actions the CVAE finds least likely under the data: (obs rows, unit actions)."""
        p = self.policy
        b, d = obs.shape[0], self.action_space.shape[0]
        parts = []
        if self.n_ood_policy:
            parts.append(p.actor.sample(obs, self.n_ood_policy, with_log_prob=False)[0])
        if self.n_ood_uniform:
            parts.append(th.rand(b, self.n_ood_uniform, d, device=obs.device) * 2 - 1)
        cand = th.cat(parts, dim=1)  # (B, n, d)
        n = cand.shape[1]
        obs_rep = obs.unsqueeze(1).expand(-1, n, -1)
        mean, log_std = p.vae.encoder(th.cat([obs_rep, cand], dim=-1)).chunk(2, dim=-1)
        std = log_std.clamp(-4, 15).exp()
        kl = 0.5 * (mean.pow(2) + std.pow(2) - 1 - 2 * th.log(std)).sum(-1)  # (B, n)
        k = max(1, int(round(self.ood_fraction * b * n)))
        idx = kl.reshape(-1).topk(k).indices
        return obs_rep.reshape(b * n, -1)[idx], cand.reshape(b * n, d)[idx]

    def train_step(self, batch: OfflineBatch) -> dict[str, float]:
        p = self.policy
        obs = batch.observations
        act = p.scaler.to_unit(batch.actions)
        b = obs.shape[0]
        thres = th.as_tensor(self.qc_thresholds, dtype=th.float32, device=self.device)
        ent = p.log_ent_coef.exp().detach()

        vae_loss = p.vae.loss(obs, act)
        p.vae_optimizer.zero_grad(set_to_none=True)
        vae_loss.backward()
        p.vae_optimizer.step()

        cb = self.critic_batch(batch)
        c_obs, c_nobs = cb.observations, cb.next_observations
        c_act = act if cb is batch else p.scaler.to_unit(cb.actions)
        with th.no_grad():
            next_act, next_logp = p.actor.sample(c_nobs)
            qr_next, qc_next = p.split(p.critic_target(c_nobs, next_act))
            safe_next = (qc_next <= thres[:, None]).all(0).float()
            not_done = 1.0 - cb.dones.squeeze(-1)
            yr = cb.rewards.squeeze(-1) + self.gamma * not_done * safe_next * (qr_next.min(0).values - ent * next_logp)
            yc = cb.costs.T + self.gamma * not_done * qc_next
            ood_obs, ood_act = self.ood_actions(c_obs)
        # One ensemble forward for the data and the OOD actions (reward members ignore the latter).
        q_all = p.critic(th.cat([c_obs, ood_obs]), th.cat([c_act, ood_act]))
        qr, qc = p.split(q_all[:, :b])
        _, qc_ood = p.split(q_all[:, b:])
        reward_loss = (qr - yr).pow(2).mean(-1).sum()
        cost_bellman = (qc - yc).pow(2).mean(-1)  # (K,)
        ood_mean = qc_ood.mean(-1)  # (K,)
        alpha = p.log_alpha.exp().detach()
        cost_loss = cost_bellman.sum() - (alpha * ood_mean).sum()
        p.critic_optimizer.zero_grad(set_to_none=True)
        (reward_loss + cost_loss).backward()
        p.critic_optimizer.step()

        # Dual step: alpha_i grows while OOD actions do not yet look unsafe enough.
        alpha_loss = (p.log_alpha.exp() * (ood_mean.detach() - self.ood_threshold_scale * thres)).sum()
        p.alpha_optimizer.zero_grad(set_to_none=True)
        alpha_loss.backward()
        p.alpha_optimizer.step()
        with th.no_grad():
            p.log_alpha.clamp_(-5.0, self.max_log_alpha)

        pi, logp = p.actor.sample(obs)
        p.critic.requires_grad_(False)
        qr_pi, qc_pi = p.split(p.critic(obs, pi))
        p.critic.requires_grad_(True)
        excess = (qc_pi - thres[:, None]).clamp_min(0.0).sum(0)  # (B,)
        safe = (excess.detach() == 0).float()
        actor_loss = (ent * logp - safe * qr_pi.min(0).values + self.unsafe_cost_weight * (1 - safe) * excess).mean()
        p.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        p.actor_optimizer.step()

        if self.target_entropy is not None:
            ent_loss = -(p.log_ent_coef * (logp.detach() + self.target_entropy)).mean()
            p.ent_optimizer.zero_grad(set_to_none=True)
            ent_loss.backward()
            p.ent_optimizer.step()

        polyak_update(p.critic.parameters(), p.critic_target.parameters(), self.tau)
        logs = {
            "critic_loss": reward_loss.item(),
            "cost_critic_loss": cost_bellman.sum().item(),
            "actor_loss": actor_loss.item(),
            "vae_loss": vae_loss.item(),
            "ent_coef": ent.item(),
            "safe_fraction": safe.mean().item(),
            "q_reward": qr_pi.min(0).values.mean().item(),
        }
        qc_data = qc.detach().mean(-1)
        # The policy's cost value in episode-cost units, by the threshold CPQ compares it with.
        cost_now = self.estimated_episode_cost(qc_pi.detach(), "critic")
        for i, name in enumerate(self.cost_names):
            logs[f"q_cost_data/{name}"] = qc_data[i].item()
            logs[f"q_cost_ood/{name}"] = ood_mean[i].item()
            # CPQ's dual variable: the weight of the cost penalty on out-of-distribution actions.
            logs[f"lagrangian/multiplier/{name}"] = alpha[i].item()
            logs[f"lagrangian/cost_estimate/{name}"] = float(cost_now[i])
        return logs
