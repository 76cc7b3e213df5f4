"""COptiDICE: offline constrained RL by stationary distribution correction estimation.

Lee, Paduraru, Mankowitz, Heess, Precup, Kim and Guez, "COptiDICE: Offline Constrained
Reinforcement Learning via Stationary Distribution Correction Estimation", ICLR 2022.

The method looks for the stationary distribution d = w * d^D (d^D: the data's distribution) that
maximizes reward minus alpha * D_f(d || d^D), subject to the Bellman flow constraints and one
cost constraint E_d[c_i] <= c_hat_i per constraint. Its Lagrangian has a closed-form inner
maximum in w, which leaves a convex problem in the flow multiplier nu(s) and the cost
multipliers lambda_i >= 0 (paper section 3.1)::

    e(s,a,s')   = r - lambda . c + gamma (1 - done) nu(s') - nu(s)
    w*(s,a)     = max(0, (f')^-1(e / alpha))
    L(nu, lam)  = (1 - gamma) E_p0[nu(s0)] + E_D[w* e - alpha f(w*)] + lambda . c_hat

With ``cost_ub_epsilon > 0`` the cost estimate is the paper's upper bound (section 3.2): the
largest E[w c] over reweightings q of the data within KL(q || d^D) <= epsilon, found through its
dual in chi_i(s) and a temperature tau_i >= 0 per constraint. The policy is then extracted by
w-weighted maximum likelihood (a tanh-Gaussian actor).

Choices made here (documented in docs/BASELINES.md):
- Initial states p0 are the first observation of every trajectory, drawn uniformly (the
  environment's start distribution, whatever trajectory weights are used), and paired one to one
  with the transitions of each batch.
- Cost limit: an episode limit kappa_i over episodes of length H becomes the per-step stationary
  limit c_hat_i = kappa_i / H. Time-outs are not absorbing in the flow constraint (only
  ``terminals`` end it), so d is the discounted stationary distribution of the continuing
  process, under which a constant per-step cost c has expectation c; a trajectory that spends
  exactly kappa_i in H steps meets c_hat_i with equality. H defaults to the longest trajectory
  in the dataset (the task's time limit when any episode ran to it).
- Trajectory weights (e.g. DIAM's) change the sampling distribution d^D, which is also the
  reference of the f-divergence: COptiDICE then stays close to the reweighted data.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F

from diam.algos.common.offline import OfflineAlgorithm, OfflineBatch
from diam.algos.common.params import COUNT, NONNEGATIVE, OPTIONAL, POSITIVE, Rule, check_args, choice
from diam.algos.common.targets import longest_episode
from diam.algos.coptidice.policies import COptiDICEPolicy
from diam.datasets import OfflineDataset, Trajectories
from diam.errors import DiamError

def f_divergence_functions(name: str):
    """(f, (f')^-1) for the f-divergences of the paper; soft-chi^2 is its default."""
    if name == "softchi":
        # f(x) = x log x - x + 1 for x < 1, (x - 1)^2 / 2 otherwise: chi^2 without its negative side.
        def f(x):
            return th.where(x < 1, x * th.log(x.clamp_min(1e-10)) - x + 1, 0.5 * (x - 1) ** 2)

        def f_prime_inv(y):
            return th.where(y < 0, th.exp(y.clamp(max=0.0)), y + 1)
    elif name == "chi2":
        def f(x):
            return 0.5 * (x - 1) ** 2

        def f_prime_inv(y):
            return y + 1
    elif name == "kl":
        def f(x):
            return x * th.log(x.clamp_min(1e-10))

        def f_prime_inv(y):
            return th.exp((y - 1).clamp(max=30.0))
    else:
        raise DiamError(f"unknown f-divergence '{name}'; choose softchi, chi2 or kl")
    return f, f_prime_inv


class COptiDICE(OfflineAlgorithm):
    """COptiDICE (Lee et al., ICLR 2022) with one cost multiplier lambda_i per constraint.

    :param alpha: weight of the f-divergence to the data distribution (larger: closer to the data)
    :param f_divergence: "softchi" (paper default), "chi2" or "kl"
    :param cost_ub_epsilon: KL radius of the cost upper bound; 0 uses the plain estimate E_D[w c]
    :param reward_scale: multiplies rewards before the dual; "auto" scales the dataset's mean
        absolute per-step reward to 0.5 (about OSRL's 0.1 on Bullet BallCircle)
    :param episode_len: H in the per-step cost limit kappa / H; None takes the longest trajectory
    :param critic_learning_rate: learning rate of nu and chi
    :param scalar_learning_rate: learning rate of lambda and tau
    :param normalize_obs: standardize observations with the dataset's mean and std
    Other parameters as ``OfflineAlgorithm``; ``learning_rate`` is the actor's.
    """

    policy_aliases = {"MlpPolicy": COptiDICEPolicy}
    default_train_steps = 10_000  # `diam train`'s default: minutes on one core (docs/DEFAULTS.md)
    param_rules = {**OfflineAlgorithm.param_rules, "alpha": POSITIVE, "f_divergence": choice("softchi", "chi2", "kl"),
                   "cost_ub_epsilon": NONNEGATIVE, "reward_scale": Rule(0.0, low_open=True, words=("auto",)),
                   "episode_len": COUNT | OPTIONAL}

    def __init__(
        self,
        policy="MlpPolicy",
        env=None,
        dataset: OfflineDataset | str | None = None,
        weights=None,
        cost_limit: float | list[float] = 20.0,
        learning_rate: float = 3e-4,
        batch_size: int = 256,
        gamma: float = 0.99,
        alpha: float = 0.5,
        f_divergence: str = "softchi",
        cost_ub_epsilon: float = 0.01,
        reward_scale: float | str = "auto",
        episode_len: int | None = None,
        critic_learning_rate: float = 3e-4,
        scalar_learning_rate: float = 3e-4,
        normalize_obs: bool = True,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        torch_threads: int | None = 1,
        precision: str = "fp32",
        _init_setup_model: bool = True,
    ) -> None:
        check_args(COptiDICE, locals())
        self.alpha = alpha
        self.f_divergence = f_divergence
        self.cost_ub_epsilon = cost_ub_epsilon
        self.reward_scale = reward_scale
        self.episode_len = episode_len
        self.critic_learning_rate = critic_learning_rate
        self.scalar_learning_rate = scalar_learning_rate
        self.normalize_obs = normalize_obs
        self._init_obs: th.Tensor | None = None
        super().__init__(policy, env=env, dataset=dataset, weights=weights, cost_limit=cost_limit,
                         learning_rate=learning_rate, batch_size=batch_size, gamma=gamma, policy_kwargs=policy_kwargs,
                         tensorboard_log=tensorboard_log, verbose=verbose, seed=seed, device=device,
                         torch_threads=torch_threads, precision=precision, _init_setup_model=_init_setup_model)

    # ----------------------------------------------------------------- data
    def set_dataset(self, dataset, weights=None) -> None:
        super().set_dataset(dataset, weights)
        ds = self.dataset
        traj = Trajectories.from_dataset(ds)
        # p0: the first observation of every trajectory.
        self._init_obs_np = ds.observations[traj.starts]
        self._init_obs = None
        if getattr(self, "_reward_scale_value", None) is None:
            if self.reward_scale == "auto":
                mean_abs = float(np.mean(np.abs(ds.rewards)))
                self._reward_scale_value = 0.5 / mean_abs if mean_abs > 0 else 1.0
            else:
                self._reward_scale_value = float(self.reward_scale)
        if self.episode_len is None:
            self.episode_len = longest_episode(traj)
        self.cost_hat = self.cost_limits / float(self.episode_len)
        self._obs_stats = (ds.observations.mean(axis=0), ds.observations.std(axis=0))

    def _excluded_save_params(self) -> list[str]:
        # The f-divergence functions are rebuilt from `f_divergence` when the model is set up.
        return [*super()._excluded_save_params(), "_init_obs", "_init_obs_np", "_obs_stats", "_f", "_f_prime_inv"]

    # ---------------------------------------------------------------- model
    def _setup_networks(self) -> None:
        self._f, self._f_prime_inv = f_divergence_functions(self.f_divergence)
        kwargs = {"n_costs": self.n_costs, **self.policy_kwargs}
        self.policy = self.policy_class(self.observation_space, self.action_space, self.lr_schedule, **kwargs).to(self.device)
        if self.normalize_obs and getattr(self, "_obs_stats", None) is not None:
            self.policy.set_obs_stats(*self._obs_stats)
        p = self.policy
        self.nu_optimizer = th.optim.Adam(p.nu.parameters(), lr=self.critic_learning_rate)
        self.chi_optimizer = th.optim.Adam(p.chi.parameters(), lr=self.critic_learning_rate)
        self.scalar_optimizer = th.optim.Adam([p.lambda_raw, p.tau_raw], lr=self.scalar_learning_rate)
        if not hasattr(self, "cost_hat"):
            self.cost_hat = None

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer", "nu_optimizer", "chi_optimizer", "scalar_optimizer"], []

    def _sample_initial_obs(self, n: int) -> th.Tensor:
        if self._init_obs is None:
            self._init_obs = th.as_tensor(np.ascontiguousarray(self._init_obs_np, dtype=np.float32), device=self.device)
        idx = th.randint(0, self._init_obs.shape[0], (n,), device=self.device)
        return self._init_obs.index_select(0, idx)

    def _advantage(self, nu_s, nu_next, rewards, costs, dones, multipliers):
        """e_{lambda,nu}(s,a,s') = r - lambda . c + gamma (1 - done) nu(s') - nu(s)."""
        return rewards * self._reward_scale_value - costs @ multipliers[:, None] + self.gamma * (1 - dones) * nu_next - nu_s

    @th.no_grad()
    def stationary_weights(self, observations, next_observations, rewards, costs, dones) -> np.ndarray:
        """w*(s,a) = d(s,a) / d^D(s,a) for the given transitions (numpy in, numpy (B,) out)."""
        p = self.policy
        as_t = lambda a: th.as_tensor(np.asarray(a, dtype=np.float32), device=self.device)  # noqa: E731
        rewards = as_t(rewards).reshape(-1, 1)
        costs = as_t(costs).reshape(rewards.shape[0], -1)
        dones = as_t(dones).reshape(-1, 1)
        e = self._advantage(p.nu(p.normalize(as_t(observations))), p.nu(p.normalize(as_t(next_observations))),
                            rewards, costs, dones, p.multipliers)
        return F.relu(self._f_prime_inv(e / self.alpha)).squeeze(-1).cpu().numpy()

    # ---------------------------------------------------------------- train
    def train_step(self, batch: OfflineBatch) -> dict[str, float]:
        p = self.policy
        gamma, alpha = self.gamma, self.alpha
        n = batch.observations.shape[0]
        obs = p.normalize(batch.observations)
        # s, s' and s0 go through nu and chi in one pass each (fewer, larger matmuls).
        states = p.normalize(th.cat([batch.observations, batch.next_observations, self._sample_initial_obs(n)]))
        nu_s, nu_next, nu_init = p.nu(states).split(n)
        costs, dones = batch.costs, batch.dones
        cost_hat = th.as_tensor(self.cost_hat, dtype=th.float32, device=self.device)

        # 1. nu: the dual of the flow constraint, w in closed form (lambda held fixed).
        lam = p.multipliers
        e = self._advantage(nu_s, nu_next, batch.rewards, costs, dones, lam.detach())
        w = F.relu(self._f_prime_inv(e / alpha))
        nu_loss = (1 - gamma) * nu_init.mean() + (w * e - alpha * self._f(w)).mean()
        w_fixed = w.detach()

        # 2. cost estimate per constraint: E_D[w c], or its KL upper bound through chi and tau.
        if self.cost_ub_epsilon > 0:
            tau = p.temperatures
            chi_s, chi_next, chi_init = p.chi(states).split(n)
            ell = (1 - gamma) * chi_init + w_fixed * (costs + gamma * (1 - dones) * chi_next - chi_s)
            logits = ell / tau.detach()
            # chi minimizes tau log E[exp(ell / tau)] (+ tau eps), the dual of the worst-case reweighting
            chi_loss = (tau.detach() * (th.logsumexp(logits, dim=0) - np.log(n))).sum()
            q = th.softmax(logits, dim=0).detach() * n  # worst-case reweighting, mean 1 per constraint
            kl = (q * th.log(q.clamp_min(1e-12))).mean(dim=0)
            tau_loss = (tau * (self.cost_ub_epsilon - kl)).sum()
            cost_estimate = (q * w_fixed * costs).mean(dim=0)
        else:
            chi_loss = tau_loss = th.zeros((), device=self.device)
            kl = th.zeros(self.n_costs, device=self.device)
            cost_estimate = (w_fixed * costs).mean(dim=0)
        # 3. lambda: gradient descent on L gives lambda += lr (cost_estimate - c_hat).
        lambda_loss = (lam * (cost_hat - cost_estimate.detach())).sum()

        # 4. policy extraction: w-weighted maximum likelihood of the data's actions.
        log_prob = p.actor.log_prob(obs, p.scaler.to_unit(batch.actions))
        actor_loss = -(w_fixed.squeeze(-1) * log_prob).mean()

        # The five losses touch disjoint parameters: one backward, then every optimizer steps.
        optimizers = (self.nu_optimizer, self.chi_optimizer, self.scalar_optimizer, p.optimizer)
        for opt in optimizers:
            opt.zero_grad(set_to_none=True)
        (nu_loss + chi_loss + tau_loss + lambda_loss + actor_loss).backward()
        for opt in optimizers:
            opt.step()

        logs = {
            "nu_loss": nu_loss.item(),
            "actor_loss": actor_loss.item(),
            "chi_loss": chi_loss.item(),
            "w_mean": w_fixed.mean().item(),
            "w_max": w_fixed.max().item(),
        }
        lam_np = lam.detach().cpu().numpy()
        est_np = cost_estimate.cpu().numpy()
        # The per-step cost estimate, in episode-cost units (cost_hat is the limit's per-step share).
        episode_cost = est_np * self.cost_limits / self.cost_hat
        for i, name in enumerate(self.cost_names):
            logs[f"lagrangian/multiplier/{name}"] = float(lam_np[i])
            logs[f"lagrangian/cost_estimate/{name}"] = float(episode_cost[i])
        if self.cost_ub_epsilon > 0:
            logs["kl"] = float(kl.mean().item())
        return logs

    def _progress_text(self) -> str:
        logs = getattr(self, "_last_logs", {})
        if not logs:
            return ""
        lam = ",".join(f"{logs[f'lagrangian/multiplier/{n}']:.2f}" for n in self.cost_names)
        return f"nu_loss={logs['nu_loss']:.3g} actor_loss={logs['actor_loss']:.3g} lambda={lam}"
