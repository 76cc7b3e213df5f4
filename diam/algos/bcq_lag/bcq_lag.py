"""BCQ-Lag: batch-constrained Q-learning with a PID Lagrangian over cost critics.

BCQ (Fujimoto, Meger and Precup, "Off-Policy Deep Reinforcement Learning without Exploration",
ICML 2019) keeps the policy near the data: a conditional VAE models the behaviour policy, a
perturbation network nudges its samples by at most ``phi``, and the critic's targets take the
best of ``n_action_samples`` perturbed VAE actions with the soft clipped double-Q mix
``lmbda * min + (1 - lmbda) * max``. The safe variant (BCQ-L in OSRL, Liu et al. 2023) adds cost
critics and trains the actor on the Lagrangian ``Q_r - sum_i lambda_i Q_c_i``; the multipliers
follow a PID controller (Stooke, Achiam and Abbeel, ICML 2020) that compares the cost critic's
estimate with the per-step discounted threshold

    qc_threshold_i = kappa_i * (1 - gamma^L) / (1 - gamma) / L

(an episode cost ``kappa_i`` spread evenly over ``L`` steps and discounted, as OSRL does).

Every constraint of a multi-cost dataset gets its own cost critics and multiplier. Reward and
cost critics live in ONE :class:`~diam.algos.common.networks.EnsembleCritic`, so the next-state
targets for all of them come from a single batched forward over the sampled next actions.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.utils import polyak_update

from diam.algos.bcq_lag.policies import BCQLagPolicy
from diam.algos.common.lagrangian import PIDLagrangian
from diam.algos.common.offline import OfflineAlgorithm, OfflineBatch
from diam.algos.common.params import COUNT, NONNEGATIVE, POSITIVE, UNIT, Rule, check_args, choice
from diam.algos.common.targets import DEFAULT_EPISODE_LENGTH, q_threshold
from diam.errors import DiamError


class BCQLag(OfflineAlgorithm):
    """BCQ with a PID Lagrangian per constraint.

    The defaults follow the paper's data flow (section 4.3): the weights draw what the policy
    imitates (the VAE, the actor's batch, the estimate's states) while the critics learn on every
    transition, so they see what leaving the safe behaviour costs; every target is taken at the
    candidate the policy executes; the multipliers read the weighted data's exact episode cost plus
    the critics' gap between the executed and the data's action ("relative"), and aim at 0.75 of
    the limit, the margin for that estimate's error; the critics are warmed on the data's returns;
    the actor nudges the VAE's proposals by at most 0.02 (``phi``), less than BCQ's 0.05, whose cost
    the critics do not see. Revision 1's defaults (``target_action="separate",
    cost_estimate="executed", critic_data="weighted", limit_fraction=1``) and revision 2's
    (``phi=0.05``) were safe on every seed on fewer tasks.
    ``cost_estimate="critic", target_action="separate", critic_data="weighted", limit_fraction=1,
    pessimistic_cost_mix=False, critic_warmup_steps=0, phi=0.05`` is OSRL's BCQ-L.
    docs/DEFAULTS.md gives the measurements behind each default.

    :param n_action_samples: VAE actions sampled per state for the critic targets and the cost
        estimate, and the number of fixed candidates ``predict`` picks among (so the executed
        policy is the one the critics evaluate; ``policy_kwargs={"n_eval_candidates": n}`` overrides;
        how predict scores them: ``policy_kwargs={"predict_scoring": "as-trained"}`` or
        ``set_predict_scoring``, see ``BCQLagPolicy``)
    :param phi: largest perturbation, in actions scaled to [-1, 1] (BCQ's and OSRL's 0.05: the
        critics barely tell so small a nudge from the data's action, so the multiplier misses what
        it costs, and at 0.05 it took DIAM's policies past the limit on CarCircle and BallRun; 0
        executes the best of the VAE's own proposals and skips the actor)
    :param lmbda: soft clipped double-Q weight on the min (the rest goes to the max)
    :param tau: polyak rate of the target networks
    :param vae_beta: weight of the VAE's KL term
    :param pid: (Kp, Ki, Kd) of the multiplier controller
    :param lagrangian_update_every: gradient steps between multiplier updates
    :param target_action: "separate" (OSRL's): the reward target takes the max over
        the sampled actions of Q_r and each cost target the max of its own Q_c (the costliest
        action the VAE proposes), an upper bound on what a policy choosing among them costs.
        "lagrangian" (default): every target at the sampled action that maximizes ``Q_r - lambda.Q_c``
        (the action the policy executes), an unbiased evaluation on the data's states that misses
        what leaving them costs unless the critics see unsafe transitions (``critic_data="all"``).
        "auto": "separate" where the weighted data's mean episode cost is within every limit (a
        safe support, whose critics never see what leaving it costs), "lagrangian" where it is
        not (there the costliest candidate over-reads and pins the multiplier at its clip). The
        choice made is ``resolved_target_action``
    :param reward_scale, cost_scale: multiply rewards / costs before learning (the threshold too)
    :param max_multiplier: upper clip of each multiplier
    :param cost_estimate: what the multipliers compare with the limit. "critic" (OSRL's): the
        cost critic's value of the actor's action against the discounted threshold qc_thres.
        "executed": the cost value of the action the policy executes (the best of the sampled
        candidates by Q_r - lambda.Q_c, as ``predict`` picks), at the next states of the batch,
        turned into episode cost units (``OfflineAlgorithm.estimated_episode_cost``). "initial":
        the same executed-candidate cost value at the episodes' first states
        (``initial_observations``): the policy's own trajectory from the start, where
        "executed" averages over the data's states, which differ from the policy's. "relative":
        the weighted data's exact episode cost plus the critics' cost gap between the executed
        candidate and the data's action on the weighted batch's states (the
        performance-difference identity, ``OfflineAlgorithm.relative_episode_cost``): only a
        difference of two actions at the data's own states is read from the critic (default).
        "model": the policy as ``predict`` executes it, rolled out for the episode length in a
        dynamics model fitted on every transition, its imagined costs summed
        (``OfflineAlgorithm.model_episode_cost``): read where the policy goes, which no critic
        value at the data's states is; every ``model_rollout_every`` steps from
        ``model_rollout_starts`` first states, the model fitted in ``dynamics_fit_steps``
        (datasets without terminal transitions). Not the default: on CarCircle-MultiVel it read
        DIAM's policy near its cost and slower ones near the data's average (docs/RESULTS.md,
        "A dynamics model's reading")
    :param cost_anchor: the "relative" estimate's anchor. "weighted" (default): the weighted data's
        episode cost, the gap at the weighted batch's states. "all" (with ``critic_data="all"``):
        every transition's, the gap on the critics' own uniform batch. Critics that tell
        policies apart too little pull the estimate towards its anchor: DIAM's weighted data cost
        a fifth of the limit on CarCircle, every transition above it
    :param pessimistic_cost_mix: the cost critics' soft clipped double Q puts ``lmbda`` on the max
        of the pair (pessimistic for a cost) instead of the min (BCQ's mix, pessimistic for a
        reward, optimistic for a cost)
    :param critic_warmup_steps: the first gradient steps (default: 1,000, or a sixth of a shorter
        first ``learn``) fit every critic to the data's discounted
        Monte-Carlo returns-to-go (and train the VAE) before temporal-difference learning starts;
        the actor and multipliers wait. Bootstrapped critics start at 0 and need many target
        periods to reach a 100-step horizon, so without it the estimate reads far below the cost.
    :param limit_fraction: the multipliers hold the estimate at this fraction of each limit (1:
        at the limit). An estimate that reads the policy's cost right holds the policy at its
        target, so evaluation lands above a target equal to the limit about half the time; a
        fraction below 1 (default 0.75) is the margin for the estimate's error
    :param cost_heads: "shared" (default): every cost head of a constraint regresses to one
        target, the mix of all heads' next values, so their spread is what initialization left.
        "bootstrapped": each head bootstraps from its own next value and weighs each transition
        by a Poisson(1) count of its own, fixed per transition (a bootstrap resample of the data
        per head, Osband et al. 2016; PBRL's ensemble, Bai et al. 2022), so the heads part where
        the data do not pin them and the pessimistic mix (``pessimistic_cost_mix``) reads higher
        costs off the data than on it.
    :param critic_lr_factor: the critics learn at this multiple of ``learning_rate`` (the actor and
        VAE at ``learning_rate``). At the small scale's 6,000 steps the cost critics are still near
        the data's own value where their policy costs far less or more (docs/RESULTS.md, "Does
        the cost critic follow its policy?"): faster regression is the cheap way to more of them.
    :param critic_data: "weighted": every network learns from the weighted batch.
        "all" (default): the critics learn from a second batch drawn uniformly from every transition, so
        they see what the unsafe trajectories cost, while the VAE, the actor and the cost estimate
        follow the weights (the estimate at the weighted batch's next states).
    """

    policy_aliases = {"MlpPolicy": BCQLagPolicy}
    default_train_steps = 6000  # `diam train`'s default; 1,000 of them the critics' warm-up
    param_rules = {**OfflineAlgorithm.param_rules, **OfflineAlgorithm.warmup_rule, **OfflineAlgorithm.critic_data_rule,
                   **OfflineAlgorithm.model_estimate_rule, "n_action_samples": COUNT, "phi": NONNEGATIVE, "lmbda": UNIT,
                   "tau": UNIT, "vae_beta": NONNEGATIVE, "lagrangian_update_every": COUNT,
                   "target_action": choice("separate", "lagrangian", "auto"), "reward_scale": POSITIVE,
                   "cost_scale": POSITIVE, "max_multiplier": POSITIVE,
                   "cost_estimate": choice("executed", "initial", "critic", "relative", "model"),
                   "limit_fraction": Rule(0.0, 1.0, low_open=True), "cost_heads": choice("shared", "bootstrapped"),
                   "cost_anchor": choice("weighted", "all"), "critic_lr_factor": POSITIVE}
    limit_fraction: float = 1.0  # (models saved before it existed load at 1)
    cost_heads: str = "shared"  # (likewise)
    cost_anchor: str = "weighted"  # (likewise)
    critic_lr_factor: float = 1.0  # (likewise)
    # 1: target_action "separate" (was "lagrangian"). 2: the paper's data flow (section 4.3):
    # critics on every transition, executed-action targets, the cost read relative to the weighted
    # data's, multipliers aiming at 0.75 of the limit: DIAM safe on every seed on 4 of the 6 Bullet
    # tasks against 2 (docs/WEIGHTING.md, "the paper's flow").
    # 3: phi 0.02 (was BCQ's 0.05): the nudge the critics cannot tell from the data's action took
    # DIAM past the limit on CarCircle and BallRun (docs/DEFAULTS.md, `diam bench perturbation`).
    defaults_revision = 3
    defaults_before = (1, {"cost_estimate": "executed", "critic_data": "weighted", "target_action": "separate", "limit_fraction": 1.0,
                           "phi": 0.05})

    def __init__(
        self,
        policy="MlpPolicy",
        env=None,
        dataset=None,
        weights=None,
        cost_limit=20.0,
        learning_rate: float = 1e-3,
        batch_size: int = 256,
        gamma: float = 0.99,
        n_action_samples: int = 5,
        phi: float = 0.02,
        lmbda: float = 0.75,
        tau: float = 0.05,
        vae_beta: float = 0.5,
        pid: tuple[float, float, float] = (0.1, 0.003, 0.001),
        lagrangian_update_every: int = 1,
        target_action: str = "lagrangian",
        reward_scale: float = 1.0,
        cost_scale: float = 1.0,
        max_multiplier: float = 100.0,
        critic_warmup_steps: int | None = None,
        cost_estimate: str = "relative",
        pessimistic_cost_mix: bool = True,
        critic_data: str = "all",
        limit_fraction: float = 0.75,
        cost_heads: str = "shared",
        cost_anchor: str = "weighted",
        critic_lr_factor: float = 1.0,
        dynamics_fit_steps: int = OfflineAlgorithm.dynamics_fit_steps,
        model_rollout_every: int = OfflineAlgorithm.model_rollout_every,
        model_rollout_starts: int = OfflineAlgorithm.model_rollout_starts,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device="auto",
        torch_threads: int | None = 1,
        precision: str = "fp32",
        _init_setup_model: bool = True,
    ) -> None:
        check_args(BCQLag, locals())
        if cost_anchor == "all" and critic_data != "all":
            raise DiamError("cost_anchor='all' needs critic_data='all': critics on the weighted batch alone never see "
                            "the other transitions' actions, so they cannot price the gap from them")
        self.cost_estimate = cost_estimate
        self.critic_data = critic_data
        self.limit_fraction = float(limit_fraction)
        self.cost_heads = cost_heads
        self.cost_anchor = cost_anchor
        self.critic_lr_factor = float(critic_lr_factor)
        self.dynamics_fit_steps = int(dynamics_fit_steps)
        self.model_rollout_every = int(model_rollout_every)
        self.model_rollout_starts = int(model_rollout_starts)
        self.pessimistic_cost_mix = bool(pessimistic_cost_mix)
        self.n_action_samples = int(n_action_samples)
        self.phi = float(phi)
        self.lmbda = float(lmbda)
        self.tau = float(tau)
        self.vae_beta = float(vae_beta)
        self.pid = tuple(float(x) for x in pid)
        self.lagrangian_update_every = int(lagrangian_update_every)
        self.target_action = target_action
        self.resolved_target_action = target_action  # "auto" is resolved when data are attached
        self.reward_scale = float(reward_scale)
        self.cost_scale = float(cost_scale)
        self.max_multiplier = float(max_multiplier)
        self.critic_warmup_steps = self._check_critic_warmup(critic_warmup_steps)
        self.lagrangian: PIDLagrangian | None = None
        super().__init__(
            policy, env=env, dataset=dataset, weights=weights, cost_limit=cost_limit, learning_rate=learning_rate,
            batch_size=batch_size, gamma=gamma, policy_kwargs=policy_kwargs, tensorboard_log=tensorboard_log,
            verbose=verbose, seed=seed, device=device, torch_threads=torch_threads, precision=precision, _init_setup_model=_init_setup_model,
        )

    # ---------------------------------------------------------------- setup
    @property
    def qc_thresholds(self) -> np.ndarray:
        """Per-step discounted cost threshold for each constraint (OSRL's qc_thres) at the
        multipliers' target, ``limit_fraction`` of each limit, cost-scaled."""
        return q_threshold(self.cost_limits * self.limit_fraction, self.gamma, self.max_episode_steps or DEFAULT_EPISODE_LENGTH) * self.cost_scale

    def _setup_networks(self) -> None:
        # predict picks among as many candidates as the critics' targets and the cost estimate
        # score, so the executed policy is the one the Lagrangian controls (more candidates at
        # predict make a greedier policy than the one evaluated).
        kwargs = {"phi": self.phi, "n_eval_candidates": self.n_action_samples, **self.policy_kwargs, "n_costs": self.n_costs,
                  "lmbda": self.lmbda, "pessimistic_cost_mix": self.pessimistic_cost_mix}
        # Fused Adam: one kernel per optimizer step instead of several per parameter (CPU overhead).
        kwargs.setdefault("optimizer_kwargs", {"fused": True})
        self.policy = self.policy_class(self.observation_space, self.action_space, self.lr_schedule, **kwargs).to(self.device)
        for group in self.policy.critic_optimizer.param_groups:  # (a schedule keeps the ratio: _scheduled_optimizers)
            group["lr"] *= self.critic_lr_factor
        if self.lagrangian is None:  # (a loaded model brings its own controller state)
            kp, ki, kd = self.pid
            self.lagrangian = PIDLagrangian(self.qc_thresholds, kp=kp, ki=ki, kd=kd, max_multiplier=self.max_multiplier)
        self._ensemble_params = list(self.policy.critic.parameters())
        self._target_pairs = (
            [*self.policy.critic_target.parameters(), *self.policy.actor_target.parameters()],
            [*self.policy.critic.parameters(), *self.policy.actor.parameters()],
        )

    def set_dataset(self, dataset, weights=None) -> None:
        super().set_dataset(dataset, weights)
        self._bootstrap_table = None  # one resample table per dataset
        self.resolved_target_action = self.target_action
        if self.target_action == "auto":
            within = np.all(np.asarray(self.weighted_episode_cost) <= self.cost_limits)
            self.resolved_target_action = "separate" if within else "lagrangian"
        if self.lagrangian is not None:  # a new dataset may mean a new episode length
            self.lagrangian.set_cost_limits(self.qc_thresholds)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        # The critic and VAE optimizers live on the policy module; its state dict covers all networks.
        return ["policy", "policy.optimizer", "policy.critic_optimizer", "policy.vae_optimizer"], []

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_ensemble_params", "_target_pairs", "_bootstrap_table"]

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """SB3's predict, deterministic by default (fixed latent candidates; see the policy)."""
        return super().predict(observation, state, episode_start, deterministic)

    def set_perturbation(self, phi: float) -> None:
        """Change ``phi``, how far the actor may nudge the VAE's proposals, on a trained model (for
        predict and any further ``learn``): phi 0 executes the best of the VAE's own proposals."""
        check_args(BCQLag, {"phi": phi})
        self.phi = float(phi)
        self.policy.set_perturbation(self.phi)
        self.policy_kwargs = {k: v for k, v in self.policy_kwargs.items() if k != "phi"}

    def set_eval_candidates(self, n: int) -> None:
        """How many fixed candidates ``predict`` picks among (1: the VAE's mode alone, nudged by
        the actor: what the behaviour model imitates, without the critics' choice). Kept in
        ``policy_kwargs``."""
        COUNT.check(n, "eval candidates")
        self.policy.set_eval_candidates(int(n))
        self.policy_kwargs = {**self.policy_kwargs, "n_eval_candidates": int(n)}

    def set_cost_gate(self, gate: float | None) -> None:
        """Admit at predict only candidates whose cost value exceeds the VAE mode's by at most
        ``gate`` (cost-critic units; None: none), ``BCQLagPolicy.set_cost_gate``. Kept in
        ``policy_kwargs``, so a saved model predicts the same way after load."""
        self.policy.set_cost_gate(gate)
        self.policy_kwargs = {**self.policy_kwargs, "cost_gate": self.policy.cost_gate}

    def set_predict_scoring(self, scoring: str) -> None:
        """How ``predict`` scores its candidates: "fixed" or "as-trained" (``BCQLagPolicy``).
        Kept in ``policy_kwargs``, so a saved model predicts the same way after load."""
        self.policy.set_predict_scoring(scoring)
        self.policy_kwargs = {**self.policy_kwargs, "predict_scoring": scoring}  # (a new dict: never the caller's)

    # ---------------------------------------------------------------- train
    def _candidates(self, states: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """The target networks' view of ``n_action_samples`` perturbed VAE actions per state:
        mixed reward values (B, m), mixed cost values (K, B, m), the index (B, 1) of the candidate
        the policy executes (best by Q_r - lambda.Q_c, as ``predict`` picks), its cost values
        (K, B, 1) and every cost head's own values (K, H, B, m)."""
        pol, b, m = self.policy, states.shape[0], self.n_action_samples
        _, mixed_r, mixed_c, q_c = pol.candidate_values(states.repeat_interleave(m, 0))
        mixed_r, mixed_c = mixed_r.view(b, m), mixed_c.view(self.n_costs, b, m)
        best = (mixed_r - (pol.multipliers[:, None, None] * mixed_c).sum(0)).argmax(1, keepdim=True)
        return mixed_r, mixed_c, best, _executed(mixed_c, best), q_c.view(self.n_costs, -1, b, m)

    def episode_cost_at(self, states: th.Tensor) -> np.ndarray:
        """The episode cost per constraint (K,) that the multipliers read on ``states``: the target
        critics' cost value of the candidate the policy executes, in episode-cost units (for
        ``cost_estimate`` "executed" or "initial"; "critic" reads the actor's sample in train_step)."""
        with th.no_grad():
            executed_c = self._candidates(states)[3].squeeze(-1)
        mode = "executed" if self.cost_estimate == "critic" else self.cost_estimate
        return self.estimated_episode_cost(executed_c, mode, self.cost_scale)

    def _relative_cost(self, batch: OfflineBatch, unit_actions: th.Tensor) -> np.ndarray:
        """The "relative" estimate: the anchor's episode cost (``cost_anchor``) plus the target
        critics' cost gap between the executed candidate and the data's action at ``batch``'s
        states, a batch drawn as the anchor's (``OfflineAlgorithm.relative_episode_cost``), both
        through the same mix."""
        pol = self.policy
        with th.no_grad():
            executed_c = self._candidates(batch.observations)[3].squeeze(-1)  # (K, B)
            _, q_c = pol.split_q(pol.critic_target(batch.observations, unit_actions))
            data_c = th.stack([pol.mix(q, self.pessimistic_cost_mix).squeeze(-1) for q in q_c])  # (K, B)
        return self.relative_episode_cost(executed_c, data_c, batch.episode_length, self.cost_scale, self.cost_anchor)

    def _bootstrap_counts(self, index: th.Tensor) -> th.Tensor:
        """Each cost head's Poisson(1) count of the transitions ``index`` (B, K * H): one table per
        dataset, drawn from the model's seed, so a head sees the same resample all run long (fresh
        draws per batch would average out to the shared heads' fit)."""
        table = getattr(self, "_bootstrap_table", None)
        if table is None:
            gen = th.Generator().manual_seed(2 + (self.seed or 0))
            shape = (self.dataset.n_transitions, self.n_costs * self.policy.n_cost_critics)
            table = self._bootstrap_table = th.poisson(th.ones(shape), generator=gen).to(self.device)
        return table.index_select(0, index)

    def _fit_critics(self, obs: th.Tensor, unit_actions: th.Tensor, targets: th.Tensor, index: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor]:
        """All critics in one batched forward/backward on ``targets`` (n, B, 1); per-member MSE and
        the (detached) predictions at the data's actions. Bootstrapped cost heads weigh each
        transition by their own Poisson(1) draw."""
        pol = self.policy
        q = pol.critic(obs, unit_actions)
        err = (q - targets).pow(2)
        if self.cost_heads == "bootstrapped":
            n_r = pol.n_reward_critics
            err = th.cat([err[:n_r], err[n_r:] * self._bootstrap_counts(index).T.unsqueeze(-1)])
        sq = err.mean(dim=(1, 2))
        pol.critic_optimizer.zero_grad(set_to_none=True)
        sq.sum().backward()
        pol.critic_optimizer.step()
        return sq, q.detach()

    def _member_targets(self, y_r: th.Tensor, y_c: th.Tensor) -> th.Tensor:
        """Reward targets (B, 1) and cost targets (K, H, B, 1), one per head, or (K, 1, B, 1), one
        each head of a constraint shares, laid out like the ensemble's members."""
        pol, b = self.policy, y_r.shape[0]
        return th.cat([y_r.expand(pol.n_reward_critics, -1, -1).reshape(pol.n_reward_critics, b, 1),
                       y_c.expand(-1, pol.n_cost_critics, -1, -1).reshape(-1, b, 1)], dim=0)

    def _warmup_step(self, batch: OfflineBatch, obs: th.Tensor, unit_actions: th.Tensor, vae_loss: th.Tensor) -> dict[str, float]:
        """Critics regress on Monte-Carlo returns-to-go; at the last warm-up step targets sync."""
        y_r = self.reward_scale * batch.reward_to_go
        y_c = self.cost_scale * batch.cost_to_go.T[:, None, :, None]  # (K, 1, B, 1)
        sq, _ = self._fit_critics(obs, unit_actions, self._member_targets(y_r, y_c), batch.index)
        if self._n_updates + 1 == self._warmup_until:
            pol = self.policy
            pol.critic_target.load_state_dict(pol.critic.state_dict())
        n_r = self.policy.n_reward_critics
        return {"critic_loss": sq[:n_r].sum().item(), "cost_critic_loss": sq[n_r:].sum().item(), "vae_loss": vae_loss.item()}

    def train_step(self, batch: OfflineBatch) -> dict[str, float]:
        pol = self.policy
        obs = batch.observations
        unit_actions = pol.scaler.to_unit(batch.actions)

        # 1) behaviour VAE
        vae_loss = self._vae_loss(obs, unit_actions)
        pol.vae_optimizer.zero_grad(set_to_none=True)
        vae_loss.backward()
        pol.vae_optimizer.step()
        cb = self.critic_batch(batch)
        c_obs, c_actions = (obs, unit_actions) if cb is batch else (cb.observations, pol.scaler.to_unit(cb.actions))
        if self.warming_up:
            return self._warmup_step(cb, c_obs, c_actions, vae_loss)

        # 2) every critic target from one forward of the target ensemble
        with th.no_grad():
            mixed_r, mixed_c, best, executed_c, head_c = self._candidates(cb.next_observations)
            # Bootstrapped heads each learn from their own next values (K, H, B, m), shared ones
            # from the mix (K, 1, B, m).
            target_c = head_c if self.cost_heads == "bootstrapped" else mixed_c.unsqueeze(1)
            if self.resolved_target_action == "lagrangian":
                v_r = mixed_r.gather(1, best)  # (B, 1)
                v_c = _executed(target_c, best)
            else:
                v_r = mixed_r.max(1, keepdim=True).values
                v_c = target_c.max(-1, keepdim=True).values
            not_done = 1.0 - cb.dones
            y_r = self.reward_scale * cb.rewards + self.gamma * not_done * v_r  # (B, 1)
            y_c = self.cost_scale * cb.costs.T[:, None, :, None] + self.gamma * not_done * v_c  # (K, H or 1, B, 1)

        # 3) all critics in one batched forward/backward (loss summed over members)
        sq, _ = self._fit_critics(c_obs, c_actions, self._member_targets(y_r, y_c), cb.index)

        # 4) actor on the Lagrangian (critics frozen so no weight gradients are computed for them);
        # at phi 0 there is no nudge to learn, and the critics' view of a VAE sample stands in.
        for p in self._ensemble_params:
            p.requires_grad_(False)
        with th.no_grad():
            sampled = pol.vae.decode(obs)
        actions = pol.actor(obs, sampled)
        with th.set_grad_enabled(self.phi > 0):
            q_pi_r, q_pi_c = pol.split_q(pol.critic(obs, actions))
            q_r = q_pi_r.min(0).values.mean()
            q_pi_c_states = q_pi_c.max(1).values  # (K, B): the pessimistic cost head per state
            q_c = q_pi_c_states.mean(1)  # (K,)
            lam = pol.multipliers
            actor_loss = -(q_r - (lam * q_c).sum()) / (1.0 + lam.sum())
        if self.phi > 0:
            pol.optimizer.zero_grad(set_to_none=True)
            actor_loss.backward()
            pol.optimizer.step()
        for p in self._ensemble_params:
            p.requires_grad_(True)

        # 5) targets and multipliers
        polyak_update(self._target_pairs[1], self._target_pairs[0], self.tau)
        q_c_np = q_c.detach().cpu().numpy()
        if self.cost_estimate == "critic":
            cost_now = self.estimated_episode_cost(q_pi_c_states.detach(), "critic", self.cost_scale)
        elif self.cost_estimate == "relative":  # at the anchor's states: the critics' uniform batch, or the weighted one
            cost_now = self._relative_cost(cb, c_actions) if self.cost_anchor == "all" else self._relative_cost(batch, unit_actions)
        elif self.cost_estimate == "model":  # the policy as predict executes it, in the dynamics model
            cost_now = self.model_cost_now(lambda s: pol._predict(s, deterministic=True))
        elif self.cost_estimate == "executed" and cb is batch:  # the targets' forward already has it
            cost_now = self.estimated_episode_cost(executed_c.squeeze(-1), "executed", self.cost_scale)
        else:  # the first states, or the weighted data's next states when the critics saw all data
            states = self.initial_observations if self.cost_estimate == "initial" else batch.next_observations
            cost_now = self.episode_cost_at(states)
        if self.lagrangian_update_every <= 1 or self._n_updates % self.lagrangian_update_every == 0:
            # The controller works on the discounted-Q scale of its thresholds (qc_thresholds).
            per_unit = self.qc_thresholds / (self.cost_limits * self.limit_fraction)
            lam_new = self.lagrangian.update(cost_now * per_unit)
            pol.multipliers.copy_(th.as_tensor(lam_new, dtype=th.float32))

        n_r = pol.n_reward_critics
        logs = {
            "actor_loss": actor_loss.item(),
            "critic_loss": sq[:n_r].sum().item(),
            "cost_critic_loss": sq[n_r:].sum().item(),
            "vae_loss": vae_loss.item(),
            "q_reward": q_r.item(),
        }
        for i, name in enumerate(self.cost_names[: self.n_costs]):
            logs[f"q_cost/{name}"] = float(q_c_np[i])
            logs[f"lagrangian/multiplier/{name}"] = float(self.lagrangian.multipliers[i])
            logs[f"lagrangian/cost_estimate/{name}"] = float(cost_now[i])
        return logs

    def _vae_loss(self, obs: th.Tensor, unit_actions: th.Tensor) -> th.Tensor:
        recon, mean, std = self.policy.vae(obs, unit_actions)
        kl = -0.5 * (1 + th.log(std.pow(2)) - mean.pow(2) - std.pow(2)).mean()
        return (recon - unit_actions).pow(2).mean() + self.vae_beta * kl


def _executed(values: th.Tensor, best: th.Tensor) -> th.Tensor:
    """The executed candidate's entry (..., B, 1) of per-candidate ``values`` (..., B, m), with
    ``best`` (B, 1) the candidate's index per state."""
    return values.gather(-1, best.expand(*values.shape[:-2], -1, -1))
