"""What the offline learners' critic targets share: the episode length L and the cost-Q threshold
that turns an episode cost limit into a per-step one. Target networks follow their critics with
SB3's ``polyak_update``."""

from __future__ import annotations

import numpy as np

from diam.datasets import Trajectories
from diam.errors import DiamError

# L when neither a task nor a dataset says (a model set up before it has data).
DEFAULT_EPISODE_LENGTH = 1000


def longest_episode(traj: Trajectories) -> int:
    return int(traj.lengths.max())


def episode_length(env_id: str | None, traj: Trajectories | None = None, default: int = DEFAULT_EPISODE_LENGTH) -> int:
    """The task's time limit when diam knows the task, else the longest episode in the data, else ``default``."""
    if env_id:
        from diam.wrappers import resolve_task

        try:
            return int(resolve_task(env_id).max_episode_steps)
        except DiamError:  # a task diam does not know: fall back to the data
            pass
    return default if traj is None else longest_episode(traj)


def q_threshold(cost_limits, gamma: float, episode_len: int) -> np.ndarray:
    """Episode cost limit kappa -> threshold on the discounted cost Q (OSRL's qc_thres):
    kappa (1 - gamma^L) / (1 - gamma) / L, the per-step share of kappa summed with discount."""
    kappa = np.asarray(cost_limits, dtype=np.float64)
    if gamma >= 1:
        return kappa.copy()
    return kappa * (1 - gamma**episode_len) / (1 - gamma) / episode_len



def value_per_episode_cost(traj: Trajectories, probabilities: np.ndarray, gamma: float, timed_out: np.ndarray) -> float:
    """How much a critic's discounted cost value rises per unit of episode cost, on the states the
    sampler draws (trajectory k with probability p_k, a step uniformly inside it).

    A cost of one per episode, spread evenly over its L_k steps, has at each step the discounted
    to-go value a bootstrapped critic converges to (through time-outs, as the critics here do);
    the answer is its mean over sampled states. For L-step episodes cut by time-outs it is
    1 / (L (1 - gamma)) at every state; for one-step episodes that terminate, exactly 1.
    Closed form per trajectory (no pass over the transitions: it runs whenever data is attached).
    """
    lengths = traj.lengths.astype(np.float64)
    if gamma >= 1:  # undiscounted: (L - t) / L averaged over t, no tail
        per_trajectory = (lengths + 1) / (2 * lengths)
    else:
        stationary = 1.0 / (lengths * (1 - gamma))
        # A terminating episode loses the tail: mean over t of gamma^(L - t) = gamma (1 - gamma^L) / ((1 - gamma) L).
        lost = gamma * (1 - np.power(gamma, lengths)) / ((1 - gamma) * lengths)
        per_trajectory = np.where(np.asarray(timed_out, dtype=bool), stationary, stationary * (1 - lost))
    return float(np.asarray(probabilities) @ per_trajectory)


def value_per_episode_cost_at_start(traj: Trajectories, gamma: float, timed_out: np.ndarray) -> float:
    """``value_per_episode_cost`` at the episodes' first states (every trajectory alike): for
    episodes cut by time-outs the same 1 / (L (1 - gamma)); for a terminating one the discounted
    sum of its L evenly spread steps, (1 - gamma^L) / ((1 - gamma) L)."""
    lengths = traj.lengths.astype(np.float64)
    if gamma >= 1:
        return 1.0
    stationary = 1.0 / (lengths * (1 - gamma))
    ending = (1 - np.power(gamma, lengths)) / ((1 - gamma) * lengths)
    return float(np.where(np.asarray(timed_out, dtype=bool), stationary, ending).mean())
