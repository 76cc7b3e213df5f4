"""BCQ-Lag: how many candidates `predict` picks among, measured on trained models (issue 12).

BCQ-Lag's critic targets and cost estimate score ``n_action_samples`` (5) perturbed VAE actions
per state; `predict` used to pick among 10 fixed candidates, a greedier policy than the one the
Lagrangian controls. Predict now follows ``n_action_samples``. This script re-evaluates models
trained before the change (their weights are what a retrain gives: the candidate count never
enters training) both ways, with `diam eval` as benchmarks/lagrangian_calibration.py runs it
(20 episodes, env seed = training seed), and with ``--update`` makes the new count the run's
result (``eval.json``; the 10-candidate one is kept as ``final_c10.json``).

    uv run --frozen --all-extras python benchmarks/bcq_lag_candidates.py runs/calib/bcq-lag_* --update \
        --out benchmarks/results/bcq_lag_candidates.md
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from report_lines import publish


def evaluate(model: Path, seed: int, out: Path, episodes: int) -> dict:
    subprocess.run([sys.executable, "-m", "diam.cli", "eval", str(model), "--episodes", str(episodes), "--seeds",
                    str(seed), "--out", str(out), "--force"], check=True, capture_output=True)
    return json.loads(out.read_text())["results"][0]


def summary(r: dict) -> str:
    return f"{r['normalized_reward']:.3f} / {max(dict(r['normalized_costs']).values()):.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="run folders of lagrangian_calibration.py (model.zip, eval.json)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--update", action="store_true", help="make the n_action_samples evaluation the run's result")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    from diam.algos.bcq_lag import BCQLag

    lines = ["# BCQ-Lag: predict's candidate count against the trained models", "",
             "`benchmarks/bcq_lag_candidates.py` (see its docstring); normalized reward / cost, 20 episodes, "
             "env seed = training seed. Models trained with 5 sampled actions per state.", "",
             "| run | 10 candidates (old predict) | n_action_samples candidates (now) |", "|---|---|---|"]
    for folder in args.runs:
        done = folder / "eval.json"
        if not done.exists() or not (folder / "model.zip").exists():
            continue
        seed = int(folder.name.rsplit("_s", 1)[1])
        model = BCQLag.load(folder / "model.zip")
        n = model.n_action_samples
        old_file = folder / "final_c10.json"
        if old_file.exists():  # already updated: the 10-candidate result is kept here
            old = json.loads(old_file.read_text())["results"][0]
        else:
            model.policy.set_eval_candidates(10)
            model.save(folder / "model_c10.zip")
            old = evaluate(folder / "model_c10.zip", seed, old_file, args.episodes)
        model.policy.set_eval_candidates(n)
        model.save(folder / f"model_c{n}.zip")
        new = evaluate(folder / f"model_c{n}.zip", seed, folder / f"final_c{n}.json", args.episodes)
        lines.append(f"| {folder.name} | {summary(old)} | {summary(new)} |")
        print(lines[-1], flush=True)
        if args.update:
            record = json.loads(done.read_text())
            record["final"] = new
            record["eval_candidates"] = n
            done.write_text(json.dumps(record))
    publish(lines, args.out)


if __name__ == "__main__":
    main()
