"""``diam data filter`` and the plane filters behind it: each filter on points whose answer is known,
then the command on real HDF5 files (input untouched, output recorded, plot drawn), and the bench's
dataset job with a recipe's warm-up drop."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from diam.cli.app import app
from diam.datasets import Trajectories, dataset_fingerprint, load_dataset, save_dataset
from diam.datasets.plane_filters import (
    PlaneFilter,
    after_warmup,
    density_capped,
    frontier,
    frontier_gap,
    outside_regions,
    runs_of,
    within_outlier_bound,
)
from diam.errors import DiamError
from tests.helpers import make_random_dataset

runner = CliRunner()


def test_frontier_is_the_best_reward_at_no_higher_cost():
    cost = np.array([0.0, 5.0, 5.0, 10.0, 20.0, 15.0])
    reward = np.array([1.0, 4.0, 2.0, 3.0, 9.0, 6.0])
    assert frontier(cost, reward).tolist() == [1.0, 4.0, 4.0, 4.0, 9.0, 6.0]
    gap = frontier_gap(cost, reward)  # as a fraction of the reward range (8)
    assert gap.tolist() == pytest.approx([0.0, 0.0, 0.25, 0.125, 0.0, 0.0])


def test_density_grid_caps_full_cells_and_drops_sparse_ones():
    rng = np.random.default_rng(0)
    # 30 points in one corner cell, 2 in the opposite one, one in a third.
    x = np.concatenate([np.full(30, 0.1), [9.9, 9.8], [0.2]])
    y = np.concatenate([np.full(30, 0.1), [9.9, 9.9], [9.9]])
    keep = density_capped(x, y, (2, 2), max_per_bin=5, min_per_bin=2, rng=rng)
    assert keep[:30].sum() == 5 and keep[30:32].all() and not keep[32]


def test_outliers_regions_and_warmup():
    x = np.array([1.0, 1.1, 0.9, 1.0, 50.0])
    y = np.array([2.0, 2.1, 1.9, 2.0, 2.0])
    assert within_outlier_bound(x, y, 3.0).tolist() == [True, True, True, True, False]
    assert outside_regions(x, y, [(0.95, 1.05, 1.95, 2.05)]).tolist() == [False, True, True, False, True]
    traj = Trajectories.from_dataset(make_random_dataset(n_episodes=12, seed=3))
    bounds = [(0, int(traj.starts[6])), (int(traj.starts[6]), int(traj.starts[-1]) + 1)]
    warm = after_warmup(traj, bounds, skip=int(traj.starts[2]))
    # Each run loses the episodes that start within its first starts[2] rows.
    run2 = traj.starts[6:] - traj.starts[6]
    assert warm[:6].tolist() == [False, False, True, True, True, True]
    assert warm[6:].tolist() == (run2 >= traj.starts[2]).tolist()


def test_filter_steps_run_in_order_on_what_is_left():
    traj = Trajectories.from_dataset(make_random_dataset(n_episodes=200, n_costs=2, seed=1))
    flt = PlaneFilter(frontier_below=0.3, bins=(4, 4), max_per_bin=6, seed=0)
    res = flt.apply(traj)
    assert [s.name for s in res.steps] == ["more than 0.3 below the frontier", "density grid 4x4"]
    assert res.steps[0].kept + res.steps[0].dropped == 200
    assert res.steps[1].kept == res.n_kept and res.steps[0].kept - res.steps[1].dropped == res.n_kept
    x, y = traj.cost_returns.sum(axis=1), traj.returns
    # Every kept point is within 0.3 of the frontier of all points (the first step's rule).
    assert (frontier_gap(x, y)[res.keep] <= 0.3 + 1e-12).all()
    assert flt.apply(traj).keep.tolist() == res.keep.tolist()  # seeded
    assert flt.to_dict() == {"frontier_below": 0.3, "bins": [4, 4], "max_per_bin": 6}


@pytest.mark.parametrize("kwargs, word", [
    ({}, None), ({"bins": 3}, "drops nothing"), ({"max_per_bin": 3}, "need bins"), ({"frontier_below": 0.0}, "frontier below"),
    ({"regions": [(1, 2)]}, "4 finite numbers"), ({"outlier_z": float("inf")}, "outlier z"),
])
def test_bad_filters_are_refused_when_built(kwargs, word):
    if word is None:
        assert PlaneFilter(**kwargs).empty
        return
    with pytest.raises(DiamError, match=word):
        PlaneFilter(**kwargs)


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_filter_command_writes_a_recorded_subset_and_leaves_the_input(tmp_path):
    ds = make_random_dataset(n_episodes=120, n_costs=2, seed=2)
    src = save_dataset(tmp_path / "src.h5", ds)
    before = _digest(src)
    out, plot = tmp_path / "kept.h5", tmp_path / "kept.png"
    res = runner.invoke(app, ["data", "filter", str(src), "--out", str(out), "--frontier-below", "0.25",
                              "--bins", "3,3", "--max-per-bin", "8", "-c", "6", "--plot", str(plot), "--json"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    assert _digest(src) == before  # the input is only read
    got = load_dataset(out)
    traj_in, traj_out = Trajectories.from_dataset(ds), Trajectories.from_dataset(got)
    assert traj_out.n == report["after"]["episodes"] == report["steps"][-1]["kept"] < traj_in.n
    # The kept episodes are the filter's, whole and in their order.
    keep = PlaneFilter(frontier_below=0.25, bins=(3, 3), max_per_bin=8).apply(traj_in).keep
    assert np.array_equal(traj_out.lengths, traj_in.lengths[keep])
    assert np.allclose(traj_out.returns, traj_in.returns[keep]) and np.allclose(traj_out.cost_returns, traj_in.cost_returns[keep])
    assert report["before"]["episodes"] == 120 and report["after"]["safe"] == int((traj_out.cost_returns <= 6).all(axis=1).sum())
    assert got.attrs["filtered_from"]["fingerprint"] == dataset_fingerprint(ds)
    assert got.attrs["filter"] == {"frontier_below": 0.25, "bins": [3, 3], "max_per_bin": 8}
    assert "runs" not in got.attrs  # a filtered file is no collect to resume
    assert plot.stat().st_size > 10_000 and plot.read_bytes()[:4] == b"\x89PNG"
    info = runner.invoke(app, ["data", "info", str(out)])
    assert info.exit_code == 0 and "filtered from" in info.stdout and "src.h5" in info.stdout
    # Nothing is overwritten without --force; with it, the same command gives the same file content.
    again = runner.invoke(app, ["data", "filter", str(src), "--out", str(out), "--frontier-below", "0.25"])
    assert again.exit_code == 1 and "already exists" in again.stderr


def test_skip_steps_reads_the_collect_runs(tmp_path):
    ds = make_random_dataset(n_episodes=10, seed=4)
    traj = Trajectories.from_dataset(ds)
    ds.attrs["runs"] = [{"first_row": 0}, {"first_row": int(traj.starts[5])}, {"first_row": "garbage"}]
    assert runs_of(ds) == [(0, int(traj.starts[5])), (int(traj.starts[5]), ds.n_transitions)]
    src = save_dataset(tmp_path / "two_runs.h5", ds)
    out = tmp_path / "warm.h5"
    res = runner.invoke(app, ["data", "filter", str(src), "--out", str(out), "--skip-steps", str(int(traj.starts[1]))])
    assert res.exit_code == 0, res.output
    got = Trajectories.from_dataset(load_dataset(out))
    # Each run loses its first episode (the only one starting before row starts[1] of its run).
    assert got.n == 8 and np.allclose(got.returns, np.delete(traj.returns, [0, 5]))


def test_bench_dataset_job_drops_each_runs_warmup(tmp_path):
    from diam.bench.steps import run_dataset

    parts = [make_random_dataset(n_episodes=6, seed=s) for s in (5, 6)]
    deps = [{"dataset_path": str(save_dataset(tmp_path / f"run{i}.h5", p)), "cpu": "test"} for i, p in enumerate(parts)]
    trajs = [Trajectories.from_dataset(p) for p in parts]
    skip = int(max(t.starts[2] for t in trajs))
    folder = tmp_path / "job"
    folder.mkdir()
    out = run_dataset({"task": "diam/BallCircle-v0", "source": "collect", "limits": [20.0], "skip_steps": skip}, deps, folder)
    expect = np.concatenate([t.returns[t.starts >= skip] for t in trajs])
    got = Trajectories.from_dataset(load_dataset(out["dataset_path"]))
    assert np.allclose(got.returns, expect) and out["collected_episodes"] == 12 and out["n_trajectories"] == len(expect)
    assert out["filter_steps"][0]["dropped"] == 12 - len(expect)


def test_frontier_recipes_plan_one_agent_per_limit_and_the_highway_driver():
    from diam.bench.experiments import FRONTIER_RECIPES, get_experiment
    from diam.bench.report import recipe_text
    from diam.bench.runner import make_plan

    plan = make_plan(get_experiment("datasets"), "small")
    assert plan.scale.eval_episodes == 20 and plan.scale.seeds == (0, 1, 2)
    car = [d.params for d in plan.datasets["diam/CarRun-v0"].deps]
    assert [r["schedule"] for r in car] == list(FRONTIER_RECIPES["CarRun"].fixed_limits) and [r["seed"] for r in car] == [0, 1, 2, 3, 4, 5]
    assert plan.datasets["diam/CarRun-v0"].params["skip_steps"] == 20_000
    assert recipe_text(plan, "diam/CarRun-v0") == ("6 x 200,000 env steps, one agent per fixed limit 5 / 10 / 20 / 40 / 80 / 160, "
                                                   "each run's first 20,000 steps dropped")
    road = [d.params for d in plan.datasets["diam/Highway-SpeedBand-v0"].deps]
    assert [r.get("behaviour") for r in road] == [None, None, "car-following"]
    # Each task is judged at its recipe's limits: any collision is unsafe on highway.
    assert plan.limits["diam/Highway-SpeedBand-v0"] == [0.5, 20.0, 20.0] and plan.limits["diam/CarRun-v0"] == [20.0]
    # Tables 1 and 2 train on these data (one build per task for every experiment on them), the
    # MultiVel tasks' agents each at one limit on all three costs.
    table1, table2 = (make_plan(get_experiment(n), "small") for n in ("table1", "table2"))
    assert table1.datasets["diam/CarRun-v0"] == plan.datasets["diam/CarRun-v0"]
    ball = "diam/BallCircle-MultiVel-v0"
    assert table2.datasets[ball] == plan.datasets[ball] and plan.limits[ball] == [20.0, 20.0, 20.0]
    assert [d.params["schedule"] for d in table2.datasets[ball].deps] == [f"{x}:{x}:{x}" for x in (5, 10, 20, 40, 80, 160)]
    assert table2.datasets[ball].params["skip_steps"] == 20_000


def test_drive_records_whole_collision_free_episodes_and_merge_joins_them(tmp_path):
    """The car-following driver on the real highway task: 2 whole episodes without a collision,
    costs as the task's wrapper gives them; `diam data merge` puts them after another file's."""
    from diam.pipeline import DriveSettings, drive

    out = tmp_path / "drive.h5"
    res = drive(DriveSettings("Highway-SpeedBand", steps=151, out=out, cruise=(24.0, 26.0), action_noise=0.05, seed=3))
    assert res.n_episodes == 2 and res.n_transitions == 300 and res.collision_free == 2 and not res.interrupted
    ds = load_dataset(out)
    traj = Trajectories.from_dataset(ds)
    assert traj.lengths.tolist() == [150, 150] and ds.cost_names == ["collision", "over_speed", "under_speed"]
    assert (traj.cost_returns[:, 0] == 0).all() and ds.attrs["algo"] == "CarFollowing"
    assert np.abs(ds.actions).max() <= 1.0 and ds.attrs["runs"][0]["end"] == "finished"
    # Within an episode next_observations is the next row's observation.
    assert np.array_equal(ds.next_observations[:149], ds.observations[1:150])
    again = drive(DriveSettings("Highway-SpeedBand", steps=151, out=tmp_path / "again.h5", cruise=(24.0, 26.0),
                                action_noise=0.05, seed=3))
    assert again.n_transitions == 300 and np.array_equal(load_dataset(tmp_path / "again.h5").actions, ds.actions)  # seeded
    merged = tmp_path / "merged.h5"
    res = runner.invoke(app, ["data", "merge", str(out), str(tmp_path / "again.h5"), "--out", str(merged)])
    assert res.exit_code == 0, res.output
    m = load_dataset(merged)
    assert m.n_transitions == 600 and np.array_equal(m.rewards[:300], ds.rewards)
    assert [s["fingerprint"] for s in m.attrs["merged_from"]] == [dataset_fingerprint(ds)] * 2
    bad = runner.invoke(app, ["data", "merge", str(out), str(save_dataset(tmp_path / "r.h5", make_random_dataset())),
                              "--out", str(tmp_path / "x.h5")])
    assert bad.exit_code == 1 and "cannot merge" in bad.stderr and not (tmp_path / "x.h5").exists()


def test_merge_keeps_each_runs_first_row_for_the_warmup_skip(tmp_path):
    """merge A B, then filter --skip-steps: both parts lose their own first episodes, as the
    bench's dataset job drops them."""
    parts = [make_random_dataset(n_episodes=5, seed=s) for s in (7, 8)]
    paths = [save_dataset(tmp_path / f"p{i}.h5", p) for i, p in enumerate(parts)]
    merged, out = tmp_path / "m.h5", tmp_path / "f.h5"
    assert runner.invoke(app, ["data", "merge", *map(str, paths), "--out", str(merged)]).exit_code == 0
    trajs = [Trajectories.from_dataset(p) for p in parts]
    skip = int(min(t.starts[1] for t in trajs))  # drops the first episode of each part only
    res = runner.invoke(app, ["data", "filter", str(merged), "--skip-steps", str(skip), "--out", str(out)])
    assert res.exit_code == 0, res.output
    got = Trajectories.from_dataset(load_dataset(out))
    assert np.allclose(got.returns, np.concatenate([t.returns[1:] for t in trajs]))


def test_a_scripted_drivers_part_has_no_warmup_to_skip(tmp_path):
    """The warm-up is a learning agent's: after merge, --skip-steps drops a collect run's first
    episodes and none of a `diam drive` part's, as the bench's dataset job does."""
    agent, driver = make_random_dataset(n_episodes=5, seed=9), make_random_dataset(n_episodes=5, seed=10)
    driver.attrs["algo"] = "CarFollowing"
    paths = [save_dataset(tmp_path / "agent.h5", agent), save_dataset(tmp_path / "drive.h5", driver)]
    assert runs_of(load_dataset(paths[1])) == []
    merged, out = tmp_path / "m.h5", tmp_path / "f.h5"
    assert runner.invoke(app, ["data", "merge", *map(str, paths), "--out", str(merged)]).exit_code == 0
    ta, td = Trajectories.from_dataset(agent), Trajectories.from_dataset(driver)
    res = runner.invoke(app, ["data", "filter", str(merged), "--skip-steps", str(int(ta.starts[1])), "--out", str(out)])
    assert res.exit_code == 0, res.output
    got = Trajectories.from_dataset(load_dataset(out))
    assert np.allclose(got.returns, np.concatenate([ta.returns[1:], td.returns]))
