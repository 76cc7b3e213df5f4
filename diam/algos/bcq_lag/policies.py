"""BCQ-Lag's networks, all in one SB3 policy module so ``save``/``load`` carry every one of them.

Everything works on actions scaled to [-1, 1] (the VAE decoder's tanh range); the scaler maps the
chosen action back onto the env's box at the very end.
"""

from __future__ import annotations

import copy

import torch as th
from stable_baselines3.common.policies import BasePolicy
from torch import nn

from diam.algos.common.networks import VAE, ActionScaler, EnsembleCritic, mlp

PREDICT_SCORINGS = ("fixed", "as-trained")


class PerturbationActor(nn.Module):
    """xi_phi(s, a): nudges a VAE sample by at most ``phi`` (in unit action space), BCQ eq. 11."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], phi: float) -> None:
        super().__init__()
        self.phi = float(phi)
        self.net = mlp(obs_dim + act_dim, act_dim, hidden, squash_output=True)

    def forward(self, obs: th.Tensor, unit_actions: th.Tensor) -> th.Tensor:
        if self.phi == 0.0:  # no nudge: the proposals as they are, without the network's forward
            return unit_actions.clamp(-1.0, 1.0)
        nudge = self.phi * self.net(th.cat([obs, unit_actions], dim=-1))
        return (unit_actions + nudge).clamp(-1.0, 1.0)


class BCQLagPolicy(BasePolicy):
    """VAE behaviour model, perturbation actor, and one critic ensemble for rewards and costs.

    The ensemble holds ``n_reward_critics`` reward heads followed by ``n_cost_critics`` heads per
    constraint (members ``[n_r + i * n_c, n_r + (i + 1) * n_c)`` belong to constraint ``i``), so a
    single batched forward gives every target. ``multipliers`` is a buffer: the Lagrange
    multipliers travel with the weights and steer action selection at test time.

    ``predict_scoring`` says how prediction picks among its candidates. "fixed" (default): the
    same ``n_eval_candidates`` latent codes at every state (the VAE's mode and draws from
    ``candidate_seed``), decoded, perturbed and scored by the online critics, the worst head of
    each (min reward, max cost). "as-trained": as training's targets and cost estimate score
    them (``candidate_values``): fresh latent draws per state (from a generator seeded with
    ``candidate_seed`` when the policy is built or loaded), the target actor and critics, and
    the soft clipped mix ``lmbda`` / ``pessimistic_cost_mix`` over the heads, so the policy the
    multipliers control is the one executed.
    """

    def __init__(
        self,
        observation_space,
        action_space,
        lr_schedule,
        n_costs: int = 1,
        net_arch: tuple[int, ...] = (256, 256),
        critic_arch: tuple[int, ...] = (256, 256),
        vae_arch: tuple[int, ...] = (256, 256),
        latent_dim: int | None = None,
        phi: float = 0.05,
        n_reward_critics: int = 2,
        n_cost_critics: int = 2,
        n_eval_candidates: int = 10,
        candidate_seed: int = 0,
        lmbda: float = 0.75,
        pessimistic_cost_mix: bool = True,
        predict_scoring: str = "fixed",
        cost_gate: float | None = None,
        **kwargs,
    ) -> None:
        super().__init__(observation_space, action_space, **kwargs)
        obs_dim = observation_space.shape[0]
        act_dim = action_space.shape[0]
        self.n_costs = int(n_costs)
        self.net_arch, self.critic_arch, self.vae_arch = tuple(net_arch), tuple(critic_arch), tuple(vae_arch)
        self.latent_dim = int(latent_dim or 2 * act_dim)
        self.phi = float(phi)
        self.n_reward_critics, self.n_cost_critics = int(n_reward_critics), int(n_cost_critics)
        self.n_eval_candidates = int(n_eval_candidates)
        self.candidate_seed = int(candidate_seed)
        self.lmbda, self.pessimistic_cost_mix = float(lmbda), bool(pessimistic_cost_mix)
        self.set_predict_scoring(predict_scoring)
        self.set_cost_gate(cost_gate)

        self.vae = VAE(obs_dim, act_dim, self.latent_dim, self.vae_arch)
        self.actor = PerturbationActor(obs_dim, act_dim, self.net_arch, self.phi)
        self.critic = EnsembleCritic(obs_dim, act_dim, self.n_reward_critics + self.n_costs * self.n_cost_critics, self.critic_arch)
        self.actor_target = copy.deepcopy(self.actor)
        self.critic_target = copy.deepcopy(self.critic)
        for p in (*self.actor_target.parameters(), *self.critic_target.parameters()):
            p.requires_grad_(False)
        self.scaler = ActionScaler(action_space.low, action_space.high)
        self.register_buffer("multipliers", th.zeros(self.n_costs))
        self.register_buffer("eval_latents", th.zeros(1, self.latent_dim))
        self.set_eval_candidates(self.n_eval_candidates)

        lr = lr_schedule(1)
        self.optimizer = self.optimizer_class(self.actor.parameters(), lr=lr, **self.optimizer_kwargs)
        self.critic_optimizer = self.optimizer_class(self.critic.parameters(), lr=lr, **self.optimizer_kwargs)
        self.vae_optimizer = self.optimizer_class(self.vae.parameters(), lr=lr, **self.optimizer_kwargs)

    def set_eval_candidates(self, n: int) -> None:
        """Deterministic prediction picks among ``n`` fixed latent candidates: the VAE's mode
        (z = 0) plus draws inside the decoder's clipped latent box, from ``candidate_seed`` (so
        prediction is reproducible, and equal after load)."""
        self.n_eval_candidates = int(n)
        gen = th.Generator().manual_seed(self.candidate_seed)
        z = th.randn(max(self.n_eval_candidates, 1), self.latent_dim, generator=gen).clamp(-self.vae.max_latent, self.vae.max_latent)
        z[0] = 0.0
        self.eval_latents = z.to(self.multipliers.device)

    def set_perturbation(self, phi: float) -> None:
        """Bound the actor's nudge of each VAE proposal at ``phi`` (unit actions), online and
        target actor alike: the nudge's direction is what the actor learned, its size scales."""
        self.phi = self.actor.phi = self.actor_target.phi = float(phi)

    def set_predict_scoring(self, scoring: str) -> None:
        """Choose how ``predict`` scores its candidates ("fixed" or "as-trained", see the class);
        "as-trained" restarts its latent draws from ``candidate_seed``."""
        if scoring not in PREDICT_SCORINGS:
            from diam.errors import DiamError

            raise DiamError(f"predict_scoring must be one of {', '.join(PREDICT_SCORINGS)}, not {scoring!r}")
        self.predict_scoring = scoring
        self._predict_generator = th.Generator().manual_seed(self.candidate_seed)

    def set_cost_gate(self, gate: float | None) -> None:
        """Admit at predict only the candidates whose cost value, every constraint's, exceeds the
        VAE mode's (the behaviour's most likely action, nudged like the rest) by at most ``gate``
        (in the cost critics' units; None: no gate). The mode always passes, so a state always has
        an action; among those admitted the Lagrangian picks as before."""
        if gate is not None and not gate >= 0:
            from diam.errors import DiamError

            raise DiamError(f"cost_gate must be >= 0 (or None for no gate), not {gate!r}")
        self.cost_gate = None if gate is None else float(gate)

    def _gated(self, score: th.Tensor, obs: th.Tensor, cost: th.Tensor, as_trained: bool) -> th.Tensor:
        """``score`` (B, m) with the candidates the cost gate refuses at -inf; ``cost`` (K, B, m)
        the candidates' cost values as the score read them, the mode's read the same way."""
        if self.cost_gate is None:
            return score
        z0 = th.zeros(obs.shape[0], self.latent_dim, device=obs.device)
        if as_trained:
            mode_c = self.candidate_values(obs, z0)[2]
        else:
            mode_c = self.split_q(self.critic(obs, self.actor(obs, self.vae.decode(obs, z0))))[1].max(1).values
        over = (cost - mode_c[:, :, None] > self.cost_gate).any(0)  # (B, m)
        return score.masked_fill(over, float("-inf"))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # A saved model keeps its own candidate count (models saved before predict followed
        # n_action_samples picked among 10).
        saved = state_dict.get(prefix + "eval_latents")
        if isinstance(saved, th.Tensor) and saved.dim() == 2 and saved.shape[0] != self.eval_latents.shape[0]:
            self.eval_latents = th.empty_like(saved, device=self.eval_latents.device)
            self.n_eval_candidates = saved.shape[0]
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # ------------------------------------------------------------- helpers
    def split_q(self, q: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """(n, B, 1) ensemble output -> reward heads (n_r, B) and cost heads (K, n_c, B)."""
        q = q.squeeze(-1)
        reward = q[: self.n_reward_critics]
        cost = q[self.n_reward_critics :].reshape(self.n_costs, self.n_cost_critics, -1)
        return reward, cost

    def mix(self, q: th.Tensor, pessimistic_cost: bool = False) -> th.Tensor:
        """Soft clipped double Q over the member axis 0: lmbda * min + (1 - lmbda) * max; for a
        cost, pessimism is the max, so ``pessimistic_cost`` swaps the two weights."""
        low, high = q.min(0).values, q.max(0).values
        if pessimistic_cost:
            low, high = high, low
        return self.lmbda * low + (1 - self.lmbda) * high

    def candidate_values(self, obs: th.Tensor, z: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """The target networks' view of one candidate per row of ``obs`` (N, obs_dim): the
        perturbed decoded action (N, act_dim) of latent ``z`` (fresh draws when None), its mixed
        reward value (N,), mixed cost values (K, N) and every cost head's value (K, H, N)."""
        actions = self.actor_target(obs, self.vae.decode(obs, z))
        q_r, q_c = self.split_q(self.critic_target(obs, actions))
        mixed_c = th.stack([self.mix(q, self.pessimistic_cost_mix) for q in q_c])
        return actions, self.mix(q_r), mixed_c, q_c

    def lagrangian_value(self, q: th.Tensor) -> th.Tensor:
        """Q_r - sum_i lambda_i Q_c_i (pessimistic heads: min reward, max cost), shape (B,)."""
        reward, cost = self.split_q(q)
        return reward.min(0).values - (self.multipliers[:, None] * cost.max(1).values).sum(0)

    # ------------------------------------------------------------- acting
    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic)

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:
        """BCQ's action selection: decode candidates, perturb them, keep the best by Q_r - lambda.Q_c."""
        obs = observation.float()
        b, m = obs.shape[0], self.n_eval_candidates
        if m <= 1:
            z = self.eval_latents[:1].expand(b, -1) if deterministic else None
            return self.scaler(self.actor(obs, self.vae.decode(obs, z)))
        rep = obs.repeat_interleave(m, 0)
        if self.predict_scoring == "as-trained":
            z = th.randn(b * m, self.latent_dim, generator=self._predict_generator).clamp(-self.vae.max_latent, self.vae.max_latent)
            actions, value_r, value_c, _ = self.candidate_values(rep, z.to(obs.device))
            score = (value_r - (self.multipliers[:, None] * value_c).sum(0)).view(b, m)
            score = self._gated(score, obs, value_c.view(self.n_costs, b, m), as_trained=True)
            return self.scaler(actions.view(b, m, -1)[th.arange(b, device=obs.device), score.argmax(1)])
        if deterministic:
            z = self.eval_latents.repeat(b, 1)
        else:
            z = th.randn(b * m, self.latent_dim, device=obs.device).clamp(-self.vae.max_latent, self.vae.max_latent)
        actions = self.actor(rep, self.vae.decode(rep, z))
        q = self.critic(rep, actions)
        score = self.lagrangian_value(q).view(b, m)
        score = self._gated(score, obs, self.split_q(q)[1].max(1).values.view(self.n_costs, b, m), as_trained=False)
        best = score.argmax(1)
        chosen = actions.view(b, m, -1)[th.arange(b, device=obs.device), best]
        return self.scaler(chosen)

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data.update(
            n_costs=self.n_costs,
            net_arch=self.net_arch,
            critic_arch=self.critic_arch,
            vae_arch=self.vae_arch,
            latent_dim=self.latent_dim,
            phi=self.phi,
            n_reward_critics=self.n_reward_critics,
            n_cost_critics=self.n_cost_critics,
            n_eval_candidates=self.n_eval_candidates,
            candidate_seed=self.candidate_seed,
            lmbda=self.lmbda,
            pessimistic_cost_mix=self.pessimistic_cost_mix,
            predict_scoring=self.predict_scoring,
            cost_gate=self.cost_gate,
        )
        return data
