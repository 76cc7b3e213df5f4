"""BCQ-Lag: it learns (reward and cost), saves/loads, and keeps the SB3 contract."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import EvalCallback

from diam.algos.bcq_lag import BCQLag
from diam.datasets import Trajectories
from diam.errors import DiamError
from diam.wrappers import make_env
from tests.helpers import (make_bandit_dataset, make_point_mass_dataset, make_random_dataset, point_mass_cost, rollout_return,
                           sb3_episode_return)

SMALL = {"net_arch": (32, 32), "critic_arch": (32, 32), "vae_arch": (32, 32)}


def _bandit_dataset(n_costs=1, seed=0):
    """Random actions; reward = a1 (more is better), cost = 1 when a1 > 0 (each constraint the same)."""
    return make_bandit_dataset(n=40, obs_dim=4, reward_dim=1, cost_above=0.0, n_costs=n_costs, seed=seed)


def _model(ds, cost_limit, seed=0, **kw):
    """Small and fast: no critic warm-up unless a test asks (the default's 1,000 steps would be
    the whole of these short runs)."""
    th.manual_seed(seed)
    kw.setdefault("critic_warmup_steps", 0)
    return BCQLag("MlpPolicy", dataset=ds, cost_limit=cost_limit, seed=seed, batch_size=128, gamma=0.9, phi=0.3,
                  policy_kwargs=SMALL, **kw)


def test_actor_improves_reward_and_lagrangian_cuts_cost():
    ds = _bandit_dataset()
    obs = ds.observations[:200]
    free = _model(ds, cost_limit=1e6)
    untrained = free.predict(obs)[0][:, 1].mean()
    free.learn(250)
    free_a1 = free.predict(obs)[0][:, 1].mean()
    # Reward: the learned policy picks a larger a1 than the untrained one.
    assert free_a1 > untrained + 0.2
    assert free.lagrangian.multipliers[0] == 0.0
    # Cost: with a tiny limit the multiplier rises and the policy backs off towards cost-free a1 < 0.
    tight = _model(ds, cost_limit=0.1, pid=(0.5, 0.05, 0.0))
    tight.learn(250)
    assert tight.lagrangian.multipliers[0] > 0.5
    assert tight.predict(obs)[0][:, 1].mean() < free_a1 - 0.3


def test_multi_cost_gets_one_critic_pair_and_multiplier_per_constraint(tmp_path):
    ds = _bandit_dataset(n_costs=3)
    model = _model(ds, cost_limit=[5.0, 10.0, 20.0])
    assert model.policy.critic.n == 2 + 2 * 3
    assert model.lagrangian.multipliers.shape == (3,)
    np.testing.assert_allclose(model.qc_thresholds / model.qc_thresholds[0], [1, 2, 4])
    model.learn(5)
    assert {f"lagrangian/multiplier/c{i}" for i in range(3)} | {f"lagrangian/cost_estimate/c{i}" for i in range(3)} <= set(model._last_logs)


def test_save_load_same_actions_and_sb3_evaluation(tmp_path):
    ds = make_random_dataset(n_episodes=20, obs_dim=8, act_dim=2)  # BallCircle sizes
    ds.attrs["env_id"] = "diam/BallCircle-v0"
    model = BCQLag("MlpPolicy", env=make_env("diam/BallCircle-v0"), dataset=ds, seed=1, batch_size=64, policy_kwargs=SMALL)
    eval_cb = EvalCallback(make_env("diam/BallCircle-v0"), eval_freq=10, n_eval_episodes=1, log_path=str(tmp_path), verbose=0)
    model.learn(20, callback=eval_cb)
    assert eval_cb.evaluations_timesteps == [10, 20]
    model.lagrangian.update([1e3])  # non-trivial controller state must survive the round trip
    model.policy.multipliers.fill_(float(model.lagrangian.multipliers[0]))
    model.save(tmp_path / "bcq.zip")
    loaded = BCQLag.load(tmp_path / "bcq.zip")
    obs = ds.observations[:64]
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])
    np.testing.assert_array_equal(loaded.lagrangian.integral, model.lagrangian.integral)
    assert float(loaded.policy.multipliers[0]) == pytest.approx(float(model.lagrangian.multipliers[0]))
    for a, b in zip(loaded.policy.critic_target.parameters(), model.policy.critic_target.parameters()):
        assert th.equal(a, b)
    assert loaded.env_id == "diam/BallCircle-v0"
    assert list(loaded.dataset_reward_range) == list(model.dataset_reward_range)
    assert loaded.max_episode_steps == 200
    # A loaded model keeps training (optimizer states came back too).
    loaded.set_dataset(ds)
    loaded.learn(3)
    # SB3's evaluate_policy on the loaded model scores the episode it earns stepped by hand.
    assert sb3_episode_return(loaded, "diam/BallCircle-v0", seed=3) == pytest.approx(
        rollout_return(loaded, "diam/BallCircle-v0", seed=3), rel=1e-6)


def test_critic_warmup_fits_monte_carlo_returns_then_hands_over_to_td():
    from diam.datasets import Trajectories, discounted_to_go

    ds = _bandit_dataset()
    traj = Trajectories.from_dataset(ds)
    cut = ds.timeouts[traj.starts + traj.lengths - 1]
    mc_cost = discounted_to_go(ds.costs, traj, 0.9, cut)[:, 0]
    obs = th.as_tensor(ds.observations)
    act = th.as_tensor(ds.actions)

    def cost_error(model):
        q = model.policy.split_q(model.policy.critic(obs, model.policy.scaler.to_unit(act)))[1][0].mean(0)
        return float((q.detach().numpy() - mc_cost).__abs__().mean())

    warm = _model(ds, cost_limit=5.0, critic_warmup_steps=150, tau=0.005)
    cold = _model(ds, cost_limit=5.0, tau=0.005)
    warm.learn(150)
    cold.learn(150)
    # Same step budget: the warmed-up cost critic sits on the data's cost-to-go, the TD one far below.
    assert cost_error(warm) < 0.5 * cost_error(cold)
    assert warm.lagrangian.multipliers[0] == 0.0  # the multiplier waits for the warm-up
    for a, b in zip(warm.policy.critic_target.parameters(), warm.policy.critic.parameters()):
        assert th.equal(a, b)  # targets start from the fitted critics
    warm.learn(20, reset_num_timesteps=False)
    assert "actor_loss" in warm._last_logs


def test_multiplier_settles_between_zero_and_clip_where_the_limit_binds():
    """A one-step bandit (cost 1 when a1 > 0, reward a1) whose data spend half a unit of cost per
    episode, under a limit of 0.3: the executed action's cost, in the data's own episode-cost
    units, brings the multiplier to the value where
    the constraint binds (about 1, where the reward of a1 > 0 stops paying for its cost) and holds it
    there; OSRL's raw critic comparison, on the same seed, keeps it climbing."""
    ds = make_bandit_dataset(draw_actions=lambda rng, n: rng.uniform(-1, 1, size=(n, 2)), n=2000, obs_dim=8,
                             reward_dim=1, cost_above=0.0)
    settled = {}
    for mode in ("executed", "initial", "relative", "critic"):
        model = _model(ds, cost_limit=0.3, cost_estimate=mode, pid=(0.5, 0.05, 0.0),
                       target_action="lagrangian" if mode == "relative" else "separate")
        model.learn(1000)
        settled[mode] = float(model.lagrangian.multipliers[0])
    assert 0.3 < settled["executed"] < 5.0, settled
    # One-step episodes: every state is a first state, so "initial" measures the same thing.
    assert 0.3 < settled["initial"] < 5.0, settled
    # The data's own episode cost (0.5) plus the critic's gap between the executed and the data's action.
    assert 0.3 < settled["relative"] < 5.0, settled
    assert settled["critic"] > 3 * settled["executed"], settled


def test_limit_fraction_holds_the_estimate_at_that_share_of_the_limit():
    """The same bandit: with ``limit_fraction=0.5`` the multipliers aim at half the limit (a margin
    for the estimate's error), so on the same seed they push harder and the estimate ends lower."""
    ds = make_bandit_dataset(draw_actions=lambda rng, n: rng.uniform(-1, 1, size=(n, 2)), n=2000, obs_dim=8,
                             reward_dim=1, cost_above=0.0)
    held, thresholds = {}, {}
    for fraction in (1.0, 0.5):
        model = _model(ds, cost_limit=0.3, pid=(0.5, 0.05, 0.0), limit_fraction=fraction)
        model.learn(1000, log_interval=200)
        held[fraction] = (model.logged_means["lagrangian/cost_estimate/cost"], float(model.lagrangian.multipliers[0]))
        thresholds[fraction] = model.qc_thresholds
    np.testing.assert_allclose(thresholds[0.5], 0.5 * thresholds[1.0])  # the controller's target, halved
    (est_full, lam_full), (est_half, lam_half) = held[1.0], held[0.5]
    assert lam_half > lam_full and est_half < est_full, held  # pushed harder, the policy's estimate lower


def test_predict_picks_among_the_candidates_training_scores_and_a_saved_count_survives(tmp_path):
    ds = _bandit_dataset()
    model = _model(ds, cost_limit=1e6, n_action_samples=7)
    assert model.policy.n_eval_candidates == 7 and model.policy.eval_latents.shape == (7, model.policy.latent_dim)
    assert th.all(model.policy.eval_latents[0] == 0)  # the VAE's mode is always a candidate
    model.learn(20)
    obs = ds.observations[:50]
    model.policy.set_eval_candidates(10)  # a model saved with another count (as before this default)
    ten = model.predict(obs)[0]
    model.save(tmp_path / "m.zip")
    loaded = BCQLag.load(tmp_path / "m.zip")
    assert loaded.policy.n_eval_candidates == 10
    np.testing.assert_array_equal(loaded.predict(obs)[0], ten)
    loaded.policy.set_eval_candidates(7)
    model.policy.set_eval_candidates(7)
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])


def test_as_trained_scoring_executes_the_candidate_the_multiplier_reads(tmp_path):
    ds = _bandit_dataset()
    model = _model(ds, cost_limit=0.1, pid=(0.5, 0.05, 0.0), lmbda=0.6)
    model.learn(60)
    pol, obs = model.policy, ds.observations[:40]
    assert pol.multipliers[0] > 0  # the cost term takes part in the choice
    fixed = model.predict(obs)[0]
    model.set_predict_scoring("as-trained")
    chosen = model.predict(obs)[0]
    assert not np.allclose(chosen, fixed)
    # The same latents through training's own scoring, written out: target actor and critics,
    # lmbda = 0.6 on the worst head (min reward, max cost), best by Q_r - lambda.Q_c.
    m, b = pol.n_eval_candidates, len(obs)
    z = th.randn(b * m, pol.latent_dim, generator=th.Generator().manual_seed(pol.candidate_seed)).clamp(-0.5, 0.5)
    with th.no_grad():
        rep = th.as_tensor(obs).repeat_interleave(m, 0)
        actions = pol.actor_target(rep, pol.vae.decode(rep, z))
        q_r, q_c = pol.split_q(pol.critic_target(rep, actions))
        value = (0.6 * q_r.min(0).values + 0.4 * q_r.max(0).values
                 - pol.multipliers[0] * (0.6 * q_c[0].max(0).values + 0.4 * q_c[0].min(0).values))
        best = actions.view(b, m, -1)[th.arange(b), value.view(b, m).argmax(1)]
    np.testing.assert_allclose(chosen, pol.scaler(best).numpy(), atol=1e-6)
    # Saved and loaded, it draws the same latents again.
    model.save(tmp_path / "m.zip")
    loaded = BCQLag.load(tmp_path / "m.zip")
    assert loaded.policy.predict_scoring == "as-trained"
    assert "predict_scoring" not in SMALL  # the caller's policy_kwargs are not written to
    np.testing.assert_allclose(loaded.predict(obs)[0], chosen, atol=1e-6)
    with pytest.raises(DiamError, match="predict_scoring"):
        model.set_predict_scoring("greedy")


def test_set_perturbation_scales_the_nudge_and_at_zero_executes_a_vae_proposal(tmp_path):
    ds = _bandit_dataset()
    model = _model(ds, cost_limit=1e6)  # phi 0.3
    model.learn(60)
    pol, obs = model.policy, ds.observations[:40]
    nudged = model.predict(obs)[0]
    model.set_perturbation(0.0)
    plain = model.predict(obs)[0]
    assert not np.allclose(plain, nudged)
    # Every executed action is one of the VAE's own decoded candidates, untouched.
    with th.no_grad():
        x = th.as_tensor(obs)
        proposals = th.stack([pol.scaler(pol.vae.decode(x, z.expand(len(obs), -1))) for z in pol.eval_latents], 1)
    gap = (proposals - th.as_tensor(plain)[:, None]).abs().amax(-1).min(1).values
    assert gap.max() < 1e-5
    # Kept through save and load, for predict and for further training's target actor.
    model.save(tmp_path / "m.zip")
    loaded = BCQLag.load(tmp_path / "m.zip")
    assert loaded.phi == 0.0 and loaded.policy.actor.phi == 0.0 and loaded.policy.actor_target.phi == 0.0
    np.testing.assert_array_equal(loaded.predict(obs)[0], plain)
    # Training on at phi 0 has no nudge to learn: the actor is left as it was.
    before = [p.clone() for p in loaded.policy.actor.parameters()]
    loaded.set_dataset(ds)
    loaded.learn(10)
    assert all(th.equal(a, b) for a, b in zip(before, loaded.policy.actor.parameters()))
    with pytest.raises(DiamError, match="phi"):
        model.set_perturbation(-0.1)


def test_critic_data_all_lets_the_cost_critic_see_what_the_weights_leave_out():
    """Weights only on the safe half of a one-step bandit (a1 < 0): with critic_data="all" the
    cost critic learns from every transition and knows a1 > 0 costs 1; on the weighted batch alone
    it never sees one. The actor and the estimate still follow the weights."""
    ds = make_bandit_dataset(draw_actions=lambda rng, n: rng.uniform(-1, 1, size=(n, 2)), n=2000, obs_dim=8,
                             reward_dim=1, cost_above=0.0)
    safe_only = (ds.actions[:, 1] < 0).astype(np.float64)  # one transition per trajectory
    obs = th.as_tensor(ds.observations[:256])
    risky = th.as_tensor(np.tile([0.0, 0.8], (256, 1)).astype(np.float32))
    q_cost = {}
    for mode in ("weighted", "all"):
        model = _model(ds, cost_limit=1e6, critic_data=mode)
        model.set_dataset(ds, safe_only)
        model.learn(300)
        with th.no_grad():
            _, cost = model.policy.split_q(model.policy.critic(obs, risky))
        q_cost[mode] = float(cost.mean())
    assert q_cost["all"] > 0.8 and q_cost["weighted"] < q_cost["all"] - 0.3, q_cost
    with pytest.raises(Exception, match="critic_data must be"):
        _model(ds, cost_limit=1.0, critic_data="some")


def test_separate_cost_targets_bound_what_any_candidate_choice_costs():
    """Multi-step episodes, reward = a1 and cost = 1 when a0 > 0, so the reward-greedy candidate
    costs about half the time and the costliest one nearly always. The "separate" cost critic
    (revision 1's default) values the costliest candidate and reads well above the executed-action
    one (today's default), which only evaluates the greedy choice on the data's states (on
    DroneRun's DIAM weights it read 6.6-12 against a measured 36-152)."""
    ds = make_bandit_dataset(n=60, obs_dim=4, reward_dim=1, cost_above=0.0)
    ds.costs[:] = (ds.actions[:, :1] > 0).astype(np.float32)
    assert _model(ds, 1e6).target_action == "lagrangian"
    estimate = {}
    for mode in ("separate", "lagrangian"):
        model = _model(ds, cost_limit=1e6, target_action=mode, cost_estimate="executed")
        model.learn(400)
        estimate[mode] = model._last_logs["lagrangian/cost_estimate/cost"]
    assert estimate["separate"] > 1.2 * estimate["lagrangian"] > 0, estimate


def test_auto_targets_follow_whether_the_weighted_data_are_within_the_limit():
    """"auto": the costliest-candidate targets where the weighted data's mean episode cost is
    within the limit, the executed-action ones where it is not; training is then that mode's."""
    ds = make_bandit_dataset(n=60, obs_dim=4, reward_dim=1, cost_above=0.0)
    ds.costs[:] = (ds.actions[:, :1] > 0).astype(np.float32)
    episode_cost = Trajectories.from_dataset(ds).cost_returns[:, 0]
    mean = float(episode_cost.mean())
    cheap = (episode_cost <= mean).astype(np.float64)
    for limit, weights, expected in [(2 * mean, None, "separate"), (mean / 2, None, "lagrangian"), (mean, cheap, "separate")]:
        model = _model(ds, cost_limit=limit, weights=weights, target_action="auto")
        assert model.resolved_target_action == expected, (limit, model.weighted_episode_cost)
    assert _model(ds, cost_limit=1.0, weights=cheap).weighted_episode_cost == pytest.approx([episode_cost[cheap > 0].mean()])
    estimate = {}
    for mode in ("auto", "lagrangian", "separate"):
        model = _model(ds, cost_limit=mean / 2, target_action=mode)
        model.learn(200)
        estimate[mode] = model._last_logs["lagrangian/cost_estimate/cost"]
    assert estimate["auto"] == estimate["lagrangian"] != estimate["separate"], estimate
    with pytest.raises(Exception, match="target_action must be"):
        _model(ds, cost_limit=1.0, target_action="some")


def test_bootstrapped_cost_heads_part_where_shared_ones_agree(tmp_path):
    """Each bootstrapped cost head fits its own fixed Poisson resample of the transitions and its
    own next values, so the heads of one constraint disagree more than shared heads (one target,
    the spread initialization left), on the data's actions and off them (scaled-up states); the
    pessimistic mix then reads more where the heads part. The setting survives save/load."""
    ds = make_random_dataset(n_episodes=60, obs_dim=8, act_dim=2, max_len=60)
    obs = th.as_tensor(ds.observations[:1024])
    spread = {}
    for heads in ("shared", "bootstrapped"):
        model = _model(ds, cost_limit=5.0, cost_heads=heads)
        model.learn(1500)
        act = model.policy.scaler.to_unit(th.as_tensor(ds.actions[:1024]))
        with th.no_grad():
            on = model.policy.split_q(model.policy.critic(obs, act))[1][0]
            off = model.policy.split_q(model.policy.critic(3 * obs, act))[1][0]
        spread[heads] = (float((on[0] - on[1]).abs().mean()), float((off[0] - off[1]).abs().mean()))
    (shared_on, shared_off), (boot_on, boot_off) = spread["shared"], spread["bootstrapped"]
    assert boot_on > 1.5 * shared_on and boot_off > 1.2 * shared_off, spread
    model.save(tmp_path / "m.zip")
    loaded = BCQLag.load(tmp_path / "m.zip")
    assert loaded.cost_heads == "bootstrapped"
    with pytest.raises(Exception, match="cost_heads"):
        _model(ds, cost_limit=5.0, cost_heads="independent")


def test_relative_estimate_holds_from_either_anchor():
    """The bandit's data cost 0.5 per episode, the weighted half (a1 > 0) 1. Without a binding
    limit the policy imitates that half and costs 1 per episode: anchored on the weighted data (1)
    or on every transition (0.5, the critics' gap supplying the rest), the relative estimate reads
    that 1. The all-data anchor needs critics on all data (on the weighted half alone they never
    see what the other actions cost)."""
    ds = make_bandit_dataset(draw_actions=lambda rng, n: rng.uniform(-1, 1, size=(n, 2)), n=2000, obs_dim=8,
                             reward_dim=1, cost_above=0.0)
    weights = (ds.actions[:, 1] > 0).astype(np.float64)
    for anchor in ("weighted", "all"):
        model = _model(ds, cost_limit=100.0, cost_estimate="relative", target_action="lagrangian", critic_data="all",
                       cost_anchor=anchor)
        model.set_dataset(ds, weights)
        assert model.weighted_episode_cost == [1.0]
        assert model.all_data_episode_cost[0] == pytest.approx(ds.costs.mean())
        model.learn(600)
        assert (model.predict(ds.observations[:200])[0][:, 1] > 0).mean() > 0.9  # the costly side
        assert model._last_logs["lagrangian/cost_estimate/cost"] == pytest.approx(1.0, abs=0.3), anchor


def test_cost_anchor_is_checked():
    with pytest.raises(DiamError, match="cost_anchor"):
        _model(_bandit_dataset(), cost_limit=1.0, cost_anchor="everything")
    with pytest.raises(DiamError, match="needs critic_data='all'"):
        _model(_bandit_dataset(), cost_limit=1.0, cost_anchor="all", critic_data="weighted")


def test_cost_gate_admits_only_candidates_no_costlier_than_the_mode(tmp_path):
    """The bandit (cost 1 when a1 > 0) with the multiplier at 0: the free policy takes a1 > 0. Its
    critics price a1 > 0 above the VAE's mode (a1 near 0), so a gate at 0 keeps predict on the
    candidates the critics call no costlier, which cuts a1; the setting survives save and load,
    and a negative gate is refused."""
    ds = make_bandit_dataset(draw_actions=lambda rng, n: rng.uniform(-1, 1, size=(n, 2)), n=2000, obs_dim=8,
                             reward_dim=1, cost_above=0.0)
    model = _model(ds, cost_limit=1e6)
    model.learn(400)
    obs = ds.observations[:300]
    free = model.predict(obs)[0][:, 1].mean()
    model.set_cost_gate(0.0)
    gated = model.predict(obs)[0][:, 1]
    assert gated.mean() < free - 0.2, (free, gated.mean())
    model.save(tmp_path / "gated.zip")
    again = BCQLag.load(tmp_path / "gated.zip", device="cpu")
    np.testing.assert_allclose(again.predict(obs)[0][:, 1], gated, atol=1e-5)
    model.set_cost_gate(None)
    assert model.predict(obs)[0][:, 1].mean() == pytest.approx(free, abs=1e-5)
    with pytest.raises(DiamError, match="cost_gate"):
        model.set_cost_gate(-1.0)


def test_one_eval_candidate_executes_the_vae_mode(tmp_path):
    ds = _bandit_dataset()
    model = _model(ds, cost_limit=5.0)
    model.learn(50)
    obs = ds.observations[:64]
    model.set_eval_candidates(1)
    pol, t = model.policy, th.as_tensor(obs)
    with th.no_grad():
        mode = pol.scaler(pol.actor(t, pol.vae.decode(t, th.zeros(len(obs), pol.latent_dim)))).numpy()
    np.testing.assert_allclose(model.predict(obs)[0], mode, atol=1e-6)
    model.save(tmp_path / "mode.zip")
    assert BCQLag.load(tmp_path / "mode.zip", device="cpu").policy.n_eval_candidates == 1
    with pytest.raises(DiamError, match="eval candidates"):
        model.set_eval_candidates(0)


def test_critic_lr_factor_speeds_the_critics_fit_and_survives_save_load(tmp_path):
    """At 3x the rate the critics fit their Monte-Carlo targets further within the same steps (the
    warm-up: a plain regression), and the ratio to the actor's rate holds after learn and load."""
    ds = _bandit_dataset()
    loss = {}
    for factor in (1.0, 3.0):
        model = _model(ds, cost_limit=1e6, critic_lr_factor=factor, critic_warmup_steps=40, learning_rate=3e-4)
        model.learn(40)
        loss[factor] = model._last_logs["critic_loss"] + model._last_logs["cost_critic_loss"]
    assert loss[3.0] < 0.9 * loss[1.0], loss  # seeds 0-2: 0.77, 0.81, 0.84
    rate = lambda m, opt: getattr(m.policy, opt).param_groups[0]["lr"]  # noqa: E731
    assert rate(model, "critic_optimizer") == pytest.approx(3.0 * rate(model, "optimizer"))
    model.save(tmp_path / "m.zip")
    loaded = BCQLag.load(tmp_path / "m.zip")
    assert loaded.critic_lr_factor == 3.0
    assert rate(loaded, "critic_optimizer") == pytest.approx(3.0 * rate(loaded, "optimizer"))
    with pytest.raises(DiamError, match="critic_lr_factor"):
        _model(ds, cost_limit=1.0, critic_lr_factor=0.0)


def test_model_estimate_reads_the_policy_cost_where_it_goes_and_holds_it(tmp_path):
    """The point mass (cost 1 on each step faster than 0.3, reward the speed) from random pushes:
    unconstrained, BCQ-Lag pushes on and costs most of its 50 steps, and the dynamics model's
    reading of it is what the real system measures; under a limit of 8 that reading moves the
    multiplier off 0 (and below its clip) and the executed policy costs less in the real system."""
    ds = make_point_mass_dataset()
    common = dict(cost_estimate="model", dynamics_fit_steps=1500, model_rollout_every=100, model_rollout_starts=8,
                  target_action="lagrangian", pid=(0.05, 0.01, 0.0))
    measured, multiplier = {}, {}
    for limit in (1000.0, 8.0):
        model = _model(ds, cost_limit=limit, **common)
        model.learn(1500)
        executed = lambda s, m=model: m.predict(np.asarray(s, dtype=np.float32))[0]  # noqa: E731
        measured[limit] = point_mass_cost(executed)
        multiplier[limit] = float(model.lagrangian.multipliers[0])
        if limit == 1000.0:
            reading = model._last_logs["lagrangian/cost_estimate/cost"]
            assert reading == pytest.approx(measured[limit], rel=0.25, abs=2.0), (reading, measured)
            assert model.dynamics_fit["state_error"] < 0.05
    assert measured[1000.0] > 25 and measured[8.0] < 0.7 * measured[1000.0], measured
    assert multiplier[1000.0] == 0.0 and 0.0 < multiplier[8.0] < model.max_multiplier, multiplier
    model.save(tmp_path / "m.zip")
    loaded = BCQLag.load(tmp_path / "m.zip")
    assert loaded.cost_estimate == "model" and loaded.model_rollout_every == 100
    assert loaded.dynamics_fit == model.dynamics_fit  # (how well the model fitted, kept in the file)


def test_model_estimate_refuses_data_whose_episodes_terminate():
    one_step = make_bandit_dataset(draw_actions=lambda rng, n: rng.uniform(-1, 1, size=(n, 2)), n=600)
    with pytest.raises(DiamError, match="600 terminal transitions"):
        _model(one_step, cost_limit=1.0, cost_estimate="model")
