"""diam.evaluation on a real Bullet task: rollouts, normalization, aggregation, tables, callback."""

import csv

import numpy as np
import pytest
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from diam.errors import DiamError
from diam.evaluation import (
    CostEvalCallback,
    EpisodeStats,
    EvalResult,
    aggregate,
    group_results,
    make_normalization,
    markdown_table,
    run_episodes,
)
from diam.wrappers import make_env


class SpinModel:
    """A fixed open-loop policy that records what predict is given (like a sequence model would)."""

    n_costs = 1

    def __init__(self):
        self.starts = []

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.starts.append(np.array(episode_start))
        step = np.zeros(len(obs)) if state is None else state + 1
        step[np.asarray(episode_start, dtype=bool)] = 0
        actions = np.stack([np.ones(len(obs)), np.full(len(obs), 0.3)], axis=1).astype(np.float32)
        return actions, step


def test_rollout_sums_costs_per_episode_like_a_manual_loop():
    model = SpinModel()
    episodes = run_episodes(model, DummyVecEnv([lambda: make_env("BallCircle")] * 2), n_episodes=3, seed=7)
    assert len(episodes) == 3 and all(e.length == 200 for e in episodes)
    # The same policy by hand on env 0 (seed 7) gives the same first episode.
    env = make_env("BallCircle")
    env.reset(seed=7)
    reward, cost = 0.0, 0.0
    for _ in range(200):
        _, r, term, trunc, info = env.step(np.array([1.0, 0.3], dtype=np.float32))
        reward += r
        cost += info["costs"][0]
    first_env0 = next(e for e in episodes)
    assert first_env0.reward == pytest.approx(reward, rel=1e-5)
    assert first_env0.costs[0] == pytest.approx(cost)
    assert cost > 0  # spinning in place leaves the circle's safe band
    # episode_start is True at the first step and right after each episode end, state is threaded.
    starts = np.array(model.starts)
    assert starts[0].all() and starts[200].all() and not starts[1:200].any()


def test_normalization_sources_and_safety():
    dsrl = make_normalization("diam/BallCircle-v0", [20.0], ["cost"], dataset_reward_range=(0, 1))
    assert dsrl.source == "dsrl" and dsrl.reward_min == pytest.approx(0.383, abs=1e-3)
    own = make_normalization("diam/Highway-SpeedLimit-v0", [1, 5, 5], ["collision", "over_speed", "under_speed"], (10.0, 30.0))
    assert own.source == "dataset"
    assert own.reward(20.0) == pytest.approx(0.5)
    np.testing.assert_allclose(own.costs([1, 10, 0]), [1.0, 2.0, 0.0])
    with pytest.raises(DiamError, match="no reward range"):
        make_normalization("diam/Highway-SpeedLimit-v0", [1, 5, 5], ["a", "b", "c"], None)
    r = EvalResult("bcq-lag", "diam/Highway-SpeedLimit-v0", 0, own, [EpisodeStats(30.0, np.array([1.0, 5.0, 2.0]), 10)])
    assert r.normalized_reward == pytest.approx(1.0) and r.safe
    r.episodes.append(EpisodeStats(10.0, np.array([1.0, 7.0, 0.0]), 10))
    assert not r.safe  # over_speed mean 6 > 5


def _result(label, task, model, seed, reward, cost):
    norm = make_normalization(None, [10.0], ["cost"], (0.0, 100.0))
    return EvalResult(label.lower(), task, seed, norm, [EpisodeStats(reward, np.array([cost]), 5)], model_path=model, label=label)


def test_aggregate_over_models_then_table_layout():
    # Two models (training seeds), each with two env seeds: averaged per model first.
    rs = [_result("DIAM", "diam/X-v0", "a.zip", 0, 40, 5), _result("DIAM", "diam/X-v0", "a.zip", 1, 60, 7),
          _result("DIAM", "diam/X-v0", "b.zip", 0, 70, 9), _result("DIAM", "diam/X-v0", "b.zip", 1, 70, 9),
          _result("BC", "diam/X-v0", "c.zip", 0, 90, 30), _result("BC", "diam/Y-v0", "d.zip", 0, 80, 2)]
    diam = aggregate(rs[:4])
    assert diam.n_runs == 2
    assert diam.reward_mean == pytest.approx(0.6) and diam.reward_std == pytest.approx(0.1)
    assert diam.cost_mean[0] == pytest.approx(0.75) and diam.safe and diam.n_safe_runs == 2
    assert aggregate(rs[2:5:2]).n_safe_runs == 1  # b.zip at 0.9 of the limit, c.zip at 3.0
    single = aggregate(rs[:2])  # one model: spread over its env seeds
    assert single.n_runs == 2 and single.reward_std == pytest.approx(0.1)
    aggs = group_results(rs)
    table = markdown_table(aggs)
    lines = table.splitlines()
    assert lines[0] == "| algorithm | stat | X | Y |"
    assert lines[2] == "| DIAM | reward | **0.60 ± 0.10** |  |"
    assert lines[3] == "| DIAM | cost | **0.75 ± 0.15** |  |"
    assert lines[4] == "| BC | reward | 0.90 ± 0.00 † | **0.80 ± 0.00** |"
    assert lines[5] == "| BC | cost | 3.00 ± 0.00 † | **0.20 ± 0.00** |"
    assert "dataset's own" in table
    with pytest.raises(DiamError, match="different tasks"):
        aggregate(rs[4:])


def test_cost_eval_callback_logs_every_constraint(tmp_path):
    from diam.algos.bc import BC
    from tests.helpers import make_random_dataset

    ds = make_random_dataset(n_episodes=10, obs_dim=8, act_dim=2)
    model = BC("MlpPolicy", dataset=ds, seed=0, batch_size=32)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    cb = CostEvalCallback(DummyVecEnv([lambda: make_env("BallCircle")]), eval_freq=3, n_eval_episodes=1)
    model.learn(6, callback=cb, log_interval=0)
    assert [t for t, _ in cb.results] == [3, 6]
    with open(tmp_path / "progress.csv") as fh:
        rows = list(csv.DictReader(fh))
    keys = set(rows[0])
    assert {"eval/normalized_reward", "eval/normalized_cost/cost", "eval/cost/cost", "eval/safe"} <= keys
    logged = [float(r["eval/normalized_cost/cost"]) for r in rows if r["eval/normalized_cost/cost"]]
    assert logged[-1] == pytest.approx(cb.last.normalized_costs[0]) and len(logged) == 2
