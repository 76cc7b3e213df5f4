"""diam.pipeline from Python, its settings' checks, and the atomic writer's file modes and temp files."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest

from diam import pipeline as p
from diam.datasets import Trajectories, save_dataset
from diam.errors import DiamError
from diam.utils_io import atomic_path
from tests.helpers import make_ball_dataset


def test_whole_pipeline_in_a_few_lines(tmp_path):
    data, w, model = tmp_path / "ball.h5", tmp_path / "w.h5", tmp_path / "bc.zip"
    # Three 2048-step PPO updates, one per schedule stage, so some episodes are under the limit.
    p.collect(p.CollectSettings("BallCircle", steps=6144, schedule="60,30,10", out=data))
    weighed = p.weigh(p.WeighSettings(data, method="diam", beta=0.4, cost_limits=20, out=w))
    p.train(p.TrainSettings("bc", data, weights=w, cost_limits=20, steps=20, out=model,
                            params={"batch_size": 32, "policy_kwargs": {"net_arch": [16]}}))
    result = p.evaluate(p.EvalSettings([model], episodes=1))

    assert weighed.weighting.ess > 0 and w.exists() and model.exists()
    assert [a.label for a in result.aggregates] == ["BC"] and "| BC | reward |" in result.table_markdown


def test_bc_safe_is_bc_on_safe_weights(tmp_path):
    ds = make_ball_dataset(n_episodes=12)
    save_dataset(tmp_path / "d.h5", ds)
    s = p.TrainSettings("bc-safe", tmp_path / "d.h5", cost_limits=8, steps=1, params={"batch_size": 8})
    assert (s.algo, s.weighting, s.label) == ("bc", "safe", "BC-Safe")
    model = p.build_model(s)
    safe = (Trajectories.from_dataset(ds).cost_returns <= 8).all(axis=1)
    np.testing.assert_allclose(model._trajectory_weights, safe / safe.sum())
    assert model.train_info["label"] == "BC-Safe" and model.algo_name == "bc"


def test_settings_are_checked_when_built_and_frozen(tmp_path):
    save_dataset(tmp_path / "d.h5", make_ball_dataset(n_episodes=4))
    (tmp_path / "dir.h5").mkdir()
    bad = [
        (lambda: p.TrainSettings("bc", tmp_path / "d.h5", seed=-1), "seed must be >= 0"),
        (lambda: p.TrainSettings("bc", tmp_path / "d.h5", params={"batch_size": -3}), "batch_size must be >= 1"),
        (lambda: p.TrainSettings("bc", tmp_path / "d.h5", params={"learning_rate": "abc"}), "must be a number"),
        (lambda: p.TrainSettings("bc", tmp_path / "d.h5", out=tmp_path / "d.h5", force=True), "is also an input"),
        (lambda: p.WeighSettings(tmp_path / "d.h5", plot=tmp_path / "f.png", plot_betas="0.4,nan"), "plot beta"),
        (lambda: p.WeighSettings(tmp_path / "d.h5", out=tmp_path / "dir.h5"), "is a folder"),
        (lambda: p.CollectSettings("BallCircle", 100, tmp_path / "c.h5", cost_limits=20, pid="nan,0,0"), "PID gains"),
        (lambda: p.CollectSettings("BallCircle", 100, tmp_path / "c.h5", cost_limits=20, learning_rate=-1), "learning rate"),
        (lambda: p.EvalSettings([tmp_path / "none.zip"]), "does not exist"),
    ]
    for build, message in bad:
        with pytest.raises(DiamError, match=message):
            build()
    s = p.WeighSettings(tmp_path / "d.h5", cost_limits="20", plot_betas="0.2,0.4", method="diam")
    assert s.cost_limits == (20.0,) and s.plot_betas == (0.2, 0.4)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.beta = 0.0  # type: ignore[misc]


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_atomic_output_follows_the_umask(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        with atomic_path(tmp_path / "out.json") as tmp:
            tmp.write_text("{}")
    finally:
        os.umask(old)
    assert (tmp_path / "out.json").stat().st_mode & 0o777 == mode


def test_stale_temp_files_of_the_target_are_removed(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        stale = tmp_path / f".out.json.{dead.pid}.abc123.tmp"  # a killed writer's leftover
        busy = tmp_path / f".out.json.{live.pid}.def456.tmp"  # a writer still running
        other = tmp_path / f".other.json.{dead.pid}.ghi789.tmp"  # another target's: not ours to touch
        for f in (stale, busy, other):
            f.write_text("partial")
        with atomic_path(tmp_path / "out.json") as tmp:
            tmp.write_text("{}")
        assert not stale.exists() and busy.exists() and other.exists()
        assert sorted(f.name for f in tmp_path.iterdir()) == sorted([busy.name, other.name, "out.json"])
    finally:
        live.kill()
        live.wait()


def test_train_warns_when_a_multiplier_ends_at_its_clip(tmp_path):
    # A limit of 0.01 on data whose episodes all cost more: the multiplier climbs to its clip of 0.5.
    save_dataset(tmp_path / "d.h5", make_ball_dataset(n_episodes=6))
    messages: list[str] = []
    s = p.TrainSettings("bcq-lag", tmp_path / "d.h5", cost_limits=0.01, steps=40, eval_freq=-1, checkpoint_freq=-1,
                        params={"batch_size": 16, "max_multiplier": 0.5, "pid": (1.0, 1.0, 0.0), "critic_warmup_steps": 0})
    outcome = p.train(s, notify=messages.append)
    assert outcome.multipliers == [0.5] and outcome.multipliers_at_clip == ["cost"]
    assert outcome.summary()["multipliers_at_clip"] == ["cost"]
    assert any(m.startswith("warning: the Lagrange multiplier of cost ended at its clip (0.5)") for m in messages)
    # A generous limit: the multiplier stays below the clip and nothing is said.
    quiet: list[str] = []
    calm = p.train(dataclasses.replace(s, cost_limits=1e6), notify=quiet.append)
    assert calm.multipliers_at_clip == [] and not any("warning" in m for m in quiet)
    assert p.train(dataclasses.replace(s, algo="bc", params={"batch_size": 16}), notify=quiet.append).multipliers is None
