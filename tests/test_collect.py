"""`diam collect`: bad input, recorded data replayed on the simulator, schedules, Ctrl-C, kill -9, resume."""

from __future__ import annotations

import contextlib
import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from diam.collection.progress import read_progress
from diam.datasets.format import load_dataset

PY = sys.executable
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}


def run_cli(args, capsys, monkeypatch):
    from diam.cli.app import main

    monkeypatch.setattr(sys, "argv", ["diam", *args])
    with pytest.raises(SystemExit) as exc:
        main()
    return exc.value.code, capsys.readouterr().err


@pytest.mark.parametrize(
    "args, message",
    [
        (["NoSuchTask", "--cost-limit", "20"], "unknown task 'NoSuchTask'"),
        (["BallCircle", "--cost-limit", "0"], "must be a finite number > 0"),
        (["BallCircle", "--cost-limit", "-5"], "must be a finite number > 0"),
        (["BallCircle", "--cost-limit", "20,5"], "got 2 cost limits for 1 constraints (cost)"),
        (["BallCircle", "--cost-limit", "abc"], "cost limit 'abc' is not a number"),
        (["BallCircle", "--cost-limit-schedule", "80,0"], "must be a finite number > 0"),
        (["BallCircle"], "give a cost limit or a cost-limit schedule"),
        (["BallCircle", "--cost-limit", "20", "--n-envs", "0"], "n envs must be >= 1"),
        (["BallCircle", "--cost-limit", "20", "--log-std-init", "nan"], "initial log-std must be a finite number in [-10, 2]"),
        (["BallCircle", "--cost-limit", "20", "--log-std-init", "5"], "initial log-std must be a finite number in [-10, 2]"),
    ],
)
def test_bad_input_one_line_nonzero(args, message, tmp_path, capsys, monkeypatch):
    code, err = run_cli(["collect", *args, "--steps", "100", "--out", str(tmp_path / "d.h5")], capsys, monkeypatch)
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], err


def test_a_diverged_update_is_one_line_and_keeps_the_finished_episodes(tmp_path, capsys, monkeypatch):
    """--lr 1e30 turns the networks to NaN in the first update; the next rollout fed NaN actions to
    Bullet, which failed on a bare assert. It stops at that update, keeping the rollout's episodes."""
    out = tmp_path / "d.h5"
    code, err = run_cli(["collect", "BallCircle", "--cost-limit", "20", "--steps", "2048", "--rollout-steps", "512",
                         "--lr", "1e30", "--no-progress", "--out", str(out)], capsys, monkeypatch)
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1 and "PPO-Lagrangian diverged" in lines[0], err
    ds = load_dataset(out)  # the first rollout's 2 episodes of 200 steps
    assert ds.episode_ends.sum() == 2 and ds.n_transitions == 400 and np.isfinite(ds.actions).all()
    assert "the 2 episodes finished before it are kept" in lines[0]
    assert ds.attrs["runs"][0]["end"] == "failed" and ds.attrs["runs"][0]["episodes"] == 2


def test_unwritable_and_existing_output(tmp_path, capsys, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    code, err = run_cli(["collect", "BallCircle", "--cost-limit", "20", "--steps", "10", "--out", str(blocker / "d.h5")], capsys, monkeypatch)
    assert code == 1 and "is not a folder" in err and len(err.strip().splitlines()) == 1, err
    code, err = run_cli(["collect", "BallCircle", "--cost-limit", "20", "--steps", "10", "--out", "/proc/diam/d.h5"], capsys, monkeypatch)
    assert code == 1 and err.startswith("error: cannot") and len(err.strip().splitlines()) == 1, err
    existing = tmp_path / "d.h5"
    existing.write_bytes(b"keep me")
    code, err = run_cli(["collect", "BallCircle", "--cost-limit", "20", "--steps", "10", "--out", str(existing)], capsys, monkeypatch)
    assert code == 1 and "already exists; pass --force" in err
    assert existing.read_bytes() == b"keep me"


def test_initial_log_std_sets_the_first_rollouts_action_noise(tmp_path):
    """--log-std-init is SB3's log_std_init: the first rollout (before any update) acts with noise
    of std exp(log_std) around a near-zero mean; the dataset records it."""
    from diam.pipeline import CollectSettings, collect

    spread = {}
    for log_std in (0.0, -2.0):
        out = tmp_path / f"d{log_std:g}.h5"
        collect(CollectSettings(task="BallCircle", steps=256, out=out, cost_limits=(20.0,), rollout_steps=256, n_epochs=1,
                                seed=0, log_std_init=log_std))
        ds = load_dataset(out)
        spread[log_std] = float(ds.actions.std())
        assert ds.attrs["ppo"].get("policy_kwargs", {}).get("log_std_init", 0.0) == log_std
    assert spread[-2.0] < 0.2 < 0.5 < spread[0.0]  # std 0.14 against std 1 clipped to [-1, 1]


def test_recorded_episode_replays_on_the_simulator(tmp_path):
    """Every row is what the env saw: replaying the first episode's actions reproduces it."""
    from diam.pipeline import CollectSettings, collect
    from diam.algos.ppo_lag import PPOLag
    from diam.wrappers import make_env

    out = tmp_path / "data.h5"
    res = collect(CollectSettings(task="BallCircle", steps=1024, out=out, schedule=[[40.0], [10.0]], rollout_steps=256,
                                  n_epochs=2, seed=3))
    assert not res.interrupted and res.env_steps == 1024
    ds = load_dataset(out)
    assert ds.n_transitions == res.n_transitions == 1000  # five 200-step episodes finished
    assert ds.attrs["env_id"] == "diam/BallCircle-v0" and ds.cost_names == ["cost"]
    assert ds.attrs["cost_limit_schedule"] == [[40.0], [10.0]] and ds.attrs["seed"] == 3 and ds.attrs["steps"] == 1024
    ends = np.flatnonzero(ds.episode_ends)
    assert np.all(np.diff(np.r_[-1, ends]) == 200) and ds.timeouts[ends].all() and not ds.terminals.any()
    inner = ~ds.episode_ends[:-1]
    np.testing.assert_array_equal(ds.next_observations[:-1][inner], ds.observations[1:][inner])
    assert np.abs(ds.actions).max() <= 1.0  # the clipped action the env got

    env = make_env("BallCircle")
    obs, _ = env.reset(seed=3)
    np.testing.assert_allclose(ds.observations[0], obs, rtol=1e-5, atol=1e-5)
    for t in range(200):
        obs, r, term, trunc, info = env.step(ds.actions[t])
        np.testing.assert_allclose(ds.next_observations[t], obs, rtol=1e-4, atol=1e-4)
        assert ds.rewards[t] == pytest.approx(r, rel=1e-4, abs=1e-4)
        assert ds.costs[t, 0] == info["costs"][0]
    assert trunc and not term

    agent = PPOLag.load(res.agent_path, device="cpu")
    assert agent.cost_limit.tolist() == [10.0]  # the schedule's last stage


def _wait_for_episodes(path: Path, n: int, proc: subprocess.Popen, timeout: float = 240.0) -> int:
    t0 = time.time()
    while time.time() - t0 < timeout:
        assert proc.poll() is None, proc.communicate()
        try:
            with h5py.File(path, "r", locking=False) as f:
                rows = int(f.attrs["n_complete"])
            if rows >= n * 200:
                return rows
        except (OSError, KeyError):
            pass
        time.sleep(0.5)
    raise AssertionError("no episodes were written in time")


_STARTED: list[subprocess.Popen] = []


@pytest.fixture(autouse=True)
def _no_collect_outlives_its_test():
    """A failed or timed-out test must not leave a 5M-step collect running (and its workers)."""
    yield
    while _STARTED:
        proc = _STARTED.pop()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the collect and its env workers (own session)
            proc.wait(timeout=30)


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(out: Path, *extra: str) -> subprocess.Popen:
    # Far more steps than the test waits for: at ~5,000 env steps/s a short run can finish
    # before the signal arrives (seen once in CI with 200,000).
    cmd = [PY, "-m", "diam.cli", "collect", "BallCircle", "--cost-limit", "20", "--steps", "5000000", "--out", str(out),
           "--no-progress", "--rollout-steps", "512", *extra]
    # Ctrl-C's default action in the child: a shell without job control starts background
    # commands (`pytest &` in a script) with SIGINT ignored, and Python keeps that inheritance.
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_default_sigint)
    _STARTED.append(proc)
    return proc


def test_ctrl_c_keeps_episodes_saves_agent_and_resume_appends(tmp_path):
    out = tmp_path / "data.h5"
    proc = _start(out, "--n-envs", "2")
    t0 = time.time()
    seen = _wait_for_episodes(out, 2, proc)
    waited = time.time() - t0
    proc.send_signal(signal.SIGINT)
    t1 = time.time()
    # 300 s as the other collect runs here: a loaded 2-core machine once kept it past 120 s.
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, f"saw {seen} rows after {waited:.1f} s, exit {time.time() - t1:.1f} s after the signal; {err}"
    assert "interrupted: kept" in err
    ds = load_dataset(out)
    assert ds.n_transitions >= seen and ds.n_transitions % 200 == 0 and ds.episode_ends.sum() == ds.n_transitions // 200
    agent = out.with_name("data.agent.zip")
    assert agent.exists()
    assert ds.attrs["runs"][0]["end"] == "interrupted" and ds.attrs["runs"][0]["episodes"] == ds.episode_ends.sum()

    # --steps counts the whole collection: ask for 512 more than the saved agent has trained.
    done = read_progress(agent).steps_done
    proc = subprocess.run(
        [PY, "-m", "diam.cli", "collect", "BallCircle", "--cost-limit", "20", "--steps", str(done + 512), "--out", str(out),
         "--no-progress", "--rollout-steps", "512", "--resume"],
        env=ENV, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    resumed = load_dataset(out)
    assert resumed.n_transitions > ds.n_transitions
    np.testing.assert_array_equal(resumed.observations[: ds.n_transitions], ds.observations)
    runs = resumed.attrs["runs"]
    assert len(runs) == 2 and runs[1]["end"] == "finished" and runs[1]["trained_steps"] == runs[1]["env_steps"] == 512
    assert read_progress(agent).steps_done == done + 512


def test_kill_9_keeps_every_finished_episode(tmp_path):
    out = tmp_path / "data.h5"
    proc = _start(out)
    seen = _wait_for_episodes(out, 2, proc)
    proc.kill()
    proc.wait(timeout=60)
    ds = load_dataset(out)
    assert ds.n_transitions >= seen and ds.n_transitions % 200 == 0
    assert ds.timeouts.sum() == ds.n_transitions // 200


def test_two_envs_end_to_end_through_the_cli_and_reproducible(tmp_path):
    """--n-envs 2 (segment rollouts in worker processes), with the progress bar: consistent
    episodes in (end step, env) order, and the same file again from the same seed."""
    outs = [tmp_path / "a.h5", tmp_path / "b.h5"]
    for out in outs:
        proc = subprocess.run(
            [PY, "-m", "diam.cli", "collect", "BallCircle", "--cost-limit", "20", "--steps", "1024", "--n-envs", "2",
             "--rollout-steps", "512", "--epochs", "2", "--seed", "4", "--out", str(out)],
            env=ENV, capture_output=True, text=True, timeout=300,
        )
        assert proc.returncode == 0, proc.stderr
        err = " ".join(proc.stderr.split())  # rich wraps lines
        assert "wrote 4 episodes (800 transitions)" in err and "1024 env steps" in err and "ep 4" in err, proc.stderr
    ds, again = load_dataset(outs[0]), load_dataset(outs[1])
    assert ds.attrs["n_envs"] == 2 and ds.n_transitions == 800
    ends = np.flatnonzero(ds.episode_ends)
    assert np.all(np.diff(np.r_[-1, ends]) == 200) and ds.timeouts[ends].all() and not ds.terminals.any()
    inner = ~ds.episode_ends[:-1]
    np.testing.assert_array_equal(ds.next_observations[:-1][inner], ds.observations[1:][inner])
    assert np.abs(ds.actions).max() <= 1.0
    # Both envs start from their seeded resets (seed + env index): episodes 0 and 1 differ.
    assert not np.array_equal(ds.observations[0], ds.observations[200])
    for key in ("observations", "next_observations", "actions", "rewards", "costs", "timeouts"):
        np.testing.assert_array_equal(getattr(ds, key), getattr(again, key))


# -- resume after kill -9 ------------------------------------------------------------------
def _rows(path: Path) -> int:
    with h5py.File(path, "r", locking=False) as f:
        return int(f.attrs.get("n_complete", -1))


def _episodes(ds):
    """(start, stop) row ranges of the episodes."""
    ends = np.flatnonzero(ds.episode_ends) + 1
    return list(zip(np.r_[0, ends[:-1]], ends))


def test_kill_9_at_random_moments_then_resume_never_repeats_an_episode(tmp_path):
    """A real collect is SIGKILLed at random moments (fixed RNG) and resumed each time: no two
    episodes are equal, the file's rows are exactly its episodes, every run's entry in ``runs``
    adds up, the agent trained the steps asked, and no SB3 log folder is left in the temp dir."""
    rng = np.random.default_rng(20261215)
    # Enough steps that the four kills (each within ~2.5 s of a run's first save) cannot reach the
    # end of training: a kill after the last update but before exit leaves nothing to resume
    # (seen once on a quiet machine with 6,144 steps).
    out, steps, rollout = tmp_path / "data.h5", 40960, 256
    agent = out.with_name("data.agent.zip")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**ENV, "TMPDIR": str(tmp)}
    cmd = [PY, "-m", "diam.cli", "collect", "SafetyBallCircle-v0", "--cost-limit", "20", "--steps", str(steps),
           "--rollout-steps", str(rollout), "--epochs", "2", "--no-progress", "--out", str(out), "--resume"]
    log = []
    for attempt in range(4):
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        t0 = time.time()
        if attempt == 0:
            delay = float(rng.uniform(0.5, 3.0))  # during start-up: imports, env and file creation
        else:
            # A random moment once this run is collecting (its first agent save: the first rollout
            # starts): episodes being written, rollouts, updates, saves.
            saved = agent.stat().st_mtime_ns if agent.exists() else None
            while proc.poll() is None and time.time() - t0 < 120:
                if agent.exists() and agent.stat().st_mtime_ns != saved:
                    break
                time.sleep(0.05)
            delay = time.time() - t0 + float(rng.uniform(0.0, 2.5))
        try:
            _, err = proc.communicate(timeout=max(delay - (time.time() - t0), 0.01))
            log.append(f"run {attempt}: finished before the kill at {delay:.2f} s (rc {proc.returncode})")
            assert proc.returncode == 0, err
            break
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
        log.append(f"run {attempt}: SIGKILL at {delay:.2f} s, file rows {_rows(out) if out.exists() else None}")
    else:
        t0 = time.time()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
        log.append(f"final run: rc {proc.returncode} in {time.time() - t0:.1f} s")
        assert proc.returncode == 0, proc.stderr
    print("\n".join(log))

    ds = load_dataset(out)
    spans = _episodes(ds)
    assert spans and spans[-1][1] == ds.n_transitions  # rows == the sum of episode lengths
    hashes = {hashlib.sha256(ds.observations[a:b].tobytes() + ds.actions[a:b].tobytes()).hexdigest() for a, b in spans}
    assert len(hashes) == len(spans), f"{len(spans) - len(hashes)} repeated episodes; {log}"

    runs = [r for r in ds.attrs["runs"] if "first_row" in r]  # (a run killed before it wrote its entry has none)
    print([(r["run"], r["end"], r["episodes"], r["transitions"], r["env_steps"], r["trained_steps"]) for r in runs])
    assert sum(r["transitions"] for r in runs) == ds.n_transitions
    assert sum(r["episodes"] for r in runs) == len(spans)
    for before, after in zip(runs, runs[1:]):
        assert after["first_row"] == before["first_row"] + before["transitions"]
        assert after["first_step"] == before["first_step"] + before["trained_steps"]
        assert before["end"] == "killed" and len(set(before["seeds"]) & set(after["seeds"])) == 0
    for r in runs:
        assert r["env_steps"] >= max(r["transitions"], r["trained_steps"])
    assert runs[-1]["end"] == "finished" and runs[-1]["env_steps"] == runs[-1]["trained_steps"]
    done = read_progress(out.with_name("data.agent.zip")).steps_done
    assert done == runs[-1]["first_step"] + runs[-1]["trained_steps"] and steps <= done < steps + rollout
    assert not list(tmp.glob("SB3-*"))


def _seven_key_file(path: Path, n: int = 400) -> None:
    """A DSRL-layout file: the seven arrays, none of diam's attributes."""
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        for key, shape in [("observations", (n, 8)), ("next_observations", (n, 8)), ("actions", (n, 2)),
                           ("rewards", (n,)), ("costs", (n,))]:
            f[key] = rng.normal(size=shape).astype(np.float32)
        f["terminals"] = np.zeros(n, dtype=bool)
        f["timeouts"] = (np.arange(n) % 200) == 199


def test_resume_refuses_a_dsrl_file_and_a_corrupt_agent_in_one_line(tmp_path, capsys, monkeypatch):
    dsrl = tmp_path / "dsrl.h5"
    _seven_key_file(dsrl)
    before = dsrl.read_bytes()
    args = ["collect", "BallCircle", "--cost-limit", "20", "--steps", "512", "--rollout-steps", "256", "--epochs", "1",
            "--no-progress", "--resume"]
    code, err = run_cli([*args, "--out", str(dsrl)], capsys, monkeypatch)
    assert code == 1 and len(err.strip().splitlines()) == 1 and "not written by diam collect" in err, err
    assert dsrl.read_bytes() == before and not dsrl.with_name("dsrl.agent.zip").exists()

    out = tmp_path / "data.h5"
    code, _ = run_cli([*args, "--out", str(out)], capsys, monkeypatch)  # a fresh file (nothing to resume yet)
    assert code == 0
    agent = out.with_name("data.agent.zip")
    before = out.read_bytes()
    for damage in (b"not a zip at all", agent.read_bytes()[:300]):
        agent.write_bytes(damage)
        code, err = run_cli([*args[:5], "1024", *args[6:], "--out", str(out)], capsys, monkeypatch)
        assert code == 1 and len(err.strip().splitlines()) == 1 and err.startswith("error: "), err
        assert out.read_bytes() == before


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead too (its parent, here the test, has not reaped it).
    with open(f"/proc/{pid}/stat") as fh:
        return fh.read().rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the workers die with their parent on Linux")
@pytest.mark.timeout(180)
def test_env_workers_die_with_a_killed_collect(tmp_path):
    """kill -9 of `collect --n-envs 2` leaves no env worker running (each held ~400 MB for minutes)."""
    proc = subprocess.Popen([PY, "-m", "diam.cli", "collect", "BallCircle", "--steps", "400000", "-c", "20", "--n-envs",
                             "2", "--no-progress", "--out", str(tmp_path / "c.h5")], env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: list[int] = []
    try:
        deadline = time.time() + 120
        while len(workers) < 2 and time.time() < deadline and proc.poll() is None:
            time.sleep(0.5)
            workers = _children(proc.pid)
        assert len(workers) >= 2, "the collect never started its two env workers"
        proc.kill()
        proc.wait()
        deadline = time.time() + 20
        while any(_alive(w) for w in workers) and time.time() < deadline:
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers), "env workers outlived their killed collect"
    finally:
        proc.kill()
        for w in workers:
            with contextlib.suppress(ProcessLookupError):
                os.kill(w, signal.SIGKILL)
