"""DIAM solver speed, memory, the cvxpy/Clarabel ratio, and the `support` comparison.

Run:  uv run --frozen --all-extras python benchmarks/speed/weighting_speed.py [--quick] [--out benchmarks/speed/results/weighting_speed.md]

Instances: trajectory returns and cost returns correlated as in data from a PPO-Lagrangian run
(rewarding trajectories cost more), K = 3 constraints, limit 20, integer cost returns.
Timings are wall clock (best and median of repeats) of ``solve_diam`` alone, in one process,
so the ratios in one run compare like with like even on a loaded machine.
"""

from __future__ import annotations

import argparse
import platform
import time
import tracemalloc
from pathlib import Path

import numpy as np

from diam.weighting import solve_diam
from diam.weighting.gibbs import solve_gibbs_dual
from diam.weighting.solver import SUBPROBLEM_SOLVERS, build_tangent, normalize_returns
from diam.weighting.stats import weighted_moments_t, safety_ratio


def instance(n: int, k: int = 3, seed: int = 0):
    rng = np.random.default_rng(seed)
    z = rng.normal(size=n)
    r = z + 0.4 * rng.normal(size=n)
    c = np.stack([np.maximum(0.0, 20 + 8 * z + 6 * rng.normal(size=n)) for _ in range(k)], axis=1)
    return r, np.round(c)


def timed(fn, repeats):
    ts = []
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return out, min(ts), float(np.median(ts))


def first_subproblem(r, c, limit=20.0):
    """The first convex subproblem of the SCA loop (tangent at the safe reference)."""
    kappa = np.full(c.shape[1], limit)
    ct = np.ascontiguousarray(c.T)
    safe = (c <= kappa).all(axis=1)
    w_ref = safe / safe.sum()
    m, sd = weighted_moments_t(w_ref, ct)
    s = safety_ratio(m, sd, kappa)
    G = np.empty_like(ct)
    build_tangent(G, ct, kappa, s, m, sd, 1e-8 * np.maximum(kappa, ct.max(axis=1)))
    return normalize_returns(r), G


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repeats, skip the 100k cvxpy solve")
    ap.add_argument("--out", default="benchmarks/speed/results/weighting_speed.md")
    args = ap.parse_args()
    rep = 2 if args.quick else 5
    lines = ["# DIAM weighting: speed, memory, cvxpy ratio, support", ""]
    lines += [f"Command: `uv run --frozen --all-extras python benchmarks/speed/weighting_speed.py{' --quick' if args.quick else ''}`", ""]
    lines += [f"Machine: {platform.processor() or platform.machine()}, {platform.python_version()}, numpy {np.__version__}; "
              f"load average at start {open('/proc/loadavg').read().split()[:3]} (2 cores shared with other jobs).", ""]

    lines += ["## Speed of the fast solver (K = 3, beta = 0.4, limit 20)", "",
              "| trajectories | support | starts | iterations | best s | median s | peak traced MB | status |",
              "|---:|---|---:|---:|---:|---:|---:|---|"]
    for n in (100_000, 1_000_000):
        r, c = instance(n)
        for support in ("all", "safe"):
            for starts in (1, 0):  # 1 is the default
                res, best, med = timed(lambda: solve_diam(r, c, 20, 0.4, support=support, n_starts=starts), rep if n < 10**6 else 2)
                tracemalloc.start()
                solve_diam(r, c, 20, 0.4, support=support, n_starts=starts)
                peak = tracemalloc.get_traced_memory()[1] / 2**20
                tracemalloc.stop()
                lines.append(f"| {n:,} | {support} | {starts} | {res.iterations} | {best:.3f} | {med:.3f} | {peak:.0f} | {res.status} |")
                print(lines[-1], flush=True)
    lines += ["", "Peak traced MB is tracemalloc's peak of Python/numpy allocations during the solve (the input "
              "arrays, 32 MB at 1M x 4 float64, are allocated before it and not counted).", ""]

    lines += ["## Against cvxpy + Clarabel on the same instances", "",
              "One convex subproblem (the entropy LP with K = 3 linearized ratio constraints, tangent at the "
              "reference), then the full SCA loop (one start, `n_starts=0`, both solvers).", "",
              "| trajectories | what | fast s | cvxpy/Clarabel s | ratio | objective rel. diff |", "|---:|---|---:|---:|---:|---:|"]
    for n in (10_000, 100_000):
        r, c = instance(n, seed=1)
        rn, G = first_subproblem(r, c)
        beta = 0.4
        fast, tf, _ = timed(lambda: solve_gibbs_dual(rn, G, beta), 3)
        if n == 100_000 and args.quick:
            continue
        cvx, tc, _ = timed(lambda: SUBPROBLEM_SOLVERS["cvxpy"].solve(rn, G, beta, np.zeros(3)), 1)
        obj = lambda w: float(w @ rn) - beta * float(np.sum(w[w > 0] * np.log(w[w > 0])))
        diff = abs(obj(fast.w) - obj(cvx.w)) / abs(obj(fast.w))
        lines.append(f"| {n:,} | one subproblem | {tf:.4f} | {tc:.2f} | {tc / tf:.0f}x | {diff:.1e} |")
        print(lines[-1], flush=True)
        if n == 10_000:
            a, tf, _ = timed(lambda: solve_diam(r, c, 20, beta, support="all", n_starts=0), 3)
            b, tc, _ = timed(lambda: solve_diam(r, c, 20, beta, support="all", n_starts=0, solver="cvxpy"), 1)
            diff = abs(a.objective - b.objective) / abs(a.objective)
            lines.append(f"| {n:,} | full SCA ({a.iterations} / {b.iterations} iterations) | {tf:.4f} | {tc:.2f} | {tc / tf:.0f}x | {diff:.1e} |")
            print(lines[-1], flush=True)

    lines += ["", "## Which trajectories may carry weight: `support`", "",
              "Same instances (50,000 trajectories, K = 3, limit 20), both supports. Every row meets all three "
              "ratio constraints (checked by the solver).", "",
              "| beta | support | mean normalized return | mean cost (3) | min ratio - ref | ESS | share of weight on unsafe |",
              "|---:|---|---:|---|---:|---:|---:|"]
    r, c = instance(50_000, seed=2)
    unsafe = ~(c <= 20).all(axis=1)
    for beta in (0.05, 0.2, 0.4, 1.0):
        for support in ("all", "safe"):
            res = solve_diam(r, c, 20, beta, support=support)
            margin = float(np.min(res.ratios - res.reference_ratios))
            lines.append(
                f"| {beta} | {support} | {res.mean_normalized_return:.4f} | {', '.join(f'{m:.2f}' for m in res.mean_costs)} "
                f"| {margin:.1e} | {res.ess:.0f} | {res.weights[unsafe].sum():.3f} |"
            )
            print(lines[-1], flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("wrote", args.out)


if __name__ == "__main__":
    main()
