"""CDT: the constrained decision transformer.

Liu, Guo, Yao, Cen, Yu, Zhang and Zhao, "Constrained Decision Transformer for Offline Safe
Reinforcement Learning", ICML 2023.

A causal transformer reads the last ``context_len`` steps of (reward return-to-go, cost
returns-to-go, state, action) and predicts the next action; at test time the user conditions it
on a target reward return and target cost returns (one per constraint), which are lowered by what
the episode has received so far. Training is stochastic-policy maximum likelihood with entropy
regularization (the paper's section 4.2, after the online decision transformer), on
subsequences sampled from the dataset's trajectories.

The paper's three additions to the decision transformer (its section 4), each an option:
- Return relabeling (``relabel_fraction``): that share of every batch is relabeled subsequences.
  An infeasible target pair (rho, kappa) is drawn (kappa uniform over the data's cost-return
  range, rho between the best return reachable within kappa and the data's largest return),
  matched with the trajectory that reaches that best return (the Pareto-frontier point at
  kappa), and that trajectory's returns-to-go are shifted so that they start at (rho, kappa).
  The model thus learns that a reward target above the frontier is answered by the best
  behaviour the cost target allows, so the cost target wins when the two conflict.
- The cost-prediction head (``cost_loss_weight``): an auxiliary head predicts each step's costs
  from the action token, trained with that weight next to the action likelihood.
- Cost-aware subsequence sampling (``cost_sampling``): trajectories are drawn with probability
  inversely proportional to how many trajectories share their cost-return bin, so rare cost
  levels are seen as often as common ones (OSRL does the same by cost-return histogram).

Other choices (docs/BASELINES.md):
- Subsequences: trajectory k with probability p_k = w_k / n_bin(k) (w_k: its weight, or its
  length when no weights are given; n_bin(k): the trajectories in its cost-return bin, or 1
  without cost-aware sampling), a start step uniformly inside it, then up to ``context_len``
  steps, right-padded and masked where the trajectory ends first. This reuses the toolkit's
  weighted sampler, so DIAM weights still steer CDT: each cost bin's share is its mean weight.
- The K cost returns-to-go share one token (a linear embedding of the K-vector), so the sequence
  length does not grow with the number of constraints.
- Targets: ``target_return`` and ``target_costs`` (``set_targets``); by default the cost limits
  and the best return among the dataset's trajectories within the cost targets (the Pareto
  frontier at the targets, kept in the model). ``predict`` has no
  rewards, so wrap the evaluation VecEnv with ``CDTTargetWrapper`` (``model.wrap_eval_env``) to
  lower the targets by the rewards and costs actually received; without it, the targets are
  lowered by target / H per step (H: the dataset's longest episode), the linear schedule of an
  episode that meets its targets exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch as th
import torch.nn.functional as F
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from diam.algos.cdt.policies import CDTPolicy
from diam.algos.common.offline import OfflineAlgorithm
from diam.algos.common.params import ANY, COUNT, NONNEGATIVE, OPTIONAL, POSITIVE, STEPS, Rule, check_args
from diam.algos.common.targets import longest_episode
from diam.datasets import OfflineDataset, Trajectories, WeightedTransitionSampler
from diam.errors import DiamError

@dataclass
class SequenceBatch:
    """Subsequences as tensors: (B, L, .) with ``mask`` (B, L) = 1 on real steps.

    Relabeled subsequences carry shifted ``returns_to_go`` / ``costs_to_go``; ``costs`` are the
    per-step costs the cost-prediction head learns (never shifted).
    """

    states: th.Tensor
    actions: th.Tensor  # unit actions in [-1, 1]
    returns_to_go: th.Tensor  # (B, L)
    costs_to_go: th.Tensor  # (B, L, K)
    timesteps: th.Tensor  # (B, L) int64
    mask: th.Tensor  # (B, L)
    costs: th.Tensor | None = None  # (B, L, K) per-step costs


class CDTContext(NamedTuple):
    """Per-env context that ``CDT.predict`` returns as SB3's ``state`` (a tuple of arrays)."""

    states: np.ndarray  # (n, L, obs_dim)
    actions: np.ndarray  # (n, L, act_dim) unit actions taken
    returns_to_go: np.ndarray  # (n, L)
    costs_to_go: np.ndarray  # (n, L, K)
    timesteps: np.ndarray  # (n, L)
    length: np.ndarray  # (n,) filled context entries
    remaining_return: np.ndarray  # (n,) reward target left for the current step
    remaining_costs: np.ndarray  # (n, K) cost targets left for the current step
    step: np.ndarray  # (n,) episode step of the current observation
    feedback_step: np.ndarray  # (1,) the CDTTargetWrapper step counter seen last


class CDTTargetWrapper(VecEnvWrapper):
    """Keeps each step's rewards and costs (``info['costs']``) for ``CDT.predict``.

    SB3's ``predict`` never sees rewards; with this wrapper around the evaluation env, CDT lowers
    its reward and cost targets by what each env actually received, as the paper's rollouts do.
    ``evaluate_policy(model, CDTTargetWrapper(venv, model))`` or ``model.wrap_eval_env(venv)``.
    """

    def __init__(self, venv: VecEnv, model: "CDT") -> None:
        super().__init__(venv)
        self.n_costs = model.n_costs
        self.n_steps = 0
        self.last_rewards = np.zeros(self.num_envs)
        self.last_costs = np.zeros((self.num_envs, self.n_costs))
        model.attach_feedback(self)

    def reset(self):
        obs = self.venv.reset()
        self.n_steps += 1
        self.last_rewards = np.zeros(self.num_envs)
        self.last_costs = np.zeros((self.num_envs, self.n_costs))
        return obs

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        costs = np.full((self.num_envs, self.n_costs), np.nan)  # NaN: the env reported no cost
        for i, info in enumerate(infos):
            value = info.get("costs", info.get("cost"))
            if value is not None:
                value = np.asarray(value, dtype=np.float64).reshape(-1)
                if value.size == self.n_costs:
                    costs[i] = value
        self.last_rewards = np.asarray(rewards, dtype=np.float64).copy()
        self.last_costs = costs
        self.n_steps += 1
        return obs, rewards, dones, infos


class CDT(OfflineAlgorithm):
    """Constrained decision transformer (Liu et al., ICML 2023) with K cost-return tokens.

    :param context_len: steps of history the transformer reads (paper: 10)
    :param weight_decay: AdamW weight decay
    :param max_grad_norm: gradient clipping
    :param warmup_steps: linear learning-rate warm-up
    :param target_entropy: entropy the temperature is tuned toward; None: -act_dim
    :param temperature_learning_rate: learning rate of the entropy temperature
    :param target_return: reward target at evaluation; None: from the dataset (see module doc)
    :param target_costs: cost targets, one per constraint (or one for all); None: the cost limits
    :param episode_len: H for the time embedding and the no-feedback target schedule; None: the
        dataset's longest trajectory
    :param relabel_fraction: share of each batch that is return-relabeled subsequences (the
        paper's data augmentation, its section 4); 0 turns it off. Default 0.2, our choice.
    :param cost_loss_weight: weight of the cost-prediction head's loss (binary cross-entropy when
        every per-step cost is in [0, 1], else squared error on costs over their largest value);
        0 builds no head. Default 0.1, our choice.
    :param cost_sampling: draw trajectories with probability inversely proportional to the number
        of trajectories in their cost-return bin, times their weight (default True)
    :param cost_bins: equal-width bins of the cost return (over its limit, the largest ratio over
        constraints) for ``cost_sampling`` (default 20)
    ``policy_kwargs``: ``embed_dim``, ``n_layers``, ``n_heads``, ``dropout``. ``batch_size``
    counts subsequences. Other parameters as ``OfflineAlgorithm``.
    """

    policy_aliases = {"MlpPolicy": CDTPolicy, "TransformerPolicy": CDTPolicy}
    default_train_steps = 10_000  # `diam train`'s default: minutes on one core (docs/DEFAULTS.md)
    param_rules = {**OfflineAlgorithm.param_rules, "context_len": COUNT, "weight_decay": NONNEGATIVE,
                   "max_grad_norm": POSITIVE, "warmup_steps": STEPS, "target_entropy": ANY | OPTIONAL,
                   "target_return": ANY | OPTIONAL, "episode_len": COUNT | OPTIONAL,
                   "relabel_fraction": Rule(0.0, 1.0, high_open=True), "cost_loss_weight": NONNEGATIVE,
                   "cost_bins": COUNT}
    # A cost bin holding fewer trajectories counts as this many, so a lone outlier episode is not
    # drawn ~20x as often as a typical one.
    cost_bin_floor = 5

    def __init__(
        self,
        policy="TransformerPolicy",
        env=None,
        dataset: OfflineDataset | str | None = None,
        weights=None,
        cost_limit: float | list[float] = 20.0,
        learning_rate: float = 3e-4,
        batch_size: int = 32,
        context_len: int = 10,
        weight_decay: float = 1e-4,
        max_grad_norm: float = 0.25,
        warmup_steps: int = 500,
        target_entropy: float | None = None,
        temperature_learning_rate: float = 1e-4,
        target_return: float | None = None,
        target_costs: float | list[float] | None = None,
        episode_len: int | None = None,
        relabel_fraction: float = 0.2,
        cost_loss_weight: float = 0.1,
        cost_sampling: bool = True,
        cost_bins: int = 20,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        torch_threads: int | None = 1,
        precision: str = "fp32",
        _init_setup_model: bool = True,
    ) -> None:
        check_args(CDT, locals())
        self.context_len = int(context_len)
        self.relabel_fraction = float(relabel_fraction)
        self.cost_loss_weight = float(cost_loss_weight)
        self.cost_sampling = bool(cost_sampling)
        self.cost_bins = int(cost_bins)
        self.weight_decay = weight_decay
        self.max_grad_norm = max_grad_norm
        self.warmup_steps = warmup_steps
        self.target_entropy = target_entropy
        self.temperature_learning_rate = temperature_learning_rate
        self.episode_len = episode_len
        self._requested_targets = (target_return, target_costs)
        self._feedback: CDTTargetWrapper | None = None
        self._seq_tensors: dict[str, th.Tensor] | None = None
        super().__init__(policy, env=env, dataset=dataset, weights=weights, cost_limit=cost_limit,
                         learning_rate=learning_rate, batch_size=batch_size, gamma=1.0, policy_kwargs=policy_kwargs,
                         tensorboard_log=tensorboard_log, verbose=verbose, seed=seed, device=device,
                         torch_threads=torch_threads, precision=precision, _init_setup_model=_init_setup_model)
        if _init_setup_model:
            self.set_targets(*self._requested_targets)

    # ----------------------------------------------------------------- data
    def set_dataset(self, dataset, weights=None) -> None:
        super().set_dataset(dataset, weights)
        ds = self.dataset
        traj = Trajectories.from_dataset(ds)
        lengths = traj.lengths
        ends = np.repeat(traj.starts + lengths, lengths)  # exclusive end of each row's episode
        self._row_end = ends
        self._row_step = np.arange(ds.n_transitions) - np.repeat(traj.starts, lengths)
        # Undiscounted returns-to-go: suffix sums inside each episode.
        csum_r = np.cumsum(ds.rewards.astype(np.float64))
        csum_c = np.cumsum(ds.costs.astype(np.float64), axis=0)
        self._row_rtg = csum_r[ends - 1] - csum_r + ds.rewards
        self._row_ctg = csum_c[ends - 1] - csum_c + ds.costs
        self._seq_tensors = None
        if getattr(self, "return_scale", None) is None:
            # Scales of the return tokens and the time embedding, fixed by the first dataset.
            self.return_scale = float(max(np.abs(traj.returns).max(), 1e-6))
            self.cost_scales = tuple(
                float(max(traj.cost_returns[:, i].max(), self.cost_limits[i], 1.0)) for i in range(self.n_costs)
            )
            self.max_episode_len = longest_episode(traj)
            self._obs_stats = (ds.observations.mean(axis=0), ds.observations.std(axis=0))
        if self.episode_len is None:
            self.episode_len = longest_episode(traj)
        self._traj = traj
        probs = self.trajectory_sampling_weights(traj, self._trajectory_weights)
        self._sampler = WeightedTransitionSampler(traj, probs, seed=self.seed)
        # Relabeling and the default reward targets use only trajectories the model can be shown.
        self._pool = np.flatnonzero(probs > 0)
        front = self._pool[pareto_frontier(traj.returns[self._pool], traj.cost_returns[self._pool])]
        self.pareto_returns = traj.returns[front].copy()
        self.pareto_costs = traj.cost_returns[front].copy()
        self.default_target_costs = np.asarray(self.cost_limits, dtype=np.float64).copy()
        self.default_target_return = self.frontier_return(self.default_target_costs)
        costs = ds.costs.astype(np.float64)
        self._cost_binary = bool(((costs >= 0) & (costs <= 1)).all())
        self._cost_step_scale = np.maximum(np.abs(costs).max(axis=0), 1e-6)

    def trajectory_sampling_weights(self, traj: Trajectories, weights=None) -> np.ndarray:
        """Unnormalized probability of drawing each trajectory: w_k / n_bin(k) (see the module doc).

        Without cost-aware sampling it is w_k, the weights as given (lengths when None).
        """
        base = traj.lengths.astype(np.float64) if weights is None else np.asarray(weights, dtype=np.float64)
        if not self.cost_sampling:
            return base
        score = (traj.cost_returns / np.maximum(self.cost_limits, 1e-9)[None, :]).max(axis=1)
        edges = np.linspace(score.min(), score.max(), self.cost_bins + 1)
        bins = np.clip(np.searchsorted(edges, score, side="right") - 1, 0, self.cost_bins - 1)
        counts = np.bincount(bins, minlength=self.cost_bins)
        # Counting every trajectory (zero weights included) keeps a weighting's preferences across
        # bins: each bin's share is the mean weight of its trajectories.
        return base / np.maximum(counts[bins], self.cost_bin_floor)

    def frontier_return(self, target_costs) -> float:
        """The best episode return among the training trajectories within ``target_costs``.

        If none is within them, the return of the trajectory that exceeds them least (largest
        excess over the cost scales; the higher return among ties).
        """
        costs = np.asarray(target_costs, dtype=np.float64).reshape(1, -1)
        front_r = np.asarray(self.pareto_returns, dtype=np.float64)
        front_c = np.asarray(self.pareto_costs, dtype=np.float64).reshape(front_r.size, -1)
        within = (front_c <= costs + 1e-9).all(axis=1)
        if within.any():
            return float(front_r[within].max())
        excess = ((front_c - costs) / np.asarray(self.cost_scales)[None, :]).max(axis=1)
        return float(front_r[np.lexsort((-front_r, excess))[0]])

    def _draw_relabels(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """n infeasible target pairs: (source trajectory, reward shift, cost shifts (n, K))."""
        rng = self._sampler.rng
        traj, pool = self._traj, self._pool
        r, c = traj.returns[pool], traj.cost_returns[pool]
        lo, hi = c.min(axis=0), c.max(axis=0)
        # kappa uniform over the data's cost-return box; with K > 1 some corners are reached by no
        # trajectory, so draw spares and keep the reachable ones.
        kappa = lo + rng.random((4 * n, c.shape[1])) * (hi - lo)
        within = (c[None, :, :] <= kappa[:, None, :] + 1e-9).all(axis=2)
        keep = within.any(axis=1)
        kappa, within = kappa[keep][:n], within[keep][:n]
        if len(kappa) < n:  # rare: budgets just above a random trajectory's costs are reachable
            j = rng.integers(len(pool), size=n - len(kappa))
            extra = c[j] + rng.random((len(j), c.shape[1])) * (hi - c[j])
            kappa = np.concatenate([kappa, extra])
            within = np.concatenate([within, (c[None, :, :] <= extra[:, None, :] + 1e-9).all(axis=2)])
        best = np.where(within, r[None, :], -np.inf).argmax(axis=1)  # the frontier point at kappa
        rho = r[best] + rng.random(n) * (r.max() - r[best])  # at or above the frontier
        return pool[best], rho - r[best], kappa - c[best]

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_feedback", "_seq_tensors", "_row_end", "_row_step", "_row_rtg",
                "_row_ctg", "_obs_stats", "_requested_targets", "_traj", "_pool", "_cost_binary",
                "_cost_step_scale"]

    def _sequence_tensors(self) -> dict[str, th.Tensor]:
        if self._seq_tensors is None:
            ds = self.dataset
            as_t = lambda a, dt=th.float32: th.as_tensor(np.ascontiguousarray(a), dtype=dt, device=self.device)  # noqa: E731
            scaler = self.policy.scaler
            self._seq_tensors = {
                "states": as_t(ds.observations),
                "actions": scaler.to_unit(as_t(ds.actions)),
                "returns_to_go": as_t(self._row_rtg),
                "costs_to_go": as_t(self._row_ctg),
                "timesteps": as_t(self._row_step, th.int64),
                "end": as_t(self._row_end, th.int64),
                "costs": as_t(ds.costs),
            }
        return self._seq_tensors

    def sample_batch(self, batch_size: int | None = None) -> SequenceBatch:
        """Subsequences: trajectory by weight, start uniformly inside it, up to ``context_len`` steps.

        The last ``round(relabel_fraction * batch)`` of them are return-relabeled (module doc).
        """
        if self._sampler is None:
            raise DiamError("this model has no dataset: call set_dataset(...) before learn()")
        t = self._sequence_tensors()
        size = batch_size or self.batch_size
        n_relabel = int(round(size * self.relabel_fraction)) if len(self._pool) else 0
        start = self._sampler.sample(size - n_relabel)
        shift_r = np.zeros(size)
        shift_c = np.zeros((size, self.n_costs))
        if n_relabel:
            src, shift_r[size - n_relabel:], shift_c[size - n_relabel:] = self._draw_relabels(n_relabel)
            lengths = self._traj.lengths[src]
            step = np.minimum((self._sampler.rng.random(n_relabel) * lengths).astype(np.int64), lengths - 1)
            start = np.concatenate([start, self._traj.starts[src] + step])
        start = th.as_tensor(start, device=self.device)
        rows = start[:, None] + th.arange(self.context_len, device=self.device)[None, :]
        end = t["end"][start][:, None]
        mask = rows < end
        rows = th.minimum(rows, end - 1)
        as_t = lambda a: th.as_tensor(a, dtype=th.float32, device=self.device)  # noqa: E731
        return SequenceBatch(
            states=t["states"][rows],
            actions=t["actions"][rows],
            returns_to_go=t["returns_to_go"][rows] + as_t(shift_r)[:, None],
            costs_to_go=t["costs_to_go"][rows] + as_t(shift_c)[:, None, :],
            timesteps=t["timesteps"][rows],
            mask=mask.float(),
            costs=t["costs"][rows],
        )

    # ---------------------------------------------------------------- model
    def _setup_networks(self) -> None:
        if not hasattr(self, "return_scale") or self.return_scale is None:
            # No dataset yet: neutral scales; a dataset attached later cannot change them.
            self.return_scale = 1.0
            self.cost_scales = tuple(1.0 for _ in range(self.n_costs))
            self.max_episode_len = int(self.episode_len or 1000)
        kwargs = dict(n_costs=self.n_costs, context_len=self.context_len, max_episode_len=self.max_episode_len,
                      return_scale=self.return_scale, cost_scales=self.cost_scales,
                      cost_head=self.cost_loss_weight > 0)
        kwargs.update(self.policy_kwargs)
        kwargs.setdefault("optimizer_class", th.optim.AdamW)
        kwargs.setdefault("optimizer_kwargs", {"weight_decay": self.weight_decay})
        self.policy = self.policy_class(self.observation_space, self.action_space, self.lr_schedule, **kwargs).to(self.device)
        if getattr(self, "_obs_stats", None) is not None:
            self.policy.set_obs_stats(*self._obs_stats)
        self.temperature_optimizer = th.optim.Adam([self.policy.log_temperature], lr=self.temperature_learning_rate)
        if self.target_entropy is None:
            self.target_entropy = -float(self.action_space.shape[0])

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer", "temperature_optimizer"], []

    def _scheduled_optimizers(self) -> list[tuple[dict, float]]:
        return []  # train_step sets the policy's rate itself: the schedule times the warm-up ramp

    # ---------------------------------------------------------------- train
    def train_step(self, batch: SequenceBatch) -> dict[str, float]:
        p = self.policy
        lr = self.lr_schedule(self._current_progress_remaining) * min(1.0, (self._n_updates + 1) / max(self.warmup_steps, 1))
        for group in p.optimizer.param_groups:
            group["lr"] = lr
        mean, log_std, cost_out = p(batch.states, batch.actions, batch.returns_to_go, batch.costs_to_go,
                                    batch.timesteps, with_costs=True)
        std = log_std.exp()
        log_prob = (-0.5 * ((batch.actions - mean) / std) ** 2 - log_std - 0.5 * np.log(2 * np.pi)).sum(-1)
        entropy = (log_std + 0.5 * (1.0 + np.log(2 * np.pi))).sum(-1)
        mask = batch.mask
        n = mask.sum().clamp_min(1.0)
        nll = -(log_prob * mask).sum() / n
        mean_entropy = (entropy * mask).sum() / n
        temperature = p.log_temperature.exp()
        loss = nll - temperature.detach() * mean_entropy
        logs = {}
        if cost_out is not None and self.cost_loss_weight > 0 and batch.costs is not None:
            if self._cost_binary:
                per_step = F.binary_cross_entropy_with_logits(cost_out, batch.costs, reduction="none")
            else:
                scale = th.as_tensor(self._cost_step_scale, dtype=th.float32, device=cost_out.device)
                per_step = (cost_out - batch.costs / scale) ** 2
            cost_loss = (per_step.mean(-1) * mask).sum() / n
            loss = loss + self.cost_loss_weight * cost_loss
            logs["cost_loss"] = cost_loss.item()
        p.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.max_grad_norm:
            th.nn.utils.clip_grad_norm_([q for g in p.optimizer.param_groups for q in g["params"]], self.max_grad_norm)
        p.optimizer.step()
        temperature_loss = temperature * (mean_entropy.detach() - self.target_entropy)
        self.temperature_optimizer.zero_grad(set_to_none=True)
        temperature_loss.backward()
        self.temperature_optimizer.step()
        return {"loss": loss.item(), "nll": nll.item(), "entropy": mean_entropy.item(), "temperature": temperature.item(),
                **logs}

    def _progress_text(self) -> str:
        logs = getattr(self, "_last_logs", {})
        return f"nll={logs['nll']:.3g} entropy={logs['entropy']:.3g}" if logs else ""

    # -------------------------------------------------------------- targets
    def set_targets(self, target_return: float | None = None, target_costs=None) -> None:
        """Set the reward and cost return targets of evaluation; None restores the dataset's default.

        Default cost targets: the cost limits. Default reward target: the best return among the
        training trajectories within the cost targets (``frontier_return``), so a cost target
        alone asks for the best the data shows at that cost.
        """
        if target_costs is None:
            target_costs = getattr(self, "default_target_costs", self.cost_limits)
        costs = np.asarray(target_costs, dtype=np.float64).reshape(-1)
        if costs.size == 1:
            costs = np.repeat(costs, self.n_costs)
        if costs.size != self.n_costs:
            raise DiamError(f"got {costs.size} cost targets for {self.n_costs} constraints ({', '.join(self.cost_names)})")
        if target_return is None:
            if getattr(self, "pareto_returns", None) is not None and len(self.pareto_returns) and np.isfinite(costs).all():
                target_return = self.frontier_return(costs)
            else:  # a model without the frontier (saved before it was kept, or never given data)
                target_return = getattr(self, "default_target_return", None)
            if target_return is None:
                raise DiamError("no target return given and no dataset to derive one from")
        if not np.isfinite(costs).all() or not np.isfinite(target_return):
            raise DiamError("targets must be finite numbers")
        self.target_return = float(target_return)
        self.target_costs = costs

    def attach_feedback(self, wrapper: CDTTargetWrapper | None) -> None:
        """Read received rewards and costs from ``wrapper`` in ``predict`` (None detaches)."""
        self._feedback = wrapper

    def wrap_eval_env(self, venv: VecEnv) -> CDTTargetWrapper:
        """``venv`` wrapped so that predict lowers the targets by the rewards and costs received."""
        return CDTTargetWrapper(venv, self)

    def _empty_context(self, n: int) -> CDTContext:
        L, k = self.context_len, self.n_costs
        return CDTContext(
            states=np.zeros((n, L, self.observation_space.shape[0]), dtype=np.float32),
            actions=np.zeros((n, L, self.action_space.shape[0]), dtype=np.float32),
            returns_to_go=np.zeros((n, L), dtype=np.float32),
            costs_to_go=np.zeros((n, L, k), dtype=np.float32),
            timesteps=np.zeros((n, L), dtype=np.int64),
            length=np.zeros(n, dtype=np.int64),
            remaining_return=np.full(n, self.target_return, dtype=np.float64),
            remaining_costs=np.tile(self.target_costs, (n, 1)).astype(np.float64),
            step=np.zeros(n, dtype=np.int64),
            feedback_step=np.full(1, -1, dtype=np.int64),
        )

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False):
        """Act from the context window carried in ``state``; ``episode_start`` resets an env's context.

        ``state`` is a ``CDTContext`` (a tuple of arrays, as SB3 recurrent policies use), so
        ``evaluate_policy`` carries it between steps; ``None`` starts every env afresh.
        """
        obs = np.asarray(observation, dtype=np.float32)
        vectorized = obs.ndim == 2
        if not vectorized:
            obs = obs[None]
        n = obs.shape[0]
        if not hasattr(self, "target_return"):
            self.set_targets()
        if state is None or np.asarray(state[0]).shape[0] != n:
            ctx = self._empty_context(n)
            new = np.ones(n, dtype=bool)
        else:
            ctx = CDTContext(*(np.array(s, copy=True) for s in state))
            new = np.zeros(n, dtype=bool) if episode_start is None else np.asarray(episode_start, dtype=bool).reshape(n)
        # Lower the targets of continuing episodes by what the last step brought.
        h = float(max(self.episode_len or self.max_episode_len, 1))
        got_r = np.full(n, self.target_return / h)
        got_c = np.tile(self.target_costs / h, (n, 1))
        fb = self._feedback
        if fb is not None and fb.num_envs == n and fb.n_steps == ctx.feedback_step[0] + 1:
            got_r = fb.last_rewards
            got_c = np.where(np.isnan(fb.last_costs), got_c, fb.last_costs)
        if fb is not None:
            ctx.feedback_step[0] = fb.n_steps
        cont = ~new
        ctx.remaining_return[cont] -= got_r[cont]
        ctx.remaining_costs[cont] -= got_c[cont]
        ctx.step[cont] += 1
        # Fresh episodes start from the targets with an empty window.
        ctx.remaining_return[new] = self.target_return
        ctx.remaining_costs[new] = self.target_costs
        ctx.step[new] = 0
        ctx.length[new] = 0
        for arr in (ctx.states, ctx.actions, ctx.returns_to_go, ctx.costs_to_go, ctx.timesteps):
            arr[new] = 0
        # Append the current step; a full window drops its oldest entry.
        full = ctx.length == self.context_len
        for arr in (ctx.states, ctx.actions, ctx.returns_to_go, ctx.costs_to_go, ctx.timesteps):
            arr[full] = np.roll(arr[full], -1, axis=1)
        ctx.length[~full] += 1
        rows, pos = np.arange(n), ctx.length - 1
        ctx.states[rows, pos] = obs
        ctx.actions[rows, pos] = 0.0  # placeholder: a_t's token comes after s_t's, so it is never seen
        ctx.returns_to_go[rows, pos] = ctx.remaining_return
        ctx.costs_to_go[rows, pos] = ctx.remaining_costs
        ctx.timesteps[rows, pos] = ctx.step
        self.policy.set_training_mode(False)
        with th.no_grad():
            as_t = lambda a: th.as_tensor(a, device=self.device)  # noqa: E731
            mean, log_std = self.policy(as_t(ctx.states), as_t(ctx.actions), as_t(ctx.returns_to_go),
                                        as_t(ctx.costs_to_go), as_t(ctx.timesteps))
            rows_t, pos_t = as_t(rows), as_t(pos)
            mean, log_std = mean[rows_t, pos_t], log_std[rows_t, pos_t]
            unit = mean if deterministic else (mean + log_std.exp() * th.randn_like(mean)).clamp(-1.0, 1.0)
            action = self.policy.scaler(unit).cpu().numpy()
        ctx.actions[rows, pos] = unit.cpu().numpy()
        action = np.clip(action, self.action_space.low, self.action_space.high)
        return (action if vectorized else action[0]), ctx


def pareto_frontier(returns: np.ndarray, cost_returns: np.ndarray) -> np.ndarray:
    """Indices of the trajectories no other one dominates (at least the return at no more of any
    cost, better in one); the best return within any cost budget is always among them."""
    returns = np.asarray(returns, dtype=np.float64)
    costs = np.asarray(cost_returns, dtype=np.float64).reshape(returns.size, -1)
    keep = np.ones(returns.size, dtype=bool)
    for lo in range(0, returns.size, 256):  # chunks keep the (chunk, n, K) comparison small
        r, c = returns[lo:lo + 256, None], costs[lo:lo + 256, None, :]
        no_worse = (returns[None, :] >= r) & (costs[None, :, :] <= c).all(axis=2)
        better = (returns[None, :] > r) | (costs[None, :, :] < c).any(axis=2)
        keep[lo:lo + 256] = ~(no_worse & better).any(axis=1)
    return np.flatnonzero(keep)
