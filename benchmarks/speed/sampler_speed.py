"""Speed of weighted transition sampling and of gathering the sampled batch.

Semantics measured (``WeightedTransitionSampler``): trajectory k with probability w_k, then a step
uniformly inside it (paper section 4.3). Two layouts of 1,000,000 transitions: 1,000 trajectories
of 1,000 steps and 5,000 of 200. Weights are DIAM-like: a Gibbs form exp(R_k / beta) over random
returns with a quarter of the trajectories at weight 0. Batch 512, one core (numpy indexing is
single-threaded; OMP/MKL threads pinned to 1).

Also timed: gathering the batch (observations, next_observations, actions, rewards, costs,
terminals) by fancy indexing ``a[idx]`` and by ``np.take(a, idx, axis=0, out=buf)`` into
preallocated buffers, as a learner does every gradient step.

    uv run --frozen --all-extras python benchmarks/speed/sampler_speed.py
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from diam.datasets import Trajectories, WeightedTransitionSampler  # noqa: E402


def timeit(fn, reps: int) -> dict:
    for _ in range(min(200, reps)):
        fn()
    times = np.empty(reps)
    for i in range(reps):
        t0 = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - t0
    return {"median_us": float(np.median(times) * 1e6), "p90_us": float(np.quantile(times, 0.9) * 1e6),
            "mean_us": float(times.mean() * 1e6)}


def layout(n_traj: int, length: int, seed: int = 0) -> Trajectories:
    starts = np.arange(n_traj, dtype=np.int64) * length
    lengths = np.full(n_traj, length, dtype=np.int64)
    rng = np.random.default_rng(seed)
    return Trajectories(starts, lengths, rng.random(n_traj), rng.random((n_traj, 1)), ("cost",))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--reps", type=int, default=5000)
    p.add_argument("--obs-dim", type=int, default=18)
    p.add_argument("--act-dim", type=int, default=2)
    p.add_argument("--json", default=None, help="also write the results to this file")
    args = p.parse_args()
    rng = np.random.default_rng(0)
    n = 1_000_000
    data = {
        "observations": rng.standard_normal((n, args.obs_dim), dtype=np.float32),
        "next_observations": rng.standard_normal((n, args.obs_dim), dtype=np.float32),
        "actions": rng.standard_normal((n, args.act_dim), dtype=np.float32),
        "rewards": rng.standard_normal(n, dtype=np.float32),
        "costs": rng.standard_normal((n, 1), dtype=np.float32),
        "terminals": np.zeros(n, dtype=bool),
    }
    bufs = {k: np.empty((args.batch, *a.shape[1:]), dtype=a.dtype) for k, a in data.items()}
    results = {}
    for n_traj, length in ((1000, 1000), (5000, 200)):
        traj = layout(n_traj, length)
        w = np.exp((traj.returns - traj.returns.max()) / 0.05)
        w[rng.random(n_traj) < 0.25] = 0.0
        sampler = WeightedTransitionSampler(traj, w, seed=0)
        idx = sampler.sample(args.batch)

        def fancy():
            return [a[idx] for a in data.values()]

        def take():
            for k, a in data.items():
                np.take(a, idx, axis=0, out=bufs[k])

        def sample_and_take():
            i = sampler.sample(args.batch)
            for k, a in data.items():
                np.take(a, i, axis=0, out=bufs[k])

        name = f"{n_traj} x {length}"
        results[name] = {
            "sample": timeit(lambda: sampler.sample(args.batch), args.reps),
            "gather_fancy": timeit(fancy, args.reps),
            "gather_take_out": timeit(take, args.reps),
            "sample_plus_take": timeit(sample_and_take, args.reps),
        }
        for what, r in results[name].items():
            print(f"{name:12s} {what:18s} median {r['median_us']:8.1f} us   p90 {r['p90_us']:8.1f} us")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
