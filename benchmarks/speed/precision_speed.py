"""Gradient steps/s of every offline learner at precision fp32 and bf16, in the same run.

Each learner at its defaults (one torch thread) on one dataset, `gradient_step()` (a fresh batch
and one train_step, what `learn` repeats) for ``--seconds`` per segment; rounds alternate fp32 and
bf16 so load shifts hit both alike. Reported: the median steps/s of each and their ratio. bf16 is
only timed where the CPU multiplies bfloat16 natively (AMX or AVX-512 BF16).

    .venv/bin/python benchmarks/speed/precision_speed.py --out benchmarks/speed/results/precision_speed.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import statistics

import torch as th

from bcq_lag_speed import make_model, step_rate
from report_lines import publish

ALGOS = ["bc", "bcq-lag", "bear-lag", "cpq", "coptidice", "cdt"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--algos", nargs="+", default=ALGOS)
    ap.add_argument("--note", default="")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    from diam.algos.common.precision import bf16_supported
    from diam.algos.registry import algorithm_class

    if not bf16_supported(th.device("cpu")):
        raise SystemExit("this CPU has no native bfloat16 matmul: nothing to compare")
    th.set_num_threads(1)
    start, load_start = dt.datetime.now(dt.timezone.utc), os.getloadavg()
    data = make_model().dataset  # bcq_lag_speed's 20,000-transition random BallCircle-sized dataset
    rows = []
    for algo in args.algos:
        cls = algorithm_class(algo)
        models = {p: cls("MlpPolicy", dataset=data, seed=0, torch_threads=1, precision=p) for p in ("fp32", "bf16")}
        for m in models.values():
            for _ in range(3):
                m.gradient_step()  # warm up
        rates = {p: [] for p in models}
        for _ in range(args.rounds):
            for p, m in models.items():
                rates[p].append(step_rate(m, args.seconds))
        med = {p: statistics.median(v) for p, v in rates.items()}
        ratios = [b / f for f, b in zip(rates["fp32"], rates["bf16"])]
        rows.append((algo, med["fp32"], med["bf16"], statistics.median(ratios)))
        print(f"{algo}: fp32 {med['fp32']:.1f}/s, bf16 {med['bf16']:.1f}/s, {statistics.median(ratios):.2f}x", flush=True)
    load_end = os.getloadavg()
    lines = ["# Offline learners: gradient steps/s at fp32 and bf16", "",
             f"Command: `.venv/bin/python benchmarks/speed/precision_speed.py --rounds {args.rounds} --seconds {args.seconds:g}"
             + (f" --out {args.out}" if args.out else "") + "`" + (" (with a --note)" if args.note else ""), "",
             f"Run at {start:%Y-%m-%d %H:%M} UTC, {os.cpu_count()} cores, torch {th.__version__}; load average "
             f"{load_start[0]:.1f} at the start, {load_end[0]:.1f} at the end (1 min). Each learner at its defaults, "
             f"one thread, 20,000 random transitions (obs 8 / act 2), rounds alternate fp32 and bf16 ({args.seconds:g} s "
             "each); medians of the rounds.", ""]
    if args.note:
        lines += [args.note, ""]
    lines += ["| learner | fp32 steps/s | bf16 steps/s | bf16 / fp32 |", "|---|---|---|---|"]
    lines += [f"| {a} | {f:.1f} | {b:.1f} | {r:.2f}x |" for a, f, b, r in rows]
    publish(lines, args.out)


if __name__ == "__main__":
    main()
