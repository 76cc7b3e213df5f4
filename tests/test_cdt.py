"""CDT: learns to follow its cost target, context through SB3 state, targets, round trips."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

from diam.algos.cdt import CDT, CDTContext
from diam.algos.registry import algorithm_class
from diam.datasets import Trajectories
from diam.errors import DiamError
from diam.wrappers import make_env
from tests.helpers import make_ball_dataset as ball_dataset

th.set_num_threads(1)
SMALL = dict(embed_dim=32, n_layers=1, n_heads=2, dropout=0.0)



def test_cdt_learns_to_act_on_its_cost_target():
    # Safe trajectories act a = f(s), costly ones a = -f(s), with equal rewards: only the cost
    # return-to-go tells them apart at an episode's first step.
    ds = ball_dataset(n_episodes=40, seed=0)
    traj = Trajectories.from_dataset(ds)
    costly = np.repeat(np.arange(traj.n) % 2 == 1, traj.lengths)
    target = np.tanh(ds.observations[:, :2])
    ds.actions[:] = np.where(costly[:, None], -target, target)
    ds.rewards[:] = 1.0
    ds.costs[:] = costly[:, None].astype(np.float32)
    model = CDT(dataset=ds, cost_limit=3.0, seed=0, batch_size=64, context_len=3, learning_rate=1e-3, warmup_steps=10,
                policy_kwargs=SMALL)
    obs = ds.observations[:400].astype(np.float64)

    def errors():
        model.set_targets(target_costs=0.0)
        safe_err = np.mean((model.predict(obs, deterministic=True)[0] - target[:400]) ** 2)
        model.set_targets(target_costs=float(traj.lengths.mean()))
        costly_err = np.mean((model.predict(obs, deterministic=True)[0] + target[:400]) ** 2)
        return safe_err, costly_err

    before = errors()
    model.learn(250)
    after = errors()
    assert after[0] < 0.3 * before[0] and after[1] < 0.3 * before[1], (before, after)
    # Default targets: the best return under the limit (only safe trajectories qualify), the limit.
    model.set_targets()
    returns = Trajectories.from_dataset(ds).returns
    assert model.target_return == pytest.approx(returns[np.arange(traj.n) % 2 == 0].max())
    np.testing.assert_array_equal(model.target_costs, [3.0])


def test_cdt_context_through_state_and_target_feedback():
    ds = ball_dataset(n_episodes=20)
    model = CDT(dataset=ds, seed=0, context_len=4, policy_kwargs=SMALL)
    model.set_targets(100.0, 10.0)
    venv = model.wrap_eval_env(DummyVecEnv([lambda: make_env("diam/BallCircle-v0") for _ in range(2)]))
    obs = venv.reset()
    action, state = model.predict(obs, deterministic=True)
    assert isinstance(state, CDTContext) and action.shape == (2, 2)
    np.testing.assert_array_equal(state.length, [1, 1])
    rewards, costs = np.zeros(2), np.zeros((2, 1))
    for _ in range(6):
        obs, r, done, infos = venv.step(action)
        rewards += r
        costs += np.array([i["costs"] for i in infos])
        action, state = model.predict(obs, state=state, episode_start=done, deterministic=True)
    np.testing.assert_array_equal(state.length, [4, 4])
    np.testing.assert_array_equal(state.step, [6, 6])
    # Targets lowered by what each env actually received.
    np.testing.assert_allclose(state.remaining_return, 100.0 - rewards, rtol=1e-6)
    np.testing.assert_allclose(state.remaining_costs, 10.0 - costs, rtol=1e-6)
    # episode_start resets that env's context only.
    _, state2 = model.predict(obs, state=state, episode_start=np.array([True, False]), deterministic=True)
    assert state2.length.tolist() == [1, 4] and state2.remaining_return[0] == 100.0
    assert state.length.tolist() == [4, 4]  # the caller's state is not modified in place
    # Without the wrapper the targets follow the per-step schedule target / H.
    model.attach_feedback(None)
    _, s = model.predict(obs[:1])
    _, s = model.predict(obs[:1], state=s, episode_start=np.array([False]))
    assert s.remaining_return[0] == pytest.approx(100.0 - 100.0 / model.episode_len)
    # SB3's evaluate_policy carries the state through a VecEnv of two envs, with and without feedback.
    model.attach_feedback(venv)
    mean, _ = evaluate_policy(model, venv, n_eval_episodes=2)
    assert np.isfinite(mean)
    mean, _ = evaluate_policy(model, DummyVecEnv([lambda: make_env("diam/BallCircle-v0")]), n_eval_episodes=1)
    assert np.isfinite(mean)


def test_cdt_multi_cost_weights_save_load(tmp_path):
    ds = ball_dataset(n_episodes=20, n_costs=3)
    traj = Trajectories.from_dataset(ds)
    w = np.zeros(traj.n)
    w[4] = 1.0
    model = CDT("MlpPolicy", dataset=ds, weights=w, cost_limit=[5, 6, 7], seed=1, batch_size=16, policy_kwargs=SMALL)
    assert algorithm_class("cdt") is CDT
    batch = model.sample_batch(32)
    s, n = traj.starts[4], traj.lengths[4]
    real = batch.states[batch.mask.bool()].numpy()
    assert all((ds.observations[s : s + n] == o).all(axis=1).any() for o in real)  # only trajectory 4 is drawn
    assert batch.costs_to_go.shape == (32, model.context_len, 3)
    model.learn(10)
    np.testing.assert_array_equal(model.target_costs, [5, 6, 7])
    model.set_targets(50.0, [1, 2, 3])
    with pytest.raises(DiamError, match="3 constraints"):
        model.set_targets(50.0, [1, 2])
    model.save(tmp_path / "cdt.zip")
    loaded = CDT.load(tmp_path / "cdt.zip")
    assert loaded.target_return == 50.0 and loaded.target_costs.tolist() == [1, 2, 3]
    obs = ds.observations[:5].astype(np.float64)
    a1, s1 = model.predict(obs, deterministic=True)
    a2, s2 = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(model.predict(obs, s1, np.zeros(5, bool), deterministic=True)[0],
                                  loaded.predict(obs, s2, np.zeros(5, bool), deterministic=True)[0])


def test_cdt_targets_through_diam_train(tmp_path):
    from typer.testing import CliRunner

    from diam.cli.app import app
    from diam.datasets import save_dataset

    data = tmp_path / "d.h5"
    save_dataset(data, ball_dataset(n_episodes=10))
    out = tmp_path / "cdt.zip"
    args = ["train", "--algo", "cdt", "--data", str(data), "--steps", "3", "--out", str(out), "--eval-freq", "-1",
            "--checkpoint-freq", "-1", "--no-progress", "--param", "target_return=42",
            "--param", "target_costs=[3]", "--param", "policy_kwargs.embed_dim=16"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    model = CDT.load(out)
    assert model.target_return == 42.0 and model.target_costs.tolist() == [3.0]
