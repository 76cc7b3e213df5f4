"""BCQ-Lag training speed: gradient steps/s and achieved GFLOP/s against the matmul rate of one
thread, measured in the same run (the machine may be shared, so only ratios taken side by side
mean much).

Common configuration: batch 512, actor and critics 2x256, VAE 2x400 with latent 2 x act_dim,
10 sampled next actions, 2 reward + 2 cost critics in one ensemble, BallCircle sizes (obs 8, act 2).
FLOPs per step are counted by torch's FlopCounterMode (matmuls forward and backward).

    uv run --frozen --all-extras python benchmarks/speed/bcq_lag_speed.py --out benchmarks/speed/results/bcq_lag_speed.md
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
import torch as th
from torch.utils.flop_counter import FlopCounterMode
from report_lines import publish


def matmul_rate(m: int, k: int = 256, n: int = 256, seconds: float = 0.3) -> float:
    a, w = th.randn(m, k), th.randn(k, n)
    out = th.empty(m, n)
    th.mm(a, w, out=out)
    reps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        th.mm(a, w, out=out)
        reps += 1
    return 2 * m * k * n * reps / (time.perf_counter() - t0) / 1e9


def make_model(n_costs: int = 1, batch: int = 512, samples: int = 10, threads: int = 1, **kw):
    """The issue's common configuration by default (batch 512, 10 samples, VAE 2x400), spelled
    out because diam's own defaults are smaller (sized for a CPU budget)."""
    kw.setdefault("policy_kwargs", {"vae_arch": (400, 400)})
    from diam.algos.bcq_lag import BCQLag
    from diam.datasets import OfflineDataset

    rng = np.random.default_rng(0)
    t = 20_000
    ends = np.zeros(t, dtype=bool)
    ends[199::200] = True
    ds = OfflineDataset(
        observations=rng.normal(size=(t, 8)).astype(np.float32),
        next_observations=rng.normal(size=(t, 8)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(t, 2)).astype(np.float32),
        rewards=rng.uniform(size=t).astype(np.float32),
        costs=(rng.uniform(size=(t, n_costs)) < 0.2).astype(np.float32),
        terminals=np.zeros(t, dtype=bool),
        timeouts=ends,
        cost_names=[f"c{i}" for i in range(n_costs)] if n_costs > 1 else ["cost"],
    )
    return BCQLag("MlpPolicy", dataset=ds, seed=0, batch_size=batch, n_action_samples=samples, torch_threads=threads, **kw)


def step_rate(model, seconds: float = 2.0) -> float:
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        model.gradient_step()
        n += 1
    return n / (time.perf_counter() - t0)


def flops_per_step(model) -> float:
    """Matmul FLOPs of one gradient step (the same count whatever the precision)."""
    counter = FlopCounterMode(display=False)
    with counter:
        model.gradient_step()
    return counter.get_total_flops()


def measure(threads: int, rounds: int, seconds: float) -> dict:
    th.set_num_threads(threads)
    model = make_model(threads=threads)
    flops = flops_per_step(model)
    for _ in range(3):
        model.gradient_step()  # warm up
    ratios, rates, mm1, mm_t = [], [], [], []
    for _ in range(rounds):
        # The single-thread reference and the learner, side by side in each round.
        th.set_num_threads(1)
        ref = max(matmul_rate(512), matmul_rate(5120))
        th.set_num_threads(threads)
        mm_t.append(matmul_rate(5120))
        sps = step_rate(model, seconds)
        rates.append(sps)
        mm1.append(ref)
        ratios.append(sps * flops / 1e9 / ref)
    return {
        "threads": threads,
        "gflop_per_step": flops / 1e9,
        "steps_per_s": statistics.median(rates),
        "achieved_gflops": statistics.median(rates) * flops / 1e9,
        "matmul_1thread_gflops": statistics.median(mm1),
        "matmul_this_threads_gflops": statistics.median(mm_t),
        "ratio": statistics.median(ratios),
        "ratio_best": max(ratios),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=2.0, help="seconds of training per round")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    rows = [measure(t, args.rounds, args.seconds) for t in args.threads]
    load = os.getloadavg()
    lines = [
        "# BCQ-Lag training speed",
        "",
        "Command: `uv run --frozen --all-extras python benchmarks/speed/bcq_lag_speed.py "
        f"--threads {' '.join(map(str, args.threads))} --rounds {args.rounds} --seconds {args.seconds}"
        + (f" --out {args.out}`" if args.out else "`"),
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {th.__version__}; "
        f"load average at the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (shared machine: other jobs were running).",
        "",
        "Configuration: batch 512, actor and critics 2x256, VAE 2x400 latent 4, 10 sampled next actions, "
        "2 reward + 2 cost critics in one batched ensemble, obs 8 / act 2 (BallCircle).",
        "Each round measures the 1-thread matmul rate (best of 512x256x256 and 5120x256x256) right before "
        "training for the given seconds; the ratio is achieved GFLOP/s over that rate, median over rounds.",
        "",
        "| threads | GFLOP/step | steps/s | achieved GFLOP/s | 1-thread matmul GFLOP/s | matmul at these threads | ratio (median) | ratio (best round) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['threads']} | {r['gflop_per_step']:.2f} | {r['steps_per_s']:.1f} | {r['achieved_gflops']:.1f} | "
            f"{r['matmul_1thread_gflops']:.1f} | {r['matmul_this_threads_gflops']:.1f} | {r['ratio']:.0%} | {r['ratio_best']:.0%} |"
        )
    best = max(rows, key=lambda r: r["steps_per_s"])
    lines += ["", f"Fastest: {best['threads']} thread(s), {best['steps_per_s']:.1f} steps/s."]
    publish(lines, args.out)


if __name__ == "__main__":
    main()
