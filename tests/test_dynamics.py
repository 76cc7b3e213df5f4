"""The learned dynamics model: it fits a real task's transitions, and a policy rolled out in it
costs what the same policy costs in the system the data came from."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from diam.algos.common.dynamics import DynamicsEnsemble, fit_dynamics, replay, rollout
from diam.errors import DiamError
from diam.wrappers import make_env
from tests.helpers import make_point_mass_dataset, point_mass_cost


def point_mass_data(n_episodes: int = 60, length: int = 50, seed: int = 0):
    ds = make_point_mass_dataset(n_episodes, length, seed)
    return ds.observations, ds.actions, ds.next_observations, ds.rewards, ds.costs


@pytest.fixture(scope="module")
def point_mass_model():
    obs, act, nxt, rew, cost = point_mass_data()
    return fit_dynamics(obs, act, nxt, rew, cost, n_members=3, hidden=(64, 64), steps=4000, holdout=300, seed=0)


def test_rollout_costs_what_the_system_costs(point_mass_model):
    model, report = point_mass_model
    assert report.state_error < 0.05, report  # (1 would be no better than the mean)
    start = th.zeros(8, 2)
    # Pushing at a constant 0.6 nears speed 0.6: over the limit from step 3 on (48 of 50 steps);
    # pushing back never is. The data's random pushes hold no such runs, so this is the model's
    # multi-step reading of a policy unlike the data's behaviour.
    for a in (0.6, -0.5):
        got = rollout(model, lambda s, a=a: th.full((s.shape[0], 1), a), start, 50).mean_cost()[0]
        want = point_mass_cost(lambda s, a=a: np.full((len(s), 1), a))
        assert abs(got - want) <= 0.15 * max(want, 1.0) + 1.0, (a, got, want)
    assert point_mass_cost(lambda s: np.full((len(s), 1), 0.6)) == 48.0


def test_replay_reproduces_recorded_costs(point_mass_model):
    model, _ = point_mass_model
    obs, act, _, _, cost = point_mass_data(n_episodes=10, seed=7)  # episodes the model never saw
    starts = th.as_tensor(obs.reshape(10, 50, 2)[:, 0])
    got = replay(model, starts, th.as_tensor(act.reshape(10, 50, 1)))
    recorded = cost.reshape(10, 50).sum(1)
    assert got.episode_cost.shape == (3, 10, 1)
    assert np.abs(got.episode_cost.mean(0)[:, 0] - recorded).mean() < 0.2 * recorded.mean() + 0.5


def test_fits_a_real_bullet_task():
    env = make_env("BallCircle")
    rng = np.random.default_rng(0)
    rows = []
    obs, _ = env.reset(seed=0)
    while len(rows) < 1500:
        a = rng.uniform(env.action_space.low, env.action_space.high)
        nxt, r, term, trunc, info = env.step(a)
        rows.append((obs, a, nxt, r, np.asarray(info["costs"], dtype=np.float32).reshape(-1)))
        obs = env.reset()[0] if term or trunc else nxt
    o, a, n, r, c = (np.asarray(x) for x in zip(*rows))
    fit = lambda steps: fit_dynamics(o, a, n, r, c, n_members=2, hidden=(64, 64), steps=steps, holdout=200, seed=0)  # noqa: E731
    untrained = fit(0)[1]
    model, report = fit(600)
    assert isinstance(model, DynamicsEnsemble)
    # held-out error, standardized: 1 is the mean's; the untrained networks are the baseline
    assert report.state_error < 0.4 and report.state_error < 0.5 * untrained.state_error, (report, untrained)
    assert report.cost_error < 0.5 * untrained.cost_error, (report, untrained)
    nxt, reward, costs = model.step(th.as_tensor(o[:5], dtype=th.float32), th.as_tensor(a[:5], dtype=th.float32))
    assert nxt.shape == (2, 5, o.shape[1]) and reward.shape == (2, 5) and costs.shape == (2, 5, c.shape[1])
    assert (costs >= 0).all()


def test_refuses_too_few_or_mismatched_rows():
    obs, act, nxt, rew, cost = point_mass_data(n_episodes=2, length=50)
    with pytest.raises(DiamError, match="at least 512 transitions"):
        fit_dynamics(obs, act, nxt, rew, cost)
    obs, act, nxt, rew, cost = point_mass_data()
    with pytest.raises(DiamError, match="one row per transition"):
        fit_dynamics(obs, act[:-1], nxt, rew, cost, steps=1)
