"""Dataset layer beyond the round trip: DSRL files, memory, crash safety, sampler edges, stats, plots."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

from diam.datasets import Trajectories, WeightedTransitionSampler, load_dataset, save_dataset
from diam.datasets.plots import reward_cost_figure, save_reward_cost_plot
from diam.datasets.filters import check_cost_limits
from diam.datasets.stats import dataset_stats
from diam.errors import DiamError
from tests.helpers import make_random_dataset

ROOT = Path(__file__).resolve().parents[1]


def _write_dsrl(path: Path, n_eps: int, ep_len: int, float_dtype, flag_dtype, seed: int = 0, cut_tail: bool = False):
    """Write a file the way DSRL's collection scripts do: the seven keys, plain h5py, no attributes."""
    rng = np.random.default_rng(seed)
    n = n_eps * ep_len
    timeouts = np.zeros(n, dtype=flag_dtype)
    timeouts[ep_len - 1 :: ep_len] = 1
    terminals = np.zeros(n, dtype=flag_dtype)
    terminals[ep_len - 1] = 1  # the first episode terminates instead
    timeouts[ep_len - 1] = 0
    arrays = {
        "observations": rng.standard_normal((n, 8)).astype(float_dtype),
        "next_observations": rng.standard_normal((n, 8)).astype(float_dtype),
        "actions": rng.uniform(-1, 1, (n, 2)).astype(float_dtype),
        "rewards": rng.uniform(0, 1, n).astype(float_dtype),
        "costs": (rng.random(n) < 0.2).astype(float_dtype),
        "terminals": terminals,
        "timeouts": timeouts,
    }
    if cut_tail:  # DSRL files can end mid-episode
        arrays = {k: v[: n - ep_len // 2] for k, v in arrays.items()}
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            f.create_dataset(k, data=v)
        f.create_group("infos").create_dataset("qpos", data=np.zeros((3, 2)))  # extra keys are ignored
    return arrays


@pytest.mark.parametrize(
    "float_dtype,flag_dtype,cut_tail",
    [
        (np.float32, bool, False),
        (np.float64, np.float64, False),
        (np.float64, bool, True),
        (np.float32, np.float32, True),
        (np.float32, np.uint8, False),
    ],
)
def test_dsrl_file_loads_unchanged(tmp_path, float_dtype, flag_dtype, cut_tail):
    path = tmp_path / "dsrl.hdf5"
    arrays = _write_dsrl(path, n_eps=6, ep_len=50, float_dtype=float_dtype, flag_dtype=flag_dtype, cut_tail=cut_tail)
    before = path.read_bytes()
    ds = load_dataset(path)
    assert path.read_bytes() == before  # loading never touches the file
    n = arrays["rewards"].shape[0]
    assert ds.n_transitions == n and ds.obs_dim == 8 and ds.act_dim == 2
    assert ds.cost_names == ["cost"] and ds.costs.shape == (n, 1)
    assert ds.observations.dtype == np.float32 and ds.terminals.dtype == bool
    np.testing.assert_array_equal(ds.observations, arrays["observations"].astype(np.float32))
    np.testing.assert_array_equal(ds.costs[:, 0], arrays["costs"].astype(np.float32))
    np.testing.assert_array_equal(ds.terminals, arrays["terminals"].astype(bool))
    traj = Trajectories.from_dataset(ds)
    assert traj.n == 6  # a cut tail still counts as one (timed-out) episode
    assert traj.lengths[0] == 50 and ds.terminals[49]
    assert ds.env_id is None


def test_load_memory_ratio(tmp_path):
    """Loading 200k transitions (18-dim obs) peaks under twice the loaded arrays' size, for a diam
    file and a DSRL-style one: the speed benchmark itself, run as a user runs it."""
    out = tmp_path / "memory.json"
    subprocess.run([sys.executable, str(ROOT / "benchmarks" / "speed" / "dataset_memory.py"), "--transitions", "200000",
                    "--json", str(out)], check=True, capture_output=True, cwd=ROOT)
    results = json.loads(out.read_text())
    assert set(results) == {"diam-float32", "dsrl-float64"}
    for kind, res in results.items():
        assert res["n"] == 200_000, kind
        assert res["tracemalloc_ratio"] < 2.0 and res["rss_ratio"] < 2.0, (kind, res)


CHILD = textwrap.dedent(
    """
    import sys
    import numpy as np
    from diam.datasets import DatasetWriter
    w = DatasetWriter(sys.argv[1], 18, 2, ["cost", "speed"], attrs={"env_id": "x"})
    rng = np.random.default_rng(int(sys.argv[2]))
    i = 0
    while True:
        n = int(rng.integers(2, 300))
        obs = np.full((n, 18), i, np.float32)  # every row of episode i holds i
        w.append_episode(obs, obs + 1, np.zeros((n, 2)), np.ones(n), np.ones((n, 2)), terminated=bool(i % 2))
        i += 1
        print(i, flush=True)
    """
)


@pytest.mark.parametrize("after", [1, 40, 150])
def test_writer_killed_with_sigkill_keeps_finished_episodes(tmp_path, after):
    path = tmp_path / "live.h5"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path), str(after)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        for _ in range(after):  # let it finish `after` episodes, then kill it while it writes more
            assert proc.stdout.readline(), "writer died early"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    ds = load_dataset(path)
    traj = Trajectories.from_dataset(ds)
    assert traj.n >= after
    for k, (s, n) in enumerate(zip(traj.starts, traj.lengths)):
        assert (ds.observations[s : s + n] == k).all(), f"episode {k} is mixed up"
        assert ds.terminals[s + n - 1] == bool(k % 2)
    assert ds.costs.shape[1] == 2 and ds.cost_names == ["cost", "speed"]
    # Resuming the killed file overwrites the unfinished tail and keeps everything before it.
    from diam.datasets import DatasetWriter

    with DatasetWriter(path, 18, 2, ["cost", "speed"], resume=True) as w:
        obs = np.full((5, 18), -1, np.float32)
        w.append_episode(obs, obs, np.zeros((5, 2)), np.ones(5), np.zeros((5, 2)), terminated=True)
    back = load_dataset(path)
    assert back.n_transitions == ds.n_transitions + 5
    np.testing.assert_array_equal(back.observations[: ds.n_transitions], ds.observations)
    assert (back.observations[-5:] == -1).all() and back.terminals[-1]


def _layout(lengths):
    lengths = np.asarray(lengths, dtype=np.int64)
    starts = np.concatenate(([0], np.cumsum(lengths)[:-1])).astype(np.int64)
    k = len(lengths)
    return Trajectories(starts, lengths, np.zeros(k), np.zeros((k, 1)), ("cost",))


def test_sampler_never_draws_zero_weight_trajectories():
    traj = _layout([3, 7, 1, 5, 9])
    w = np.array([1 / 3, 0.0, 1 / 3, 1 / 3, 0.0])  # last one weightless: the CDF must end before it
    idx = WeightedTransitionSampler(traj, w, seed=1).sample(200_000)
    k = np.searchsorted(traj.starts, idx, side="right") - 1
    counts = np.bincount(k, minlength=5)
    assert counts[1] == 0 and counts[4] == 0
    np.testing.assert_allclose(counts[[0, 2, 3]] / idx.size, 1 / 3, atol=0.01)
    # uniform inside a trajectory
    steps = idx[k == 3] - traj.starts[3]
    np.testing.assert_allclose(np.bincount(steps, minlength=5) / steps.size, 0.2, atol=0.01)


def test_sampler_default_is_uniform_over_transitions():
    traj = _layout([2, 10, 4])
    idx = WeightedTransitionSampler(traj, seed=0).sample(160_000)
    np.testing.assert_allclose(np.bincount(idx, minlength=16) / idx.size, 1 / 16, atol=0.005)
    with pytest.raises(DiamError):
        WeightedTransitionSampler(traj, np.zeros(3))
    with pytest.raises(DiamError):
        WeightedTransitionSampler(traj, np.ones(2))
    # Huge weights do not overflow the CDF.
    idx = WeightedTransitionSampler(traj, np.array([1e308, 1e308, 0.0]), seed=0).sample(1000)
    assert idx.max() < 12


def test_stats_match_numpy():
    ds = make_random_dataset(n_episodes=40, n_costs=2, seed=3)
    traj = Trajectories.from_dataset(ds)
    st = dataset_stats(ds, ["6", "4,8"])  # threshold sets as the CLI gives them
    assert st.n_episodes == 40 and st.n_transitions == ds.n_transitions
    np.testing.assert_allclose(st.episode_return.quantiles(), np.quantile(traj.returns, [0, 0.25, 0.5, 0.75, 1]))
    np.testing.assert_allclose(st.episode_cost["c1"].quantiles(), np.quantile(traj.cost_returns[:, 1], [0, 0.25, 0.5, 0.75, 1]))
    assert st.episode_length.max == traj.lengths.max()
    safe = (traj.cost_returns <= [4, 8]).all(axis=1)
    assert st.safety[1].all == pytest.approx(safe.mean()) and st.safety[1].n_safe == safe.sum()
    assert st.safety[1].per_constraint["c0"] == pytest.approx((traj.cost_returns[:, 0] <= 4).mean())
    assert st.safety[0].cost_limits == (6.0, 6.0)
    # What a collection is judged by: the tempting share above twice each limit, the best safe return.
    assert st.safety[1].above_twice["c1"] == pytest.approx((traj.cost_returns[:, 1] > 16).mean())
    assert 0 < st.safety[1].above_twice["c0"] < 1
    assert st.safety[1].best_safe_return == pytest.approx(traj.returns[safe].max())
    assert st.safety[1].best_safe_return < traj.returns.max()  # this data's best episode is unsafe
    none_safe = dataset_stats(ds, ["0.001"]).safety[0]
    assert none_safe.best_safe_return is None and none_safe.safe_return is None
    # The safe episodes' reward quantiles: what a learner as safe as its data can imitate.
    np.testing.assert_allclose(st.safety[1].safe_return.quantiles(), np.quantile(traj.returns[safe], [0, 0.25, 0.5, 0.75, 1]))
    assert st.safety[1].safe_return.max == st.safety[1].best_safe_return
    d = st.to_dict()
    assert d["episode_cost"]["c0"]["median"] == st.episode_cost["c0"].median
    for bad in (["0"], ["-1"], ["1,2,3"], ["abc"], ["inf"]):
        with pytest.raises(DiamError):
            dataset_stats(ds, bad)
    np.testing.assert_array_equal(check_cost_limits("4,8", 2), [4.0, 8.0])


def test_plot_one_panel_per_constraint(tmp_path):
    ds = make_random_dataset(n_episodes=30, n_costs=3)
    traj = Trajectories.from_dataset(ds)
    fig = reward_cost_figure(traj, [5, 6, 7])
    assert len(fig.axes) == 3
    assert [ax.get_lines()[0].get_xdata()[0] for ax in fig.axes] == [5, 6, 7]
    out = save_reward_cost_plot(traj, tmp_path / "f.png", 5)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(DiamError, match="already exists"):
        save_reward_cost_plot(traj, out, 5)
    assert list(tmp_path.iterdir()) == [out]  # no temporary left behind


def test_load_rejects_short_arrays_against_n_complete(tmp_path):
    path = save_dataset(tmp_path / "d.h5", make_random_dataset())
    with h5py.File(path, "a") as f:
        n = int(f.attrs["n_complete"])
        del f["costs"]
        f["costs"] = np.zeros(n - 3, dtype=np.float32)
    with pytest.raises(DiamError, match="'costs'.*n_complete"):
        load_dataset(path)


def test_discounted_to_go_matches_a_loop_and_bootstraps_time_outs():
    from diam.datasets import Trajectories, discounted_to_go

    ds = make_random_dataset(n_episodes=6, n_costs=2, seed=3)
    traj = Trajectories.from_dataset(ds)
    ds.timeouts[:] = False
    last = traj.starts + traj.lengths - 1
    cut = np.array([True, False, True, False, False, True])
    ds.timeouts[last[cut]] = True
    ds.terminals[last[~cut]] = True
    gamma = 0.9
    got = discounted_to_go(ds.costs, traj, gamma, cut)
    assert got.shape == ds.costs.shape
    for i, (s, n) in enumerate(zip(traj.starts, traj.lengths)):
        seg = ds.costs[s : s + n].astype(np.float64)
        tail = seg.mean(axis=0) / (1 - gamma) if cut[i] else np.zeros(2)
        g = tail.copy()
        for t in range(n - 1, -1, -1):
            g = seg[t] + gamma * g
            np.testing.assert_allclose(got[s + t], g, rtol=1e-10)
