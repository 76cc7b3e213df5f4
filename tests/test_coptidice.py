"""COptiDICE: learns the rewarding safe behaviour, per-constraint multipliers, SB3 round trips."""

import numpy as np
import pytest
import torch as th

from diam.algos.coptidice import COptiDICE
from diam.algos.registry import algorithm_class
from diam.datasets import Trajectories, save_weights
from diam.errors import DiamError
from tests.helpers import make_random_dataset, rollout_return, sb3_episode_return

th.set_num_threads(1)


def three_behaviours(seed=0):
    """Trajectories of three kinds with the same states: A rewarding and safe (a = f(s)),
    B rewarding but always costly (a = -f(s)), C safe but unrewarding (a = -f(s))."""
    ds = make_random_dataset(n_episodes=36, obs_dim=8, act_dim=2, seed=seed)
    traj = Trajectories.from_dataset(ds)
    kind = np.repeat(np.arange(traj.n) % 3, traj.lengths)  # 0: A, 1: B, 2: C
    target = np.tanh(ds.observations[:, :2])
    ds.actions[:] = np.where((kind == 0)[:, None], target, -target)
    ds.rewards[:] = np.where(kind == 2, 0.0, 1.0)
    ds.costs[:] = (kind == 1)[:, None].astype(np.float32)
    return ds, kind, target


def test_coptidice_weights_and_policy_follow_the_safe_rewarding_data():
    ds, kind, target = three_behaviours()
    # A small alpha (weaker pull toward the data distribution) makes w sharp enough to see in 150 steps.
    model = COptiDICE("MlpPolicy", dataset=ds, cost_limit=2.0, seed=0, batch_size=256, learning_rate=1e-3, alpha=0.1,
                      critic_learning_rate=1e-3, scalar_learning_rate=1e-2,
                      policy_kwargs=dict(actor_arch=(64, 64), critic_arch=(64, 64)))
    obs = ds.observations.astype(np.float64)  # float64 as a VecEnv would deliver them
    before = np.mean((model.predict(obs, deterministic=True)[0] - target) ** 2)
    lambda0 = model.policy.multipliers.item()
    model.learn(150)
    after = np.mean((model.predict(obs, deterministic=True)[0] - target) ** 2)
    to_other = np.mean((model.predict(obs, deterministic=True)[0] + target) ** 2)
    assert after < 0.3 * before, (before, after)
    assert after < 0.5 * to_other  # it imitates A, not the more numerous B and C
    w = model.stationary_weights(ds.observations, ds.next_observations, ds.rewards, ds.costs, ds.terminals)
    w_a, w_b, w_c = (w[kind == k].mean() for k in range(3))
    assert w_a > 2 * w_b and w_a > 2 * w_c, (w_a, w_b, w_c)
    # B's cost is far above c_hat = 2 / 29 per step, so the multiplier must have grown.
    assert model.policy.multipliers.item() > lambda0
    assert model.cost_hat[0] == pytest.approx(2.0 / Trajectories.from_dataset(ds).lengths.max())


def test_coptidice_multi_cost_weights_file_save_load_and_evaluate(tmp_path):
    ds = make_random_dataset(n_episodes=20, obs_dim=8, act_dim=2, n_costs=3)
    ds.attrs["env_id"] = "diam/BallCircle-v0"
    traj = Trajectories.from_dataset(ds)
    path = save_weights(tmp_path / "w.h5", np.linspace(0.0, 1.0, traj.n), ds, {"method": "test"})
    model = COptiDICE("MlpPolicy", dataset=ds, weights=str(path), cost_limit=[5, 6, 7], seed=1, batch_size=64,
                      policy_kwargs=dict(actor_arch=(32,), critic_arch=(32,)))
    assert algorithm_class("coptidice") is COptiDICE
    model.learn(20)
    assert model.policy.multipliers.shape == (3,)
    assert {"lagrangian/multiplier/c0", "lagrangian/multiplier/c2", "lagrangian/cost_estimate/c1"} <= set(model._last_logs)
    np.testing.assert_allclose(model.cost_hat, np.array([5, 6, 7]) / traj.lengths.max())
    model.save(tmp_path / "m.zip")
    loaded = COptiDICE.load(tmp_path / "m.zip")
    obs = ds.observations[:50].astype(np.float64)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    np.testing.assert_array_equal(loaded.policy.multipliers.detach().numpy(), model.policy.multipliers.detach().numpy())
    # SB3's evaluate_policy scores the loaded model exactly as an episode stepped by hand.
    assert sb3_episode_return(loaded, "diam/BallCircle-v0", seed=3) == pytest.approx(
        rollout_return(loaded, "diam/BallCircle-v0", seed=3), rel=1e-6)
    with pytest.raises(DiamError):
        COptiDICE("MlpPolicy", dataset=ds, cost_limit=[5, 6])
    with pytest.raises(DiamError, match="f_divergence must be one of"):
        COptiDICE("MlpPolicy", dataset=ds, f_divergence="tv")
