"""`diam collect` writes the SB3 logger's CSV and TensorBoard files beside the dataset (as `diam
train` does), never a tempdir/SB3-<time> folder, and `diam plot` draws that log."""

from __future__ import annotations

import json
import tempfile

from typer.testing import CliRunner

from diam.cli.app import app
from diam.evaluation.curves import read_progress

PNG = b"\x89PNG\r\n\x1a\n"


def test_collect_logs_beside_the_data_and_plot_draws_them(tmp_path, monkeypatch):
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where SB3's default logger would go
    out = tmp_path / "ball.h5"
    res = CliRunner().invoke(app, ["collect", "BallCircle", "--steps", "2048", "-c", "20", "-o", str(out),
                                   "--no-progress", "--threads", "1", "--device", "cpu"])
    assert res.exit_code == 0, res.output
    logs = tmp_path / "ball_logs"
    assert list(logs.glob("events.out.tfevents.*"))
    columns = read_progress(logs)
    for key in ("rollout/ep_rew_mean", "rollout/ep_cost_mean_cost", "lagrangian/multiplier/cost",
                "lagrangian/cost_estimate/cost"):
        assert [s for s, _ in columns[key]] == [2048], key
    assert not list(scratch.glob("SB3-*")), "SB3 made a folder in the temp dir"
    # The dataset file stands for its log, as a model.zip does for a training log.
    res = CliRunner().invoke(app, ["plot", str(out), "-c", "20", "-o", str(tmp_path / "curves.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "curves.png").read_bytes()[:8] == PNG


def test_collect_log_dir_option(tmp_path):
    out = tmp_path / "d.h5"
    res = CliRunner().invoke(app, ["collect", "BallCircle", "--steps", "64", "--rollout-steps", "64", "--cost-limit",
                                   "20", "--out", str(out), "--no-progress", "--torch-threads", "1",
                                   "--log-dir", str(tmp_path / "mine"), "--json"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "mine" / "progress.csv").is_file() and not (tmp_path / "d_logs").exists()
    summary = json.loads(res.stdout)
    assert summary["env_steps"] == 64 and summary["out"] == str(out) and summary["log_dir"] == str(tmp_path / "mine")
