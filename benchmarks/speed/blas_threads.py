"""numpy's OpenBLAS threads against other work: DIAM's solve with OPENBLAS_NUM_THREADS unset and 1.

    uv run --frozen --all-extras python benchmarks/speed/blas_threads.py --rounds 5 \
        --out benchmarks/speed/results/blas_threads.md

Each round runs the solve (100,000 trajectories whose returns and cost returns are drawn as
startup_speed.py's two-step instance sums them; one constraint, limit 10) in a fresh process per setting, the settings taking turns; then again beside ``--load`` busy processes,
which stand in for a bench's workers or a training run on the same cores. The `diam` CLI sets
OPENBLAS_NUM_THREADS=1 unless the user set it (diam/cli/__init__.py); this is the measurement
behind that default. Run it on an otherwise quiet machine.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import time

from report_lines import publish

SOLVE = """
import time, numpy as np
from diam.weighting import solve_diam
rng = np.random.default_rng(0)
skill = rng.uniform(size={n})
returns = 2 * skill + 0.1 * rng.normal(size={n}) * np.sqrt(2)
costs = rng.poisson(np.repeat(20 * skill, 2)).reshape(-1, 2).sum(axis=1, keepdims=True).astype(float)
solve_diam(returns[:1000], costs[:1000], 10.0, 0.4)  # warm caches and lazy imports
t = time.perf_counter()
solve_diam(returns, costs, 10.0, 0.4)
print(time.perf_counter() - t)
"""


def _spin() -> None:
    while True:
        pass


def solve_seconds(threads: str | None, n: int) -> float:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if threads is not None:
        env["OPENBLAS_NUM_THREADS"] = threads
    out = subprocess.run([sys.executable, "-c", SOLVE.format(n=n)], env=env, check=True, capture_output=True, text=True)
    return float(out.stdout.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--trajectories", type=int, default=100_000)
    parser.add_argument("--load", type=int, default=2, help="busy processes beside the loaded rounds")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    settings = {"unset (OpenBLAS: one thread per core)": None, "1": "1"}
    rows = []
    for load in (0, args.load):
        burners = [mp.Process(target=_spin, daemon=True) for _ in range(load)]
        for b in burners:
            b.start()
        try:
            times = {name: [] for name in settings}
            for _ in range(args.rounds):
                for name, value in settings.items():
                    times[name].append(solve_seconds(value, args.trajectories))
        finally:
            for b in burners:
                b.terminate()
        base = statistics.median(times[next(iter(settings))])
        for name, ts in times.items():
            med = statistics.median(ts)
            rows.append(f"| {load} | {name} | {med:.3f} | {', '.join(f'{t:.3f}' for t in ts)} | {base / med:.2f}x |")
    lines = [
        "# numpy's BLAS threads and DIAM's solve",
        "",
        f"`uv run --frozen --all-extras python benchmarks/speed/blas_threads.py --rounds {args.rounds} --load {args.load}`; "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {os.cpu_count()} cores, {args.trajectories:,} trajectories, "
        "each setting in a fresh process, the settings taking turns.",
        "",
        "| busy processes beside | OPENBLAS_NUM_THREADS | median solve (s) | rounds (s) | unset / this |",
        "|---|---|---|---|---|",
        *rows,
    ]
    publish(lines, args.out)


if __name__ == "__main__":
    main()
