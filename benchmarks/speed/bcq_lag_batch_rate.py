"""BCQ-Lag's gradient steps/s at diam's defaults (5 sampled actions, networks 2x256) for several
batch sizes, one thread, rounds alternating between them (a shared machine moves every figure,
so read the ratios taken side by side). Issue 12 allows 10 minutes of one core per run: the
table says how many steps each batch size buys in that time on this machine.

    .venv/bin/python benchmarks/speed/bcq_lag_batch_rate.py --batches 256 128 --rounds 3 --seconds 10
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics

import torch as th
from bcq_lag_speed import make_model, step_rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[256, 128])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds of training per batch size and round")
    ap.add_argument("--budget-minutes", type=float, default=10.0)
    args = ap.parse_args()
    th.set_num_threads(1)
    models = {b: make_model(batch=b, samples=5, policy_kwargs={}) for b in args.batches}
    for m in models.values():
        step_rate(m, 1.0)  # warm the allocator and the kernels' first calls
    rates: dict[int, list[float]] = {b: [] for b in args.batches}
    for _ in range(args.rounds):
        for b, m in models.items():
            rates[b].append(step_rate(m, args.seconds))
    base = args.batches[0]
    print(f"{platform.machine()}, {os.cpu_count()} cores, torch {th.__version__}, one thread; load average "
          f"{' / '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"| batch | steps/s per round | median | / batch {base} | steps in {args.budget_minutes:g} min |")
    print("|---|---|---|---|---|")
    for b in args.batches:
        med = statistics.median(rates[b])
        ratio = statistics.median(r / q for r, q in zip(rates[b], rates[base]))
        print(f"| {b} | {', '.join(f'{r:.1f}' for r in rates[b])} | {med:.1f} | {ratio:.2f}x | "
              f"{int(med * 60 * args.budget_minutes):,} |")


if __name__ == "__main__":
    main()
