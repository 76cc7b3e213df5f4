"""Describe a collected dataset's spread over the reward-cost plane (for docs/COLLECT.md).

    uv run --frozen --all-extras python benchmarks/collect_recipe.py data.h5 --threshold 20 \
        --out benchmarks/results/collect_recipe_ballcircle.md

Reports episodes, the fraction safe at the threshold, reward and cost ranges (raw and
DSRL-normalized), cost quantiles, a per-stage breakdown for schedule runs, and a coarse text
histogram of episodes by normalized reward and cost.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from diam.datasets import load_dataset, normalize_return
from report_lines import publish


def episode_stats(ds):
    ends = np.flatnonzero(ds.episode_ends)
    starts = np.r_[0, ends[:-1] + 1]
    rewards = np.add.reduceat(ds.rewards, starts)
    costs = np.add.reduceat(ds.costs.sum(axis=1), starts)
    return rewards, costs, ends - starts + 1


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset")
    p.add_argument("--threshold", type=float, default=20.0)
    p.add_argument("--label", default="")
    p.add_argument("--out", default=None)
    args = p.parse_args()

    from diam.wrappers import resolve_task

    ds = load_dataset(args.dataset)
    info = resolve_task(ds.env_id)
    r, c, lengths = episode_stats(ds)
    lo, hi = info.reward_range if info.reward_range else (float(r.min()), float(r.max()))
    nr = normalize_return(r, lo, hi)
    kappa = args.threshold
    safe = c <= kappa
    lines = [f"## {args.label or Path(args.dataset).name}", ""]
    lines.append(f"- attrs: env_id {ds.env_id}, schedule {ds.attrs.get('cost_limit_schedule')}, "
                 f"mode {ds.attrs.get('schedule_mode')}, steps {ds.attrs.get('steps')}, n_envs {ds.attrs.get('n_envs')}, seed {ds.attrs.get('seed')}")
    lines.append(f"- {len(r)} episodes, {ds.n_transitions} transitions")
    lines.append(f"- safe at threshold {kappa:g}: {safe.mean():.0%} of episodes")
    lines.append(f"- episode reward: {r.min():.1f} to {r.max():.1f} (normalized {nr.min():.2f} to {nr.max():.2f} with DSRL's range {lo:.1f}..{hi:.1f})")
    q = np.quantile(c, [0.1, 0.25, 0.5, 0.75, 0.9])
    lines.append(f"- episode cost: {c.min():.0f} to {c.max():.0f}; quantiles 10/25/50/75/90%: " + ", ".join(f"{x:.0f}" for x in q))
    for mult in (2, 3, 4):
        lines.append(f"- cost >= {mult * kappa:g}: {(c >= mult * kappa).mean():.0%}")
    if safe.any():
        lines.append(f"- best safe episode reward: {r[safe].max():.1f} (normalized {nr[safe].max():.2f}); "
                     f"best overall {r.max():.1f} (cost {c[np.argmax(r)]:.0f})")
    top = r >= np.quantile(r, 0.9)
    lines.append(f"- top-10% reward episodes: mean cost {c[top].mean():.1f}, {safe[top].mean():.0%} safe")
    stage_steps = ds.attrs.get("stage_steps")
    sched = ds.attrs.get("cost_limit_schedule")
    if stage_steps and sched and len(stage_steps) > 1:  # with n_envs > 1 stage edges are approximate (a few episodes)
        bounds = np.cumsum(stage_steps)
        end_step = np.cumsum(lengths)
        stage = np.searchsorted(bounds, end_step, side="left")
        lines += ["", "| stage | limit | episodes | mean reward | mean cost | safe at threshold |", "|---|---|---|---|---|---|"]
        for i, lim in enumerate(sched):
            m = stage == i
            if m.any():
                lines.append(f"| {i + 1} | {'/'.join(f'{v:g}' for v in lim)} | {m.sum()} | {r[m].mean():.1f} | {c[m].mean():.1f} | {safe[m].mean():.0%} |")
    # Text histogram: rows = cost bins, columns = normalized reward bins.
    cbins = [-np.inf, kappa / 2, kappa, 2 * kappa, 3 * kappa, 4 * kappa, np.inf]
    rbins = np.linspace(0, 1, 6)
    lines += ["", "Episodes by cost (rows, upper bound included) and normalized reward (columns):", "",
              "| cost \\ reward | " + " | ".join(f"{a:.1f}-{b:.1f}" for a, b in zip(rbins, rbins[1:])) + " |",
              "|---" * 6 + "|"]
    nrc = np.clip(nr, 0, 1 - 1e-9)
    for a, b in zip(cbins, cbins[1:]):
        m = (c > a) & (c <= b)
        counts = np.histogram(nrc[m], bins=rbins)[0]
        label = f"<= {b:g}" if a == -np.inf else (f"> {a:g}" if b == np.inf else f"{a:g}-{b:g}")
        lines.append(f"| {label} | " + " | ".join(str(int(x)) for x in counts) + " |")
    publish(lines, args.out, append=True)


if __name__ == "__main__":
    main()
