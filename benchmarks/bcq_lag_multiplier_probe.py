"""Does a trained BCQ-Lag cost critic rank actions? Evaluate one model with its multipliers forced.

If the cost falls as the forced multiplier rises, the critics are informative and an unsafe policy
means the multiplier did not engage during training (benchmarks/results/ballcircle_quality.md,
run 6 diagnosis)::

    uv run --frozen --all-extras python benchmarks/bcq_lag_multiplier_probe.py model.zip \
        --multipliers 0 2 10 50 --episodes 10
"""

from __future__ import annotations

import argparse


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("--multipliers", type=float, nargs="+", default=[0.0, 2.0, 10.0, 50.0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1000)
    args = ap.parse_args()

    import torch as th

    th.set_num_threads(1)
    from diam.algos.bcq_lag import BCQLag
    from diam.evaluation import evaluate_model

    model = BCQLag.load(args.model)
    print(f"trained multipliers: {model.lagrangian.multipliers.round(3).tolist()}")
    print("| forced multiplier | normalized reward | normalized cost |\n|---|---|---|")
    for lam in args.multipliers:
        model.policy.multipliers.fill_(lam)
        r = evaluate_model(model, args.episodes, seed=args.seed).to_dict()
        costs = ", ".join(f"{c:.2f}" for c in r["normalized_costs"].values())
        print(f"| {lam:g} | {r['normalized_reward']:.3f} | {costs} |", flush=True)


if __name__ == "__main__":
    main()
