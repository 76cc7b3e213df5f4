"""``diam weigh`` through the real Typer app on real HDF5 files."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from diam.cli.app import app
from diam.datasets import Trajectories, load_dataset, load_weights, save_dataset
from diam.errors import DiamError
from tests.helpers import make_random_dataset

runner = CliRunner()


@pytest.fixture
def data(tmp_path):
    return save_dataset(tmp_path / "data.h5", make_random_dataset(n_episodes=80, n_costs=2, seed=4, max_len=40))


def test_diam_writes_weights_and_report(data, tmp_path):
    out = tmp_path / "w.h5"
    res = runner.invoke(app, ["weigh", str(data), "--method", "diam", "--beta", "0.3", "--cost-limit", "8,8", "--out", str(out)])
    assert res.exit_code == 0, res.output
    for text in ("effective sample size", "weighted mean return", "ref ratio", "solve time", "c0", "c1"):
        assert text in res.output
    ds = load_dataset(data)
    w, meta = load_weights(out, ds)
    assert w.shape == (Trajectories.from_dataset(ds).n,) and abs(w.sum() - 1) < 1e-12
    assert meta["method"] == "diam" and meta["params"] == {"beta": 0.3, "support": "all", "solver": "fast"}
    assert meta["cost_limits"] == [8.0, 8.0] and meta["report"]["ess"] > 1
    ratios, refs = meta["report"]["ratios"], meta["report"]["reference_ratios"]
    assert all(a >= b - 1e-8 for a, b in zip(ratios, refs))
    # The fingerprint ties the file to this dataset: another dataset is refused at train time.
    other = make_random_dataset(n_episodes=80, n_costs=2, seed=5, max_len=40)
    with pytest.raises(DiamError, match="another dataset"):
        load_weights(out, other)
    # No silent overwrite.
    again = runner.invoke(app, ["weigh", str(data), "--cost-limit", "8", "--out", str(out)])
    assert again.exit_code == 1 and "already exists" in again.output


@pytest.mark.parametrize("method", ["vanilla", "safe", "top10", "safe-top10", "softmax"])
def test_every_baseline_writes_the_same_file_format(data, tmp_path, method):
    out = tmp_path / f"{method}.h5"
    res = runner.invoke(app, ["weigh", str(data), "--method", method, "--cost-limit", "8", "--out", str(out)])
    assert res.exit_code == 0, res.output
    w, meta = load_weights(out, load_dataset(data))
    assert meta["method"] == method and np.isclose(w.sum(), 1)
    with h5py.File(out) as f:
        assert set(f) == {"weights"} and "dataset_fingerprint" in f.attrs


def test_plot_for_a_list_of_betas(data, tmp_path):
    png = tmp_path / "fig5.png"
    res = runner.invoke(
        app,
        ["weigh", str(data), "--cost-limit", "8", "--out", str(tmp_path / "w.npy"), "--plot", str(png), "--plot-beta", "0.1,1.0"],
    )
    assert res.exit_code == 0, res.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert np.load(tmp_path / "w.npy").shape == (80,)


def test_user_errors_are_one_line(data, tmp_path):
    def run(*args):
        return runner.invoke(app, ["weigh", str(data), *args, "--out", str(tmp_path / "x.h5")])

    cases = [
        (("--cost-limit", "0.5"), "no trajectory is under every cost limit"),
        (("--cost-limit", "8", "--beta", "0"), "beta must be a finite number > 0"),
        (("--cost-limit", "8", "--method", "nope"), "unknown method"),
        (("--method", "safe"), "needs --cost-limit"),
        (("--cost-limit", "8,8,8"), "got 3 cost limits for 2 constraints"),
        (("--cost-limit", "8", "--support", "some"), "unknown support"),
    ]
    for args, text in cases:
        res = run(*args)
        assert res.exit_code == 1 and "error: " in res.output and text in res.output, (args, res.output)
        assert not (tmp_path / "x.h5").exists()


def test_nan_dataset_is_refused(tmp_path):
    ds = make_random_dataset(n_episodes=10)
    path = save_dataset(tmp_path / "nan.h5", ds)
    with h5py.File(path, "a") as f:
        f["costs"][3] = np.nan
    res = runner.invoke(app, ["weigh", str(path), "--cost-limit", "5", "--out", str(tmp_path / "w.h5")])
    assert res.exit_code == 1 and "NaN" in res.output
