"""`diam train` and `diam eval` end to end on a tiny real dataset file (BallCircle sizes)."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from diam.cli.app import app
from diam.datasets import Trajectories, save_dataset, save_weights
from tests.helpers import make_random_dataset

SMALL = ["--param", "batch_size=32", "--param", "policy_kwargs.net_arch=[32,32]"]
BCQ_SMALL = SMALL + ["--param", "policy_kwargs.critic_arch=[32,32]", "--param", "policy_kwargs.vae_arch=[32,32]",
                     "--param", "n_action_samples=4"]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    ds = make_random_dataset(n_episodes=20, obs_dim=8, act_dim=2)
    ds.attrs["env_id"] = "diam/BallCircle-v0"
    save_dataset(d / "data.h5", ds)
    other = make_random_dataset(n_episodes=20, obs_dim=8, act_dim=2, seed=3)
    save_weights(d / "other_w.h5", np.ones(Trajectories.from_dataset(other).n), other, {"method": "vanilla"})
    save_weights(d / "w.h5", np.ones(Trajectories.from_dataset(ds).n), ds, {"method": "vanilla"})
    return d


def _run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_train_checkpoints_eval_log_then_eval_aggregates(files):
    out = files / "bcq.zip"
    res = _run("train", "--algo", "bcq-lag", "--data", files / "data.h5", "--weights", files / "w.h5", "--steps", 4,
               "--eval-freq", 2, "--eval-episodes", 1, "--checkpoint-freq", 2, "--out", out, *BCQ_SMALL)
    assert res.exit_code == 0, res.output
    assert out.exists()
    assert sorted(p.name for p in (files / "bcq_checkpoints").iterdir()) == ["bcq_2_steps.zip", "bcq_4_steps.zip"]
    header = (files / "bcq_logs" / "progress.csv").read_text().splitlines()[0]
    assert "eval/normalized_cost/cost" in header and "lagrangian/multiplier/cost" in header
    assert "lagrangian/cost_estimate/cost" in header
    assert list((files / "bcq_logs").glob("events.out.tfevents.*"))
    # Periodic evaluations on: the multiplier / estimate / measured cost picture lies beside the logs.
    assert (files / "bcq_logs" / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and "curves.png" in res.output
    # No overwrite without --force.
    again = _run("train", "--algo", "bcq-lag", "--data", files / "data.h5", "--steps", 1, "--out", out)
    assert again.exit_code == 1 and "already exists" in again.output
    # A second model of the same learner aggregates with the first (mean ± std over models).
    res = _run("train", "--algo", "bc-safe", "--data", files / "data.h5", "--steps", 2, "--out", files / "bcs.zip",
               "--eval-freq", -1, "--checkpoint-freq", -1, "--cost-limit", 5, *SMALL)
    assert res.exit_code == 0, res.output
    assert not (files / "bcs_logs" / "curves.png").exists()  # no evaluations, nothing to draw
    res = _run("eval", out, files / "bcq_checkpoints" / "bcq_2_steps.zip", files / "bcs.zip", "--episodes", 1,
               "--seeds", 0, 1, "--out", files / "r.json", "--markdown", files / "t.md")
    assert res.exit_code == 0, res.output
    assert "DSRL reference reward range" in res.output
    payload = json.loads((files / "r.json").read_text())
    assert len(payload["results"]) == 6 and payload["seeds"] == [0, 1]
    labels = {a["label"]: a for a in payload["aggregates"]}
    assert set(labels) == {"BCQ-Lag", "BC-Safe"}
    assert labels["BCQ-Lag"]["n_runs"] == 2 and labels["BC-Safe"]["n_runs"] == 2
    bcs = [r for r in payload["results"] if r["label"] == "BC-Safe"][0]
    assert bcs["normalization"]["cost_limits"] == [5.0]
    table = (files / "t.md").read_text()
    assert "| BCQ-Lag | reward |" in table and "| BC-Safe | cost |" in table


@pytest.mark.parametrize(
    "args, message",
    [
        (["--algo", "bcq-lag", "--data", "missing.h5"], "does not exist"),
        (["--algo", "nope", "--data", "{d}/data.h5"], "unknown algorithm 'nope'"),
        (["--algo", "bcq-lag", "--data", "{d}/data.h5", "--weights", "{d}/other_w.h5"], "another dataset"),
        (["--algo", "bcq-lag", "--data", "{d}/data.h5", "--cost-limit", "0"], "must be a finite number > 0"),
        (["--algo", "bcq-lag", "--data", "{d}/data.h5", "--cost-limit", "20,5"], "2 cost limits for 1 constraints"),
        (["--algo", "bcq-lag", "--data", "{d}/data.h5", "--param", "bogus=1"], "unknown parameter 'bogus'"),
        (["--algo", "bc-safe", "--data", "{d}/data.h5", "--weights", "{d}/w.h5"], "drop --weights"),
    ],
)
def test_train_bad_input_is_one_line(files, args, message):
    res = _run("train", *[a.format(d=files) for a in args], "--steps", 1, "--out", files / "never.zip")
    assert res.exit_code == 1
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], res.output
    assert not (files / "never.zip").exists()


def test_eval_bad_input(files):
    res = _run("eval", files / "nothing.zip")
    assert res.exit_code == 1 and "does not exist" in res.output
    (files / "junk.zip").write_text("not a zip")
    res = _run("eval", files / "junk.zip", "--out", files / "junk.json")
    assert res.exit_code == 1 and res.output.startswith("error:") and len(res.output.strip().splitlines()) == 1


def test_eval_sets_cdt_targets_and_refuses_them_for_other_learners(files):
    cdt = files / "cdt.zip"
    res = _run("train", "--algo", "cdt", "--data", files / "data.h5", "--steps", 2, "--out", cdt,
               "--eval-freq", -1, "--checkpoint-freq", -1, "--param", "batch_size=4", "--param", "policy_kwargs.embed_dim=16")
    assert res.exit_code == 0, res.output
    res = _run("eval", cdt, "--episodes", 1, "--target-return", 123.0, "--target-cost", 4, "--out", files / "cdt.json")
    assert res.exit_code == 0, res.output
    # The targets reach the model: a wrong count is refused by CDT.set_targets.
    res = _run("eval", cdt, "--episodes", 1, "--target-cost", "4,5", "--out", files / "z.json")
    assert res.exit_code == 1 and "2 cost targets for 1 constraints" in res.output
    res = _run("eval", files / "bcs.zip", "--episodes", 1, "--target-return", 5, "--out", files / "x.json")
    assert res.exit_code == 1 and "(CDT) only" in res.output
    res = _run("eval", cdt, "--episodes", 1, "--target-cost", "abc", "--out", files / "y.json")
    assert res.exit_code == 1 and "'abc' is not a number" in res.output


DSRL_KEYS = ("observations", "next_observations", "actions", "rewards", "costs", "terminals", "timeouts")


@pytest.fixture(scope="module")
def dsrl_file(tmp_path_factory):
    """A file in DSRL's layout: the seven keys, 1-D costs, no attributes (so no task)."""
    import h5py

    d = tmp_path_factory.mktemp("dsrl")
    ds = make_random_dataset(n_episodes=12, obs_dim=8, act_dim=2)
    with h5py.File(d / "BallCircle.hdf5", "w") as f:
        for key in DSRL_KEYS:
            value = getattr(ds, key)
            f[key] = value[:, 0] if key == "costs" else value
        assert not dict(f.attrs)
    return d / "BallCircle.hdf5"


def test_train_task_on_a_dsrl_file_is_recorded_so_eval_needs_nothing(dsrl_file, tmp_path):
    model = tmp_path / "m.zip"
    res = _run("train", dsrl_file, "--algo", "bc", "--task", "BallCircle", "--steps", 2, "--eval-freq", -1,
               "--checkpoint-freq", -1, "--out", model, "--json", *SMALL)
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["task"] == "diam/BallCircle-v0" and summary["model"] == str(model) and summary["steps"] == 2
    import torch

    assert summary["device"] == ("cuda:0" if torch.cuda.is_available() else "cpu")  # what --device auto chose
    res = _run("eval", model, "--episodes", 1, "--out", tmp_path / "r.json", "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["results"][0]["task"] == "diam/BallCircle-v0"
    assert json.loads((tmp_path / "r.json").read_text())["results"][0]["task"] == "diam/BallCircle-v0"


def test_eval_task_provides_the_task_a_model_lacks_and_refuses_other_sizes(dsrl_file, tmp_path):
    model = tmp_path / "bare.zip"
    res = _run("train", dsrl_file, "--algo", "bc", "--steps", 2, "--eval-freq", -1, "--checkpoint-freq", -1,
               "--out", model, *SMALL)
    assert res.exit_code == 0, res.output
    res = _run("eval", model, "--episodes", 1, "--out", tmp_path / "r.json")
    assert res.exit_code == 1 and "pass --task" in res.stderr
    res = _run("eval", model, "--episodes", 1, "--task", "diam/BallCircle-v0", "--device", "cpu",
               "--out", tmp_path / "r.json")
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "r.json").read_text())["results"][0]["normalization"]["source"] == "dsrl"
    res = _run("eval", model, "--episodes", 1, "--task", "DroneCircle", "--out", tmp_path / "d.json")
    assert res.exit_code == 1 and "obs 18 / act 4" in res.stderr and not (tmp_path / "d.json").exists()


def test_train_task_must_fit_the_data_and_agree_with_the_file(dsrl_file, files, tmp_path):
    res = _run("train", dsrl_file, "--algo", "bc", "--task", "BallRun", "--steps", 1, "--out", tmp_path / "x.zip")
    assert res.exit_code == 1 and "obs 7 / act 2" in res.stderr
    res = _run("train", files / "data.h5", "--algo", "bc", "--task", "CarCircle", "--steps", 1, "--out", tmp_path / "y.zip")
    assert res.exit_code == 1 and "records task diam/BallCircle-v0" in res.stderr
    assert not list(tmp_path.iterdir())


def test_train_takes_a_linear_learning_rate_decay_and_logs_the_rate(files):
    out = files / "lin.zip"
    res = _run("train", "--algo", "bc", "--data", files / "data.h5", "--steps", 4, "--eval-freq", -1,
               "--checkpoint-freq", -1, "--log-interval", 2, "--out", out, "--param", "learning_rate=lin_1e-3", *SMALL)
    assert res.exit_code == 0, res.output
    rows = (files / "lin_logs" / "progress.csv").read_text().splitlines()
    column = rows[0].split(",").index("train/learning_rate")
    # The rate of each interval's last step: steps 2 and 4 of 4 run at progress remaining 0.75 and 0.25.
    assert [float(r.split(",")[column]) for r in rows[1:]] == pytest.approx([7.5e-4, 2.5e-4])
    from diam.algos import BC

    assert BC.load(out).train_info["params"]["learning_rate"] == "lin_1e-3"


def test_eval_json_twice_writes_nothing_unasked_and_video_records_each_model(tmp_path):
    """`--json` alone prints the document and writes no file, so the same command runs twice;
    `--video DIR` records real MP4s of the model's episodes (rgb_array frames, headless). BallRun:
    the shortest Bullet episodes (100 steps), as a frame takes about 0.25 s to render."""
    ds = make_random_dataset(n_episodes=10, obs_dim=7, act_dim=2)
    ds.attrs["env_id"] = "diam/BallRun-v0"
    data = save_dataset(tmp_path / "run.h5", ds)
    model = tmp_path / "m.zip"
    res = _run("train", data, "--algo", "bc", "--steps", 2, "--eval-freq", -1,
               "--checkpoint-freq", -1, "--out", model, *SMALL)
    assert res.exit_code == 0, res.output
    before = sorted(p.name for p in tmp_path.iterdir())
    for _ in range(2):
        res = _run("eval", model, "--episodes", 1, "--json")
        assert res.exit_code == 0, res.output
        assert json.loads(res.stdout)["out"] is None and json.loads(res.stdout)["videos"] == []
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    videos = tmp_path / "videos"
    res = _run("eval", model, "--episodes", 1, "--out", tmp_path / "r.json", "--video", videos)
    assert res.exit_code == 0, res.output
    assert "[green]" not in res.output and "[red]" not in res.output  # styled cells, not markup printed as text
    mp4 = sorted(videos.glob("*.mp4"))
    assert [p.name for p in mp4] == ["m-episode-0.mp4"]
    assert all(p.stat().st_size > 5_000 and p.read_bytes()[4:8] == b"ftyp" for p in mp4)  # MP4 files, not stubs
    again = _run("eval", model, "--episodes", 1, "--out", tmp_path / "r2.json", "--video", videos)
    assert again.exit_code == 1 and "already holds videos" in again.output and not (tmp_path / "r2.json").exists()


def test_a_diverged_run_saves_no_model(files, tmp_path):
    out = tmp_path / "nan.zip"
    res = _run("train", files / "data.h5", "--algo", "bc", "--param", "learning_rate=1e30", "--steps", 30,
               "--eval-freq", -1, "--checkpoint-freq", -1, "--out", out, *SMALL)
    assert res.exit_code == 1 and "training diverged" in res.output and not out.exists()
