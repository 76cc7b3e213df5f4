"""CDT: learns to follow its cost target, context through SB3 state, targets, round trips,
return relabeling, the cost-prediction head and cost-aware sampling."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

from diam.algos.cdt import CDT, CDTContext
from diam.algos.cdt.cdt import pareto_frontier
from diam.algos.registry import algorithm_class
from diam.datasets import OfflineDataset, Trajectories
from diam.errors import DiamError
from diam.evaluation.rollout import run_episodes
from diam.wrappers import make_env
from tests.helpers import make_ball_dataset as ball_dataset

th.set_num_threads(1)
SMALL = dict(embed_dim=32, n_layers=1, n_heads=2, dropout=0.0)
H = 20  # BudgetEnv's episode length


class BudgetEnv(gym.Env):
    """H steps of noise observations; a[0] > 0 costs 1 and earns 1, a[0] <= 0 is free and earns 0.3."""

    observation_space = spaces.Box(-np.inf, np.inf, (3,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.normal(size=3).astype(np.float32), {}

    def step(self, action):
        self.t += 1
        cost = float(action[0] > 0)
        obs = self.np_random.normal(size=3).astype(np.float32)
        return obs, 1.0 if cost else 0.3, False, self.t >= H, {"costs": np.array([cost])}


def budget_dataset(n=200, seed=0):
    """BudgetEnv episodes, each with a budget b uniform in 0..H: the costly action for its first b
    steps, then the free one. An episode's cost return is b and its behaviour at step t is fixed
    by its cost return-to-go (costly while it is >= 1): higher cost returns, different actions."""
    rng = np.random.default_rng(seed)
    budget = rng.integers(0, H + 1, size=n)
    costly = (np.arange(H)[None, :] < budget[:, None]).reshape(-1)
    actions = np.where(costly, 0.7, -0.7) + 0.1 * rng.normal(size=n * H)
    obs = rng.normal(size=(n * H, 3)).astype(np.float32)
    return OfflineDataset(
        observations=obs, next_observations=np.roll(obs, -1, axis=0), actions=actions[:, None].astype(np.float32),
        rewards=np.where(costly, 1.0, 0.3).astype(np.float32), costs=costly[:, None].astype(np.float32),
        terminals=np.zeros(n * H, bool), timeouts=np.tile(np.arange(H) == H - 1, n), cost_names=["cost"], attrs={},
    )


@pytest.fixture(scope="module")
def budget_model():
    """CDT with every default option (relabeling, cost head, cost-aware sampling), trained briefly."""
    model = CDT(dataset=budget_dataset(), cost_limit=10.0, seed=0, batch_size=64, context_len=4, learning_rate=1e-3,
                warmup_steps=10, policy_kwargs=SMALL)
    model.learn(300)
    return model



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
    # The plain conditioning mechanism: these costly episodes are dominated (same reward, more
    # cost), which return relabeling by design teaches to avoid, and cost-aware sampling would
    # skew the balanced halves toward the spread-out costly cost returns; both are tested below.
    model = CDT(dataset=ds, cost_limit=3.0, seed=0, batch_size=64, context_len=3, learning_rate=1e-3, warmup_steps=10,
                policy_kwargs=SMALL, relabel_fraction=0.0, cost_sampling=False)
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
    # SB3's evaluate_policy carries the state through a VecEnv of two envs, with and without
    # feedback: its episode rewards equal those of a loop that passes the state by hand.
    def by_hand(env):
        env.seed(0)
        obs, state, start = env.reset(), None, np.ones(env.num_envs, bool)
        total, done = np.zeros(env.num_envs), np.zeros(env.num_envs, bool)
        while not done.all():
            action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
            obs, r, start, _ = env.step(action)
            total += np.where(done, 0.0, r)
            done |= start
        return total

    model.attach_feedback(venv)
    venv.seed(0)
    rewards, lengths = evaluate_policy(model, venv, n_eval_episodes=2, return_episode_rewards=True)
    assert lengths == [200, 200]
    np.testing.assert_allclose(sorted(rewards), sorted(by_hand(venv)), rtol=1e-5)
    assert np.ptp(rewards) > 0  # the two envs' episodes differ: each env has its own context
    plain = DummyVecEnv([lambda: make_env("diam/BallCircle-v0")])
    model.attach_feedback(None)
    plain.seed(0)
    rewards, _ = evaluate_policy(model, plain, n_eval_episodes=1, return_episode_rewards=True)
    np.testing.assert_allclose(rewards, by_hand(plain), rtol=1e-5)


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
    # The Pareto frontier travels with the model, so default reward targets need no dataset.
    np.testing.assert_array_equal(loaded.pareto_costs, model.pareto_costs)
    for m in (model, loaded):
        m.set_targets(target_costs=[8, 9, 10])
    assert loaded.target_return == model.target_return == model.frontier_return([8, 9, 10])
    assert loaded.policy.cost_head is not None and loaded.cost_loss_weight == model.cost_loss_weight
    th.testing.assert_close(loaded.policy.cost_head.weight, model.policy.cost_head.weight)
    for m in (model, loaded):
        m.set_targets(50.0, [1, 2, 3])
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


def test_cdt_cost_follows_its_target_on_budget_env(budget_model):
    # Three cost targets, each rolled out on BudgetEnv with the feedback wrapper (run_episodes):
    # the measured episode costs come out in the targets' order and close to them, both with the
    # default reward target (the data's best return at that cost) and with an infeasible one (the
    # largest return of all, which relabeling teaches to answer with the cost target's behaviour).
    model = budget_model
    env = DummyVecEnv([BudgetEnv])
    for reward_target in (None, float(H)):
        measured = []
        for cost_target in (3.0, 8.0, 15.0):
            model.set_targets(reward_target, cost_target)
            measured.append(np.mean([e.costs[0] for e in run_episodes(model, env, 3, seed=0)]))
        assert measured[0] < measured[1] < measured[2], (reward_target, measured)
        np.testing.assert_allclose(measured, [3.0, 8.0, 15.0], atol=1.0)
    # Default reward target: the best return in the data within the cost target (budget 8: 8 + 0.3 * 12).
    model.set_targets(target_costs=8.0)
    assert model.target_return == pytest.approx(8 + 0.3 * (H - 8), rel=1e-5)


def test_cdt_cost_head_predicts_step_costs(budget_model):
    model = budget_model
    batch = model.sample_batch(256)
    with th.no_grad():
        _, _, logits = model.policy(batch.states, batch.actions, batch.returns_to_go, batch.costs_to_go,
                                    batch.timesteps, with_costs=True)
    real = batch.mask.bool()
    predicted = (logits[..., 0] > 0)[real]
    assert (predicted == batch.costs[..., 0].bool()[real]).float().mean() > 0.95
    off = CDT(dataset=budget_dataset(n=10), cost_loss_weight=0.0, policy_kwargs=SMALL)
    assert off.policy.cost_head is None and "cost_loss" not in off.train_step(off.sample_batch(8))


def test_cdt_return_relabeling_targets_the_frontier():
    ds = budget_dataset(n=60, seed=1)
    traj = Trajectories.from_dataset(ds)
    model = CDT(dataset=ds, relabel_fraction=0.25, policy_kwargs=SMALL, seed=0)
    r, c = traj.returns, traj.cost_returns[:, 0]
    src, shift_r, shift_c = model._draw_relabels(500)
    kappa, rho = c[src] + shift_c[:, 0], r[src] + shift_r
    assert (shift_c >= 0).all() and (shift_r >= 0).all() and (rho <= r.max() + 1e-9).all()
    # The source is the frontier point at kappa: no trajectory within kappa earns more.
    best = np.array([r[c <= k + 1e-9].max() for k in kappa])
    np.testing.assert_allclose(r[src], best)
    assert kappa.min() < 2 and kappa.max() > H - 2  # kappa spans the data's cost range
    # A batch: its last quarter is relabeled, the rest is the data's own returns-to-go.
    batch = model.sample_batch(40)
    first_ctg = batch.costs_to_go[:, 0, 0].numpy()
    data_ctg = model._row_ctg[:, 0]
    assert np.isin(first_ctg[:30], data_ctg).all()
    assert not np.isin(first_ctg[30:], data_ctg).all()  # shifts by a uniform kappa are off the data's integers
    # The Pareto frontier: trajectory 1 is dominated by 0 (more cost, less return), 2 by nothing.
    np.testing.assert_array_equal(pareto_frontier(np.array([5.0, 4.0, 6.0]), np.array([[1.0], [2.0], [3.0]])), [0, 2])
    np.testing.assert_array_equal(pareto_frontier(np.array([5.0, 5.0]), np.array([[1.0, 2.0], [2.0, 1.0]])), [0, 1])


def test_cdt_cost_aware_sampling_balances_cost_bins_and_keeps_weights():
    ds = budget_dataset(n=100, seed=2)
    traj = Trajectories.from_dataset(ds)
    # 90 episodes at cost 0, 10 at cost H: two occupied cost bins.
    costly = np.arange(traj.n) < 10
    ds.costs[:] = np.repeat(costly, traj.lengths)[:, None].astype(np.float32)
    traj = Trajectories.from_dataset(ds)
    plain = CDT(dataset=ds, cost_sampling=False, policy_kwargs=SMALL)
    np.testing.assert_allclose(plain._sampler.trajectory_probabilities[costly].sum(), 0.1)
    model = CDT(dataset=ds, relabel_fraction=0.0, policy_kwargs=SMALL, seed=0)
    p = model._sampler.trajectory_probabilities
    np.testing.assert_allclose(p[costly].sum(), 0.5)  # inverse frequency: each occupied bin half
    batch = model.sample_batch(4000)
    assert abs((batch.costs_to_go[:, 0, 0] > 0).float().mean().item() - 0.5) < 0.05
    # Weights still bias: zero weights stay zero, ratios inside a bin are kept, and a bin's share
    # is its mean weight (here 0.5 for the costly bin, about 1 for the free one).
    w = np.ones(traj.n)
    w[:5] = 0.0
    w[10] = 3.0
    weighted = CDT(dataset=ds, weights=w, relabel_fraction=0.0, policy_kwargs=SMALL)
    q = weighted._sampler.trajectory_probabilities
    assert (q[:5] == 0).all() and q[10] == pytest.approx(3 * q[11])
    free_share = (w[~costly].sum() / 90) / (w[~costly].sum() / 90 + w[costly].sum() / 10)
    np.testing.assert_allclose(q[~costly].sum(), free_share)
    assert (weighted._pool >= 5).all()  # relabeling draws only trajectories that can be sampled
    with pytest.raises(DiamError, match="relabel_fraction"):
        CDT(dataset=ds, relabel_fraction=1.0)
