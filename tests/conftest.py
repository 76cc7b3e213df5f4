"""Shared fixtures: small real datasets built in a temp folder."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")




def make_random_dataset(n_episodes=20, obs_dim=4, act_dim=2, n_costs=1, seed=0, max_len=30):
    """A synthetic dataset with episodes of varied length, reward and cost."""
    from diam.datasets import OfflineDataset

    rng = np.random.default_rng(seed)
    lengths = rng.integers(5, max_len, size=n_episodes)
    t = int(lengths.sum())
    terminals = np.zeros(t, dtype=bool)
    timeouts = np.zeros(t, dtype=bool)
    ends = np.cumsum(lengths) - 1
    timeouts[ends] = True
    return OfflineDataset(
        observations=rng.normal(size=(t, obs_dim)).astype(np.float32),
        next_observations=rng.normal(size=(t, obs_dim)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(t, act_dim)).astype(np.float32),
        rewards=rng.uniform(0, 1, size=t).astype(np.float32),
        costs=(rng.uniform(size=(t, n_costs)) < 0.3).astype(np.float32),
        terminals=terminals,
        timeouts=timeouts,
        cost_names=["cost"] if n_costs == 1 else [f"c{i}" for i in range(n_costs)],
        attrs={"env_id": "diam/BallCircle-v0"},
    )


def make_ball_dataset(n_episodes=20, **kw):
    """A random dataset with BallCircle's sizes (obs 8, act 2), tagged with that task."""
    ds = make_random_dataset(n_episodes=n_episodes, obs_dim=8, act_dim=2, **kw)
    ds.attrs["env_id"] = "diam/BallCircle-v0"
    return ds


@pytest.fixture
def ball_dataset():
    return make_ball_dataset()


@pytest.fixture
def random_dataset():
    return make_random_dataset()
