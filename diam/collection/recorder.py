"""Record every finished training episode of an SB3 on-policy learner into a dataset file."""

from __future__ import annotations

import collections

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from diam.collection.signals import signals_deferred
from diam.datasets.format import DatasetWriter


class EpisodeRecorder(BaseCallback):
    """SB3 callback: buffer each env's episode in numpy, append it to a writer when it ends.

    Works with SB3's own PPO/A2C loop and with :class:`~diam.algos.ppo_lag.PPOLag`: it reads
    the rollout loop's locals at each step, before the model moves on, so

    * ``observations`` is the model's ``_last_obs`` (the obs the action was chosen from),
    * ``actions`` are ``clipped_actions``: what the env actually received,
    * ``rewards`` are the env's rewards (read before any value bootstrap is added),
    * ``next_observations`` is the next row's observation, and at an episode end the VecEnv's
      ``infos[i]["terminal_observation"]`` (the VecEnv has already reset that env),
    * an end is a timeout when ``infos[i]["TimeLimit.truncated"]``, otherwise a terminal.

    Costs come from the loop's ``costs`` local (PPOLag) or else ``info["costs"]`` /
    ``info["cost"]``. Episodes still running when training stops are not written.

    With PPOLag on a :class:`~diam.collection.segment_env.SegmentVecEnv` the workers build
    the episodes (same fields, same rules) and :meth:`record_episode` writes each one as it
    arrives; ``on_step`` then comes once per segment and only counts its steps.
    """

    def __init__(self, writer: DatasetWriter, n_costs: int, window: int = 100, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.writer = writer
        self.n_costs = int(n_costs)
        self.episode_returns: collections.deque = collections.deque(maxlen=window)
        self.episode_costs: collections.deque = collections.deque(maxlen=window)
        self.n_episodes = 0
        self.n_transitions = 0
        self.n_steps_seen = 0  # env steps observed, finished episodes or not
        self._n_envs = 0
        self._last_new_obs = None

    # -- buffers ------------------------------------------------------------------------
    def _allocate(self, n_envs: int, obs_dim: int, act_dim: int, capacity: int = 1024) -> None:
        self._n_envs = n_envs
        self._rows = np.arange(n_envs)
        self._t = np.zeros(n_envs, dtype=np.int64)
        self._obs = np.zeros((n_envs, capacity, obs_dim), dtype=np.float32)
        self._act = np.zeros((n_envs, capacity, act_dim), dtype=np.float32)
        self._rew = np.zeros((n_envs, capacity), dtype=np.float32)
        self._cost = np.zeros((n_envs, capacity, self.n_costs), dtype=np.float32)

    def _grow(self) -> None:
        def double(a):
            out = np.zeros((a.shape[0], 2 * a.shape[1], *a.shape[2:]), dtype=a.dtype)
            out[:, : a.shape[1]] = a
            return out

        self._obs, self._act, self._rew, self._cost = map(double, (self._obs, self._act, self._rew, self._cost))

    def reset_partial(self) -> None:
        """Drop the unfinished episodes (the env was reset under us)."""
        if self._n_envs:
            self._t[:] = 0

    def _on_training_start(self) -> None:
        env = self.training_env
        n_envs = env.num_envs
        obs_dim = int(np.prod(env.observation_space.shape))
        act_dim = int(np.prod(env.action_space.shape)) if env.action_space.shape else 1
        if self._n_envs != n_envs or self._obs.shape[2] != obs_dim or self._act.shape[2] != act_dim:
            self._allocate(n_envs, obs_dim, act_dim)
        elif self.model._last_obs is not self._last_new_obs:
            # learn() reset the env: the episodes we were building are gone.
            self.reset_partial()

    # -- per step -----------------------------------------------------------------------
    def _on_step(self) -> bool:
        loc = self.locals
        if loc.get("segments") is not None:
            self.n_steps_seen += int(loc["n_env_steps"])
            return True
        obs = self.model._last_obs
        new_obs = loc["new_obs"]
        dones = loc["dones"]
        infos = loc["infos"]
        costs = loc.get("costs")
        if costs is None:
            costs = np.array(
                [info["costs"] if "costs" in info else [info.get("cost", 0.0)] for info in infos], dtype=np.float32
            )
        t = self._t
        if (t >= self._obs.shape[1]).any():
            self._grow()
        rows = self._rows
        n = self._n_envs
        self._obs[rows, t] = np.asarray(obs).reshape(n, -1)
        self._act[rows, t] = np.asarray(loc["clipped_actions"]).reshape(n, -1)
        self._rew[rows, t] = loc["rewards"]
        self._cost[rows, t] = np.asarray(costs).reshape(n, -1)
        self._t += 1
        self.n_steps_seen += n
        if dones.any():
            with signals_deferred():  # a Ctrl-C here would drop an episode already taken off its env
                for i in np.flatnonzero(dones):
                    self._finish(i, infos[i])
        self._last_new_obs = new_obs
        return True

    def _finish(self, i: int, info: dict) -> None:
        length = int(self._t[i])
        self._t[i] = 0
        terminal_obs = info.get("terminal_observation")
        if terminal_obs is None:
            return  # not a VecEnv episode end we can reconstruct; skip rather than guess
        obs = self._obs[i, :length]
        next_obs = np.empty_like(obs)
        next_obs[:-1] = obs[1:]
        next_obs[-1] = np.asarray(terminal_obs, dtype=np.float32).reshape(-1)
        rewards = self._rew[i, :length].copy()
        costs = self._cost[i, :length].copy()
        terminated = not info.get("TimeLimit.truncated", False)
        self._write(obs.copy(), next_obs, self._act[i, :length].copy(), rewards, costs, terminated)

    def record_episode(self, episode: dict) -> None:
        """Write one whole episode built by a segment worker (float32 rows, costs (L, K))."""
        e = episode
        self._write(e["observations"], e["next_observations"], e["actions"], e["rewards"], e["costs"], e["terminated"])

    def _write(self, obs, next_obs, actions, rewards, costs, terminated: bool) -> None:
        length = len(rewards)
        self.writer.append_episode(obs, next_obs, actions, rewards, costs, terminated)
        self.n_episodes += 1
        self.n_transitions += length
        self.episode_returns.append(float(rewards.sum()))
        self.episode_costs.append(costs.sum(axis=0))
