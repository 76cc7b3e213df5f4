"""Minari export/import round trips (vector costs included) and d4rl-style files without
next_observations, on real Minari folders and real HDF5 files."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from diam.datasets import Trajectories, load_dataset
from diam.datasets.format import derive_next_observations
from diam.datasets.minari_io import export_minari, import_minari
from diam.errors import DiamError
from tests.helpers import make_random_dataset

KEYS = ("observations", "next_observations", "actions", "rewards", "costs", "terminals", "timeouts")


def consistent_dataset(n_costs: int, env_id: str, seed: int = 0):
    """A random dataset whose next observation is the following row inside each episode (as in
    any logged data; Minari stores T + 1 observations per episode and cannot hold anything else)."""
    ds = make_random_dataset(n_episodes=6, obs_dim=8, act_dim=2, n_costs=n_costs, seed=seed)
    ends = ds.episode_ends
    nxt = ds.next_observations.copy()
    inside = np.flatnonzero(~ends)
    nxt[inside] = ds.observations[inside + 1]
    ds.next_observations = nxt
    ds.terminals[np.flatnonzero(ends)[0]] = True  # one episode ends in a terminal, not a time-out
    ds.timeouts[np.flatnonzero(ends)[0]] = False
    ds.attrs = {"env_id": env_id, "cost_limits": [20.0] * n_costs, "algo": "PPOLag"}
    return ds


@pytest.mark.parametrize("n_costs,env_id", [(1, "diam/BallCircle-v0"), (3, "diam/BallCircle-MultiVel-v0")])
def test_minari_round_trip_keeps_every_array_and_the_costs(tmp_path, n_costs, env_id):
    ds = consistent_dataset(n_costs, env_id)
    folder = export_minari(ds, f"diam/ballcircle/k{n_costs}-v0", root=tmp_path)
    assert (folder / "data" / "main_data.hdf5").is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "staging folder left behind"
    back = import_minari(f"diam/ballcircle/k{n_costs}-v0", root=tmp_path)
    for key in KEYS:
        np.testing.assert_array_equal(getattr(back, key), getattr(ds, key), err_msg=key)
    assert back.costs.shape == (ds.n_transitions, n_costs)
    assert back.cost_names == ds.cost_names
    assert back.env_id == env_id
    assert back.attrs["cost_limits"] == [20.0] * n_costs
    # The same folder opened by path, and the env Minari recovers is the diam task with its costs.
    assert import_minari(folder).n_transitions == ds.n_transitions
    import minari

    env = minari.MinariDataset(folder / "data").recover_environment()
    _, info = env.reset(seed=0)
    assert np.asarray(info["costs"]).shape == (n_costs,)
    env.close()


def test_minari_export_refuses_to_overwrite_and_import_needs_costs(tmp_path):
    ds = consistent_dataset(1, "diam/BallCircle-v0")
    export_minari(ds, "diam/ballcircle/x-v0", root=tmp_path)
    with pytest.raises(DiamError, match="already exists"):
        export_minari(ds, "diam/ballcircle/x-v0", root=tmp_path)
    export_minari(ds, "diam/ballcircle/x-v0", root=tmp_path, force=True)
    # A Minari dataset written without costs in its infos (any reward-only dataset) is refused.
    with h5py.File(tmp_path / "diam/ballcircle/x-v0/data/main_data.hdf5", "a") as f:
        for name in f:
            del f[name]["infos"]["costs"], f[name]["infos"]["cost"]
    with pytest.raises(DiamError, match="has no costs"):
        import_minari("diam/ballcircle/x-v0", root=tmp_path)
    with pytest.raises(DiamError, match="no Minari dataset"):
        import_minari("diam/nothing-v0", root=tmp_path)


def test_d4rl_file_without_next_observations_is_derived(tmp_path):
    ds = consistent_dataset(1, "diam/BallCircle-v0", seed=4)
    path = tmp_path / "d4rl.hdf5"
    with h5py.File(path, "w") as f:  # d4rl's layout: no next_observations, 'costs' 1-D
        for key in ("observations", "actions", "rewards", "terminals", "timeouts"):
            f[key] = getattr(ds, key)
        f["costs"] = ds.costs[:, 0]
    back = load_dataset(path)
    ends = ds.episode_ends
    np.testing.assert_array_equal(back.next_observations[~ends], ds.next_observations[~ends])
    np.testing.assert_array_equal(back.next_observations[ends], ds.observations[ends])
    assert back.attrs["next_observations_derived"] is True
    assert Trajectories.from_dataset(back).n == Trajectories.from_dataset(ds).n


def test_derive_next_observations_by_hand():
    obs = np.arange(10, dtype=np.float32).reshape(5, 2)
    ends = np.array([False, True, False, False, False])  # the last row ends an episode implicitly
    got = derive_next_observations(obs, ends)
    np.testing.assert_array_equal(got, [[2, 3], [2, 3], [6, 7], [8, 9], [8, 9]])
