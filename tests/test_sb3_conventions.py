"""SB3 conventions on models built from a dataset alone: SB3's own EvalCallback, load + learn,
and the cost-aware eval callback that keeps the best safe model."""

import shutil

import numpy as np
import pytest
from stable_baselines3.common.callbacks import EvalCallback

from diam.algos import BC, BCQLag
from diam.datasets import save_dataset
from diam.errors import DiamError
from diam.evaluation import CostEvalCallback, make_eval_env
from tests.helpers import make_ball_dataset

SMALL = {"net_arch": (32, 32)}


@pytest.fixture
def data_file(tmp_path):
    path = tmp_path / "data.h5"
    save_dataset(path, make_ball_dataset(n_episodes=12))
    return path


def test_sb3_eval_callback_runs_on_the_datasets_task(data_file, tmp_path):
    model = BC("MlpPolicy", dataset=str(data_file), cost_limit=20, seed=0, batch_size=32, policy_kwargs=SMALL)
    assert model.get_env() is not None and model.get_env().observation_space.shape == (8,)
    callback = EvalCallback(make_eval_env("diam/BallCircle-v0"), eval_freq=5, n_eval_episodes=1,
                            best_model_save_path=str(tmp_path / "best"), verbose=0)
    model.learn(10, callback=callback)
    assert np.isfinite(callback.last_mean_reward)  # it evaluated (it starts at -inf)
    assert BC.load(tmp_path / "best" / "best_model.zip").observation_space.shape == (8,)


def test_a_loaded_model_continues_learning_on_its_recorded_dataset(data_file, tmp_path):
    model = BCQLag("MlpPolicy", dataset=str(data_file), cost_limit=20, seed=0, batch_size=32,
                   policy_kwargs={**SMALL, "critic_arch": (32, 32), "vae_arch": (32, 32)})
    model.learn(3)
    model.save(tmp_path / "m.zip")
    loaded = BCQLag.load(tmp_path / "m.zip")
    before = {k: v.clone() for k, v in loaded.policy.state_dict().items()}
    loaded.learn(3, reset_num_timesteps=False)
    assert loaded.num_timesteps == 6
    assert any(not np.array_equal(before[k].numpy(), v.numpy()) for k, v in loaded.policy.state_dict().items())
    # The recorded file changed (another dataset at the same path): refused with one line.
    save_dataset(data_file, make_ball_dataset(n_episodes=12, seed=5), force=True)
    with pytest.raises(DiamError, match="not the dataset this model was trained on"):
        BCQLag.load(tmp_path / "m.zip").learn(1)
    # Moved away: the missing file is named.
    shutil.move(data_file, tmp_path / "elsewhere.h5")
    with pytest.raises(DiamError, match="does not exist"):
        BCQLag.load(tmp_path / "m.zip").learn(1)


def test_cost_eval_callback_keeps_the_best_safe_model(data_file, tmp_path):
    model = BC("MlpPolicy", dataset=str(data_file), cost_limit=1e6, seed=0, batch_size=32, policy_kwargs=SMALL)
    best = tmp_path / "best_safe.zip"
    callback = CostEvalCallback(make_eval_env("diam/BallCircle-v0"), eval_freq=4, n_eval_episodes=1, seed=0,
                                best_model_save_path=best)
    model.learn(8, callback=callback)
    # Every policy is safe under a limit of 1e6: the file holds the most rewarding evaluation.
    rewards = [r.normalized_reward for _, r in callback.results]
    assert len(rewards) == 2 and callback.best_safe_reward == pytest.approx(max(rewards))
    assert best.is_file() and BC.load(best).observation_space.shape == (8,)
    # A later evaluation that is safe but not more rewarding than the best so far writes nothing.
    strict = CostEvalCallback(make_eval_env("diam/BallCircle-v0"), eval_freq=4, n_eval_episodes=1, seed=0,
                              best_model_save_path=tmp_path / "never.zip")
    strict.best_safe_reward = float("inf")
    model.learn(4, callback=strict)
    assert not (tmp_path / "never.zip").exists()
