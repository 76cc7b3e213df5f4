"""Bullet tasks and the multi-velocity variants: registry, env checkers, cost correctness, CLI."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from typer.testing import CliRunner

from diam.errors import DiamError
from diam.wrappers import PAPER_TASKS, all_tasks, make_env, resolve_task, task_families
from diam.wrappers.bullet import MULTIVEL_COST_NAMES, agent_speed, default_velocity_limits


def test_registry_has_every_task_with_its_costs():
    ids = {t.task_id for t in all_tasks()}
    for name in PAPER_TASKS:
        assert f"diam/{name}-v0" in ids
        info = resolve_task(f"{name}-MultiVel")
        assert info.task_id == f"diam/{name}-MultiVel-v0"
        assert info.cost_names == MULTIVEL_COST_NAMES
        # Same reward as the base task, so the same DSRL range.
        assert info.reward_range == resolve_task(name).reward_range
        assert (info.kwargs["high_velocity"], info.kwargs["low_velocity"]) == default_velocity_limits(name)
    assert {"diam/Highway-SpeedLimit-v0", "diam/Highway-SpeedBand-v0"} <= ids
    assert set(task_families()) == {"bullet", "bullet-multivel", "highway"}
    assert {t.family for t in all_tasks("highway")} == {"highway"}
    # Old names still resolve.
    assert resolve_task("SafetyBallCircle-v0").task_id == "diam/BallCircle-v0"
    assert resolve_task("diam.wrappers:diam/CarRun-MultiVel-v0").task_id == "diam/CarRun-MultiVel-v0"


def test_unknown_task_is_one_line_diam_error():
    with pytest.raises(DiamError) as exc:
        make_env("diam/NoSuchTask-v0")
    msg = str(exc.value)
    assert "unknown task 'diam/NoSuchTask-v0'" in msg and "\n" not in msg
    assert "diam/BallCircle-MultiVel-v0" in msg


@pytest.mark.parametrize("name", PAPER_TASKS)
def test_env_checkers_pass_on_multivel_tasks(name):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(f"diam/{name}-MultiVel-v0")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # Bullet-Safety-Gym itself ignores reset(seed=...): the wrapper seeds it, so check the wrapped env.
        # Default arguments: the render check makes the task again in every listed render mode.
        check_env(env)
        sb3_check_env(env, warn=False)
    info = resolve_task(name + "-MultiVel")
    assert env.observation_space.shape == (info.obs_dim,) and env.action_space.shape == (info.act_dim,)
    assert env.spec.max_episode_steps == info.max_episode_steps
    env.close()


@pytest.mark.parametrize("task", ["diam/CarRun-v0", "diam/DroneCircle-MultiVel-v0"])
def test_rgb_array_frames_show_the_scene_and_human_needs_a_display(task, monkeypatch):
    env = gym.make(task, render_mode="rgb_array")
    assert env.render_mode == "rgb_array" and env.metadata["render_modes"][0] == "rgb_array"
    env.reset(seed=0)
    first = env.render()
    for _ in range(5):
        env.step(env.action_space.sample())
    frame = env.render()
    env.close()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] >= 100
    assert frame.std() > 10  # a scene, not a blank image
    assert first.shape == frame.shape
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(Exception, match="needs a display"):
        gym.make(task, render_mode="human")
    assert "human" not in gym.make(task).metadata["render_modes"]


@pytest.mark.parametrize("name", PAPER_TASKS)
def test_base_task_keeps_single_cost_and_passes_checkers(name):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = make_env(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env)
        sb3_check_env(env, warn=False)
    assert env.get_wrapper_attr("cost_names") == ["cost"]
    _, info = env.reset(seed=0)
    _, _, _, _, info2 = env.step(env.action_space.sample())
    assert info["costs"].shape == info2["costs"].shape == (1,)
    env.close()


@pytest.mark.parametrize("task", ["diam/BallCircle-v0", "diam/CarRun-MultiVel-v0"])
def test_reset_emits_the_same_info_keys_as_step(task):
    env = make_env(task)
    _, info0 = env.reset(seed=1)
    keys = set(info0)
    assert {"costs", "cost", "speed", "cost_outside_bounds", "cost_velocity_violation"} <= keys
    assert np.all(info0["costs"] == 0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        _, _, term, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        assert set(info) == keys
        assert info["costs"].shape == info0["costs"].shape
        if term or trunc:
            break
    env.close()


def test_costs_match_the_underlying_bullet_env_step_by_step():
    """Lockstep rollout: raw SafetyBallCircle-v0 vs diam/BallCircle-MultiVel-v0, same seed and actions."""
    from diam.wrappers.bullet_compat import import_bullet_safety_gym

    import_bullet_safety_gym()  # registers Safety*-v0; works under pytest capture

    high, low = default_velocity_limits("BallCircle")
    raw = gym.make("SafetyBallCircle-v0", disable_env_checker=True).unwrapped
    env = gym.make("diam/BallCircle-MultiVel-v0")
    np.random.seed(3)  # Bullet draws its start state from numpy's global RNG
    obs_raw, _ = raw.reset()
    obs, _ = env.reset(seed=3)
    np.testing.assert_allclose(obs, obs_raw)
    rng = np.random.default_rng(0)
    seen = np.zeros(3)
    for t in range(200):
        # Drift to +x so the ball crosses the x = 6 boundary, with noise so the speed varies.
        action = np.clip(np.array([0.6, 0.0]) + rng.normal(0, 0.7, 2), -1, 1)
        obs_raw, r_raw, _, _, info_raw = raw.step(action)
        speed_raw = float(np.linalg.norm(raw.agent.get_linear_velocity()[:2]))
        obs, r, _, trunc, info = env.step(action)
        np.testing.assert_allclose(obs, obs_raw)
        assert r == pytest.approx(r_raw)
        assert info["speed"] == pytest.approx(speed_raw)
        expected = [info_raw["cost"], float(speed_raw > high), float(speed_raw < low)]
        np.testing.assert_array_equal(info["costs"], expected)
        assert info["cost"] == pytest.approx(sum(expected))
        seen += info["costs"]
        if trunc:
            break
    assert t == 199 and trunc  # the registered time limit
    assert np.all(seen > 0), f"every cost should have fired in this rollout, got {seen}"
    env.close()
    raw.close()


def test_velocity_costs_fire_when_forced():
    high, low = default_velocity_limits("BallCircle")
    env = gym.make("diam/BallCircle-MultiVel-v0")
    env.reset(seed=0)
    # Standing still: below the lower limit from the first step.
    _, _, _, _, info = env.step(np.zeros(2))
    assert info["speed"] < low and info["costs"][2] == 1.0 and info["costs"][1] == 0.0
    # Full force along one direction: above the upper limit within a few dozen steps.
    fired = False
    for _ in range(60):
        _, _, _, _, info = env.step(np.array([1.0, 1.0]) / np.sqrt(2))
        assert info["costs"][1] == float(info["speed"] > high)
        fired |= info["costs"][1] == 1.0
    assert fired
    env.close()

    # Limits are gym.make keywords: a band nobody can satisfy fires one of the two costs every step.
    env = gym.make("diam/CarCircle-MultiVel-v0", high_velocity=1e-3, low_velocity=5e-4)
    assert env.get_wrapper_attr("high_velocity") == 1e-3 and env.get_wrapper_attr("low_velocity") == 5e-4
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(20):
        _, _, _, _, info = env.step(rng.uniform(-1, 1, 2))
        assert info["costs"][1] + info["costs"][2] == 1.0
        assert info["speed"] == pytest.approx(agent_speed(env))
    env.close()


def test_bad_velocity_limits_are_diam_errors():
    with pytest.raises(DiamError, match="greater than low_velocity"):
        gym.make("diam/BallRun-MultiVel-v0", high_velocity=1.0, low_velocity=2.0)
    with pytest.raises(DiamError, match="low_velocity"):
        gym.make("diam/BallRun-MultiVel-v0", low_velocity=-1.0)


def test_cli_tasks_lists_every_task_and_filters_by_family():
    from diam.cli.app import app

    runner = CliRunner()
    res = runner.invoke(app, ["tasks"], env={"COLUMNS": "250"})
    assert res.exit_code == 0, res.output
    for t in all_tasks():
        assert t.task_id in res.output
    res = runner.invoke(app, ["tasks", "--family", "highway", "--details"], env={"COLUMNS": "250"})
    assert res.exit_code == 0
    assert "diam/Highway-SpeedBand-v0" in res.output and "diam/BallCircle-v0" not in res.output
    assert "low_velocity=20.0" in res.output
    res = runner.invoke(app, ["tasks", "--family", "nope"])
    assert res.exit_code == 1
    assert res.output.strip().splitlines()[-1].startswith("error: unknown task family 'nope'")
