"""Does BCQ-Lag's behaviour model reproduce the weighted data's policy? BC against the VAE.

BC on DIAM's DroneRun weights is safe while BCQ-Lag on the same weights is unsafe even with its
policy reduced to the VAE (issue 13). This trains, on one dataset and its weights, BC and
BCQ-Lag's VAE alone (``phi=0``: no perturbation, ``n_action_samples=1``: the decoder at z = 0),
with the same seed and steps, and reports for each the measured reward and cost, plus how far the
VAE's decoded action sits from BC's on the weighted data's states.

    python benchmarks/behaviour_model.py $(python benchmarks/bench_paths.py DroneRun DIAM) \
        --steps 6000 --episodes 10 [--vae-param vae_beta=0.05 ...] [--json rows.jsonl]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import torch as th

from diam.algos import BC, BCQLag
from diam.errors import DiamError
from diam.pipeline.jobs import evaluate_model
from diam.pipeline.settings import learner_params, parse_params


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--weights", required=True)
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--precision", default="fp32")
    ap.add_argument("--vae-param", action="append", default=[], help="BCQ-Lag key=value, as `diam train --param`")
    ap.add_argument("--skip-bc", action="store_true")
    ap.add_argument("--json", help="append one JSON line per learner here")
    args = ap.parse_args()

    learners = {} if args.skip_bc else {"BC": BC("MlpPolicy", dataset=args.data, weights=args.weights, seed=args.seed, precision=args.precision)}
    cfg = learner_params("bcq-lag", {"phi": 0.0, "n_action_samples": 1, **parse_params(args.vae_param)})
    learners["VAE " + json.dumps(cfg, sort_keys=True)] = BCQLag(
        dataset=args.data, weights=args.weights, seed=args.seed, precision=args.precision, **cfg)
    rows = []
    for name, model in learners.items():
        t0 = time.perf_counter()
        model.learn(args.steps)
        train_s = time.perf_counter() - t0
        r = evaluate_model(model, args.episodes, seed=args.seed)
        rows.append({"learner": name, "steps": args.steps, "seed": args.seed, "train_s": round(train_s, 1),
                     "reward": r.normalized_reward, "cost": float(r.normalized_costs.max())})
        print(json.dumps(rows[-1]), flush=True)

    if "BC" in learners:
        bc, vae_model = learners["BC"], list(learners.values())[-1]
        batch = vae_model.sample_batch(4096)
        with th.no_grad():
            a_bc = bc.policy(batch.observations)
            a_vae = vae_model.policy(batch.observations)
        data = batch.actions
        print(json.dumps({
            "mse_bc_vs_data": float((a_bc - data).pow(2).mean()),
            "mse_vae_vs_data": float((a_vae - data).pow(2).mean()),
            "mse_vae_vs_bc": float((a_vae - a_bc).pow(2).mean()),
            "mean_abs_action_bc": float(a_bc.abs().mean()), "mean_abs_action_vae": float(a_vae.abs().mean()),
        }), flush=True)
    if args.json:
        with open(args.json, "a") as fh:
            for row in rows:
                fh.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    try:
        main()
    except DiamError as exc:
        sys.exit(f"error: {exc}")
