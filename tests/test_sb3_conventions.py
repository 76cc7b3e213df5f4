"""SB3 conventions on models built from a dataset alone: SB3's own EvalCallback, load + learn,
and the cost-aware eval callback that keeps the best safe model."""

import shutil

import numpy as np
import pytest
import torch as th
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


def _rates(optimizer) -> list[float]:
    return [group["lr"] for group in optimizer.param_groups]


def test_a_learning_rate_schedule_drives_every_optimizer_and_survives_save_load(data_file, tmp_path):
    """SB3's convention: a callable learning_rate of the progress remaining (1 -> 0 over learn).
    Before, the offline learners read it once at construction and kept that rate."""
    from stable_baselines3.common.utils import LinearSchedule

    kwargs = {"dataset": str(data_file), "cost_limit": 20, "seed": 0, "batch_size": 32,
              "policy_kwargs": {**SMALL, "critic_arch": (32, 32), "vae_arch": (32, 32)}}
    model = BCQLag("MlpPolicy", learning_rate=LinearSchedule(1e-3, 1e-4, 1.0), **kwargs)
    optimizers = (model.policy.optimizer, model.policy.critic_optimizer, model.policy.vae_optimizer)
    assert all(r == pytest.approx(1e-3) for o in optimizers for r in _rates(o))
    model.learn(10)
    # The last step ran at progress remaining 0.1: 1e-3 + 0.9 * (1e-4 - 1e-3).
    assert all(r == pytest.approx(1.9e-4) for o in optimizers for r in _rates(o))
    model.save(tmp_path / "m.zip")
    loaded = BCQLag.load(tmp_path / "m.zip")
    assert isinstance(loaded.learning_rate, LinearSchedule) and loaded.lr_schedule(0.5) == pytest.approx(5.5e-4)
    loaded.learn(4)  # a fresh learn restarts the schedule from each optimizer's starting rate
    assert _rates(loaded.policy.critic_optimizer)[0] == pytest.approx(1e-3 + 0.75 * (1e-4 - 1e-3))

    # rl-zoo3's 'lin_<start>' (what `diam train --param learning_rate=lin_1e-3` passes): linear to 0.
    linear = BCQLag("MlpPolicy", learning_rate="lin_2e-3", **kwargs)
    linear.learn(4)
    assert _rates(linear.policy.critic_optimizer)[0] == pytest.approx(2e-3 * 0.25)
    constant = BCQLag("MlpPolicy", learning_rate=1e-3, **kwargs)
    constant.learn(4)
    assert _rates(constant.policy.critic_optimizer)[0] == 1e-3


def test_a_schedule_keeps_the_ratio_between_a_learners_own_rates(data_file):
    from diam.algos import CPQ

    model = CPQ("MlpPolicy", dataset=str(data_file), cost_limit=20, seed=0, batch_size=32, learning_rate="lin_1e-3",
                policy_kwargs={**SMALL, "critic_arch": (32, 32), "vae_arch": (32, 32)})
    start = {name: _rates(getattr(model.policy, name))[0] for name in ("critic_optimizer", "actor_optimizer", "vae_optimizer")}
    model.learn(4)
    for name, rate in start.items():
        assert _rates(getattr(model.policy, name))[0] == pytest.approx(rate * 0.25)


@pytest.mark.parametrize("value, message", [
    (0.0, r"learning_rate must be a finite number in \(0, "), (float("nan"), "finite number"),
    ("lin_-1e-3", r"its start must be a finite number in \(0, "), ("fast", "must be a number > 0 or 'lin_<start>'"),
])
def test_bad_learning_rates_are_one_line_errors(data_file, value, message):
    with pytest.raises(DiamError, match=message):
        BC("MlpPolicy", dataset=str(data_file), cost_limit=20, learning_rate=value, policy_kwargs=SMALL)


def test_a_schedule_that_turns_negative_is_refused_when_it_does(data_file):
    model = BC("MlpPolicy", dataset=str(data_file), cost_limit=20, seed=0, batch_size=32, policy_kwargs=SMALL,
               learning_rate=lambda progress: 1e-3 * (2 * progress - 1))
    with pytest.raises(DiamError, match="learning-rate schedule gave"):
        model.learn(4)


def test_a_lambda_schedule_trains_but_a_model_file_refuses_it(data_file, tmp_path):
    model = BC("MlpPolicy", dataset=str(data_file), cost_limit=20, seed=0, batch_size=32, policy_kwargs=SMALL,
               learning_rate=lambda progress: 1e-3 * progress)
    model.learn(4)
    assert model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(2.5e-4)
    with pytest.raises(DiamError, match="cannot save attribute 'learning_rate'"):
        model.save(tmp_path / "m.zip")
    assert not (tmp_path / "m.zip").exists()


def test_a_schedule_starting_at_zero_is_refused_before_training(data_file):
    model = BC("MlpPolicy", dataset=str(data_file), cost_limit=20, seed=0, batch_size=32, policy_kwargs=SMALL,
               learning_rate=lambda progress: 1e-3 * (1 - progress))
    before = [p.detach().clone() for p in model.policy.parameters()]
    with pytest.raises(DiamError, match="must start above 0"):
        model.learn(4)
    assert model.num_timesteps == 0 and all(th.equal(a, b) for a, b in zip(before, model.policy.parameters()))
