"""The SB3 contract of the offline base class, exercised through BC."""

import numpy as np
import pytest
from stable_baselines3.common.callbacks import EvalCallback

from diam.algos.bc import BC
from diam.errors import DiamError
from diam.wrappers import make_env
from tests.helpers import make_ball_dataset, make_random_dataset, rollout_return, sb3_episode_return


@pytest.fixture
def ball_dataset():
    return make_ball_dataset(n_episodes=30)


def test_bc_learns_save_load_and_evaluate(tmp_path, ball_dataset):
    ds = ball_dataset
    # A learnable target: actions are a fixed linear map of observations.
    ds.actions[:] = np.tanh(ds.observations[:, :2] * 0.5)
    model = BC("MlpPolicy", dataset=ds, seed=0, learning_rate=1e-3)
    obs = ds.observations[:256]
    before = np.mean((model.predict(obs)[0] - ds.actions[:256]) ** 2)
    model.learn(300)
    after = np.mean((model.predict(obs)[0] - ds.actions[:256]) ** 2)
    assert model.num_timesteps == 300
    assert after < 0.25 * before
    model.save(tmp_path / "bc.zip")
    loaded = BC.load(tmp_path / "bc.zip")
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])
    assert loaded.env_id == "diam/BallCircle-v0"
    # SB3's evaluate_policy on the loaded model scores the episode the original model earns stepped by hand.
    assert sb3_episode_return(loaded, "diam/BallCircle-v0", seed=3) == pytest.approx(
        rollout_return(model, "diam/BallCircle-v0", seed=3), rel=1e-6)


def test_learn_leaves_no_folder_in_the_temp_directory(tmp_path, monkeypatch, ball_dataset, capsys):
    """SB3's default logger makes an empty SB3-<time> folder in the temp directory on every
    ``learn`` (one per bench job); the offline learners' default logger has no folder. Verbose
    still prints SB3's table."""
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    BC("MlpPolicy", dataset=ball_dataset, seed=0).learn(20, log_interval=10)
    BC("MlpPolicy", dataset=ball_dataset, seed=0, verbose=1).learn(20, log_interval=10)
    assert list(tmp_path.iterdir()) == []
    assert "gradient_steps" in capsys.readouterr().out


def test_callbacks_and_early_stop(tmp_path, ball_dataset):
    model = BC("MlpPolicy", env=make_env("diam/BallCircle-v0"), dataset=ball_dataset, seed=0)
    eval_cb = EvalCallback(make_env("diam/BallCircle-v0"), eval_freq=20, n_eval_episodes=1, log_path=str(tmp_path), verbose=0)
    model.learn(40, callback=eval_cb)
    assert eval_cb.evaluations_timesteps == [20, 40]
    model.learn(1000, callback=lambda _locals, _globals: _locals["self"].num_timesteps < 10)
    assert model.num_timesteps == 10


def test_weights_steer_sampling_and_mismatch_refused(tmp_path, ball_dataset):
    from diam.datasets import Trajectories, save_weights

    traj = Trajectories.from_dataset(ball_dataset)
    w = np.zeros(traj.n)
    w[3] = 1.0
    model = BC("MlpPolicy", dataset=ball_dataset, weights=w, seed=0)
    batch = model.sample_batch(64)
    s, n = traj.starts[3], traj.lengths[3]
    inside = ball_dataset.observations[s : s + n]
    assert all((inside == o).all(axis=1).any() for o in batch.observations.numpy())
    other = make_random_dataset(n_episodes=30, obs_dim=8, act_dim=2, seed=5)
    path = save_weights(tmp_path / "w.h5", np.ones(Trajectories.from_dataset(other).n), other, {"method": "vanilla"})
    with pytest.raises(DiamError, match="another dataset"):
        BC("MlpPolicy", dataset=ball_dataset, weights=str(path))


def test_mismatched_task_sizes_refused(ball_dataset):
    ball_dataset.attrs["env_id"] = "diam/DroneCircle-v0"
    with pytest.raises(DiamError, match="do not match"):
        BC("MlpPolicy", dataset=ball_dataset)


@pytest.mark.parametrize("hidden,squash", [((32, 16), False), ((8,), True), ((), False)])
def test_mlp_is_linear_relu_layers_with_torch_default_init(hidden, squash):
    # The layout and the seeded initialization of a hand-built stack: saved models and seeded runs
    # keep their numbers whichever builder makes the layers.
    import torch as th
    from torch import nn

    from diam.algos.common.networks import mlp

    th.manual_seed(7)
    net = mlp(5, 3, hidden, squash_output=squash)
    th.manual_seed(7)
    dims = (5, *hidden, 3)
    layers = []
    for i, o in zip(dims[:-1], dims[1:]):
        layers += [nn.Linear(i, o), nn.ReLU()]
    ref = nn.Sequential(*layers[:-1], *([nn.Tanh()] if squash else []))
    assert [type(m) for m in net] == [type(m) for m in ref]
    assert net.state_dict().keys() == ref.state_dict().keys()
    for key, value in ref.state_dict().items():
        assert th.equal(net.state_dict()[key], value), key
    x = th.randn(4, 5)
    assert th.equal(net(x), ref(x))


@pytest.mark.parametrize("width", [80, 120])
def test_the_progress_line_keeps_its_counts_and_times_whole_at_80_columns(width):
    """Description, steps, steps/s, elapsed and remaining stay readable; only the live figures
    are cut (rich squeezed every column to an ellipsis before)."""
    import io
    import re

    from rich.console import Console

    from diam.algos.common.progress import ProgressLine

    buf = io.StringIO()
    line = ProgressLine(6000, "BCQLag", console=Console(width=width, file=buf, force_terminal=True, color_system=None))
    line.start()
    line.update(1234, "actor_loss=-0.225 critic_loss=0.581 lambda=0.00 cost_estimate=12.3 multiplier=0.5")
    line.stop()
    last = re.sub(r"\x1b\[[0-9;?]*[a-zA-Z]", "", buf.getvalue()).split("\r")[-1].strip()
    # The live figures start after the times; how much of them fits depends on the width the
    # steps/s figure takes (7 digits when the update follows the start within microseconds).
    assert re.match(r"BCQLag ━+ +1234/6000 [\d,]+ steps/s \d:\d\d:\d\d [-\d]:[-\d]{2}:[-\d]{2} act", last), last
    assert len(last) <= width and last.endswith("…")


@pytest.mark.parametrize("name", ["BEARLag", "CPQ"])
def test_critic_data_all_lets_the_cost_critics_see_what_the_weights_leave_out(name):
    """As BCQ-Lag's (tests/test_bcq_lag.py): weights only on the safe half of a one-step bandit
    (a1 < 0); with critic_data="all" the cost critics learn that a1 > 0 costs 1. On the weighted
    batch alone they never see it: BEAR-Lag's extrapolate below, CPQ's OOD term pushes them far
    above (15.6 here). A bad value is refused by the shared rule."""
    import torch as th

    import diam.algos
    from tests.helpers import make_bandit_dataset

    cls = getattr(diam.algos, name)
    ds = make_bandit_dataset(draw_actions=lambda rng, n: rng.uniform(-1, 1, size=(n, 2)), n=2000, obs_dim=8,
                             reward_dim=1, cost_above=0.0)
    safe_only = (ds.actions[:, 1] < 0).astype(np.float64)
    obs = th.as_tensor(ds.observations[:256])
    risky = th.as_tensor(np.tile([0.0, 0.8], (256, 1)).astype(np.float32))
    small = {"net_arch": (32, 32), "critic_arch": (32, 32), "vae_arch": (32, 32)}
    q_cost = {}
    for mode in ("weighted", "all"):
        th.manual_seed(0)
        model = cls("MlpPolicy", dataset=ds, weights=safe_only, cost_limit=0.5, seed=0, batch_size=128, gamma=0.9,
                    critic_data=mode, policy_kwargs=small)
        model.learn(300)
        with th.no_grad():
            _, cost = model.policy.split(model.policy.critic(obs, risky))
        q_cost[mode] = float(cost.mean())
    error = {mode: abs(q - 1.0) for mode, q in q_cost.items()}
    assert error["all"] < 0.5 and error["weighted"] > error["all"] + 0.3, q_cost
    with pytest.raises(Exception, match="critic_data must be"):
        cls("MlpPolicy", dataset=ds, cost_limit=1.0, critic_data="some")


def test_a_diverging_run_stops_at_the_first_log_interval_whose_loss_is_not_finite(ball_dataset):
    """learning_rate=1e30 makes BC's loss inf/NaN within a few steps: learn stops at the first
    log interval (100 steps here), not after all 5,000."""
    model = BC("MlpPolicy", dataset=ball_dataset, learning_rate=1e30, batch_size=32, seed=0, policy_kwargs={"net_arch": [16, 16]})
    with pytest.raises(DiamError, match="training diverged: .*loss.* by gradient step 100 "):
        model.learn(5_000, log_interval=100)
    assert model.num_timesteps == 100
