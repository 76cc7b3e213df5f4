"""The shared critic-target pieces of the offline learners, against hand computations."""

import numpy as np
import pytest

from diam.algos.common.targets import q_threshold, value_per_episode_cost, value_per_episode_cost_at_start
from diam.datasets import Trajectories
from tests.helpers import make_random_dataset


def test_value_per_episode_cost_by_hand():
    ds = make_random_dataset(n_episodes=6, seed=2)
    traj = Trajectories.from_dataset(ds)
    p = np.full(traj.n, 1 / traj.n)
    gamma = 0.99
    # Every episode cut by its time limit: the bootstrapped value of cost 1/L per step is
    # 1 / (L (1 - gamma)) at every state, whatever L.
    got = value_per_episode_cost(traj, p, gamma, np.ones(traj.n, bool))
    assert got == pytest.approx(np.mean(1 / (traj.lengths * (1 - gamma))), rel=1e-12)
    # One-step episodes that terminate: a unit of episode cost is a unit of value.
    one = Trajectories(starts=np.arange(4), lengths=np.ones(4, int), returns=np.zeros(4), cost_returns=np.zeros((4, 1)), cost_names=("cost",))
    assert value_per_episode_cost(one, np.full(4, 0.25), gamma, np.zeros(4, bool)) == pytest.approx(1.0)
    # Terminating L-step episodes, by the geometric sum averaged over the steps.
    L = traj.lengths[0]
    only_first = np.eye(traj.n)[0]
    by_hand = np.mean([(1 - gamma ** (L - t)) / (1 - gamma) / L for t in range(L)])
    assert value_per_episode_cost(traj, only_first, gamma, np.zeros(traj.n, bool)) == pytest.approx(by_hand, rel=1e-12)


def test_value_per_episode_cost_at_start_by_hand():
    ds = make_random_dataset(n_episodes=6, seed=3)
    traj = Trajectories.from_dataset(ds)
    gamma = 0.95
    # Cut by time-outs: the same stationary value as at any state.
    got = value_per_episode_cost_at_start(traj, gamma, np.ones(traj.n, bool))
    assert got == pytest.approx(np.mean(1 / (traj.lengths * (1 - gamma))), rel=1e-12)
    # Terminating: the whole discounted sum of 1/L per step from the first state, per trajectory.
    by_hand = np.mean([sum(gamma**t / L for t in range(L)) for L in traj.lengths])
    assert value_per_episode_cost_at_start(traj, gamma, np.zeros(traj.n, bool)) == pytest.approx(by_hand, rel=1e-12)


def test_q_threshold_is_the_discounted_even_share():
    assert q_threshold([20.0], 0.99, 200)[0] == pytest.approx(20 * (1 - 0.99**200) / 0.01 / 200)
