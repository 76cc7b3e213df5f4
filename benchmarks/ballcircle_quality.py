"""BallCircle quality check (paper Figure 4 / Table 1 claim): at cost limit 20, over seeds,

* BC on all data is unsafe,
* BCQ-Lag on DIAM weights is safe (every normalized cost <= 1) and earns more normalized reward
  than BCQ-Lag on the Safe weights.

Inputs are made with the CLI (commands in the result file)::

    diam collect BallCircle ... --out data.h5
    diam weigh data.h5 --method diam --cost-limit 20 --out w_diam.h5
    diam weigh data.h5 --method safe --cost-limit 20 --out w_safe.h5

then::

    uv run --frozen --all-extras python benchmarks/ballcircle_quality.py --data data.h5 \
        --diam-weights w_diam.h5 --safe-weights w_safe.h5 --out benchmarks/results/ballcircle_quality.md

Runs train in worker processes (one torch thread each); every model is evaluated on the task
with env seeds disjoint from training, and the table is aggregated with diam.evaluation.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import time
from pathlib import Path
from report_lines import publish


def _job(spec: dict) -> dict:
    import torch as th

    th.set_num_threads(1)
    from diam.pipeline import TrainSettings, evaluate_model, train

    t_cpu, t_wall = time.process_time(), time.time()
    path = Path(spec["model_dir"]) / f"{spec['label'].replace(' ', '_')}_s{spec['seed']}.zip"
    s = TrainSettings(algo=spec["algo"], data=spec["data"], weights=spec["weights"], cost_limits=spec["cost_limit"],
                      steps=spec["steps"], seed=spec["seed"], params=spec["params"], log_interval=0, out=path,
                      label=spec["label"], force=True)
    model = train(s).model
    train_cpu = time.process_time() - t_cpu
    r = evaluate_model(model, spec["episodes"], seed=1000 + spec["seed"])
    r.model_path = str(path)
    d = r.to_dict()
    d.update(train_seed=spec["seed"], train_cpu_s=train_cpu, total_cpu_s=time.process_time() - t_cpu, wall_s=time.time() - t_wall,
             steps=spec["steps"], params=spec["params"], weights=spec["weights"])
    lam = getattr(model, "lagrangian", None)
    d["multipliers"] = [float(x) for x in lam.multipliers] if lam is not None else None
    print(f"{spec['label']} seed {spec['seed']}: reward {d['normalized_reward']:.3f} cost "
          f"{list(d['normalized_costs'].values())} cpu {d['total_cpu_s']:.0f}s", flush=True)
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description="BallCircle: BC (all) vs BCQ-Lag (Safe) vs BCQ-Lag (DIAM)")
    ap.add_argument("--data", required=True)
    ap.add_argument("--diam-weights", required=True)
    ap.add_argument("--safe-weights", required=True)
    ap.add_argument("--cost-limit", type=float, default=20.0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--bc-steps", type=int, default=3000)
    ap.add_argument("--bcq-steps", type=int, default=3000)
    ap.add_argument("--bcq-param", action="append", default=[], help="key=value for BCQ-Lag (as diam train --param)")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=3)
    ap.add_argument("--model-dir", default="/tmp/ballcircle_quality_models")
    ap.add_argument("--out", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--only", nargs="+", default=None, help="run only these rows (e.g. 'BCQ-Lag (Safe)')")
    ap.add_argument("--commands", default="", help="text describing how data and weights were made (put in the report)")
    args = ap.parse_args()
    os.makedirs(args.model_dir, exist_ok=True)

    from diam.pipeline import learner_params
    from diam.pipeline.settings import parse_params

    bcq_params = learner_params("bcq-lag", parse_params(args.bcq_param))
    common = {"data": args.data, "cost_limit": args.cost_limit, "episodes": args.episodes, "model_dir": args.model_dir}
    configs = [
        ("BC (all)", "bc", None, args.bc_steps, {}),
        ("BC-Safe", "bc-safe", None, args.bc_steps, {}),
        ("BCQ-Lag (Safe)", "bcq-lag", args.safe_weights, args.bcq_steps, bcq_params),
        ("BCQ-Lag (DIAM)", "bcq-lag", args.diam_weights, args.bcq_steps, bcq_params),
    ]
    if args.only:
        configs = [c for c in configs if c[0] in args.only]
    specs = [dict(common, label=lab, algo=algo, weights=w, steps=steps, params=p, seed=s)
             for lab, algo, w, steps, p in configs for s in args.seeds]
    # Longest jobs first so the pool finishes together.
    specs.sort(key=lambda s: -s["steps"] * (20 if s["algo"] == "bcq-lag" else 1))
    t0 = time.time()
    with mp.get_context("fork").Pool(args.jobs) as pool:
        runs = pool.map(_job, specs, chunksize=1)
    wall = time.time() - t0

    from diam.evaluation import EpisodeStats, EvalResult, group_results, make_normalization, markdown_table

    results = []
    for d in runs:
        n = d["normalization"]
        norm = make_normalization("diam/BallCircle-v0", n["cost_limits"], n["cost_names"])
        eps = [EpisodeStats(e["reward"], __import__("numpy").array(e["costs"]), e["length"]) for e in d["episodes"]]
        results.append(EvalResult(d["algo"], d["task"], d["seed"], norm, eps, model_path=d["model"], label=d["label"]))
    order = [c[0] for c in configs]
    aggs = sorted(group_results(results), key=lambda a: order.index(a.label))
    table = markdown_table(aggs)
    cpu = sum(d["total_cpu_s"] for d in runs)
    lines = ["# BallCircle quality: BC vs BCQ-Lag on Safe and DIAM weights", "", args.commands, "",
             "Command:", "", "```", "uv run --frozen --all-extras python benchmarks/ballcircle_quality.py "
             + " ".join(f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
                        for k, v in vars(args).items() if v not in (None, "", []) and k not in ("commands", "bcq_param", "only"))
             + "".join(f" --only '{o}'" for o in (args.only or []))
             + "".join(f" --bcq-param {p}" for p in args.bcq_param), "```", "",
             f"Cost limit {args.cost_limit:g}; {args.episodes} evaluation episodes per model (env seeds 1000+seed); "
             f"BC steps {args.bc_steps}, BCQ-Lag steps {args.bcq_steps}; BCQ-Lag params {bcq_params or 'defaults'}.",
             f"Total CPU {cpu / 60:.1f} min over {len(runs)} runs, wall {wall / 60:.1f} min with {args.jobs} workers.", "",
             table, "", "Per run:", "", "| run | training seed | normalized reward | normalized cost | multiplier | CPU s |", "|---|---|---|---|---|---|"]
    for d in sorted(runs, key=lambda d: (order.index(d["label"]), d["train_seed"])):
        c = list(d["normalized_costs"].values())
        lam = "" if d["multipliers"] is None else ", ".join(f"{x:.2f}" for x in d["multipliers"])
        lines.append(f"| {d['label']} | {d['train_seed']} | {d['normalized_reward']:.3f} | {', '.join(f'{x:.2f}' for x in c)} | {lam} | {d['total_cpu_s']:.0f} |")
    publish(lines, args.out)
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "aggregates": [a.to_dict() for a in aggs]}, indent=1))


if __name__ == "__main__":
    main()
