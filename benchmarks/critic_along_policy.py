"""What BCQ-Lag's cost critic reads on its own policy's episodes, beside what those episodes cost.

The bench's "What the Lagrangian learners read" table compares the multiplier's estimate (read at
the data's states) with the measured episode cost. This probe splits the gap in two: it rolls the
saved policy out, reads the target cost critic at the states the policy itself visits (the
executed candidate's value, as training reads it) and compares it with the discounted cost-to-go
those episodes realized. If the critic is right on the policy's own states and wrong only at the
data's, the estimate is read in the wrong place; if it is wrong on the policy's own states too, the
critic itself does not follow the policy. Both are in episode-cost units (a discounted value divided
by the value one unit of episode cost has, ``_value_per_cost``); the realized cost-to-go past the
time-out, which the critic bootstraps through, continues at the episode's own mean rate.

The last two columns ask why: how far the cost critic's value moves over the whole action box at
a data state (the std over uniform random actions, averaged over 2,000 of the data's states)
against how far it moves between states. A critic that barely tells actions apart cannot follow
a policy: temporal-difference learning bootstraps through Q(s', pi(s')), and where Q ignores its
action that is the data's own next value, so its fixed point is the value of the data's
behaviour, whatever the policy does.

``--continue-steps N --chunks k`` trains each model k times N more gradient steps on its bench
weights and repeats the reading after each: how the multiplier and the two readings move on.
With ``--freeze-multipliers`` the multipliers stay where training left them, so the policy moves
only as its critics do: whether more temporal-difference steps alone bring the critic to what
its policy costs (the step budget) or not (what the critic can represent).

    diam bench claims --task CarCircle          # trains the models this reads
    python benchmarks/critic_along_policy.py --task CarCircle --method DIAM --method "BCQ-Lag-Safe" \\
        --out benchmarks/results/critic_along_policy_CarCircle.md
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch as th

from diam.algos.registry import algorithm_class
from diam.bench.session import prepare
from diam.bench.settings import DEFAULT_CACHE, BenchSettings
from diam.datasets import load_dataset, load_weights
from diam.errors import DiamError
from diam.wrappers import make_env


def readings(model, task: str, episodes: int, seed: int) -> dict[str, np.ndarray]:
    """Roll ``model`` out; per constraint the measured episode cost, the critic's reading on the
    visited states and the realized discounted cost-to-go, both in episode units, and the reward."""
    env = make_env(task)
    g, k = model.gamma, model.n_costs
    measured, critic, realized, reward = [], [], [], []
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep)
        states, costs, total = [], [], 0.0
        done = False
        while not done:
            states.append(obs)
            action, _ = model.predict(obs[None], deterministic=True)
            obs, r, term, trunc, info = env.step(action[0])
            costs.append(np.asarray(info["costs"], dtype=np.float64).reshape(k))
            total += float(r)
            done = term or trunc
        c = np.asarray(costs)  # (T, K)
        to_go, acc = np.zeros_like(c), np.zeros(k)
        for t in range(len(c) - 1, -1, -1):
            acc = c[t] + g * acc
            to_go[t] = acc
        if trunc and not term:  # the critic bootstraps through time-outs: the tail at the episode's mean rate
            tail = c.mean(0) / (1 - g)
            to_go += g ** (len(c) - np.arange(len(c)))[:, None] * tail
        with th.no_grad():
            s = th.as_tensor(np.asarray(states, dtype=np.float32), device=model.device)
            values = model._candidates(s)[3].squeeze(-1).cpu().numpy().T  # (T, K): the executed candidate's
        per_unit = model._value_per_cost * model.cost_scale
        measured.append(c.sum(0))
        critic.append(values.mean(0) / per_unit)
        realized.append(to_go.mean(0) / model._value_per_cost)
        reward.append(total)
    return {k_: np.asarray(v) for k_, v in (("measured", measured), ("critic", critic), ("realized", realized), ("reward", reward))}


def action_spread(model, dataset, n_states: int = 2000, n_actions: int = 16, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Per constraint, in episode units: the target cost critic's (mean over heads) std over
    ``n_actions`` uniform actions at each of ``n_states`` data states, averaged over the states;
    and the std over those states of its mean over the actions."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(dataset.observations), size=min(n_states, len(dataset.observations)), replace=False)
    obs = th.as_tensor(np.asarray(dataset.observations[idx], dtype=np.float32), device=model.device)
    act_dim = model.action_space.shape[0]
    values = []
    with th.no_grad():
        for _ in range(n_actions):
            actions = th.as_tensor(rng.uniform(-1.0, 1.0, size=(len(idx), act_dim)).astype(np.float32), device=model.device)
            values.append(model.policy.split_q(model.policy.critic_target(obs, actions))[1].mean(1))  # (K, B)
    v = th.stack(values).cpu().numpy() / (model._value_per_cost * model.cost_scale)  # (actions, K, B)
    return v.std(0).mean(-1), v.mean(0).std(-1)


def initial_reading(model) -> np.ndarray:
    """What ``cost_estimate="initial"`` would read now: the executed candidate's cost value at the
    data's first states, in episode units (K,)."""
    with th.no_grad():
        executed = model._candidates(model.initial_observations)[3].squeeze(-1)
    return model.estimated_episode_cost(executed, "initial", model.cost_scale)


def relative_parts(model, n_batches: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """The "relative" estimate's two parts, read now on ``n_batches`` weighted batches (K,) each:
    the weighted data's own episode cost (its anchor) and the critics' gap between the executed
    candidate and the data's action, summed along the episode (the estimate is their sum)."""
    every = model.cost_anchor == "all"  # then the anchor is every transition's, the batch uniform
    anchor = np.asarray(model.all_data_episode_cost if every else model.weighted_episode_cost, dtype=np.float64)
    gaps = []
    for _ in range(n_batches):
        batch = model.sample_batch(uniform=every)
        gaps.append(model._relative_cost(batch, model.policy.scaler.to_unit(batch.actions)) - anchor)
    return anchor, np.mean(gaps, axis=0)


def row(label: str, seed: int, steps: int, model, got: dict, estimate, spread) -> str:
    lam = ", ".join(f"{m:.3g}" for m in model.lagrangian.multipliers)
    est = "" if estimate is None else ", ".join(f"{e:.1f}" for e in np.atleast_1d(estimate))
    m, c, r = got["measured"].mean(0), got["critic"].mean(0), got["realized"].mean(0)
    se = got["measured"].std(0, ddof=1) / np.sqrt(len(got["measured"]))
    fmt = lambda a: ", ".join(f"{x:.1f}" for x in a)  # noqa: E731
    ratio = ", ".join(f"{a / b:.2f}" if b else "n/a" for a, b in zip(c, r))
    anchor, gap = relative_parts(model)
    return (f"| {label} | {seed} | {steps:,} | {got['reward'].mean():.1f} | {fmt(m)} ± {fmt(se)} | {fmt(c)} | {fmt(r)} | {ratio} | "
            f"{est} | {fmt(anchor)} + {fmt(gap)} | {fmt(initial_reading(model))} | {lam} | {fmt(spread[0])} | {fmt(spread[1])} |")


def saved_model_parser(description: str, episodes: int) -> argparse.ArgumentParser:
    """The arguments of a probe of a bench experiment's saved BCQ-Lag models: which models, how
    many task episodes each is evaluated on, the cache and the report file."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--experiment", default="claims")
    parser.add_argument("--task", required=True)
    parser.add_argument("--method", action="append", required=True, help="a BCQ-Lag method label of the experiment")
    parser.add_argument("--episodes", type=int, default=episodes, help="evaluation episodes in the task per model")
    parser.add_argument("--seed", type=int, default=1000, help="first evaluation episode's seed")
    parser.add_argument("--model-seed", type=int, action="append", default=None, help="only these training seeds (default: all)")
    parser.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    parser.add_argument("--out", type=Path, default=None)
    return parser


def main() -> None:
    parser = saved_model_parser(__doc__.splitlines()[0], episodes=10)
    parser.add_argument("--continue-steps", type=int, default=0)
    parser.add_argument("--chunks", type=int, default=1)
    parser.add_argument("--freeze-multipliers", action="store_true", help="continue with the multipliers held")
    args = parser.parse_args()
    th.set_num_threads(1)

    run = prepare(BenchSettings(experiment=args.experiment, tasks=(args.task,), methods=tuple(args.method), cache=args.cache))
    lines = ["| Method | seed | gradient steps | reward | measured episode cost ± se | critic on own states | realized (discounted, episode units) "
             "| critic / realized | estimate in training | relative now: data's cost + critic's gap | at the first states | multiplier "
             "| critic's spread over actions | over states |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    pairs = []  # (critic, realized) per reading and constraint
    for files in run.files():
        spec = next(m for m in run.plan.methods if m.label == files["method"])
        if spec.algo != "bcq-lag":
            raise DiamError(f"{files['method']} is {spec.algo}: this probe reads BCQ-Lag's critics")
        ds = load_dataset(files["dataset"])
        weights = load_weights(files["weights"], ds)[0] if files["weights"] else None
        for seed, path in files["models"].items():
            if args.model_seed is not None and seed not in args.model_seed:
                continue
            if path is None:
                print(f"{files['method']} seed {seed}: no model yet (run the bench first)")
                continue
            model = algorithm_class("bcq-lag").load(path, device="cpu")
            model.set_dataset(ds, weights)
            if args.freeze_multipliers:
                model.lagrangian_update_every = 10**12  # (updates only when the step count is a multiple)
            estimate = json.loads((Path(path).parent / "result.json").read_text()).get("cost_estimates")
            for chunk in range(1 + (args.chunks if args.continue_steps else 0)):
                if chunk:
                    model.learn(args.continue_steps, reset_num_timesteps=False)
                    estimate = [model.logged_means.get(f"lagrangian/cost_estimate/{n}") for n in model.cost_names[: model.n_costs]]
                got = readings(model, files["task"], args.episodes, args.seed)
                pairs += list(zip(got["critic"].mean(0), got["realized"].mean(0)))
                lines.append(row(files["method"], seed, model._n_updates, model, got, estimate, action_spread(model, ds)))
                print(lines[-1], flush=True)
    if len(pairs) >= 2:
        critic, realized = np.asarray(pairs).T
        slope, intercept = np.polyfit(realized, critic, 1)
        lines += ["", f"Critic against realized over the {len(pairs)} readings (least squares): slope {slope:.2f}, intercept "
                  f"{intercept:.1f} (a critic that follows its policy: slope 1, intercept 0); readings {critic.min():.1f} to "
                  f"{critic.max():.1f} where the realized cost ran {realized.min():.1f} to {realized.max():.1f}."]
        print(lines[-1])
    if args.out:
        cmd = (f"python benchmarks/critic_along_policy.py "
               + (f"--experiment {args.experiment} " if args.experiment != "claims" else "") + f"--task {args.task} " + " ".join(f'--method "{m}"' for m in args.method)
               + f" --episodes {args.episodes}" + "".join(f" --model-seed {m}" for m in args.model_seed or ())
               + (f" --continue-steps {args.continue_steps} --chunks {args.chunks}" if args.continue_steps else "")
               + (" --freeze-multipliers" if args.freeze_multipliers else ""))
        head = [f"# BCQ-Lag's cost critic on its own policy's episodes: {args.task}", "",
                f"`{cmd}` (after `diam bench {args.experiment} --task {args.task}`); {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
                f"{args.episodes} episodes per reading.", "",
                "Critic on own states: the target cost critic's value of the executed candidate at the states the policy visits; "
                "realized: the discounted cost-to-go those episodes had (past the time-out at the episode's mean rate); both "
                "in episode-cost units. Estimate in training: what the multiplier last compared with the limit (at the data's states); "
                "relative now: the `cost_estimate=\"relative\"` reading of the model now, split into its anchor (the weighted data's own "
                "episode cost) and the critics' gap between the executed candidate and the data's action (over 20 weighted batches); "
                "at the first states: what `cost_estimate=\"initial\"` reads of the model now (the executed candidate's value at the data's first states). "
                "Spread over actions: the target cost critic's std over 16 uniform random actions at a data state, averaged "
                "over 2,000 of the data's states; over states: the std of its action-mean across those states (episode units).", ""]
        args.out.write_text("\n".join(head + lines) + "\n")


if __name__ == "__main__":
    main()
