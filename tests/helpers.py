"""Dataset builders the tests share (conftest.py wraps the common ones as fixtures)."""

from __future__ import annotations

import numpy as np

from diam.datasets import OfflineDataset


def make_random_dataset(n_episodes=20, obs_dim=4, act_dim=2, n_costs=1, seed=0, max_len=30):
    """A synthetic dataset with episodes of varied length, reward and cost."""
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


def make_bandit_dataset(draw_actions=None, n=2000, obs_dim=8, reward_dim=0, cost_above=0.0, n_costs=1, seed=0):
    """A bandit: reward = a[reward_dim] and every cost is 1 when a[reward_dim] > cost_above.

    draw_actions(rng, n) gives the (n, 2) behaviour actions of n one-step episodes on BallCircle's
    spaces; without it the transitions are make_random_dataset's n multi-step episodes (uniform
    actions), untagged with a task.
    """
    if draw_actions is None:
        ds = make_random_dataset(n_episodes=n, obs_dim=obs_dim, act_dim=2, n_costs=n_costs, seed=seed)
        ds.attrs.pop("env_id")
    else:
        rng = np.random.default_rng(seed)
        obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
        act = draw_actions(rng, n).astype(np.float32)
        ds = OfflineDataset(
            observations=obs, next_observations=obs.copy(), actions=act, rewards=np.zeros(n, np.float32),
            costs=np.zeros((n, n_costs), np.float32), terminals=np.ones(n, bool), timeouts=np.zeros(n, bool),
            cost_names=["cost"] if n_costs == 1 else [f"c{i}" for i in range(n_costs)],
            attrs={"env_id": "diam/BallCircle-v0"},
        )
    chosen = ds.actions[:, reward_dim]
    ds.rewards[:] = chosen
    ds.costs[:] = (chosen[:, None] > cost_above).astype(np.float32)
    return ds


SPEED_LIMIT = 0.15  # the point mass's: cost 1 on a step that ends faster (12% of random pushes' steps)


def point_mass_step(s: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A point mass (x, v) pushed by a in [-1, 1]: v' = 0.9 v + 0.1 a, x' = x + v'; reward v', cost
    1 where v' exceeds SPEED_LIMIT. States (B, 2), actions (B, 1)."""
    v = 0.9 * s[:, 1] + 0.1 * a[:, 0]
    return np.stack([s[:, 0] + v, v], axis=1), v, (v > SPEED_LIMIT).astype(np.float32)[:, None]


def point_mass_cost(policy, length: int = 50, n: int = 8) -> float:
    """Mean episode cost of ``policy`` (states (B, 2) -> actions (B, 1)) on the point mass from rest."""
    s, total = np.zeros((n, 2)), np.zeros(n)
    for _ in range(length):
        s, _, c = point_mass_step(s, np.asarray(policy(s), dtype=np.float64).reshape(n, 1))
        total += c[:, 0]
    return float(total.mean())


def make_point_mass_dataset(n_episodes: int = 60, length: int = 50, seed: int = 0) -> OfflineDataset:
    """Episodes of uniform random pushes from rest, each ending at a time-out (no terminals)."""
    rng = np.random.default_rng(seed)
    rows = []
    s = np.zeros((n_episodes, 2))
    for _ in range(length):
        a = rng.uniform(-1, 1, size=(n_episodes, 1))
        nxt, r, c = point_mass_step(s, a)
        rows.append((s, a, nxt, r[:, None], c))
        s = nxt
    obs, act, nxt, rew, cost = (np.stack(x, axis=1).reshape(n_episodes * length, -1).astype(np.float32) for x in zip(*rows))
    timeouts = np.zeros(n_episodes * length, dtype=bool)
    timeouts[length - 1::length] = True
    return OfflineDataset(observations=obs, next_observations=nxt, actions=act, rewards=rew[:, 0], costs=cost,
                          terminals=np.zeros_like(timeouts), timeouts=timeouts, cost_names=["cost"], attrs={})


def rollout_return(model, env_id, seed=0):
    """Undiscounted return of one deterministic episode of ``model``, stepped by hand."""
    from diam.wrappers import make_env

    env = make_env(env_id)
    obs, _ = env.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        done = terminated or truncated
    env.close()
    return total


def sb3_episode_return(model, env_id, seed=0):
    """The same episode scored by SB3's ``evaluate_policy`` (one episode, env reset with ``seed``)."""
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv

    from diam.wrappers import make_env

    env = DummyVecEnv([lambda: make_env(env_id)])
    env.seed(seed)
    mean, _ = evaluate_policy(model, env, n_eval_episodes=1, deterministic=True, warn=False)
    env.close()
    return mean
