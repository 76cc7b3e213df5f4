"""BEAR-Lag: BEAR with a PID Lagrange multiplier per constraint.

BEAR (Kumar, Fu, Tucker and Levine, NeurIPS 2019, "Stabilizing Off-Policy Q-Learning via
Bootstrapping Error Reduction") keeps the actor on the support of the behaviour policy by a
constraint MMD(pi(.|s), beta(.|s)) <= epsilon, with beta modelled by a conditional VAE and the
constraint's dual variable alpha tuned by gradient ascent. Critic targets take the best of m
actor samples of a soft-clipped double Q (lambda min + (1 - lambda) max).

The safe-RL extension (as in OSRL's BEAR-Lag, Liu et al. 2023) adds K cost critics, two per
constraint, and a PID Lagrangian multiplier lambda_i (Stooke et al. 2020) that compares the cost
critic's estimate under the actor with the per-state threshold

    qc_thres_i = kappa_i * (1 - gamma^L) / (1 - gamma) / L

(the discounted value of spreading the episode budget kappa_i evenly over L steps, L the task's
episode length). The actor minimizes

    -(Q_r - sum_i lambda_i Q_ci) / (1 + sum_i lambda_i) / |Q| + alpha * (MMD^2 - epsilon)

where the 1 / (1 + sum lambda) rescaling (as in PPO-Lag) keeps the step size steady as the
multipliers grow and |Q| (the batch mean magnitude of that objective, TD3+BC style; switch off
with ``normalize_q=False``) makes alpha and epsilon independent of the reward scale. (OSRL's
BEAR-Lag adds lambda (Q_c - thres) to -Q_r + alpha (MMD - eps) without either rescaling.)

Decisions of this implementation:

- MMD is computed in the unit action box (tanh space) with the unbiased U-statistic of MMD^2, so
  its floor is 0 for a matched actor whatever the sample count (the biased form BEAR uses has a
  floor of about 2 (1 - E k) / N, which a threshold of 0.05 can never meet with N = 5).
- Cost critic targets average over the m next-action samples (an evaluation of pi's cost) of the
  pessimistic clip lambda max + (1 - lambda) min; reward targets take the max over samples, as
  BEAR does.
- The first ``warmup_steps`` actor updates use only the MMD term (BEAR's "policy warm-up").
"""

from __future__ import annotations

from typing import Any

import torch as th

from stable_baselines3.common.utils import polyak_update

from diam.algos.bear_lag.policies import BEARLagPolicy
from diam.algos.common import OfflineAlgorithm, OfflineBatch, PIDLagrangian
from diam.algos.common.params import ANY, COUNT, NONNEGATIVE, OPTIONAL, POSITIVE, STEPS, UNIT, Rule, check_args, choice
from diam.algos.common.targets import DEFAULT_EPISODE_LENGTH, q_threshold


def mmd_squared(x: th.Tensor, y: th.Tensor, kernel: str = "laplacian", sigma: float = 0.5) -> th.Tensor:
    """Unbiased MMD^2 between sample sets x (B, n, d) and y (B, m, d), per row: (B,)."""

    def k(a: th.Tensor, b: th.Tensor) -> th.Tensor:
        diff = a.unsqueeze(2) - b.unsqueeze(1)
        if kernel == "laplacian":
            return th.exp(-diff.abs().sum(-1) / sigma)
        return th.exp(-diff.pow(2).sum(-1) / (2 * sigma**2))

    n, m = x.shape[1], y.shape[1]
    # k(a, a) = 1 on the diagonal; dropping it gives the unbiased estimate.
    kxx = (k(x, x).sum((1, 2)) - n) / (n * (n - 1))
    kyy = (k(y, y).sum((1, 2)) - m) / (m * (m - 1))
    return kxx + kyy - 2 * k(x, y).mean((1, 2))


class BEARLag(OfflineAlgorithm):
    """BEAR-Lag: ``BEARLag("MlpPolicy", dataset="data.h5", cost_limit=20).learn(20_000)``.

    Arguments beyond :class:`~diam.algos.common.OfflineAlgorithm`'s (``learning_rate`` is the
    critics' learning rate; the actor's, VAE's and alpha's are in ``policy_kwargs``:
    ``actor_lr=1e-4``, ``vae_lr=1e-3``, ``alpha_lr=1e-2``; network sizes ``net_arch``,
    ``critic_arch``, ``vae_arch``, all (256, 256)):

    :param tau: Polyak rate of the target actor and critics
    :param lmbda: weight of the pessimistic member in the soft-clipped double-Q target
    :param n_target_samples: actor samples per next state for the critic targets (m)
    :param n_mmd_samples: actor and VAE samples per state for the MMD estimate (N)
    :param kernel: "laplacian" or "gaussian"
    :param mmd_sigma: kernel width, in units of the unit action box
    :param mmd_epsilon: threshold on the (unbiased, squared) MMD; alpha rises while it is exceeded
    :param max_log_alpha: upper clip of log alpha (lower clip is -5)
    :param normalize_q: divide the Lagrangian objective by its batch magnitude (False: raw Q units)
    :param warmup_steps: initial gradient steps in which the actor follows only the MMD term
    :param episode_len: L in the threshold transform (default: the task's time limit)
    :param pid_kp, pid_ki, pid_kd: PID gains of the cost multipliers
    :param max_multiplier: upper bound of each multiplier
    :param cost_estimate: what the multipliers compare with the limit: "critic" (OSRL's) the cost
        value of the actor's sample against qc_thres; "executed" the same value in episode-cost
        units of the data's own horizon (``OfflineAlgorithm.estimated_episode_cost``); "relative"
        the weighted data's exact episode cost plus the critic's cost gap between the actor's
        sample and the data's action (``OfflineAlgorithm.relative_episode_cost``)
    :param critic_warmup_steps: the first gradient steps fit every critic to the data's
        discounted Monte-Carlo returns-to-go before TD learning (the actor follows only the MMD
        term, the multipliers wait), as BCQ-Lag's (None: 1,000, or a sixth of a shorter first
        ``learn``; 0, the default: none). With ``tau`` 0.005 the bootstrapped cost critic needs
        far more than 5,000 steps to reach a 100-step horizon.
    :param critic_data: "weighted" (default) or "all": the critics learn from a batch drawn
        uniformly from every transition while the VAE (the MMD's behaviour samples) and the
        actor follow the weights (``OfflineAlgorithm.critic_batch``)
    """

    policy_aliases = {"MlpPolicy": BEARLagPolicy}
    policy: BEARLagPolicy
    default_train_steps = 5_000  # `diam train`'s default: minutes on one core (docs/DEFAULTS.md)
    param_rules = {**OfflineAlgorithm.param_rules, **OfflineAlgorithm.warmup_rule, **OfflineAlgorithm.critic_data_rule, "tau": UNIT, "lmbda": UNIT, "n_target_samples": COUNT,
                   "n_mmd_samples": Rule(2, integer=True),  # the unbiased MMD estimate needs two
                   "kernel": choice("laplacian", "gaussian"), "mmd_sigma": POSITIVE, "mmd_epsilon": NONNEGATIVE,
                   "max_log_alpha": ANY, "warmup_steps": STEPS, "episode_len": COUNT | OPTIONAL, "pid_kp": NONNEGATIVE,
                   "pid_ki": NONNEGATIVE, "pid_kd": NONNEGATIVE, "max_multiplier": POSITIVE,
                   "cost_estimate": choice("critic", "executed", "relative")}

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
        lmbda: float = 0.75,
        n_target_samples: int = 4,
        n_mmd_samples: int = 4,
        kernel: str = "laplacian",
        mmd_sigma: float = 0.5,
        mmd_epsilon: float = 0.05,
        max_log_alpha: float = 5.0,
        warmup_steps: int = 500,
        normalize_q: bool = True,
        episode_len: int | None = None,
        pid_kp: float = 0.1,
        pid_ki: float = 0.003,
        pid_kd: float = 0.001,
        max_multiplier: float = 100.0,
        cost_estimate: str = "critic",
        critic_warmup_steps: int | None = 0,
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
        check_args(BEARLag, locals())
        self.cost_estimate = cost_estimate
        self.critic_data = critic_data
        self.critic_warmup_steps = self._check_critic_warmup(critic_warmup_steps)
        self.tau, self.lmbda = tau, lmbda
        self.n_target_samples, self.n_mmd_samples = n_target_samples, n_mmd_samples
        self.kernel, self.mmd_sigma, self.mmd_epsilon, self.max_log_alpha = kernel, mmd_sigma, mmd_epsilon, max_log_alpha
        self.warmup_steps = warmup_steps
        self.normalize_q = normalize_q
        self.episode_len = episode_len
        self.pid_kp, self.pid_ki, self.pid_kd, self.max_multiplier = pid_kp, pid_ki, pid_kd, max_multiplier
        self.lagrangian: PIDLagrangian | None = None
        super().__init__(policy, env=env, dataset=dataset, weights=weights, cost_limit=cost_limit,
                         learning_rate=learning_rate, batch_size=batch_size, gamma=gamma, policy_kwargs=policy_kwargs,
                         tensorboard_log=tensorboard_log, verbose=verbose, seed=seed, device=device,
                         torch_threads=torch_threads, precision=precision, _init_setup_model=_init_setup_model)

    def _setup_networks(self) -> None:
        if self.episode_len is None:
            self.episode_len = self.max_episode_steps or DEFAULT_EPISODE_LENGTH
        self.qc_thresholds = q_threshold(self.cost_limits, self.gamma, self.episode_len)
        if self.lagrangian is None:  # a loaded model brings its own controller state
            self.lagrangian = PIDLagrangian(self.qc_thresholds, kp=self.pid_kp, ki=self.pid_ki, kd=self.pid_kd,
                                            max_multiplier=self.max_multiplier)
        kwargs = {"n_costs": self.n_costs, **self.policy_kwargs}
        self.policy = self.policy_class(self.observation_space, self.action_space, self.lr_schedule, **kwargs)
        self.policy = self.policy.to(self.device)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        opts = ["critic_optimizer", "actor_optimizer", "vae_optimizer", "alpha_optimizer"]
        return ["policy", *(f"policy.{o}" for o in opts)], []

    def train_step(self, batch: OfflineBatch) -> dict[str, float]:
        p = self.policy
        obs = batch.observations
        act = p.scaler.to_unit(batch.actions)  # critics and VAE work in the unit box

        # Behaviour model.
        vae_loss = p.vae.loss(obs, act)
        p.vae_optimizer.zero_grad(set_to_none=True)
        vae_loss.backward()
        p.vae_optimizer.step()

        # Critics: Monte-Carlo returns-to-go while warming up; then reward targets take the best
        # of m actor samples, cost targets their mean.
        cb = self.critic_batch(batch)
        if self.warming_up:
            yr, yc = cb.reward_to_go.squeeze(-1), cb.cost_to_go.T
        else:
            yr, yc = self._td_targets(cb)
        qr, qc = p.split(p.critic(obs, act) if cb is batch else p.critic(cb.observations, p.scaler.to_unit(cb.actions)))
        reward_loss = (qr - yr).pow(2).mean(-1).sum()
        cost_loss = (qc - yc.unsqueeze(1)).pow(2).mean(-1).sum()
        p.critic_optimizer.zero_grad(set_to_none=True)
        (reward_loss + cost_loss).backward()
        p.critic_optimizer.step()
        if self.warming_up and self._n_updates + 1 == self._warmup_until:
            p.critic_target.load_state_dict(p.critic.state_dict())  # TD starts from the fitted critics

        # Actor: Lagrangian objective on one sample, MMD against VAE samples on N.
        n = self.n_mmd_samples
        with th.no_grad():
            behaviour = p.vae.decode(obs.unsqueeze(1).expand(-1, n, -1))
        pi, _ = p.actor.sample(obs, n, with_log_prob=False)
        mmd2 = mmd_squared(pi, behaviour, self.kernel, self.mmd_sigma)
        p.critic.requires_grad_(False)  # no critic weight gradients from the actor's loss
        qr_pi, qc_pi = p.split(p.critic(obs, pi[:, 0]))
        p.critic.requires_grad_(True)
        vr_pi = qr_pi.min(0).values  # (B,)
        vc_pi = qc_pi.max(1).values  # (K, B): conservative cost estimate
        multipliers = th.as_tensor(self.lagrangian.multipliers, dtype=th.float32, device=self.device)
        objective = (vr_pi - (multipliers[:, None] * vc_pi).sum(0)) / (1 + multipliers.sum())
        if self.normalize_q:
            scale = ((vr_pi.abs().mean() + (multipliers * vc_pi.abs().mean(1)).sum()) / (1 + multipliers.sum())).detach()
            scale = scale.clamp_min(1e-2)
        else:
            scale = th.ones((), device=self.device)
        alpha = p.log_alpha.exp().detach()
        mmd_term = alpha * (mmd2.mean() - self.mmd_epsilon)
        warm = self.num_timesteps < self.warmup_steps or self.warming_up
        actor_loss = mmd_term if warm else mmd_term - (objective / scale).mean()
        p.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        p.actor_optimizer.step()

        # Dual ascent on alpha: it grows while MMD^2 exceeds epsilon.
        alpha_loss = -p.log_alpha.exp() * (mmd2.mean().detach() - self.mmd_epsilon)
        p.alpha_optimizer.zero_grad(set_to_none=True)
        alpha_loss.backward()
        p.alpha_optimizer.step()
        with th.no_grad():
            p.log_alpha.clamp_(-5.0, self.max_log_alpha)

        # What the multiplier compares with the limit (see OfflineAlgorithm.estimated_episode_cost);
        # the controller works on the discounted-Q scale of qc_thresholds.
        q_cost = vc_pi.mean(1).detach().cpu().numpy()
        if self.cost_estimate == "relative":  # both values at the weighted batch's states
            with th.no_grad():
                qc_data = qc if cb is batch else p.split(p.critic(obs, act))[1]
            cost_now = self.relative_episode_cost(vc_pi.detach(), qc_data.detach().max(1).values, batch.episode_length)
        else:
            cost_now = self.estimated_episode_cost(vc_pi.detach(), self.cost_estimate)
        if not self.warming_up:  # the warm-up's fitted critics become the targets at its end
            self.lagrangian.update(q_cost if self.cost_estimate == "critic" else cost_now * self.qc_thresholds / self.cost_limits)
            polyak_update(p.critic.parameters(), p.critic_target.parameters(), self.tau)
        polyak_update(p.actor.parameters(), p.actor_target.parameters(), self.tau)

        logs = {
            "critic_loss": reward_loss.item(),
            "cost_critic_loss": cost_loss.item(),
            "actor_loss": actor_loss.item(),
            "vae_loss": vae_loss.item(),
            "mmd2": mmd2.mean().item(),
            "alpha": alpha.item(),
            "q_reward": vr_pi.mean().item(),
        }
        for i, name in enumerate(self.cost_names):
            logs[f"q_cost/{name}"] = float(q_cost[i])
            logs[f"lagrangian/multiplier/{name}"] = float(self.lagrangian.multipliers[i])
            logs[f"lagrangian/cost_estimate/{name}"] = float(cost_now[i])
        return logs

    @th.no_grad()
    def _td_targets(self, batch: OfflineBatch) -> tuple[th.Tensor, th.Tensor]:
        """Reward targets (B,) from the best of m actor samples, cost targets (K, B) from their mean."""
        p, nobs = self.policy, batch.next_observations
        b, m = nobs.shape[0], self.n_target_samples
        next_act, _ = p.actor_target.sample(nobs, m, with_log_prob=False)
        nobs_rep = nobs.unsqueeze(1).expand(-1, m, -1).reshape(b * m, -1)
        qr_next, qc_next = p.split(p.critic_target(nobs_rep, next_act.reshape(b * m, -1)))
        lam = self.lmbda
        vr = (lam * qr_next.min(0).values + (1 - lam) * qr_next.max(0).values).reshape(b, m).max(1).values
        vc = lam * qc_next.max(1).values + (1 - lam) * qc_next.min(1).values  # (K, B*m): pessimistic for costs
        vc = vc.reshape(self.n_costs, b, m).mean(-1)
        not_done = 1.0 - batch.dones.squeeze(-1)
        yr = batch.rewards.squeeze(-1) + self.gamma * not_done * vr
        yc = batch.costs.T + self.gamma * not_done * vc
        return yr, yc
