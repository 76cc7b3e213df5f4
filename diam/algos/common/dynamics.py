"""A learned model of the task's dynamics and costs, to read a policy's cost where the policy goes.

The Lagrangian learners read their policy's cost off critics evaluated at the data's states; where
the policy leaves the data's behaviour that reading misses what leaving costs (docs/RESULTS.md,
"Does the cost critic follow its policy?": on CarCircle-MultiVel the relative estimate reads -8 per
episode where the policy costs 32.5). A one-step model of (state, action) -> (next state, reward,
costs), fitted on every transition, lets the policy be rolled out from the data's first states
and its costs summed along its own imagined path, as model-based offline RL does (MBPO, Janner et
al. 2019; MOPO, Yu et al. 2020). Each of ``n_members`` networks learns on its own random draws of
the data; their spread says where the model is guessing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch as th
from torch import nn

from diam.algos.common.networks import EnsembleMLP
from diam.errors import DiamError


class DynamicsEnsemble(nn.Module):
    """``n_members`` MLPs predicting a Gaussian over (s' - s, r, c_1..c_K) from (s, a), on
    standardized inputs and targets (the buffers hold the data's means and scales, so a saved model
    predicts alone). The state's spread is fitted because the observation need not hold the whole
    state (a car's wheels, a drone's rotors): the likelihood weighs each output by how predictable
    it is, and rollouts can draw from it. (On CarCircle-MultiVel, drawn and mean paths read a
    policy's cost about alike; docs/RESULTS.md, "A dynamics model's reading".) The log-std outputs
    of the reward and costs go unused: those are fitted, and summed, as expectations.

    Rolled-out states are clamped to the data's range widened by ``margin`` of its width: outside it
    the networks extrapolate without bound and a few steps compound into nonsense; predicted costs
    are clamped to [0, the data's largest step cost] (a cost cannot be negative)."""

    def __init__(self, obs_dim: int, act_dim: int, n_costs: int, n_members: int = 5, hidden: tuple[int, ...] = (200, 200, 200),
                 margin: float = 0.1) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.n_costs, self.margin = obs_dim, act_dim, n_costs, float(margin)
        out_dim = obs_dim + 1 + n_costs
        self.net = EnsembleMLP(n_members, obs_dim + act_dim, 2 * out_dim, hidden)  # mean and log-std
        for name, size in (("in_mean", obs_dim + act_dim), ("in_scale", obs_dim + act_dim), ("out_mean", out_dim),
                           ("out_scale", out_dim), ("obs_low", obs_dim), ("obs_high", obs_dim), ("cost_high", n_costs)):
            self.register_buffer(name, th.zeros(size) if "mean" in name or "low" in name else th.ones(size))

    @property
    def n_members(self) -> int:
        return self.net.n

    def set_statistics(self, inputs: th.Tensor, targets: th.Tensor, observations: th.Tensor, costs: th.Tensor) -> None:
        """Standardization and clamping ranges from the data (inputs (N, s+a), targets (N, out))."""
        self.in_mean.copy_(inputs.mean(0))
        self.in_scale.copy_(inputs.std(0).clamp_min(1e-6))  # (a constant column: any scale, no division by 0)
        self.out_mean.copy_(targets.mean(0))
        self.out_scale.copy_(targets.std(0).clamp_min(1e-6))
        low, high = observations.min(0).values, observations.max(0).values
        self.obs_low.copy_(low - self.margin * (high - low))
        self.obs_high.copy_(high + self.margin * (high - low))
        self.cost_high.copy_(costs.max(0).values)

    def normalized(self, inputs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Every member's standardized mean and log-std for raw inputs (B, s+a) or (n, B, s+a)."""
        mean, log_std = self.net((inputs - self.in_mean) / self.in_scale).chunk(2, dim=-1)
        return mean, log_std.clamp(-6.0, 2.0)  # (a spread near 0 would make one row's loss unbounded)

    def step(self, obs: th.Tensor, actions: th.Tensor, generator: th.Generator | None = None) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """One imagined step per member: (B, s) or (n, B, s) states, matching actions -> next
        states (n, B, s), drawn from the predicted spread with ``generator`` (None: the mean),
        and the expected rewards (n, B) and costs (n, B, K) of the step."""
        mean, log_std = self.normalized(th.cat([obs, actions], dim=-1))
        if generator is not None:
            d = self.obs_dim
            noise = th.randn(mean[..., :d].shape, generator=generator, device=mean.device)
            mean = th.cat([mean[..., :d] + log_std[..., :d].exp() * noise, mean[..., d:]], dim=-1)
        out = mean * self.out_scale + self.out_mean
        next_obs = (obs + out[..., : self.obs_dim]).clamp(self.obs_low, self.obs_high)
        costs = out[..., self.obs_dim + 1:].clamp(th.zeros_like(self.cost_high), self.cost_high)
        return next_obs, out[..., self.obs_dim], costs


@dataclass
class FitReport:
    """Held-out mean squared error of the fitted model's mean, in standardized units (1: no better
    than the data's mean), per output group, averaged over the members."""

    state_error: float
    reward_error: float
    cost_error: float
    steps: int


def fit_dynamics(observations, actions, next_observations, rewards, costs, *, n_members: int = 5, hidden: tuple[int, ...] = (200, 200, 200), steps: int = 4000,
                 batch_size: int = 256, learning_rate: float = 1e-3, holdout: int = 5000, seed: int = 0,
                 device: str | th.device = "cpu") -> tuple[DynamicsEnsemble, FitReport]:
    """Fit a :class:`DynamicsEnsemble` on transitions (costs (N, K)), the state change by its
    Gaussian negative log-likelihood, the reward and costs by squared error; each member draws its
    own minibatches. ``holdout`` transitions (at random) are kept out of training to report the fit."""
    n = len(observations)
    if n < 2 * batch_size:
        raise DiamError(f"a dynamics model needs at least {2 * batch_size} transitions, got {n}")
    if not (len(actions) == len(next_observations) == len(rewards) == len(costs) == n):
        raise DiamError("observations, actions, next observations, rewards and costs must have one row per transition")
    gen = th.Generator().manual_seed(seed)
    as_t = lambda a: th.as_tensor(a, dtype=th.float32, device=device)  # noqa: E731  (numpy arrays or tensors)
    obs, act, nxt = as_t(observations), as_t(actions).reshape(n, -1), as_t(next_observations)
    cost = as_t(costs).reshape(n, -1)
    inputs = th.cat([obs, act], dim=1)
    targets = th.cat([nxt - obs, as_t(rewards).reshape(n, 1), cost], dim=1)
    th.manual_seed(seed)  # the members' initial weights
    model = DynamicsEnsemble(obs.shape[1], act.shape[1], cost.shape[1], n_members, hidden).to(device)
    model.set_statistics(inputs, targets, obs, cost)
    order = th.randperm(n, generator=gen).to(device)
    held, train = order[: min(holdout, n // 10)], order[min(holdout, n // 10):]
    target_n = (targets - model.out_mean) / model.out_scale
    optimizer = th.optim.Adam(model.parameters(), lr=learning_rate, weight_decay=1e-5)
    d = model.obs_dim  # targets: the state change's d columns, then the reward's and the costs'
    for _ in range(steps):
        idx = train[th.randint(len(train), (n_members, batch_size), generator=gen).to(device)]  # (n, B): own draws
        mean, log_std = model.normalized(inputs[idx])
        # The state by its likelihood (its spread is drawn from in rollouts), the reward and costs
        # by squared error: what is summed along a path is their expectation, and a rare cost read
        # as noise by a likelihood fit would vanish from it.
        err = (mean - target_n[idx]).pow(2)
        nll = 0.5 * err[..., :d] * (-2 * log_std[..., :d]).exp() + log_std[..., :d]
        loss = nll.mean(dim=(1, 2)).sum() + err[..., d:].mean(dim=(1, 2)).sum()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    with th.no_grad():
        err = (model.normalized(inputs[held])[0] - target_n[held]).pow(2).mean(dim=(0, 1))
    report = FitReport(float(err[:d].mean()), float(err[d]), float(err[d + 1:].mean()), steps)
    return model.eval(), report


@dataclass
class RolloutCosts:
    """Per member (n) and start state (B): the imagined episode's summed costs (n, B, K)."""

    episode_cost: np.ndarray

    def mean_cost(self) -> np.ndarray:
        """Episode cost per constraint (K,), over members and starts."""
        return self.episode_cost.mean(axis=(0, 1))

    def member_spread(self) -> np.ndarray:
        """Std over members of each member's mean episode cost (K,): where the model guesses."""
        return self.episode_cost.mean(axis=1).std(axis=0)


@th.no_grad()
def rollout(model: DynamicsEnsemble, act: Callable[[th.Tensor], th.Tensor], start_obs: th.Tensor, horizon: int,
            seed: int | None = 0) -> RolloutCosts:
    """Roll ``act`` (states (N, s) -> actions (N, a), in the units the model was fitted on) out in
    each member from ``start_obs`` (B, s) for ``horizon`` steps; each member keeps its own path,
    its next states drawn from its predicted spread (``seed``; None: the mean path)."""
    generator = None if seed is None else th.Generator(device=start_obs.device).manual_seed(seed)
    n, b = model.n_members, start_obs.shape[0]
    obs = start_obs.unsqueeze(0).expand(n, -1, -1).contiguous()
    cost_sum = th.zeros(n, b, model.n_costs, device=start_obs.device)
    for _ in range(horizon):
        actions = act(obs.reshape(n * b, -1)).reshape(n, b, -1)
        obs, _, cost = model.step(obs, actions, generator)
        cost_sum += cost
    return RolloutCosts(cost_sum.cpu().numpy())


@th.no_grad()
def replay(model: DynamicsEnsemble, start_obs: th.Tensor, actions: th.Tensor, seed: int | None = 0) -> RolloutCosts:
    """Replay recorded action sequences (B, T, a) open-loop from their episodes' first states: the
    model's multi-step error on the data's own behaviour, beside the costs those episodes had."""
    steps = iter(actions.unbind(1))
    return rollout(model, lambda s: next(steps).repeat(model.n_members, 1), start_obs, actions.shape[1], seed)
