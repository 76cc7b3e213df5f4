"""Files a user is handed never run code (issue 14): model and agent zips load without unpickling,
and damaged or foreign models and weights are refused with one line."""

from __future__ import annotations

import base64
import json
import os
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from diam.algos.bc import BC
from diam.algos.bcq_lag import BCQLag
from diam.cli.app import app
from diam.datasets import Trajectories, dataset_fingerprint, load_weights, save_dataset
from diam.errors import DiamError
from tests.helpers import make_ball_dataset

SMALL = {"batch_size": 32, "policy_kwargs": {"net_arch": [16, 16]}}
BCQ_SMALL = {"batch_size": 32, "n_action_samples": 2,
             "policy_kwargs": {"net_arch": [16, 16], "critic_arch": [16, 16], "vae_arch": [16, 16]}}
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}


class _Touch:
    """A pickle payload: unpickling it creates ``path`` (as a hostile file would run os.system)."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _rewrite(src: Path, dst: Path, change) -> Path:
    """Copy a zip, letting ``change(entries)`` edit its entries (name -> bytes) on the way."""
    with zipfile.ZipFile(src) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    change(entries)
    with zipfile.ZipFile(dst, "w") as zf:
        for name, blob in entries.items():
            zf.writestr(name, blob)
    return dst


def _plant(src: Path, dst: Path, marker: Path) -> Path:
    """Add a pickled field to SB3's ``data`` and swap the observation space's pickle for the payload."""
    blob = base64.b64encode(pickle.dumps(_Touch(marker))).decode()

    def change(entries):
        data = json.loads(entries["data"])
        data["planted"] = {":type:": "<class 'object'>", ":serialized:": blob}
        data["observation_space"][":serialized:"] = blob
        entries["data"] = json.dumps(data).encode()

    return _rewrite(src, dst, change)


def _edit_meta(src: Path, dst: Path, edit) -> Path:
    def change(entries):
        meta = json.loads(entries["diam.json"])
        edit(meta["attributes"])
        entries["diam.json"] = json.dumps(meta).encode()

    return _rewrite(src, dst, change)


def _run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def _one_error_line(output: str) -> str:
    lines = [line for line in output.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in output, output
    return errors[0]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("safe")
    ds = make_ball_dataset(n_episodes=6)
    save_dataset(d / "data.h5", ds)
    bc = BC("MlpPolicy", dataset=str(d / "data.h5"), seed=0, **SMALL)
    bc.learn(2)
    bc.algo_name = "bc"
    bc.save(d / "bc.zip")
    bcq = BCQLag("MlpPolicy", dataset=ds, seed=0, **BCQ_SMALL)
    bcq.learn(2)
    bcq.save(d / "bcq.zip")
    return d


def test_the_planted_payload_runs_under_sb3s_own_loader(files, tmp_path):
    """The control: the crafted file really runs code when SB3 unpickles it."""
    from stable_baselines3.common.save_util import load_from_zip_file

    marker = tmp_path / "ran"
    crafted = _plant(files / "bc.zip", tmp_path / "bc.zip", marker)
    load_from_zip_file(crafted, device="cpu")
    assert marker.exists()


@pytest.mark.parametrize("cls, name", [(BC, "bc.zip"), (BCQLag, "bcq.zip")])
def test_learner_load_ignores_planted_pickles(files, tmp_path, cls, name):
    marker = tmp_path / "ran"
    crafted = _plant(files / name, tmp_path / name, marker)
    loaded, original = cls.load(crafted), cls.load(files / name)
    assert not marker.exists()
    obs = make_ball_dataset(n_episodes=2).observations[:20]
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], original.predict(obs, deterministic=True)[0])
    assert loaded.observation_space == original.observation_space and not hasattr(loaded, "planted")


def test_eval_cli_ignores_planted_pickles(files, tmp_path):
    marker = tmp_path / "ran"
    crafted = _plant(files / "bc.zip", tmp_path / "bc.zip", marker)
    res = _run("eval", crafted, "--episodes", 1, "--out", tmp_path / "r.json")
    assert res.exit_code == 0, res.output
    assert not marker.exists()


def test_eval_refuses_a_plain_sb3_zip_without_running_it(tmp_path):
    from stable_baselines3 import PPO

    from diam.wrappers import make_env

    PPO("MlpPolicy", make_env("diam/BallCircle-v0"), n_steps=64, batch_size=32, device="cpu").save(tmp_path / "ppo.zip")
    marker = tmp_path / "ran"
    crafted = _plant(tmp_path / "ppo.zip", tmp_path / "crafted.zip", marker)
    res = _run("eval", crafted, "--episodes", 1, "--out", tmp_path / "r.json")
    assert res.exit_code == 1 and "is not a diam model file" in _one_error_line(res.output)
    assert "retrain" in res.output and not marker.exists()


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda a: a.update(policy_class={"__diam__": "class", "name": "subprocess:Popen"}), "may name"),
        (lambda a: a.update(policy_class={"__diam__": "class", "name": "os:system"}), "may name"),
        (lambda a: a.update(policy_class={"__diam__": "class", "name": "torch.fx.graph_module:GraphModule"}), "may name"),
        (lambda a: a.update(lagrangian={"__diam__": "object", "class": "subprocess:Popen", "state": {}}), "may hold"),
        (lambda a: a.update(_setup_model={"__diam__": "class", "name": "torch.nn.modules.linear:Linear"}), "replace a method"),
        (lambda a: a["lagrangian"]["state"].update(update=1), "replace its method"),
        (lambda a: a.update(cost_limits={"__diam__": "ndarray", "dtype": "|O", "shape": [1], "data": [1]}), "not numeric"),
        (lambda a: a.pop("observation_space"), "no observation/action space"),
        (lambda a: a.update(cost_limits={"__diam__": "ndarray", "dtype": "<f8", "shape": [1], "data": [-20.0]}), "cost limit"),
        (lambda a: a.update(cost_limits={"__diam__": "ndarray", "dtype": "<f8", "shape": [1], "data": [0.0]}), "cost limit"),
        (lambda a: a["policy_kwargs"].update(no_such_arg=1), "does not build"),
    ],
)
def test_damaged_metadata_is_one_line(files, tmp_path, edit, message):
    bad = _edit_meta(files / "bcq.zip", tmp_path / "bad.zip", edit)
    with pytest.raises(DiamError, match=message) as exc:
        BCQLag.load(bad)
    assert "\n" not in str(exc.value)


def test_classes_in_policy_kwargs_round_trip(tmp_path):
    import torch as th

    model = BC("MlpPolicy", dataset=make_ball_dataset(n_episodes=2), seed=0,
               policy_kwargs={"net_arch": [8], "optimizer_class": th.optim.SGD, "optimizer_kwargs": {"momentum": 0.9}})
    model.save(tmp_path / "sgd.zip")
    loaded = BC.load(tmp_path / "sgd.zip")
    assert isinstance(loaded.policy.optimizer, th.optim.SGD) and loaded.policy_kwargs["optimizer_kwargs"] == {"momentum": 0.9}


def test_foreign_learner_and_non_json_metadata_refused(files, tmp_path):
    with pytest.raises(DiamError, match="holds a bcq-lag model"):
        BC.load(files / "bcq.zip")

    def garbage(entries):
        entries["diam.json"] = b"{not json"

    with pytest.raises(DiamError, match="cannot read"):
        BC.load(_rewrite(files / "bc.zip", tmp_path / "g.zip", garbage))

    def unknown(entries):
        meta = json.loads(entries["diam.json"])
        meta["learner"] = "dqn"
        entries["diam.json"] = json.dumps(meta).encode()

    res = _run("eval", _rewrite(files / "bc.zip", tmp_path / "dqn.zip", unknown), "--out", tmp_path / "r.json")
    assert res.exit_code == 1 and "holds a 'dqn' model" in _one_error_line(res.output)


def test_truncated_or_mismatched_weights_are_one_line(files, tmp_path):
    def truncate(entries):
        entries["policy.pth"] = entries["policy.pth"][: len(entries["policy.pth"]) // 2]

    bad = _rewrite(files / "bc.zip", tmp_path / "trunc.zip", truncate)
    res = _run("eval", bad, "--episodes", 1, "--out", tmp_path / "r.json")
    assert res.exit_code == 1 and "policy.pth is truncated or corrupt" in _one_error_line(res.output)

    wide = BC("MlpPolicy", dataset=make_ball_dataset(n_episodes=2), seed=0, policy_kwargs={"net_arch": [8]})
    wide.save(tmp_path / "wide.zip")
    with zipfile.ZipFile(tmp_path / "wide.zip") as zf:
        other_policy = zf.read("policy.pth")
    swapped = _rewrite(files / "bc.zip", tmp_path / "swap.zip", lambda e: e.update({"policy.pth": other_policy}))
    with pytest.raises(DiamError, match="do not fit a BC") as exc:
        BC.load(swapped)
    assert "\n" not in str(exc.value)


def test_eval_of_a_model_recorded_for_another_observation_shape(files, tmp_path):
    moved = _edit_meta(files / "bc.zip", tmp_path / "drone.zip", lambda a: a.update(env_id="diam/DroneCircle-v0"))
    res = _run("eval", moved, "--episodes", 1, "--out", tmp_path / "r.json")
    assert res.exit_code == 1
    assert "takes observations of shape (8,), task diam/DroneCircle-v0 has" in _one_error_line(res.output)


def test_model_records_the_dataset_path_as_given_and_its_fingerprint(files, monkeypatch):
    monkeypatch.chdir(files)
    model = BC("MlpPolicy", dataset="data.h5", seed=0, **SMALL)
    assert model.dataset_path == "data.h5"
    loaded = BC.load(files / "bc.zip")
    from diam.datasets import load_dataset

    assert loaded.dataset_fingerprint == dataset_fingerprint(load_dataset("data.h5")) == model.dataset_fingerprint
    assert loaded.dataset_reward_range == model.dataset_reward_range


def test_weights_files_from_elsewhere(files, tmp_path, capsys):
    from diam.datasets import load_dataset

    ds = load_dataset(files / "data.h5")
    n = Trajectories.from_dataset(ds).n
    with h5py.File(tmp_path / "s.h5", "w") as f:
        f["weights"] = np.array([b"1.0"] * n)
        f.attrs["dataset_fingerprint"] = dataset_fingerprint(ds)
    with pytest.raises(DiamError, match="must be a numeric array, got dtype"):
        load_weights(tmp_path / "s.h5", ds)

    np.save(tmp_path / "w.npy", np.ones(n))
    weights, _ = load_weights(tmp_path / "w.npy", ds)
    assert weights.shape == (n,)
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("warning:") and "no dataset fingerprint" in err[0] and ".h5" in err[0]

    # An .h5 whose fingerprint attribute was deleted warns as .npy does; weights near the float
    # limit neither overflow nor "sum to 0".
    with h5py.File(tmp_path / "nofp.h5", "w") as f:
        f["weights"] = np.full(n, 1e308)
    weights, _ = load_weights(tmp_path / "nofp.h5", ds)
    np.testing.assert_allclose(weights, 1.0 / n)
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("warning:") and "dataset_fingerprint attribute gone" in err[0]

    marker = tmp_path / "ran"
    np.save(tmp_path / "p.npy", np.array([_Touch(marker)] * n, dtype=object), allow_pickle=True)
    with pytest.raises(DiamError, match="cannot read weights"):
        load_weights(tmp_path / "p.npy", ds)
    assert not marker.exists() and capsys.readouterr().err == ""

    np.save(tmp_path / "u.npy", np.array(["1"] * n))
    with pytest.raises(DiamError, match="must be numbers"):
        load_weights(tmp_path / "u.npy", ds)


def _collect(out: Path, steps: int, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "diam.cli", "collect", "BallCircle", "--cost-limit", "20", "--steps", str(steps),
           "--out", str(out), "--no-progress", "--rollout-steps", "512", *extra]
    return subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=300)


def test_collect_resume_with_a_crafted_agent_runs_nothing(tmp_path):
    out = tmp_path / "d.h5"
    first = _collect(out, 1024)
    assert first.returncode == 0, first.stderr
    agent = tmp_path / "d.agent.zip"
    assert agent.exists()
    marker = tmp_path / "ran"
    _plant(agent, agent, marker)
    res = _collect(out, 2048, "--resume")
    assert not marker.exists()
    assert res.returncode == 0 or (res.returncode == 1 and _one_error_line(res.stderr)), res.stderr

    def truncate(entries):
        entries["policy.pth"] = entries["policy.pth"][:100]

    _rewrite(agent, agent, truncate)
    res = _collect(out, 4096, "--resume")  # (more than the 2048 steps so far, so there is something to resume)
    assert res.returncode == 1 and "policy.pth is truncated or corrupt" in _one_error_line(res.stderr)


def test_a_zip_bomb_and_oversized_layers_are_refused_before_any_allocation(files, tmp_path):
    """Bounded resources: an entry declaring far more bytes than its file can hold as tensors is
    refused before it is read, and layer sizes in diam.json the tensors cannot hold before any
    network is built (``net_arch=[40000, 40000]`` would allocate 6 GB)."""
    import resource

    with zipfile.ZipFile(files / "bc.zip") as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    bomb = tmp_path / "bomb.zip"
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, blob in entries.items():
            zf.writestr(name, blob)
        zf.writestr("extra.pth", bytes(200 * 2**20))  # 200 MiB of zeros, about 200 KB deflated
    assert bomb.stat().st_size < 2**20
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(DiamError, match="MiB unpacked") as exc:
        BC.load(bomb)
    assert "\n" not in str(exc.value)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak < 100 * 1024  # KiB: the entry was never read

    wide = _edit_meta(files / "bc.zip", tmp_path / "wide.zip", lambda a: a["policy_kwargs"].update(net_arch=[40000, 40000]))
    res = _run("eval", wide, "--episodes", 1, "--out", tmp_path / "r.json")
    assert res.exit_code == 1 and "layer sizes [40000, 40000] need" in _one_error_line(res.output)
    assert not (tmp_path / "r.json").exists()
    for name in ("bc.zip", "bcq.zip"):  # the real models pass both checks
        assert (BC if name == "bc.zip" else BCQLag).load(files / name) is not None
