"""BEAR-Lag: threshold transform, MMD, support constraint and multiplier on a bandit, SB3 contract."""

import numpy as np
import pytest
import torch as th

from diam.algos.bear_lag import BEARLag
from diam.algos.bear_lag.bear_lag import mmd_squared
from diam.algos.common.targets import episode_length, q_threshold
from diam.datasets import Trajectories
from tests.helpers import make_bandit_dataset, make_random_dataset, rollout_return, sb3_episode_return

SMALL = {"net_arch": (64, 64), "critic_arch": (64, 64), "vae_arch": (64, 64)}


def bandit_dataset(seed=0):
    """Behaviour actions near (-0.4, -0.4), reward a0 (the critic wants to go right, off the data),
    cost 1 when a0 > -0.4 (half the data)."""
    near = lambda rng, n: np.clip(rng.normal(-0.4, 0.15, size=(n, 2)), -1, 1)  # noqa: E731
    return make_bandit_dataset(near, cost_above=-0.4, seed=seed)


def test_threshold_transform_and_episode_length():
    assert episode_length("diam/BallCircle-v0") == 200
    # kappa = 20 over 200 steps at gamma 0.99: 20 * (1 - 0.99^200) / 0.01 / 200.
    np.testing.assert_allclose(q_threshold([20.0], 0.99, 200), [20 * (1 - 0.99**200) / 0.01 / 200])
    ds = make_random_dataset(n_episodes=5, max_len=12)
    ds.attrs["env_id"] = None
    assert episode_length(None, Trajectories.from_dataset(ds)) == int(np.diff(np.concatenate([[-1], np.flatnonzero(ds.timeouts)])).max())
    assert episode_length(None) == 1000  # neither a task nor data: the default
    # Undiscounted, the threshold is the episode limit itself.
    np.testing.assert_array_equal(q_threshold([20.0, 5.0], 1.0, 200), [20.0, 5.0])


@pytest.mark.parametrize("kernel", ["laplacian", "gaussian"])
def test_mmd_is_near_zero_for_matched_samples_and_grows_with_shift(kernel):
    g = th.Generator().manual_seed(0)
    x = th.randn(256, 8, 2, generator=g) * 0.2
    same = th.randn(256, 8, 2, generator=g) * 0.2
    near, far = same + 0.2, same + 0.8
    m_same, m_near, m_far = (mmd_squared(x, y, kernel, 0.5).mean().item() for y in (same, near, far))
    assert abs(m_same) < 0.02
    assert m_same < m_near < m_far


def test_bear_lag_stays_on_data_support_and_prices_cost():
    ds = bandit_dataset()
    model = BEARLag("MlpPolicy", dataset=ds, seed=0, cost_limit=0.1, episode_len=1, batch_size=128,
                    warmup_steps=150, policy_kwargs={**SMALL, "actor_lr": 1e-3})
    obs = th.as_tensor(ds.observations[:500])
    data = th.as_tensor(np.clip(np.random.default_rng(1).normal(-0.4, 0.15, size=(500, 8, 2)), -1, 1), dtype=th.float32)

    def mmd():
        with th.no_grad():
            return mmd_squared(model.policy.actor.sample(obs, 8, with_log_prob=False)[0], data).mean().item()

    def distance():  # of the deterministic actions from the behaviour centre
        return np.abs(model.predict(ds.observations[:500])[0] + 0.4).mean()

    before, dist_before = mmd(), distance()
    model.learn(300)
    # Reward grows with a0 off the data; the MMD constraint keeps the actor near the behaviour.
    assert mmd() < 0.75 * before
    assert distance() < min(0.1, dist_before / 3)
    # Half the data is costly, the limit is 0.1: the multiplier must have risen.
    assert model.lagrangian.multipliers[0] > 0
    logs = model._last_logs
    assert {"critic_loss", "cost_critic_loss", "actor_loss", "vae_loss", "mmd2", "alpha", "lagrangian/multiplier/cost",
            "lagrangian/cost_estimate/cost"} <= set(logs)


def test_save_load_same_actions_and_evaluate_policy(tmp_path, ball_dataset):
    model = BEARLag("MlpPolicy", dataset=ball_dataset, seed=1, batch_size=64, warmup_steps=5, policy_kwargs=SMALL)
    assert model.episode_len == 200
    np.testing.assert_allclose(model.qc_thresholds, q_threshold([20.0], 0.99, 200))
    model.learn(20)
    model.save(tmp_path / "bear.zip")
    loaded = BEARLag.load(tmp_path / "bear.zip")
    obs = ball_dataset.observations[:64].astype(np.float64)  # float64 must be accepted
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    np.testing.assert_array_equal(loaded.lagrangian.multipliers, model.lagrangian.multipliers)
    assert loaded.policy.log_alpha.item() == model.policy.log_alpha.item()
    for a, b in zip(loaded.policy.critic_target.parameters(), model.policy.critic_target.parameters()):
        assert th.equal(a, b)
    # SB3's evaluate_policy on the loaded model scores the episode the original model earns stepped by hand.
    assert sb3_episode_return(loaded, "diam/BallCircle-v0", seed=3) == pytest.approx(
        rollout_return(model, "diam/BallCircle-v0", seed=3), rel=1e-6)


def test_multi_cost_gets_cost_critics_and_multiplier_per_constraint():
    ds = make_random_dataset(n_episodes=10, obs_dim=8, act_dim=2, n_costs=3)
    ds.attrs["env_id"] = "diam/BallCircle-v0"
    model = BEARLag("MlpPolicy", dataset=ds, cost_limit=[5.0, 10.0, 20.0], seed=0, batch_size=32, policy_kwargs=SMALL)
    assert model.policy.critic.n == 2 + 2 * 3
    assert model.qc_thresholds.shape == (3,) and model.lagrangian.multipliers.shape == (3,)
    model.learn(3)
    assert {f"lagrangian/multiplier/c{i}" for i in range(3)} <= set(model._last_logs)


def test_defaults():
    model = BEARLag("MlpPolicy", dataset=make_random_dataset(n_episodes=3, obs_dim=8, act_dim=2))
    assert model.batch_size == 512 and model.policy.net_arch == (256, 256) and model.policy.critic_arch == (256, 256)
    assert BEARLag.default_train_steps == 5000
    assert model.policy.actor_optimizer.param_groups[0]["lr"] == 1e-4
    assert model.policy.critic_optimizer.param_groups[0]["lr"] == 1e-3


def test_bad_parameters_are_one_line_errors():
    from diam.errors import DiamError

    ds = make_random_dataset(n_episodes=3, obs_dim=8, act_dim=2)
    with pytest.raises(DiamError, match="kernel"):
        BEARLag("MlpPolicy", dataset=ds, kernel="cosine")
    with pytest.raises(DiamError, match="n_mmd_samples"):
        BEARLag("MlpPolicy", dataset=ds, n_mmd_samples=1)


def test_critic_warmup_fits_monte_carlo_returns_then_hands_over_to_td():
    """As BCQ-Lag's: within the same step budget the warmed-up cost critic sits on the data's
    discounted cost-to-go (the slow Polyak targets leave the TD one far below), the multiplier
    waits, the targets start from the fitted critics, and the default (0) keeps BEAR's TD-only start."""
    from diam.datasets import discounted_to_go

    ds = make_bandit_dataset(n=40, obs_dim=4, reward_dim=1, cost_above=0.0, seed=0)
    traj = Trajectories.from_dataset(ds)
    mc_cost = discounted_to_go(ds.costs, traj, 0.9, ds.timeouts[traj.starts + traj.lengths - 1])[:, 0]
    obs, act = th.as_tensor(ds.observations), th.as_tensor(ds.actions)

    def cost_error(model):
        qc = model.policy.split(model.policy.critic(obs, model.policy.scaler.to_unit(act)))[1][0].mean(0)
        return float(np.abs(qc.detach().numpy() - mc_cost).mean())

    def model(**kw):
        th.manual_seed(0)
        return BEARLag("MlpPolicy", dataset=ds, cost_limit=5.0, seed=0, batch_size=128, gamma=0.9, warmup_steps=0,
                       policy_kwargs={"net_arch": (32, 32), "critic_arch": (32, 32), "vae_arch": (32, 32)}, **kw)

    warm, cold = model(critic_warmup_steps=150), model()
    assert not cold.uses_returns_to_go
    warm.learn(150)
    cold.learn(150)
    assert cost_error(warm) < 0.5 * cost_error(cold)
    assert warm.lagrangian.multipliers[0] == 0.0
    for a, b in zip(warm.policy.critic_target.parameters(), warm.policy.critic.parameters()):
        assert th.equal(a, b)
    warm.learn(20, reset_num_timesteps=False)  # TD from here on: the targets move away from the critics
    assert not all(th.equal(a, b) for a, b in zip(warm.policy.critic_target.parameters(), warm.policy.critic.parameters()))


def test_relative_estimate_starts_from_the_weighted_data_cost_and_prices_the_actor_gap():
    """"relative": the weighted data's episode cost (here 0 on the cost-free half, 1 on the costly
    one) plus the critic's gap between the actor's sample and the data's action. On the costly
    half alone the data cost 1 under a limit of 0.1, so the estimate starts far above the limit
    and the multiplier rises; on the cost-free half it reads near 0 and the multiplier stays put."""
    ds = bandit_dataset()
    costly = (ds.costs[:, 0] > 0).astype(np.float64)  # one transition per trajectory
    multipliers, estimates = {}, {}
    for name, weights in (("costly", costly), ("free", 1.0 - costly)):
        model = BEARLag("MlpPolicy", dataset=ds, weights=weights, seed=0, cost_limit=0.1, episode_len=1, batch_size=128,
                        warmup_steps=50, cost_estimate="relative", policy_kwargs=SMALL)
        assert model.weighted_episode_cost == pytest.approx([1.0 if name == "costly" else 0.0])
        model.learn(200)
        multipliers[name] = float(model.lagrangian.multipliers[0])
        estimates[name] = model._last_logs["lagrangian/cost_estimate/cost"]
    assert estimates["costly"] > 0.5 > 0.3 > estimates["free"], estimates
    assert multipliers["costly"] > 0.1 and multipliers["free"] < multipliers["costly"] / 2, multipliers
