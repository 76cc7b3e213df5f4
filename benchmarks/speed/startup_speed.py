"""Whole-command wall time: `diam --help`, every command's `--help`, and `diam weigh` on a 100,000-trajectory DSRL file.

Each command runs as a user types it, through `python3 -m uv run --frozen --all-extras` (uv's
environment check included) and from the venv directly; the median of ``--rounds`` runs is
reported. With ``--baseline REV`` the venv rows also run REV's code (a temporary git worktree on
PYTHONPATH, the same venv), its rounds interleaved with this tree's, and the ratio is reported.
The weigh instance is a DSRL-layout file (seven keys, no diam attributes) of 100,000
two-step trajectories whose costs rise with reward, so the DIAM ratio constraint binds.

    uv run --frozen --all-extras python benchmarks/speed/startup_speed.py --rounds 5 \
        --baseline 29dcac1 --out benchmarks/speed/results/startup_speed.md
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
from report_lines import publish

ROOT = Path(__file__).resolve().parents[2]
COMMANDS = ("demo", "tasks", "collect", "drive", "data info", "data filter", "weigh", "train", "eval", "plot", "bench")


def write_instance(path: Path, n_traj: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    t = 2 * n_traj
    skill = rng.uniform(size=n_traj)  # per trajectory: better ones earn more and cost more
    rewards = np.repeat(skill, 2) + 0.1 * rng.normal(size=t)
    costs = rng.poisson(np.repeat(20 * skill, 2)).astype(np.float32)
    timeouts = np.zeros(t, dtype=bool)
    timeouts[1::2] = True
    with h5py.File(path, "w") as f:
        f["observations"] = rng.normal(size=(t, 8)).astype(np.float32)
        f["next_observations"] = rng.normal(size=(t, 8)).astype(np.float32)
        f["actions"] = rng.uniform(-1, 1, size=(t, 2)).astype(np.float32)
        f["rewards"] = rewards.astype(np.float32)
        f["costs"] = costs
        f["terminals"] = np.zeros(t, dtype=bool)
        f["timeouts"] = timeouts


def wall_times(runs: list[tuple[list[str], dict | None]], rounds: int) -> list[list[float]]:
    """Seconds per round of each (command, environment), the commands taking turns within a round."""
    times: list[list[float]] = [[] for _ in runs]
    for _ in range(rounds):
        for cmd_times, (cmd, env) in zip(times, runs):
            start = time.perf_counter()
            subprocess.run(cmd, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            cmd_times.append(time.perf_counter() - start)
    return times


@contextlib.contextmanager
def baseline_tree(rev: str | None):
    """A detached git worktree of ``rev`` (None: no baseline), removed afterwards."""
    if rev is None:
        yield None
        return
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "baseline"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(tree), rev], cwd=ROOT, check=True)
        try:
            yield tree
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, check=True)


def _seconds(times: list[float]) -> str:
    return ", ".join(f"{t:.2f}" for t in times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--trajectories", type=int, default=100_000)
    parser.add_argument("--out", type=Path, default=None, help="markdown report (default: print only)")
    parser.add_argument("--baseline", default=None, help="a git revision whose code the venv rows also time")
    args = parser.parse_args()

    # `uv run` tells its children where uv is; else the one on PATH.
    uv = [os.environ.get("UV") or shutil.which("uv") or "uv", "run", "--frozen", "--all-extras"]
    venv_diam = str(Path(sys.executable).with_name("diam"))
    with tempfile.TemporaryDirectory() as tmp, baseline_tree(args.baseline) as baseline:
        data = Path(tmp) / "dsrl.hdf5"
        write_instance(data, args.trajectories)
        weigh = ["weigh", str(data), "--cost-limit", "10", "--out", str(Path(tmp) / "w.h5"), "--force"]
        rows = [
            ("`diam --help`", "uv run", [*uv, "diam", "--help"]),
            ("`diam --help`", "venv", [venv_diam, "--help"]),
            *[(f"`diam {cmd} --help`", "uv run", [*uv, "diam", *cmd.split(), "--help"]) for cmd in COMMANDS],
            (f"`diam weigh` ({args.trajectories:,} trajectories)", "uv run", [*uv, "diam", *weigh]),
            (f"`diam weigh` ({args.trajectories:,} trajectories)", "venv", [venv_diam, *weigh]),
        ]
        subprocess.run(rows[0][2], cwd=ROOT, check=True, stdout=subprocess.DEVNULL)  # uv's first sync
        results = []
        for what, how, cmd in rows:
            runs = [(cmd, None)]
            if baseline is not None and how == "venv":
                runs.append((cmd, {**os.environ, "PYTHONPATH": str(baseline)}))
            times = wall_times(runs, args.rounds)
            ratio = statistics.median(times[1]) / statistics.median(times[0]) if len(times) > 1 else None
            results.append((what, how, times[0], times[1] if len(times) > 1 else None, ratio))
    load = os.getloadavg()[0]
    lines = [
        "# Start-up and whole-command time",
        "",
        f"`uv run --frozen --all-extras python benchmarks/speed/startup_speed.py --rounds {args.rounds}`; "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average {load:.2f} at the end, "
        f"{os.cpu_count()} cores" + (f"; baseline {args.baseline} in the same rounds." if args.baseline else "."),
        "",
        "| command | through | median wall (s) | rounds (s) | baseline median (s) | baseline / this |",
        "|---|---|---|---|---|---|",
        *[f"| {what} | {how} | {statistics.median(ts):.2f} | {_seconds(ts)} | "
          + (f"{statistics.median(base):.2f} | {ratio:.2f}x |" if base else "| |")
          for what, how, ts, base, ratio in results],
    ]
    publish(lines, args.out)


if __name__ == "__main__":
    main()
