"""Whole-command wall time: `diam --help`, every command's `--help`, and `diam weigh` on a 100,000-trajectory DSRL file.

Each command runs as a user types it, through `python3 -m uv run --frozen --all-extras` (uv's
environment check included) and from the venv directly; the median of ``--rounds`` runs is
reported. The weigh instance is a DSRL-layout file (seven keys, no diam attributes) of 100,000
two-step trajectories whose costs rise with reward, so the DIAM ratio constraint binds.

    uv run --frozen --all-extras python benchmarks/speed/startup_speed.py --rounds 5 \
        --out benchmarks/speed/results/startup_speed.md
"""

from __future__ import annotations

import argparse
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


def median_wall(cmd: list[str], rounds: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - start)
    return statistics.median(times), times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--trajectories", type=int, default=100_000)
    parser.add_argument("--out", type=Path, default=None, help="markdown report (default: print only)")
    args = parser.parse_args()

    # `uv run` tells its children where uv is; else the one on PATH.
    uv = [os.environ.get("UV") or shutil.which("uv") or "uv", "run", "--frozen", "--all-extras"]
    venv_diam = str(Path(sys.executable).with_name("diam"))
    with tempfile.TemporaryDirectory() as tmp:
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
        results = [(what, how, *median_wall(cmd, args.rounds)) for what, how, cmd in rows]
    load = os.getloadavg()[0]
    lines = [
        "# Start-up and whole-command time",
        "",
        f"`uv run --frozen --all-extras python benchmarks/speed/startup_speed.py --rounds {args.rounds}`; "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average {load:.2f} at the end, "
        f"{os.cpu_count()} cores.",
        "",
        "| command | through | median wall (s) | rounds (s) |",
        "|---|---|---|---|",
        *[f"| {what} | {how} | {med:.2f} | {', '.join(f'{t:.2f}' for t in ts)} |" for what, how, med, ts in results],
    ]
    publish(lines, args.out)


if __name__ == "__main__":
    main()
