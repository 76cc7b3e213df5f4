"""The README's first command, at tiny sizes: collect -> weigh -> train -> eval through the real CLI."""

import json

from typer.testing import CliRunner

from diam.cli.app import app


def test_demo_runs_the_whole_pipeline(tmp_path):
    out = tmp_path / "demo"
    # --steps counts the whole collection: three 2048-step updates, one per schedule stage.
    args = ["demo", "--out", str(out), "--steps", "6144", "--train-steps", "30", "--episodes", "1"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    for name in ("data.h5", "weights.h5", "weights.png", "model.zip", "results.json"):
        assert (out / name).stat().st_size > 0, name
    results = json.loads((out / "results.json").read_text())
    assert "BallCircle" in json.dumps(results)
    # BCQ-Lag's multiplier and the cost it read, beside the measured cost
    assert "cost: the multiplier ended at " in result.output and "the evaluation measured" in result.output
    # A second run refuses to overwrite the outputs without --force.
    again = CliRunner().invoke(app, args)
    assert again.exit_code == 1
    assert "already exists" in again.output
    assert again.output.count("error:") == 1
