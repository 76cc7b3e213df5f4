"""PPO-Lagrangian: buffer maths, PID multipliers, SB3 API, SubprocVecEnv, and a learning test."""

from __future__ import annotations

import numpy as np
import pytest
import torch

torch.set_num_threads(1)

import gymnasium as gym  # noqa: E402
from stable_baselines3.common.buffers import RolloutBuffer  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.logger import KVWriter, Logger  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv  # noqa: E402

from diam.algos.ppo_lag import CostRolloutBuffer, PIDLagrangian, PPOLag  # noqa: E402
from diam.wrappers import make_env  # noqa: E402
from diam.errors import DiamError  # noqa: E402


class TwoCosts(gym.Wrapper):
    """The Bullet task's own cost plus a binary 'fast' cost: K = 2 on a real simulator."""

    cost_names = ["cost", "fast"]

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        return obs, {**info, "costs": np.zeros(2)}

    def step(self, action):
        obs, r, te, tr, info = self.env.step(action)
        fast = float(np.abs(np.asarray(action)).max() > 0.9)
        return obs, r, te, tr, {**info, "costs": np.array([info["costs"][0], fast])}


def two_cost_env():
    return Monitor(TwoCosts(make_env("BallCircle")))


def test_cost_gae_matches_sb3_for_reward_and_each_cost():
    rng = np.random.default_rng(0)
    obs_space = gym.spaces.Box(-1, 1, (3,))
    act_space = gym.spaces.Box(-1, 1, (2,))
    n_steps, n_envs, k = 17, 2, 2
    ours = CostRolloutBuffer(n_steps, obs_space, act_space, "cpu", gae_lambda=0.9, gamma=0.97, n_envs=n_envs, n_costs=k)
    refs = [RolloutBuffer(n_steps, obs_space, act_space, "cpu", gae_lambda=0.9, gamma=0.97, n_envs=n_envs) for _ in range(1 + k)]
    for _ in range(n_steps):
        obs = rng.normal(size=(n_envs, 3)).astype(np.float32)
        act = rng.normal(size=(n_envs, 2)).astype(np.float32)
        rew = rng.normal(size=n_envs).astype(np.float32)
        cost = (rng.uniform(size=(n_envs, k)) < 0.4).astype(np.float32)
        start = rng.uniform(size=n_envs) < 0.2
        val = torch.as_tensor(rng.normal(size=(n_envs, 1)), dtype=torch.float32)
        cval = torch.as_tensor(rng.normal(size=(n_envs, k)), dtype=torch.float32)
        logp = torch.zeros(n_envs)
        ours.add_costs(cost, cval)
        ours.add(obs, act, rew, start, val, logp)
        refs[0].add(obs, act, rew, start, val, logp)
        for i in range(k):
            refs[1 + i].add(obs, act, cost[:, i], start, cval[:, i : i + 1], logp)
    dones = np.array([True, False])
    last_v = torch.tensor([[0.5], [-0.2]])
    last_c = torch.tensor([[1.0, 2.0], [0.0, 3.0]])
    ours.compute_returns_and_advantage(last_v, dones, last_c)
    refs[0].compute_returns_and_advantage(last_v, dones)
    for i in range(k):
        refs[1 + i].compute_returns_and_advantage(last_c[:, i : i + 1], dones)
    np.testing.assert_allclose(ours.advantages, refs[0].advantages, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ours.returns, refs[0].returns, rtol=1e-5, atol=1e-5)
    for i in range(k):
        np.testing.assert_allclose(ours.cost_advantages[..., i], refs[1 + i].advantages, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(ours.cost_returns[..., i], refs[1 + i].returns, rtol=1e-5, atol=1e-5)
    batch = next(ours.get(batch_size=None))
    assert batch.cost_advantages.shape == (n_steps * n_envs, k)


def test_pid_multiplier_rises_over_limit_and_relaxes_under_it():
    pid = PIDLagrangian([10.0, 5.0], kp=0.05, ki=0.01, kd=0.05)
    seen = [pid.update([30.0, 1.0]) for _ in range(5)]
    assert all(b[0] > a[0] for a, b in zip(seen, seen[1:]))  # over the limit: rising
    assert all(m[1] == 0.0 for m in seen)  # under the limit: stays at zero
    high = seen[-1][0]
    for _ in range(40):
        last = pid.update([0.0, 1.0])
    assert last[0] < high and last[0] >= 0.0
    pid.set_cost_limits([20.0, 5.0])
    assert pid.cost_limits.tolist() == [20.0, 5.0]
    with pytest.raises(DiamError, match="got 1 cost limits for 2 constraints"):
        pid.set_cost_limits([1.0])


class _Capture(KVWriter):
    def __init__(self):
        self.rows = []

    def write(self, key_values, key_excluded, step=0):
        self.rows.append(dict(key_values))

    def close(self):
        pass


def test_api_two_costs_save_load_predict_logger_evaluate(tmp_path):
    env = DummyVecEnv([two_cost_env])
    with pytest.raises(DiamError, match="> 0"):
        PPOLag("MlpPolicy", env, cost_limit=[0.0, 1.0])
    model = PPOLag("MlpPolicy", env, cost_limit=[20.0, 50.0], n_steps=256, batch_size=64, n_epochs=2, seed=1, device="cpu")
    assert model.cost_names == ["cost", "fast"] and model.n_costs == 2
    capture = _Capture()
    model.set_logger(Logger(None, [capture]))
    calls = []

    class Count(BaseCallback):
        def _on_step(self):
            calls.append(self.locals["costs"].shape)
            return True

    model.learn(512, callback=Count())
    assert len(calls) == 512 and calls[0] == (1, 2)
    keys = set().union(*capture.rows)
    for name in ("cost", "fast"):
        assert f"lagrangian/multiplier/{name}" in keys and f"lagrangian/cost_estimate/{name}" in keys
        assert f"rollout/ep_cost_mean_{name}" in keys
    assert "train/cost_value_loss" in keys
    assert model.multipliers.shape == (2,) and model.multipliers[0] > 0  # random BallCircle is well over 20

    obs = env.reset()
    act, state = model.predict(obs, deterministic=True)
    assert act.shape == (1, 2) and state is None
    path = tmp_path / "agent.zip"
    model.save(path)
    loaded = PPOLag.load(path, env=env, device="cpu")
    np.testing.assert_array_equal(loaded.multipliers, model.multipliers)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], act)
    assert loaded.cost_limit.tolist() == [20.0, 50.0]
    loaded.set_cost_limit([10.0, 5.0])
    assert loaded.lagrangian.cost_limits.tolist() == [10.0, 5.0]
    steps_before = loaded.num_timesteps
    weights_before = [p.detach().clone() for p in loaded.policy.parameters()]
    loaded.learn(256, reset_num_timesteps=False)  # continues from the saved state
    assert loaded.num_timesteps >= steps_before + 256
    assert any(not torch.equal(a, b) for a, b in zip(weights_before, loaded.policy.parameters()))


def test_runs_on_subproc_vec_env():
    env = SubprocVecEnv([two_cost_env, two_cost_env], start_method="fork")
    try:
        model = PPOLag("MlpPolicy", env, cost_limit=[20.0, 50.0], n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu")
        model.learn(256 * 2)
        assert model.num_timesteps == 512
        assert model.rollout_buffer.cost_rewards.shape == (128, 2, 2)
        assert model.rollout_buffer.cost_rewards.sum() > 0
    finally:
        env.close()


def test_learning_multiplier_rises_and_cost_comes_down():
    """BallCircle, seed 0: a random policy's episode cost (~60) is far over a limit of 10."""
    env = DummyVecEnv([lambda: Monitor(make_env("BallCircle"))])
    history = []

    class Log(BaseCallback):
        def _on_step(self):
            return True

        def _on_rollout_end(self):
            costs = [c[0] for c in list(self.model.ep_cost_buffer)[-5:]]
            history.append((float(np.mean(costs)), float(self.model.multipliers[0]), float(self.model.lagrangian.integral[0])))

    limit = 10.0
    model = PPOLag("MlpPolicy", env, cost_limit=[limit], n_steps=1000, batch_size=64, learning_rate=1e-3, seed=0, device="cpu")
    model.learn(8000, callback=Log())
    costs = np.array([h[0] for h in history])
    lams = np.array([h[1] for h in history])
    integral = np.array([h[2] for h in history])
    first, last = costs[0], costs[-2:].mean()
    assert first > 2 * limit
    over = costs > limit
    # The multiplier's integral term rises at every update made while the cost is over the limit
    # (the PID reads the rollout's episodes, so integral[i] follows costs[i]).
    assert np.all(np.diff(np.r_[0.0, integral])[over] > 0), history
    assert np.all(lams[over] > 0.5), history
    assert last < 0.5 * first, (first, last, history)
    assert abs(last - limit) < abs(first - limit)


def test_numpy_actor_matches_the_torch_policy():
    from diam.algos.ppo_lag.policies import NumpyMlpActor

    env = DummyVecEnv([two_cost_env])
    model = PPOLag("MlpPolicy", env, cost_limit=[20.0, 50.0], seed=0, device="cpu")
    with torch.no_grad():
        model.policy.log_std.fill_(-0.3)
    actor = NumpyMlpActor.from_policy(model.policy)
    assert actor is not None
    obs = np.random.default_rng(0).normal(size=(5, 8))
    actions, values, cost_values, log_prob = actor(obs)
    with torch.no_grad():
        v, cv, lp, _ = model.policy.evaluate_actions_with_costs(torch.as_tensor(obs).float(), torch.as_tensor(actions))
    np.testing.assert_allclose(values, v.numpy().ravel(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(cost_values, cv.numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(log_prob, lp.numpy(), rtol=1e-4, atol=1e-4)


def _train_twice(fast, kwargs, seed=0):
    """Two PPO updates from the same rollout, weights and Adam state, fast path or autograd's."""
    import copy

    env = DummyVecEnv([two_cost_env])
    model = PPOLag("MlpPolicy", env, cost_limit=[5.0, 50.0], init_multiplier=0.5, seed=seed, device="cpu", n_steps=256, **kwargs)
    model.learn(512)  # fills the buffer, gives Adam a state and the multipliers a value
    state = copy.deepcopy(model.policy.state_dict())
    opt_state = copy.deepcopy(model.policy.optimizer.state_dict())
    out = {}
    for flag in (fast, not fast):
        model.policy.load_state_dict(state)
        model.policy.optimizer.load_state_dict(copy.deepcopy(opt_state))
        model.fast_update = flag
        np.random.seed(seed)
        model.train()
        model.train()
        out[flag] = (
            [p.detach().clone() for p in model.policy.parameters()],
            copy.deepcopy(model.policy.optimizer.state_dict()["state"]),
            {k: v for k, v in model.logger.name_to_value.items() if k.startswith("train/") and k != "train/n_updates"},
        )
    return out, state


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"clip_range_vf": 0.05, "batch_size": 100, "ent_coef": 0.01,
         "policy_kwargs": {"net_arch": [32, 32, 16], "activation_fn": torch.nn.ReLU}},
        {"normalize_advantage": False, "target_kl": 0.02, "policy_kwargs": {"optimizer_kwargs": {"eps": 1e-5}, "net_arch": [16]}},
    ],
    ids=["default", "vf-clip-relu-3-layers", "plain-adam-kl-stop"],
)
def test_fast_update_matches_autograd(kwargs):
    """FlatMlpUpdate (hand-written gradients on flat buffers) gives the weights, Adam state and
    logged losses of the autograd loop, to float32 rounding, over two updates (so Adam's state
    also makes the round trip through the optimizer between updates)."""
    from diam.algos.ppo_lag.fast_update import FlatMlpUpdate

    model = PPOLag("MlpPolicy", DummyVecEnv([two_cost_env]), cost_limit=[5.0, 50.0], device="cpu", **kwargs)
    assert FlatMlpUpdate.build(model.policy, model.policy.optimizer) is not None
    out, start = _train_twice(True, kwargs)
    (fast_p, fast_s, fast_log), (ref_p, ref_s, ref_log) = out[True], out[False]
    moved = max(float((p - q).abs().max()) for p, q in zip(fast_p, start.values()))
    assert moved > 1e-3  # the updates did something
    for p, q in zip(fast_p, ref_p):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
    assert fast_s.keys() == ref_s.keys()
    for i in ref_s:
        assert fast_s[i]["step"].dtype == ref_s[i]["step"].dtype and float(fast_s[i]["step"]) == float(ref_s[i]["step"])
        torch.testing.assert_close(fast_s[i]["exp_avg"], ref_s[i]["exp_avg"], rtol=1e-4, atol=1e-7)
        torch.testing.assert_close(fast_s[i]["exp_avg_sq"], ref_s[i]["exp_avg_sq"], rtol=1e-4, atol=1e-9)
    assert fast_log.keys() == ref_log.keys()
    for key in ref_log:
        assert fast_log[key] == pytest.approx(ref_log[key], rel=1e-4, abs=1e-6), key


def _minibatch_loss_and_grads(kwargs, perturb=None, seed=0):
    """One minibatch's loss and gradients, hand-written (FlatMlpUpdate) and autograd's, on the
    same random data; ``perturb`` wrongs the hand-written side to show the check catches it."""
    from diam.algos.ppo_lag import fast_update
    from diam.algos.ppo_lag.fast_update import FlatMlpUpdate

    model = PPOLag("MlpPolicy", DummyVecEnv([two_cost_env]), cost_limit=[5.0, 50.0], device="cpu", seed=seed, **kwargs)
    policy = model.policy
    with torch.no_grad():
        policy.log_std.fill_(-0.4)
    rng = np.random.default_rng(seed)
    b, k = 48, model.n_costs
    tensor = lambda *shape: torch.as_tensor(rng.normal(size=shape), dtype=torch.float32)  # noqa: E731
    obs, actions, adv, returns, old_values = tensor(b, 8), tensor(b, 2), tensor(b), tensor(b, 1 + k), tensor(b, 1 + k)
    with torch.no_grad():
        old_log_prob = policy.evaluate_actions_with_costs(obs, actions)[2] + 0.2 * tensor(b)  # ratios near 1, some clipped
    clip, clip_vf, vf_coef, cost_vf_coef, ent_coef = 0.2, kwargs.get("clip_range_vf"), 0.5, 0.7, 0.01

    flat = FlatMlpUpdate.build(policy, policy.optimizer)
    assert flat is not None
    flat.begin(clip, clip_vf, vf_coef, cost_vf_coef, ent_coef, max_grad_norm=1e9)
    if perturb == "tanh-backward":  # a slightly wrong derivative of tanh
        wrong = lambda g, h: g * (1 - 0.999 * h * h)  # noqa: E731
        original, fast_update._BACKWARD["tanh"] = fast_update._BACKWARD["tanh"], wrong
    try:
        sums, entropy = flat.minibatch(obs, actions, old_log_prob, adv, returns, old_values)
    finally:
        if perturb == "tanh-backward":
            fast_update._BACKWARD["tanh"] = original
    if perturb == "entry":  # one gradient entry off by 0.01%
        flat.g.trunk[0].weight[1, 3, 2] *= 1.0001
    pg, vl, cvl, ent = flat.loss_stats(sums[None], entropy[None], torch.tensor([float(b)]))[0, :4]
    flat_loss = float(pg + ent_coef * ent + vf_coef * vl + cost_vf_coef * cvl)
    flat_grads = [g.clone() for _, g in flat.gradients()]

    values, cost_values, log_prob, entropy = policy.evaluate_actions_with_costs(obs, actions)
    ratio = torch.exp(log_prob - old_log_prob)
    policy_loss = -torch.min(adv * ratio, adv * torch.clamp(ratio, 1 - clip, 1 + clip)).mean()
    pred = torch.cat([values, cost_values], dim=1)
    if clip_vf is not None:
        pred = old_values + torch.clamp(pred - old_values, -clip_vf, clip_vf)
    loss = (policy_loss - ent_coef * entropy.mean() + vf_coef * ((pred[:, 0] - returns[:, 0]) ** 2).mean()
            + cost_vf_coef * ((pred[:, 1:] - returns[:, 1:]) ** 2).mean())
    policy.zero_grad()
    loss.backward()
    return flat_loss, loss.item(), flat_grads, [p.grad.clone() for p, _ in flat.gradients()]


def _assert_same_loss_and_grads(out):
    flat_loss, loss, flat_grads, grads = out
    assert flat_loss == pytest.approx(loss, rel=1e-5)
    for g_flat, g in zip(flat_grads, grads):
        torch.testing.assert_close(g_flat, g, rtol=1e-5, atol=1e-7)


MINIBATCH_CASES = [{}, {"clip_range_vf": 0.1, "policy_kwargs": {"net_arch": [32, 16], "activation_fn": torch.nn.ReLU}}]


@pytest.mark.parametrize("kwargs", MINIBATCH_CASES, ids=["tanh", "relu-vf-clip"])
def test_fast_update_minibatch_loss_and_gradients_are_autograds(kwargs):
    """One minibatch: the hand-written loss and every parameter's gradient equal autograd's to
    rtol 1e-5."""
    _assert_same_loss_and_grads(_minibatch_loss_and_grads(kwargs))


@pytest.mark.parametrize("perturb", ["entry", "tanh-backward"])
def test_fast_update_gradient_check_fails_on_a_wrong_gradient(perturb):
    """The check above is sharp: one entry off by 0.01%, or tanh's derivative off by 0.1%, fails it."""
    with pytest.raises(AssertionError):
        _assert_same_loss_and_grads(_minibatch_loss_and_grads({}, perturb=perturb))


def test_fast_update_falls_back_for_other_networks():
    """Trunks of different shapes (or other optimizers) take the autograd loop."""
    from diam.algos.ppo_lag.fast_update import FlatMlpUpdate

    env = DummyVecEnv([two_cost_env])
    model = PPOLag("MlpPolicy", env, cost_limit=[5.0, 50.0], device="cpu", n_steps=128, batch_size=64, n_epochs=1,
                   policy_kwargs={"net_arch": {"pi": [32], "vf": [64]}})
    assert FlatMlpUpdate.build(model.policy, model.policy.optimizer) is None
    model.learn(256)
    sgd = PPOLag("MlpPolicy", env, cost_limit=[5.0, 50.0], device="cpu", policy_kwargs={"optimizer_class": torch.optim.SGD})
    assert FlatMlpUpdate.build(sgd.policy, sgd.policy.optimizer) is None


class _EpisodeList:
    """A stand-in for the dataset writer: keeps every appended episode."""

    def __init__(self):
        self.episodes = []

    def append_episode(self, obs, next_obs, actions, rewards, costs, terminated):
        self.episodes.append((np.array(obs), np.array(next_obs), np.array(actions), np.array(rewards), np.array(costs), terminated))


def _train_two_envs(vec_env_class, n_costs, steps=1200, n_steps=300):
    from functools import partial

    from diam.collection.run import _worker_env
    from diam.collection.recorder import EpisodeRecorder

    env_fn = partial(_worker_env, "BallCircle") if n_costs == 1 else two_cost_env
    env = vec_env_class([env_fn] * 2, start_method="fork")
    try:
        writer = _EpisodeList()
        recorder = EpisodeRecorder(writer, n_costs)
        limits = [20.0, 50.0][:n_costs]
        model = PPOLag("MlpPolicy", env, cost_limit=limits, n_steps=n_steps, batch_size=60, n_epochs=2, seed=1, device="cpu")
        model.learn(steps, callback=recorder)
        buf = model.rollout_buffer
        return {
            "episodes": writer.episodes, "steps_seen": recorder.n_steps_seen, "num_timesteps": model.num_timesteps,
            "advantages": buf.advantages.copy(), "cost_returns": buf.cost_returns.copy(), "multipliers": model.multipliers,
            "ep_info": [info["r"] for info in model.ep_info_buffer], "ep_costs": [c.tolist() for c in model.ep_cost_buffer],
            "params": [p.detach().clone() for p in model.policy.parameters()],
        }
    finally:
        env.close()


@pytest.mark.parametrize("n_costs", [1, 2])
def test_segment_rollouts_match_the_lockstep_loop(n_costs):
    """SegmentVecEnv (a whole rollout per worker) gives what SB3's lockstep SubprocVecEnv gives:
    the same episodes (every field, bit for bit), buffers, multipliers and weights after four
    updates, with episodes spanning rollout boundaries (200-step episodes, 300-step rollouts)."""
    from diam.collection.segment_env import SegmentVecEnv

    lock = _train_two_envs(SubprocVecEnv, n_costs)
    seg = _train_two_envs(SegmentVecEnv, n_costs)
    assert seg["num_timesteps"] == lock["num_timesteps"] == seg["steps_seen"] == lock["steps_seen"] == 1200
    assert len(seg["episodes"]) == len(lock["episodes"]) == 6
    for a, b in zip(lock["episodes"], seg["episodes"]):
        for x, y in zip(a[:5], b[:5]):
            assert x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)
        assert a[5] == b[5] is False  # time-limit ends, not terminals
    for obs, next_obs, actions, rewards, costs, _ in seg["episodes"]:
        assert len(obs) == 200 and costs.shape == (200, n_costs)
        np.testing.assert_array_equal(next_obs[:-1], obs[1:])
        assert np.abs(actions).max() <= 1.0
    for key in ("advantages", "cost_returns", "multipliers"):
        np.testing.assert_array_equal(seg[key], lock[key])
    assert seg["ep_info"] == lock["ep_info"] and seg["ep_costs"] == lock["ep_costs"]
    if n_costs == 2:
        assert seg["episodes"][0][4][:, 1].sum() > 0  # the second cost is recorded too
    for p, q in zip(seg["params"], lock["params"]):
        assert torch.equal(p, q)


def test_segment_episode_order_rule():
    """Episodes go out in (end step, env) order: one waits until no earlier one can arrive."""
    from diam.collection.segment_env import _writable

    # Env 0 ended one at step 199 (so it has taken 200 steps).
    assert not _writable(199, 0, [200, 150])  # env 1 may still end one at steps 150..198
    assert _writable(199, 0, [200, 199])  # env 1's episodes before step 199 are all known
    # Env 1 ended one at step 199: env 0's episode ending at 199 goes first.
    assert not _writable(199, 1, [199, 200])
    assert _writable(199, 1, [200, 200]) and _writable(199, 1, [np.inf, 200])


def test_learn_leaves_no_folder_in_the_temp_directory(tmp_path, monkeypatch, capsys):
    """SB3's default logger made an empty SB3-<time> folder in the temp directory on every
    PPOLag.learn (the test suite left dozens); PPOLag's default has no folder, verbose still prints."""
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    for verbose in (0, 1):
        model = PPOLag("MlpPolicy", make_env("diam/BallCircle-v0"), cost_limit=20, n_steps=64, batch_size=32,
                       n_epochs=1, seed=0, verbose=verbose, device="cpu")
        model.learn(64)
        model.learn(64, reset_num_timesteps=False)
    assert list(tmp_path.iterdir()) == []
    assert "total_timesteps" in capsys.readouterr().out
