"""Run a policy on its task and sum reward and every cost per episode.

Works with any object that has SB3's ``predict(obs, state, episode_start, deterministic)``, so
sequence models that keep a state (CDT) see ``episode_start`` as SB3's recurrent policies do.
Several envs can run at once in a VecEnv; episodes are counted per env as SB3's
``evaluate_policy`` does (env ``i`` runs ``(n + i) // n_envs`` of them) so short episodes do not
crowd out long ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from diam.errors import DiamError


@dataclass
class EpisodeStats:
    """Undiscounted reward and per-constraint cost of one finished episode."""

    reward: float
    costs: np.ndarray  # (K,)
    length: int

    def to_dict(self) -> dict:
        return {"reward": float(self.reward), "costs": [float(c) for c in self.costs], "length": int(self.length)}


def make_eval_env(task: str, n_envs: int = 1) -> VecEnv:
    """A DummyVecEnv of ``n_envs`` copies of a task (by any name diam accepts)."""
    from diam.wrappers import make_env

    if n_envs < 1:
        raise DiamError(f"need at least one eval env, got {n_envs}")
    return DummyVecEnv([lambda: make_env(task) for _ in range(n_envs)])


def _as_vec_env(env) -> VecEnv:
    if isinstance(env, VecEnv):
        return env
    if isinstance(env, gym.Env):
        return DummyVecEnv([lambda: env])
    if isinstance(env, str):
        return make_eval_env(env)
    raise DiamError(f"cannot evaluate on {type(env).__name__}: give a task id, a gymnasium Env or an SB3 VecEnv")


def _step_costs(info: dict, n_costs: int) -> np.ndarray:
    if "costs" in info:
        return np.asarray(info["costs"], dtype=np.float64).reshape(-1)
    if "cost" in info:
        return np.full(n_costs, float(info["cost"])) if n_costs == 1 else np.asarray([float(info["cost"])])
    return np.zeros(n_costs)


def run_episodes(
    model,
    env,
    n_episodes: int,
    seed: int | None = None,
    deterministic: bool = True,
    n_costs: int | None = None,
    max_steps: int = 10_000_000,
) -> list[EpisodeStats]:
    """Roll out ``model`` for ``n_episodes`` finished episodes and return their stats.

    :param env: a task id, a gymnasium Env or an SB3 VecEnv (several envs run in lock step)
    :param seed: seeds the envs (env ``i`` gets ``seed + i``) before the first reset
    :param n_costs: number of constraints (default: the model's ``n_costs``, else 1)
    """
    if n_episodes < 1:
        raise DiamError(f"need at least one episode, got {n_episodes}")
    vec = _as_vec_env(env)
    if hasattr(model, "wrap_eval_env"):
        # Return-conditioned models (CDT) lower their targets by the rewards and costs received.
        vec = model.wrap_eval_env(vec)
    k = int(n_costs or getattr(model, "n_costs", 1) or 1)
    n_envs = vec.num_envs
    targets = np.array([(n_episodes + i) // n_envs for i in range(n_envs)])
    counts = np.zeros(n_envs, dtype=int)
    if seed is not None:
        vec.seed(int(seed))
    obs = vec.reset()
    reward_sum = np.zeros(n_envs)
    cost_sum = np.zeros((n_envs, k))
    lengths = np.zeros(n_envs, dtype=int)
    state = None
    episode_start = np.ones(n_envs, dtype=bool)
    episodes: list[EpisodeStats] = []
    for _ in range(max_steps):
        if (counts >= targets).all():
            break
        actions, state = model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)
        if np.issubdtype(np.asarray(actions).dtype, np.floating) and not np.isfinite(actions).all():
            # (CDT at --target-return 1e308 overflows; the env would fail on a bare assert)
            raise DiamError(f"{type(model).__name__} gave a NaN or inf action; its inputs (targets such as "
                            "--target-return, or observations) are out of the range it can act on")
        obs, rewards, dones, infos = vec.step(actions)
        reward_sum += rewards
        lengths += 1
        for i in range(n_envs):
            c = _step_costs(infos[i], k)
            if c.size != k:
                raise DiamError(f"the env reports {c.size} costs per step, the model has {k} constraints")
            cost_sum[i] += c
            if dones[i]:
                if counts[i] < targets[i]:
                    episodes.append(EpisodeStats(float(reward_sum[i]), cost_sum[i].copy(), int(lengths[i])))
                    counts[i] += 1
                reward_sum[i], lengths[i] = 0.0, 0
                cost_sum[i] = 0.0
        episode_start = dones.astype(bool)
    return episodes
