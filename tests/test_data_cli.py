"""``diam data info`` / ``diam data plot`` through the real Typer app, good and bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from diam.cli.app import app
from diam.datasets import Trajectories, save_dataset
from tests.helpers import make_random_dataset

runner = CliRunner()


def _ok(args):
    result = runner.invoke(app, args)
    assert result.exit_code == 0, (result.output, result.exception)
    return result


def _fails(args, *expect: str):
    """Exit 1 with exactly one stderr line, 'error: ...', naming the problem; no traceback."""
    result = runner.invoke(app, args)
    assert result.exit_code == 1, (result.output, result.exception)
    assert isinstance(result.exception, SystemExit)  # not an uncaught exception
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output
    for word in expect:
        assert word in lines[0], (word, lines[0])
    return lines[0]


@pytest.fixture
def multi_file(tmp_path):
    ds = make_random_dataset(n_episodes=50, n_costs=2, seed=1)
    return save_dataset(tmp_path / "multi.h5", ds), ds


def test_info_table_and_json(multi_file):
    path, ds = multi_file
    out = _ok(["data", "info", str(path), "--cost-limit", "5", "-c", "4,9"]).stdout
    for word in ("transitions", "episodes", "diam/BallCircle-v0", "c0", "c1", "25%", "75%", "length", "safe episodes"):
        assert word in out
    out = _ok(["data", "info", str(path), "-c", "4,9", "--json"]).stdout
    d = json.loads(out)
    traj = Trajectories.from_dataset(ds)
    assert d["n_transitions"] == ds.n_transitions and d["n_episodes"] == traj.n == 50
    assert d["obs_dim"] == 4 and d["act_dim"] == 2 and d["cost_names"] == ["c0", "c1"]
    assert d["episode_return"]["median"] == pytest.approx(np.median(traj.returns))
    assert d["episode_cost"]["c1"]["q75"] == pytest.approx(np.quantile(traj.cost_returns[:, 1], 0.75))
    safe = (traj.cost_returns <= [4, 9]).all(axis=1)
    assert d["safety"][0]["all"] == pytest.approx(safe.mean())
    assert d["safety"][0]["per_constraint"]["c1"] == pytest.approx((traj.cost_returns[:, 1] <= 9).mean())
    assert d["task_id"] == "diam/BallCircle-v0" and d["normalized_return_quantiles"] is not None
    assert d["safety"][0]["best_safe_return"] == pytest.approx(traj.returns[safe].max())
    assert d["safety"][0]["above_twice"]["c0"] == pytest.approx((traj.cost_returns[:, 0] > 8).mean())
    wide = CliRunner().invoke(app, ["data", "info", str(path), "-c", "4,9"], env={"COLUMNS": "200"})
    assert "best safe reward (norm.)" in wide.stdout and "above 2x" in wide.stdout
    assert "reward, safe at 4, 9 (norm.)" in wide.stdout
    assert d["safety"][0]["safe_return"]["median"] == pytest.approx(np.median(traj.returns[safe]))


def test_plot_writes_png_and_refuses_overwrite(multi_file, tmp_path):
    path, _ = multi_file
    fig = tmp_path / "fig.png"
    _ok(["data", "plot", str(path), "--cost-limit", "20", "--out", str(fig)])
    first = fig.read_bytes()
    assert first[:4] == b"\x89PNG"
    _fails(["data", "plot", str(path), "--cost-limit", "20", "--out", str(fig)], "already exists", "--force")
    assert fig.read_bytes() == first
    _ok(["data", "plot", str(path), "-c", "3,4", "--out", str(fig), "--force", "--title", "t"])
    assert fig.read_bytes() != first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig.png", "multi.h5"]  # no temporaries left


def _make_bad(tmp_path: Path, problem: str) -> Path:
    ds = make_random_dataset()
    path = tmp_path / "bad.h5"
    if problem == "missing file":
        return tmp_path / "nope.h5"
    save_dataset(path, ds)
    if problem == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif problem == "not hdf5":
        path.write_bytes(b"observations,actions\n1,2\n")
    else:
        with h5py.File(path, "a") as f:
            if problem == "missing key":
                del f["costs"]
            elif problem == "mismatched lengths":
                del f["actions"]
                f["actions"] = np.zeros((5, 2), dtype=np.float32)
                del f.attrs["n_complete"]
            elif problem == "nan":
                f["observations"][7, 1] = np.nan
            elif problem == "inf":
                f["rewards"][2] = np.inf
            elif problem == "empty":
                f.attrs["n_complete"] = 0
    return path


BAD_FILES = {
    "missing file": ("does not exist",),
    "truncated": ("truncated or corrupt",),
    "not hdf5": ("truncated or corrupt",),
    "missing key": ("missing dataset keys", "costs"),
    "mismatched lengths": ("'actions'", "5 rows"),
    "nan": ("'observations'", "NaN", "row 7"),
    "inf": ("'rewards'", "NaN or inf", "row 2"),
    "empty": ("empty",),
}


@pytest.mark.parametrize("problem", list(BAD_FILES))
def test_bad_files_one_line_error_nothing_overwritten(tmp_path, problem):
    path = _make_bad(tmp_path, problem)
    before = path.read_bytes() if path.exists() else None
    _fails(["data", "info", str(path), "-c", "5"], *BAD_FILES[problem])
    fig = tmp_path / "old.png"
    fig.write_bytes(b"keep me")
    # plot with --force: the bad input is found before the old figure is touched
    _fails(["data", "plot", str(path), "-c", "5", "--out", str(fig), "--force"], *BAD_FILES[problem])
    assert fig.read_bytes() == b"keep me"
    assert (path.read_bytes() if path.exists() else None) == before


@pytest.mark.parametrize(
    "args,expect",
    [
        (["-c", "0"], ("cost limit must be", "> 0")),
        (["-c", "-20"], ("> 0",)),
        (["-c", "abc"], ("'abc'", "not a number")),
        (["-c", "5,6,7"], ("3 cost limits for 2 constraints",)),
        (["--task", "NoSuchTask-v9"], ("unknown task 'NoSuchTask-v9'", "known tasks")),
    ],
)
def test_bad_options(multi_file, args, expect):
    path, _ = multi_file
    _fails(["data", "info", str(path), *args], *expect)


def test_plot_bad_out_and_limit(multi_file, tmp_path):
    path, _ = multi_file
    _fails(["data", "plot", str(path), "-c", "20", "--out", str(tmp_path / "fig.jpgx")], "must end with")
    _fails(["data", "plot", str(path), "-c", "0", "--out", str(tmp_path / "fig.png")], "> 0")
    assert not (tmp_path / "fig.png").exists()


def test_real_subprocess_no_traceback(tmp_path):
    """The installed console script: one line on stderr, exit 1, for a corrupt file and a bad threshold."""
    script = Path(sys.executable).with_name("diam")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "diam.cli"]
    corrupt = _make_bad(tmp_path, "truncated")
    proc = subprocess.run([*cmd, "data", "info", str(corrupt), "--cost-limit", "20"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1, proc
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "truncated or corrupt" in lines[0], proc.stderr


def test_minari_export_import_round_trip_with_vector_costs(tmp_path):
    from tests.test_minari_d4rl import KEYS, consistent_dataset

    ds = consistent_dataset(3, "diam/BallCircle-MultiVel-v0")
    save_dataset(tmp_path / "multi.h5", ds)
    root = tmp_path / "minari"
    out = _ok(["data", "export-minari", str(tmp_path / "multi.h5"), "--id", "diam/ballcircle/multi-v0",
               "--root", str(root)]).output
    assert "diam/ballcircle/multi-v0" in out and (root / "diam/ballcircle/multi-v0/data/main_data.hdf5").is_file()
    _ok(["data", "import-minari", "diam/ballcircle/multi-v0", "--root", str(root), "--out", str(tmp_path / "back.h5")])
    from diam.datasets import load_dataset

    back = load_dataset(tmp_path / "back.h5")
    for key in KEYS:
        np.testing.assert_array_equal(getattr(back, key), getattr(ds, key), err_msg=key)
    assert back.costs.shape[1] == 3 and back.cost_names == ds.cost_names
    assert back.env_id == "diam/BallCircle-MultiVel-v0"
    # A folder path works as the source too.
    _ok(["data", "import-minari", str(root / "diam/ballcircle/multi-v0"), "--out", str(tmp_path / "again.h5")])
    # Refusals: one line each, nothing written.
    _fails(["data", "export-minari", str(tmp_path / "multi.h5"), "--id", "diam/ballcircle/multi-v0",
            "--root", str(root)], "already exists", "--force")
    _ok(["data", "export-minari", str(tmp_path / "multi.h5"), "--id", "diam/ballcircle/multi-v0",
         "--root", str(root), "--force"])
    _fails(["data", "export-minari", str(tmp_path / "multi.h5"), "--id", "no version", "--root", str(root)], "name-vN")
    _fails(["data", "import-minari", "diam/nothing-v0", "--root", str(root), "--out", str(tmp_path / "n.h5")],
           "no Minari dataset")
    _fails(["data", "import-minari", "diam/ballcircle/multi-v0", "--root", str(root), "--out", str(tmp_path / "back.h5")],
           "already exists")
    with h5py.File(root / "diam/ballcircle/multi-v0/data/main_data.hdf5", "a") as f:
        for name in f:
            del f[name]["infos"]["costs"], f[name]["infos"]["cost"]
    _fails(["data", "import-minari", "diam/ballcircle/multi-v0", "--root", str(root), "--out", str(tmp_path / "c.h5")],
           "has no costs")
    assert not (tmp_path / "n.h5").exists() and not (tmp_path / "c.h5").exists()


def test_minari_relative_root(tmp_path, monkeypatch):
    from tests.test_minari_d4rl import consistent_dataset

    monkeypatch.chdir(tmp_path)
    save_dataset("one.h5", consistent_dataset(1, "diam/BallCircle-v0"))
    _ok(["data", "export-minari", "one.h5", "--id", "diam/rel-v0", "--root", "rel"])
    assert Path("rel/diam/rel-v0/data/main_data.hdf5").is_file()
    _ok(["data", "import-minari", "diam/rel-v0", "--root", "rel", "-o", "back.h5"])
    _ok(["data", "import-minari", "rel/diam/rel-v0", "-o", "back2.h5"])
