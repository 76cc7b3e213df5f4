"""A full disk: `diam collect` keeps every finished episode and says so in one line; any command
that meets ENOSPC prints one line instead of a traceback (issue: a 300 KB disk crashed collect,
exit 139, keeping nothing)."""

from __future__ import annotations

import errno
import shutil
import subprocess
import sys
from collections import namedtuple
from pathlib import Path

import pytest
from typer.testing import CliRunner

from diam.cli.app import app
from diam.datasets import load_dataset

Usage = namedtuple("Usage", "total used free")


def _disk_fills_after(n_ok: int, monkeypatch) -> list[int]:
    """shutil.disk_usage reports plenty of room for ``n_ok`` calls, then none."""
    calls, real = [], shutil.disk_usage

    def usage(path):
        calls.append(1)
        return real(path) if len(calls) <= n_ok else Usage(10**9, 10**9, 0)

    monkeypatch.setattr(shutil, "disk_usage", usage)
    return calls


def _errors(result) -> list[str]:
    return [line for line in result.stderr.splitlines() if line.startswith("error:")]


def test_collect_on_a_full_disk_keeps_every_finished_episode_and_resumes(tmp_path, monkeypatch):
    out = tmp_path / "c.h5"
    args = ["collect", "BallCircle", "--steps", "4096", "-c", "20", "--no-progress", "--out", str(out)]
    _disk_fills_after(4, monkeypatch)  # room for four episodes
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 1 and "Traceback" not in res.output + res.stderr
    errors = _errors(res)
    assert len(errors) == 1 and "is full" in errors[0] and "--resume" in errors[0], res.stderr
    kept = load_dataset(out)
    assert kept.n_transitions == 4 * 200 and int(kept.terminals.sum() + kept.timeouts.sum()) == 4
    monkeypatch.undo()  # space freed
    res = CliRunner().invoke(app, args + ["--resume"])
    assert res.exit_code == 0, res.output + res.stderr
    assert load_dataset(out).n_transitions > kept.n_transitions


def test_no_space_left_anywhere_is_one_error_line(tmp_path, monkeypatch):
    import diam.pipeline.jobs as jobs

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "w.h5"))

    monkeypatch.setattr(jobs, "weigh", full)
    monkeypatch.setattr("diam.pipeline.weigh", full, raising=False)
    from tests.helpers import make_ball_dataset

    from diam.datasets import save_dataset

    save_dataset(tmp_path / "d.h5", make_ball_dataset(n_episodes=4))
    res = CliRunner().invoke(app, ["weigh", str(tmp_path / "d.h5"), "-c", "20", "--out", str(tmp_path / "w.h5")])
    assert res.exit_code == 1 and "Traceback" not in res.output + res.stderr
    assert _errors(res) == [f"error: no space left on the disk writing {tmp_path / 'w.h5'}; free some space and run the command again"]


def test_a_real_full_disk(tmp_path):
    """On a 1.5 MB tmpfs where this machine lets the tests mount one (root): the real ENOSPC path."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1500k", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (not root)")
    try:
        proc = subprocess.run([sys.executable, "-m", "diam.cli", "collect", "BallCircle", "--steps", "40000", "-c", "20",
                               "--no-progress", "--out", str(mnt / "c.h5")], capture_output=True, text=True, timeout=600)
        assert proc.returncode == 1, proc.stderr[-2000:]
        assert [line for line in proc.stderr.splitlines() if line.startswith("error:")][0].count("is full") == 1
        assert "Traceback" not in proc.stderr
        assert load_dataset(Path(mnt / "c.h5")).n_transitions >= 200  # every episode written before the disk filled
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_a_real_full_disk_refuses_every_writer_in_one_line(tmp_path):
    """On a 300 KB tmpfs with 16 KB left (root only): weigh (it crashed, exit 139), data merge,
    export-minari (it left an empty folder) and weigh --plot (it had written its --out) each
    print one error line and leave both folders as they were."""
    from tests.helpers import make_ball_dataset

    from diam.datasets import save_dataset

    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=300k", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (not root)")
    try:
        here = tmp_path / "here"
        here.mkdir()
        save_dataset(here / "d.h5", make_ball_dataset(n_episodes=12))
        (mnt / "fill").write_bytes(b"\0" * 290_000)
        cases = [["weigh", str(here / "d.h5"), "-c", "20", "--out", str(mnt / "w.h5")],
                 ["data", "merge", str(here / "d.h5"), str(here / "d.h5"), "--out", str(mnt / "m.h5")],
                 ["data", "export-minari", str(here / "d.h5"), "--id", "diam/y-v0", "--root", str(mnt / "minari")],
                 ["weigh", str(here / "d.h5"), "-c", "20", "--out", str(here / "w.h5"), "--plot", str(mnt / "w.png")]]
        for args in cases:
            proc = subprocess.run([sys.executable, "-m", "diam.cli", *args], capture_output=True, text=True, timeout=300)
            errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
            assert proc.returncode == 1 and len(errors) == 1 and "Traceback" not in proc.stderr, (args, proc.stderr[-2000:])
            assert sorted(p.name for p in mnt.iterdir()) == ["fill"], args
            assert sorted(p.name for p in here.iterdir()) == ["d.h5"], args
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)
