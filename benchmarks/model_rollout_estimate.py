"""Does a learned dynamics model read a saved policy's episode cost where its critics do not?

A screen before training with it (issue 32: "an estimate read where the policy goes"). For each
saved BCQ-Lag model of a bench experiment, a :class:`~diam.algos.common.dynamics.DynamicsEnsemble`
is fitted on every transition of the model's dataset, and three readings are set side by side:

- replay: the recorded actions of data episodes replayed open-loop in the model from their first
  states, against the costs those episodes had (the model's own multi-step error on the data);
- model: the saved policy (``predict``'s candidate choice) rolled out in the model from the
  data's first states for the episode length, its imagined costs summed;
- the episode cost the policy measures in the task itself, and the "relative" estimate its
  multipliers read now (the weighted data's cost plus the critics' gap at the data's states).

If the model's reading lands near the measured cost where the relative estimate does not, a
model-based estimate is worth training with; if the replay already misses, the model cannot tell.

    diam bench table2 --task CarCircle-MultiVel        # trains the models this reads
    python benchmarks/model_rollout_estimate.py --experiment table2 --task CarCircle-MultiVel \\
        --method DIAM --method Safe --method Vanilla --model-seed 0 \\
        --out benchmarks/results/model_rollout_estimate_CarCircle-MultiVel.md
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from critic_along_policy import readings, relative_parts, saved_model_parser  # noqa: E402

from diam.algos.common.dynamics import fit_dynamics, replay, rollout  # noqa: E402
from diam.algos.common.targets import DEFAULT_EPISODE_LENGTH  # noqa: E402
from diam.algos.registry import algorithm_class  # noqa: E402
from diam.bench.session import prepare  # noqa: E402
from diam.bench.settings import BenchSettings  # noqa: E402
from diam.datasets import Trajectories, load_dataset, load_weights  # noqa: E402
from diam.errors import DiamError  # noqa: E402

fmt = lambda a: ", ".join(f"{x:.1f}" for x in np.atleast_1d(a))  # noqa: E731


def replay_check(dynamics, ds, n_episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Mean recorded and replayed episode cost (K,) of ``n_episodes`` random full-length data
    episodes, and the correlation of the two over episodes (first constraint)."""
    traj = Trajectories.from_dataset(ds)
    length = int(np.median(traj.lengths))
    full = np.flatnonzero(traj.lengths == length)
    pick = np.random.default_rng(seed).choice(full, size=min(n_episodes, len(full)), replace=False)
    rows = traj.starts[pick, None] + np.arange(length)  # (B, T)
    start = th.as_tensor(np.asarray(ds.observations[traj.starts[pick]], dtype=np.float32))
    actions = th.as_tensor(np.asarray(ds.actions[rows], dtype=np.float32))
    got = replay(dynamics, start, actions).episode_cost.mean(0)  # (B, K)
    true = traj.cost_returns[pick]
    corr = float(np.corrcoef(got[:, 0], true[:, 0])[0, 1]) if true[:, 0].std() > 0 else float("nan")
    return true.mean(0), got.mean(0), corr


def main() -> None:
    parser = saved_model_parser(__doc__.splitlines()[0], episodes=20)
    parser.add_argument("--starts", type=int, default=200, help="data first states the policy is rolled out from in the model")
    parser.add_argument("--fit-steps", type=int, default=8000, help="the model's gradient steps (BCQ-Lag's dynamics_fit_steps)")
    parser.add_argument("--members", type=int, default=5)
    parser.add_argument("--mean-paths", action="store_true", help="roll out each member's mean path (no draws from its spread)")
    args = parser.parse_args()
    th.set_num_threads(1)

    run = prepare(BenchSettings(experiment=args.experiment, tasks=(args.task,), methods=tuple(args.method), cache=args.cache))
    lines = ["| Method | seed | reward | measured episode cost ± se | model's reading (members' spread) | costliest member's | relative estimate now "
             "| multiplier |", "|---|---|---|---|---|---|---|---|"]
    fitted = {}  # dataset path -> (model, report, replay) : one fit per dataset
    for files in run.files():
        spec = next(m for m in run.plan.methods if m.label == files["method"])
        if spec.algo != "bcq-lag":
            raise DiamError(f"{files['method']} is {spec.algo}: this probe rolls out BCQ-Lag's policy")
        ds = load_dataset(files["dataset"])
        if float(np.mean(ds.terminals)) > 0:
            raise DiamError("this probe's rollouts run to the time-out: the dataset has terminal transitions")
        if files["dataset"] not in fitted:
            t0 = time.perf_counter()
            dyn, report = fit_dynamics(ds.observations, ds.actions, ds.next_observations, ds.rewards, ds.costs,
                                       n_members=args.members, steps=args.fit_steps, seed=0)
            fitted[files["dataset"]] = (dyn, report, replay_check(dyn, ds, 200, seed=0), time.perf_counter() - t0)
            print(f"fit {files['dataset']}: {report} in {fitted[files['dataset']][3]:.0f} s", flush=True)
        dyn, report, (true, replayed, corr), fit_s = fitted[files["dataset"]]
        weights = load_weights(files["weights"], ds)[0] if files["weights"] else None
        for seed, path in files["models"].items():
            if (args.model_seed is not None and seed not in args.model_seed) or path is None:
                continue
            model = algorithm_class("bcq-lag").load(path, device="cpu")
            model.set_dataset(ds, weights)
            starts = model.initial_observations[th.randperm(len(model.initial_observations), generator=th.Generator().manual_seed(seed))[: args.starts]]
            imagined = rollout(dyn, lambda s: model.policy._predict(s, deterministic=True), starts, int(model.max_episode_steps or DEFAULT_EPISODE_LENGTH),
                               seed=None if args.mean_paths else 0)
            got = readings(model, files["task"], args.episodes, args.seed)
            m, se = got["measured"].mean(0), got["measured"].std(0, ddof=1) / np.sqrt(len(got["measured"]))
            anchor, gap = relative_parts(model)
            lam = ", ".join(f"{x:.3g}" for x in model.lagrangian.multipliers)
            lines.append(f"| {files['method']} | {seed} | {got['reward'].mean():.1f} | {fmt(m)} ± {fmt(se)} | {fmt(imagined.mean_cost())} "
                         f"({fmt(imagined.member_spread())}) | {fmt(imagined.episode_cost.mean(1).max(0))} | {fmt(anchor + gap)} | {lam} |")
            print(lines[-1], flush=True)
    fits = [f"- {Path(p).parent.name}: held-out error (standardized; 1 = the mean's) state {r.state_error:.3f}, reward "
            f"{r.reward_error:.3f}, costs {r.cost_error:.3f} after {r.steps:,} steps in {s:.0f} s; replaying 200 data episodes' "
            f"actions: recorded cost {fmt(t)}, model's {fmt(g)} (correlation over episodes {c:.2f})"
            for p, (_, r, (t, g, c), s) in fitted.items()]
    if args.out:
        cmd = (f"python benchmarks/model_rollout_estimate.py --experiment {args.experiment} --task {args.task} "
               + " ".join(f'--method "{m}"' for m in args.method) + f" --episodes {args.episodes}"
               + "".join(f" --model-seed {m}" for m in args.model_seed or ()) + f" --fit-steps {args.fit_steps}" + (" --mean-paths" if args.mean_paths else ""))
        head = [f"# A dynamics model's reading of the saved policies' cost: {args.task}", "",
                f"`{cmd}` (after `diam bench {args.experiment} --task {args.task}`); {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; "
                f"{args.episodes} task episodes per model, {args.starts} imagined ones from the data's first states, "
                f"{args.members} model members.", "",
                "Model's reading: the saved policy rolled out in the fitted model for the episode length, its imagined "
                "costs summed (mean over members and starts; the spread is the std over members); relative estimate "
                "now: what the multipliers read (the weighted data's cost plus the critics' gap at the data's states).", "",
                "The model's fit:", "", *fits, ""]
        args.out.write_text("\n".join(head + lines) + "\n")
    else:
        print("\n".join(fits))


if __name__ == "__main__":
    main()
