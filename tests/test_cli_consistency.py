"""One flag per concept across the commands (issue 16): the dataset is the DATA argument, torch
runs with --threads and --device, cost limits are --cost-limit/-c, outputs --out/-o; results a
script reads come with --json; shell completion is on and `diam --help` stays light."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import typer.main
from typer.testing import CliRunner

from diam.cli.app import app
from diam.datasets import save_dataset
from tests.helpers import make_ball_dataset

# bench's flags belong to diam/cli/bench.py (its --data is TASK=PATH, its --out a folder).
SKIP = {"bench"}


def _commands():
    def walk(cmd, path):
        if hasattr(cmd, "commands"):
            for name, sub in cmd.commands.items():
                yield from walk(sub, [*path, name])
        else:
            yield " ".join(path), cmd

    return {name: cmd for name, cmd in walk(typer.main.get_command(app), []) if name.split()[0] not in SKIP}


COMMANDS = _commands()


def _options(cmd, hidden: bool = False) -> dict[str, list[str]]:
    return {p.name: [*p.opts, *p.secondary_opts] for p in cmd.params
            if p.param_type_name == "option" and bool(getattr(p, "hidden", False)) == hidden}


def _arguments(cmd) -> list[str]:
    return [p.name for p in cmd.params if p.param_type_name == "argument"]


def test_one_spelling_per_concept():
    for name, cmd in COMMANDS.items():
        opts = _options(cmd)
        flags = {flag for spelling in opts.values() for flag in spelling}
        assert not any("thread" in f for f in flags - {"--threads"}), name
        for long, short in (("--cost-limit", "-c"), ("--out", "-o")):
            if long in flags:
                assert any(long in s and short in s for s in opts.values()), f"{name}: {long} without {short}"
    # The dataset a command reads is its DATA argument; --data is a hidden alias that still works.
    for name in ("weigh", "train", "data info", "data plot", "data export-minari"):
        assert _arguments(COMMANDS[name])[0] == "data", name
        assert ["--data"] in _options(COMMANDS[name], hidden=True).values(), name
    assert ["--torch-threads"] in _options(COMMANDS["collect"], hidden=True).values()
    for name in ("collect", "train", "eval", "demo"):
        assert "--device" in {f for s in _options(COMMANDS[name]).values() for f in s}, name
    for name in ("tasks", "collect", "weigh", "train", "eval", "data info"):
        assert ["--json"] in _options(COMMANDS[name]).values(), name


def test_help_imports_no_torch_and_completion_works():
    code = "import sys; from diam.cli.app import app; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
    # Typer's own switch: --show-completion then takes the shell as its value instead of detecting
    # the parent process's (under `sh` or nohup detection finds no shell it supports).
    env = {**os.environ, "_TYPER_COMPLETE_TEST_DISABLE_SHELL_DETECTION": "1"}
    res = subprocess.run([sys.executable, "-m", "diam.cli", "--show-completion", "bash"], capture_output=True, text=True, env=env)
    assert res.returncode == 0 and "complete" in res.stdout, res.stderr
    assert "--install-completion" in CliRunner().invoke(app, ["--help"]).output


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("consistency") / "data.h5"
    save_dataset(path, make_ball_dataset(n_episodes=12))
    return path


def test_json_documents(data, tmp_path):
    tasks = json.loads(CliRunner().invoke(app, ["tasks", "--json"]).stdout)
    ball = next(t for t in tasks if t["task_id"] == "diam/BallCircle-v0")
    assert (ball["obs_dim"], ball["act_dim"], ball["cost_names"]) == (8, 2, ["cost"])
    res = CliRunner().invoke(app, ["weigh", str(data), "-c", "1000", "-o", str(tmp_path / "w.h5"), "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["weights_file"] == str(tmp_path / "w.h5") and summary["method"] == "diam"
    assert summary["report"]["ess"] > 0 and summary["report"]["status"] and len(summary["report"]["mean_costs"]) == 1
    # The old spelling still runs, and the same input given both ways must agree.
    res = CliRunner().invoke(app, ["weigh", "--data", str(data), "-m", "vanilla", "-o", str(tmp_path / "v.h5")])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(app, ["weigh", str(data), "--data", str(tmp_path / "v.h5"), "-o", str(tmp_path / "x.h5")])
    assert res.exit_code == 1 and "not both" in res.stderr


def test_data_plot_takes_one_threshold_set(data, tmp_path):
    res = CliRunner().invoke(app, ["data", "plot", str(data), "-c", "20", "-c", "30", "-o", str(tmp_path / "p.png")])
    assert res.exit_code == 1 and "one threshold set" in res.stderr and not (tmp_path / "p.png").exists()
    res = CliRunner().invoke(app, ["data", "plot", str(data), "-c", "20", "-o", str(tmp_path / "p.png")])
    assert res.exit_code == 0, res.output
    assert np.frombuffer((tmp_path / "p.png").read_bytes()[:8], np.uint8).tolist() == [137, 80, 78, 71, 13, 10, 26, 10]


@pytest.mark.parametrize("args, word", [
    (["train", "x.h5", "--algo", "bc", "--steps", "1e3"], "--steps"),
    (["eval", "x.zip", "--episodes", "2.5"], "--episodes"),
    (["weigh", "x.h5", "-c", "5"], "--out"),
    (["no-such-command"], "No such command"),
    (["data", "info", "x.h5", "--no-such-option"], "--no-such-option"),
])
def test_usage_errors_are_one_line_through_the_console_script(args, word):
    """Typer's own errors (types, missing options, unknown commands) print as every other user
    error does through `diam`: one `error:` line, exit 1, no box and no traceback."""
    import subprocess
    import sys

    code = "import sys; from diam.cli.app import main; sys.argv = ['diam', *sys.argv[1:]]; main()"
    res = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert res.returncode == 1 and len(lines) == 1 and lines[0].startswith("error: ") and word in lines[0], res.stderr
    assert res.stdout == ""


def test_bench_help_names_every_experiment():
    """The NAME argument's help is static (building it from EXPERIMENTS would import the bench at
    start-up), so a new experiment must be added to it by hand: this fails until it is."""
    from diam.bench.experiments import EXPERIMENTS

    bench = typer.main.get_command(app).commands["bench"]
    name_help = next(p for p in bench.params if p.name == "name").help
    assert all(name in name_help for name in EXPERIMENTS), name_help
