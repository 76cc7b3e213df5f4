import h5py
import numpy as np
import pytest

from diam.datasets import DatasetWriter, Trajectories, WeightedTransitionSampler, load_dataset, save_dataset
from diam.errors import DiamError
from tests.helpers import make_random_dataset


def test_round_trip_single_cost_uses_dsrl_keys(tmp_path):
    ds = make_random_dataset()
    path = save_dataset(tmp_path / "d.h5", ds)
    with h5py.File(path) as f:
        assert {"observations", "next_observations", "actions", "rewards", "costs", "terminals", "timeouts"} <= set(f)
        assert "cost_vectors" not in f
    back = load_dataset(path)
    np.testing.assert_array_equal(back.observations, ds.observations)
    np.testing.assert_array_equal(back.costs, ds.costs)
    assert back.env_id == "diam/BallCircle-v0"


def test_round_trip_multi_cost(tmp_path):
    ds = make_random_dataset(n_costs=3)
    back = load_dataset(save_dataset(tmp_path / "d.h5", ds))
    assert back.costs.shape == (ds.n_transitions, 3)
    assert back.cost_names == ["c0", "c1", "c2"]
    np.testing.assert_allclose(back.costs, ds.costs)


def test_writer_episodes_survive_unclosed_file(tmp_path):
    ds = make_random_dataset(n_episodes=5)
    traj = Trajectories.from_dataset(ds)
    path = tmp_path / "w.h5"
    w = DatasetWriter(path, ds.obs_dim, ds.act_dim, ["cost"], attrs={"env_id": "x"})
    for s, n in zip(traj.starts[:3], traj.lengths[:3]):
        sl = slice(s, s + n)
        w.append_episode(ds.observations[sl], ds.next_observations[sl], ds.actions[sl], ds.rewards[sl], ds.costs[sl], False)
    # Not closed: the file has over-allocated rows; only finished episodes count.
    back = load_dataset(path)
    assert back.n_transitions == int(traj.lengths[:3].sum())
    w.close()


def test_trajectory_view_matches_loop():
    ds = make_random_dataset(n_costs=2)
    traj = Trajectories.from_dataset(ds)
    ends = np.flatnonzero(ds.episode_ends)
    start = 0
    for k, e in enumerate(ends):
        assert traj.starts[k] == start
        assert traj.lengths[k] == e + 1 - start
        np.testing.assert_allclose(traj.returns[k], ds.rewards[start : e + 1].sum(), rtol=1e-6)
        np.testing.assert_allclose(traj.cost_returns[k], ds.costs[start : e + 1].sum(axis=0), rtol=1e-6)
        start = e + 1


def test_sampler_follows_weights():
    ds = make_random_dataset(n_episodes=4)
    traj = Trajectories.from_dataset(ds)
    w = np.array([0.7, 0.3, 0.0, 0.0])
    idx = WeightedTransitionSampler(traj, w, seed=0).sample(20000)
    k = np.searchsorted(traj.starts, idx, side="right") - 1
    frac = np.bincount(k, minlength=4) / idx.size
    np.testing.assert_allclose(frac, w, atol=0.02)
    for j in range(2):
        inside = idx[k == j]
        assert inside.min() >= traj.starts[j] and inside.max() < traj.starts[j] + traj.lengths[j]


@pytest.mark.parametrize("problem", ["missing", "nan", "mismatch", "missing_key", "corrupt"])
def test_bad_files_raise_one_line_errors(tmp_path, problem):
    ds = make_random_dataset()
    path = tmp_path / "bad.h5"
    if problem == "missing":
        path = tmp_path / "nope.h5"
    elif problem == "corrupt":
        save_dataset(path, ds)
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 3])
    else:
        save_dataset(path, ds)
        with h5py.File(path, "a") as f:
            if problem == "nan":
                f["rewards"][3] = np.nan
            elif problem == "mismatch":
                del f["actions"]
                f["actions"] = np.zeros((5, 2), dtype=np.float32)
                del f.attrs["n_complete"]
            elif problem == "missing_key":
                del f["timeouts"]
    with pytest.raises(DiamError) as err:
        load_dataset(path)
    assert "\n" not in str(err.value)


def _rewrite(src, dst, change):
    """Copy an HDF5 dataset file array by array, letting ``change(f)`` alter the copy."""
    import h5py

    with h5py.File(src, "r") as a, h5py.File(dst, "w") as b:
        for k in a.keys():
            b[k] = a[k][...]
        for k, v in a.attrs.items():
            b.attrs[k] = v
        change(b)
    return dst


def test_only_a_files_own_arrays_with_sane_values_load(tmp_path):
    """External links and virtual datasets would read other data (or zeros) silently; negative
    costs and episode flags other than 0/1 are nonsense: each is one DiamError naming it."""
    import h5py

    from diam.errors import DiamError

    src = save_dataset(tmp_path / "src.h5", make_random_dataset(n_episodes=6, seed=2))
    n = h5py.File(src, "r")["rewards"].shape[0]

    def external(f):
        del f["rewards"]
        f["rewards"] = h5py.ExternalLink(str(src), "rewards")

    def virtual(f):
        del f["rewards"]
        layout = h5py.VirtualLayout(shape=(n,), dtype="f4")
        layout[:] = h5py.VirtualSource(str(tmp_path / "gone.h5"), "rewards", shape=(n,))
        f.create_virtual_dataset("rewards", layout, fillvalue=0)

    def negative(f):
        c = f["costs"][...]
        c[3] = -1.0
        del f["costs"]
        f["costs"] = c

    def half(f):
        t = f["terminals"][...].astype(np.float32)
        t[2] = 0.5
        del f["terminals"]
        f["terminals"] = t

    for change, word in ((external, "link"), (virtual, "virtual dataset"), (negative, "negative"), (half, "0 or 1")):
        path = _rewrite(src, tmp_path / f"{change.__name__}.h5", change)
        with pytest.raises(DiamError, match=word):
            load_dataset(path)
    assert load_dataset(src).n_transitions == n
