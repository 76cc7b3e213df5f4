"""CPQ: conservative cost critic on OOD actions, safe actor on a bandit, SB3 contract."""

import numpy as np
import pytest
import torch as th

from diam.algos.cpq import CPQ
from tests.helpers import make_bandit_dataset, make_random_dataset, rollout_return, sb3_episode_return

SMALL = {"net_arch": (64, 64), "critic_arch": (64, 64), "vae_arch": (64, 64)}


def bandit_dataset(seed=0):
    """a0 uniform on [-1, 0.6] (nothing beyond 0.6 is seen), reward a0, cost 1 when a0 > 0.2.
    Reward alone would pull the actor to the unseen, costly right edge."""
    seen = lambda rng, n: np.stack([rng.uniform(-1, 0.6, n), rng.uniform(-1, 1, n)], 1)  # noqa: E731
    return make_bandit_dataset(seen, cost_above=0.2, seed=seed)


def test_cpq_cost_critic_is_pessimistic_off_data_and_actor_stays_safe():
    ds = bandit_dataset()
    # episode_len=1 makes the Q threshold the per-step limit itself: 0.5.
    model = CPQ("MlpPolicy", dataset=ds, seed=0, cost_limit=0.5, episode_len=1, batch_size=128,
                policy_kwargs={**SMALL, "actor_lr": 1e-3})
    assert model.qc_thresholds[0] == pytest.approx(0.5)
    obs = ds.observations[:500]
    # Reward under the constraint: a0 where safe, -1 where a0 crosses the cost boundary.
    score = lambda a0: np.where(a0 <= 0.2, a0, -1.0).mean()  # noqa: E731
    before = score(model.predict(obs)[0][:, 0])
    model.learn(400)
    p = model.policy
    o = th.as_tensor(obs)
    with th.no_grad():
        qc = lambda a: p.split(p.critic(o, th.tensor(a).expand(len(o), -1)))[1].mean().item()  # noqa: E731
        qc_data = p.split(p.critic(o, p.scaler.to_unit(th.as_tensor(ds.actions[:500]))))[1].mean().item()
        qc_ood, qc_safe = qc([0.9, 0.0]), qc([-0.5, 0.0])
    # Unseen actions look costlier than the data, and beyond the threshold.
    assert qc_ood > qc_data + 1.0 and qc_ood > 0.5
    assert qc_safe < 0.5
    # The actor beats its start and the behaviour policy (score -0.55) and keeps off the unseen edge.
    after = model.predict(obs)[0][:, 0]
    assert score(after) > max(before, score(ds.actions[:, 0])) + 0.25
    assert (after > 0.2).mean() < 0.3 and after.max() < 0.6
    assert {"critic_loss", "cost_critic_loss", "actor_loss", "lagrangian/multiplier/cost",
            "lagrangian/cost_estimate/cost", "q_cost_ood/cost"} <= set(model._last_logs)


def test_save_load_same_actions_and_evaluate_policy(tmp_path, ball_dataset):
    model = CPQ("MlpPolicy", dataset=ball_dataset, seed=1, batch_size=64, policy_kwargs=SMALL)
    model.learn(20)
    model.save(tmp_path / "cpq.zip")
    loaded = CPQ.load(tmp_path / "cpq.zip")
    obs = ball_dataset.observations[:64].astype(np.float64)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    assert th.equal(loaded.policy.log_alpha, model.policy.log_alpha)
    assert loaded.policy.log_ent_coef.item() == model.policy.log_ent_coef.item()
    for a, b in zip(loaded.policy.critic_target.parameters(), model.policy.critic_target.parameters()):
        assert th.equal(a, b)
    # SB3's evaluate_policy on the loaded model scores the episode the original model earns stepped by hand.
    assert sb3_episode_return(loaded, "diam/BallCircle-v0", seed=3) == pytest.approx(
        rollout_return(model, "diam/BallCircle-v0", seed=3), rel=1e-6)


def test_multi_cost_gets_one_conservative_cost_critic_per_constraint():
    ds = make_random_dataset(n_episodes=10, obs_dim=8, act_dim=2, n_costs=3)
    ds.attrs["env_id"] = "diam/BallCircle-v0"
    model = CPQ("MlpPolicy", dataset=ds, cost_limit=[5.0, 10.0, 20.0], seed=0, batch_size=32, policy_kwargs=SMALL)
    assert model.policy.critic.n == 2 + 3
    assert model.policy.log_alpha.shape == (3,) and model.qc_thresholds.shape == (3,)
    model.learn(3)
    assert {f"lagrangian/multiplier/c{i}" for i in range(3)} <= set(model._last_logs)


def test_defaults():
    model = CPQ("MlpPolicy", dataset=make_random_dataset(n_episodes=3, obs_dim=8, act_dim=2))
    assert model.batch_size == 512 and model.policy.net_arch == (256, 256)
    assert model.target_entropy == -2.0 and CPQ.default_train_steps == 5000
    assert model.policy.actor_optimizer.param_groups[0]["lr"] == 1e-4
    assert model.policy.critic_optimizer.param_groups[0]["lr"] == 1e-3


def test_bad_parameters_are_one_line_errors():
    from diam.errors import DiamError

    ds = make_random_dataset(n_episodes=3, obs_dim=8, act_dim=2)
    with pytest.raises(DiamError, match="ood_fraction"):
        CPQ("MlpPolicy", dataset=ds, ood_fraction=0)
    with pytest.raises(DiamError, match="OOD candidate"):
        CPQ("MlpPolicy", dataset=ds, n_ood_policy=0, n_ood_uniform=0)
