"""What BCQ-Lag's cost critic reads at the end of training, beside the data's own cost level.

For each of the bench's trained BCQ-Lag models of a method (its model files, seeds in order),
the multiplier's input at the last step (the executed candidate's cost value on the weighted
data's next states, in episode-cost units) averaged over 20 weighted batches of 2,048, and the
weighted data's mean episode cost from the bench's weigh job; the bench's measured cost beside.

    uv run --frozen --all-extras python benchmarks/critic_estimate.py DroneCircle DIAM [table1]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch as th

from bench_paths import data_and_weights, model_files
from diam.errors import DiamError


def main(task: str, method: str, experiment: str = "table1") -> None:
    from diam.algos.bcq_lag.bcq_lag import BCQLag

    th.set_num_threads(1)
    try:
        data, weights = data_and_weights(task, method, experiment)
        models = model_files(task, method, experiment)
    except DiamError as exc:
        sys.exit(f"error: {exc}")
    weighted_cost = json.loads((Path(weights).parent / "result.json").read_text())["weighted_costs"]
    print(f"{task} {method}: weighted data's mean episode cost {', '.join(f'{c:.1f}' for c in weighted_cost)}")
    print("| seed | critic's estimate (per episode) | bench's measured cost (per episode) | multiplier |")
    print("|---|---|---|---|")
    for path in models:
        result = json.loads((Path(path).parent / "result.json").read_text())
        model = BCQLag.load(path, device="cpu")
        model.set_dataset(str(data), str(weights))
        reads = [model.episode_cost_at(model.sample_batch(2048).next_observations) for _ in range(20)]
        limits = result["eval"]["normalization"]["cost_limits"]
        measured = [c * lim for c, lim in zip(result["normalized_costs"], limits)]
        print(f"| {result['params']['seed']} | {', '.join(f'{x:.1f}' for x in np.mean(reads, 0))} | "
              f"{', '.join(f'{x:.1f}' for x in measured)} | {', '.join(f'{m:.2f}' for m in result['multipliers'])} |")


if __name__ == "__main__":
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    main(*sys.argv[1:])
