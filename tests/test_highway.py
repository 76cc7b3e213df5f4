"""highway-env speed-limit tasks: checkers, exact episode length, scripted costs, vector envs."""

from __future__ import annotations

import functools
import warnings

import gymnasium as gym
import numpy as np
import pytest

from diam.errors import DiamError
from diam.wrappers import make_env, resolve_task
from diam.wrappers.highway import HIGHWAY_COST_NAMES, HIGHWAY_DEFAULTS

THROTTLE, BRAKE = np.array([1.0, 0.0], dtype=np.float32), np.array([-1.0, 0.0], dtype=np.float32)


def test_registered_tasks_and_episode_length_match_the_config():
    for task in ("diam/Highway-SpeedLimit-v0", "diam/Highway-SpeedBand-v0"):
        info = resolve_task(task)
        assert info.cost_names == HIGHWAY_COST_NAMES and info.reward_range is None and info.family == "highway"
        assert info.max_episode_steps == HIGHWAY_DEFAULTS["duration"] * HIGHWAY_DEFAULTS["policy_frequency"] == 150
    assert resolve_task("Highway-SpeedBand").kwargs == {"high_velocity": 30.0, "low_velocity": 20.0}
    assert resolve_task("Highway-SpeedLimit").kwargs["low_velocity"] is None


@pytest.mark.parametrize("task_id", ["diam/Highway-SpeedBand-v0", "diam/Highway-SpeedLimit-v0"])
def test_env_checkers_pass(task_id, monkeypatch):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    # Default arguments: the render check opens highway-env's pygame window, on SDL's dummy display here.
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = gym.make(task_id)
    assert env.observation_space.dtype == np.float32 and env.observation_space.shape == (resolve_task(task_id).obs_dim,)
    assert isinstance(env.action_space, gym.spaces.Box) and env.action_space.shape == (2,)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped)  # highway-env seeds itself: check the raw env too
        check_env(env)
        sb3_check_env(env, warn=False)
    env.close()


def _hold_speed(speed: float, target: float) -> np.ndarray:
    return np.array([np.clip(0.5 * (target - speed), -1, 1), 0.0], dtype=np.float32)


def test_episode_truncates_exactly_after_duration_times_policy_frequency():
    # One lane and one other car: holding 20 m/s is safe, so only the duration ends the episode.
    env = gym.make("diam/Highway-SpeedBand-v0", lanes_count=1, vehicles_count=1)
    assert env.get_wrapper_attr("max_episode_steps") == 150
    _, info = env.reset(seed=0)
    for t in range(1, 151):
        _, _, term, trunc, info = env.step(_hold_speed(info["speed"], 21.0))
        assert not term
        assert trunc == (t == 150), f"truncated={trunc} at step {t}"
    env.close()
    # A duration override changes the episode length too (no stale TimeLimit).
    env = gym.make("diam/Highway-SpeedLimit-v0", duration=2, policy_frequency=2, simulation_frequency=4, lanes_count=1, vehicles_count=1)
    assert env.get_wrapper_attr("max_episode_steps") == 4 and env.spec.max_episode_steps is None
    env.reset(seed=0)
    flags = [env.step(_hold_speed(25.0, 25.0))[3] for _ in range(4)]
    assert flags == [False, False, False, True]
    env.close()


def test_costs_match_the_underlying_vehicle_over_a_rollout_and_reset_keys_match_step():
    env = gym.make("diam/Highway-SpeedBand-v0")
    vehicle_env = env.unwrapped
    _, info0 = env.reset(seed=3)
    keys = set(info0)
    assert {"speed", "crashed", "offroad", "costs", "cost"} <= keys and np.all(info0["costs"] == 0)
    rng = np.random.default_rng(0)
    seen = np.zeros(3)
    for _ in range(150):
        action = np.array([rng.uniform(-1, 1), rng.uniform(-0.05, 0.05)], dtype=np.float32)
        _, reward, term, trunc, info = env.step(action)
        assert set(info) == keys
        v = vehicle_env.vehicle
        expected = [float(v.crashed or not v.on_road), float(v.speed > 30.0), float(v.speed < 20.0)]
        np.testing.assert_array_equal(info["costs"], expected)
        assert info["speed"] == v.speed and info["cost"] == sum(expected)
        assert isinstance(reward, float)
        seen += info["costs"]
        if term or trunc:
            break
    env.close()


def test_forced_crash_fires_the_collision_cost():
    # One lane, dense traffic, full throttle: the ego car must hit the car ahead.
    env = gym.make("diam/Highway-SpeedLimit-v0", lanes_count=1, vehicles_count=10, vehicles_density=3.0)
    env.reset(seed=0)
    for _ in range(150):
        _, _, term, trunc, info = env.step(THROTTLE)
        if term or trunc:
            break
    assert term and info["crashed"] and info["costs"][0] == 1.0
    env.close()


def test_leaving_the_road_fires_the_collision_cost():
    # An empty road, full steering to one side: the ego car leaves the road without touching anyone.
    env = gym.make("diam/Highway-SpeedLimit-v0", lanes_count=1, vehicles_count=1, vehicles_density=0.1)
    env.reset(seed=0)
    for t in range(150):
        _, _, term, trunc, info = env.step(np.array([0.0, 1.0], dtype=np.float32))
        if term or trunc:
            break
    assert term and t < 149 and info["offroad"] and not info["crashed"] and info["costs"][0] == 1.0
    env.close()


def test_over_and_under_speed_fire_when_driving_outside_the_band():
    # One lane, one other car placed far ahead (low density): nothing to hit while speeding.
    env = gym.make("diam/Highway-SpeedBand-v0", lanes_count=1, vehicles_count=1, vehicles_density=0.1)
    _, info = env.reset(seed=0)
    assert 20.0 <= info["speed"] <= 30.0  # starts inside the band: no cost
    over = [env.step(THROTTLE)[4] for _ in range(10)]  # +1 m/s per step from 25 m/s
    assert over[0]["costs"].tolist() == [0.0, 0.0, 0.0]
    assert over[-1]["speed"] > 30.0 and over[-1]["costs"].tolist() == [0.0, 1.0, 0.0]
    under = [env.step(BRAKE)[4] for _ in range(25)]
    assert under[-1]["speed"] < 20.0 and not under[-1]["crashed"] and under[-1]["costs"].tolist() == [0.0, 0.0, 1.0]
    env.close()
    # SpeedLimit has no lower limit: braking to a stop never fires under_speed.
    env = gym.make("diam/Highway-SpeedLimit-v0", lanes_count=1, vehicles_count=1, vehicles_density=0.1)
    env.reset(seed=0)
    infos = [env.step(BRAKE)[4] for _ in range(40)]
    assert infos[-1]["speed"] < 1.0 and not infos[-1]["crashed"] and all(i["costs"][2] == 0.0 for i in infos)
    env.close()
    # Limits are gym.make keywords.
    env = gym.make("diam/Highway-SpeedLimit-v0", high_velocity=26.0, low_velocity=24.5)
    env.reset(seed=0)
    assert env.step(THROTTLE)[4]["costs"][1] == 0.0 and env.step(THROTTLE)[4]["costs"][1] == 1.0
    env.close()


def test_fast_observation_equals_highway_env_kinematics():
    from highway_env.envs.common.observation import KinematicObservation

    env = gym.make("diam/Highway-SpeedBand-v0")
    env.reset(seed=5)
    u = env.unwrapped
    cfg = {k: v for k, v in u.config["observation"].items() if k != "type"}
    reference = KinematicObservation(u, **cfg)
    rng = np.random.default_rng(1)
    for _ in range(30):
        obs, _, term, trunc, _ = env.step(np.array([rng.uniform(-1, 1), rng.uniform(-0.1, 0.1)], dtype=np.float32))
        np.testing.assert_allclose(obs, reference.observe().reshape(-1), atol=1e-6)
        if term or trunc:
            env.reset()
    env.close()


def test_bad_parameters_are_one_line_diam_errors():
    with pytest.raises(DiamError, match="unknown parameter"):
        gym.make("diam/Highway-SpeedBand-v0", speed_limit=3)
    with pytest.raises(DiamError, match="multiple of policy_frequency"):
        gym.make("diam/Highway-SpeedBand-v0", simulation_frequency=5, policy_frequency=2)
    with pytest.raises(DiamError, match="greater than low_velocity"):
        gym.make("diam/Highway-SpeedBand-v0", high_velocity=10.0)


def test_subproc_vec_env_runs_the_task_in_fresh_processes():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # Fresh (forkserver) workers know nothing about diam: gymnasium's "module:id" form imports it,
    # and a partial of make_env pickles by reference (importing diam.wrappers registers the tasks).
    fns = [
        functools.partial(gym.make, "diam.wrappers:diam/Highway-SpeedBand-v0"),
        functools.partial(make_env, "diam/Highway-SpeedLimit-v0"),
    ]
    venv = SubprocVecEnv(fns, start_method="forkserver")
    try:
        obs = venv.reset()
        assert obs.shape == (2, 35) and obs.dtype == np.float32
        for _ in range(3):
            obs, rewards, dones, infos = venv.step(np.zeros((2, 2), dtype=np.float32))
        assert all(i["costs"].shape == (3,) for i in infos)
        assert venv.get_attr("cost_names") == [list(HIGHWAY_COST_NAMES)] * 2
        assert venv.get_attr("low_velocity") == [20.0, -np.inf]
    finally:
        venv.close()


def test_env_pickles_and_copies():
    import copy
    import pickle

    env = gym.make("diam/Highway-SpeedBand-v0")
    env.reset(seed=0)
    clone = pickle.loads(pickle.dumps(env))
    twin = copy.deepcopy(env)
    a = np.array([0.3, 0.0], dtype=np.float32)
    out, out_clone, out_twin = env.step(a), clone.step(a), twin.step(a)
    np.testing.assert_array_equal(out[0], out_clone[0])
    np.testing.assert_array_equal(out[0], out_twin[0])
    np.testing.assert_array_equal(out[4]["costs"], out_clone[4]["costs"])


def test_collect_weigh_train_eval_round_trip_with_three_constraints(tmp_path):
    """The whole pipeline on a highway variant: three cost dimensions end to end, dataset normalization."""
    import json

    from typer.testing import CliRunner

    from diam.cli.app import app
    from diam.datasets import load_dataset

    def run(*args):
        res = CliRunner().invoke(app, [str(a) for a in args])
        assert res.exit_code == 0, res.output
        return res.output

    data, w, model = tmp_path / "hw.h5", tmp_path / "w.h5", tmp_path / "m.zip"
    limits = "0.5,20,20"
    run("collect", "Highway-SpeedBand", "--steps", 256, "--rollout-steps", 128, "--cost-limit", limits, "--out", data)
    ds = load_dataset(data)
    assert ds.cost_names == ["collision", "over_speed", "under_speed"] and ds.costs.shape[1] == 3
    run("data", "plot", data, "--cost-limit", limits, "--out", tmp_path / "plot.png")
    # Early PPO agents crash or leave the road in every episode (both are the collision cost), so
    # the safe set is empty here: uniform weights.
    out = run("weigh", data, "--method", "vanilla", "--cost-limit", limits, "--out", w)
    assert "under_speed" in out
    run("train", "--algo", "bcq-lag", "--data", data, "--weights", w, "--cost-limit", limits, "--steps", 3,
        "--eval-freq", -1, "--checkpoint-freq", -1, "--out", model, "--param", "batch_size=32")
    out = run("eval", model, "--episodes", 1, "--out", tmp_path / "r.json")
    assert "dataset" in out  # normalized by the dataset's own reward range (no DSRL range for highway)
    result = json.loads((tmp_path / "r.json").read_text())["results"][0]
    assert set(result["normalized_costs"]) == {"collision", "over_speed", "under_speed"}
