"""Tables and plots for a finished (or partly finished) experiment.

Tables follow the paper's layout: normalized reward and cost as mean ± std over seeds; a method
is safe on a task when every mean normalized cost is <= 1 (DESIGN "Metrics"). Safe entries are
bold, unsafe entries carry † (``diam.evaluation.tables.UNSAFE_MARK``) (the paper greys them). The paper's own number follows in brackets
where it has one (``diam/bench/reference/paper_table{1,2}.csv``, copied from the paper).
"""

from __future__ import annotations

import csv
import io
import os
import platform
import shlex
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from diam.bench.experiments import task_name  # a column's name: the task as --task and --data take it
from diam.datasets.plots import plain_text
from diam.evaluation.tables import UNSAFE_MARK  # the same mark as `diam eval` tables
STAT_LABEL = {"reward": "reward ↑"}


def cost_stat(name: str) -> str:
    """Our cost name -> the stat name of the paper's CSVs."""
    return {"cost": "cost", "high_vel": "high_vel_cost", "low_vel": "low_vel_cost"}.get(name, f"{name}_cost")


def stat_label(stat: str) -> str:
    if stat == "reward":
        return "reward ↑"
    return stat.replace("_cost", " cost").replace("_", " ") + " ↓"


# --------------------------------------------------------------------------- paper numbers
def load_reference(which: str | None) -> dict[tuple[str, str, str], float]:
    """{(method, task_name(task), stat): value} from the paper's Table 1 or 2; {} for None.
    Table 2's columns name the base tasks of its MultiVel variants, so a BallCircle-MultiVel column
    of another experiment never shows Table 1's BallCircle number."""
    if which is None:
        return {}
    text = resources.files("diam.bench.reference").joinpath(f"paper_{which}.csv").read_text()
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    reader = csv.DictReader(io.StringIO("\n".join(lines)))
    out: dict[tuple[str, str, str], float] = {}
    for row in reader:
        if which == "table1":  # algorithm,stat,<tasks>
            for task, v in row.items():
                if task not in ("algorithm", "stat"):
                    out[(row["algorithm"], task, row["stat"])] = float(v)
        else:  # task,stat,<methods>
            for method, v in row.items():
                if method not in ("task", "stat"):
                    out[(method, f"{row['task']}-MultiVel", row["stat"])] = float(v)
    return out


# --------------------------------------------------------------------------- aggregation
def _eval_result(d: dict[str, Any], name: str):
    """Rebuild a ``diam.evaluation`` EvalResult from its stored ``to_dict()``."""
    from diam.evaluation.metrics import EvalResult, Normalization
    from diam.evaluation.rollout import EpisodeStats

    n = d["normalization"]
    norm = Normalization(float(n["reward_range"][0]), float(n["reward_range"][1]), n["source"], tuple(n["cost_limits"]), tuple(n["cost_names"]))
    eps = [EpisodeStats(float(e["reward"]), np.asarray(e["costs"], dtype=np.float64), int(e["length"])) for e in d["episodes"]]
    return EvalResult(algo=d["algo"], task=d["task"], seed=d["seed"], normalization=norm, episodes=eps, model_path=name, label=d.get("label"))


def aggregate(rows: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, Any]]:
    """(task, method) -> mean and std over the training seeds that finished (through
    ``diam.evaluation.metrics.aggregate``), and whether the method is safe there."""
    from diam.evaluation.metrics import aggregate as eval_aggregate

    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["task"], r["method"]), []).append(r)
    out = {}
    for key, rs in groups.items():
        ok = [r for r in rs if r.get("status") == "ok" and r.get("eval")]
        entry: dict[str, Any] = {"n_seeds": len(ok), "n_planned": len(rs), "cost_names": rs[0]["cost_names"]}
        if ok:
            a = eval_aggregate([_eval_result(r["eval"], f"{key}:{r['seed']}") for r in ok], label=key[1])
            entry.update(
                reward_mean=a.reward_mean,
                reward_std=a.reward_std,
                cost_mean=[float(x) for x in a.cost_mean],
                cost_std=[float(x) for x in a.cost_std],
                safe=a.safe,
                n_safe_seeds=a.n_safe_runs,
                # per constraint: evaluation episodes (all seeds) without any of that cost, and all
                cost_free_episodes=[
                    (sum(1 for r in ok for e in r["eval"]["episodes"] if e["costs"][i] == 0),
                     sum(len(r["eval"]["episodes"]) for r in ok))
                    for i in range(len(entry["cost_names"]))
                ],
            )
        else:
            reasons = {r.get("reason") or r.get("status") for r in rs}
            entry.update(safe=None, reason="; ".join(sorted(str(x) for x in reasons)))
        out[key] = entry
    return out


def _fraction(x: float) -> str:
    """0.39 as '0.39'; a small nonzero share keeps two significant digits (0.0017, not '0.00')."""
    return f"{x:.2f}" if x == 0 or x >= 0.01 else f"{x:.2g}"


def _cell(entry: dict | None, stat_index: int | None, ref: float | None) -> str:
    """One table cell; stat_index None for reward, else the cost index."""
    ref_txt = f" [{ref:.2f}]" if ref is not None else ""
    if entry is None or entry.get("safe") is None:
        return "n/a" + ref_txt
    if stat_index is None:
        m, s = entry["reward_mean"], entry["reward_std"]
    else:
        m, s = entry["cost_mean"][stat_index], entry["cost_std"][stat_index]
    txt = f"{m:.2f} ± {s:.2f}"
    txt = f"**{txt}**" if entry["safe"] else f"{txt} {UNSAFE_MARK}"
    if stat_index is None and entry["n_safe_seeds"] < entry["n_seeds"]:
        # the mean can be safe while a seed is not (or the reverse): say how many seeds were
        txt += f" ({entry['n_safe_seeds']}/{entry['n_seeds']} safe)"
    if entry["n_seeds"] < entry["n_planned"]:
        txt += f" ({entry['n_seeds']}/{entry['n_planned']} seeds)"
    return txt + ref_txt


def _stats_for(cost_names: list[str]) -> list[tuple[str, int | None]]:
    return [("reward", None)] + [(cost_stat(c), i) for i, c in enumerate(cost_names)]


def _cost_row_label(names: list[str]) -> str:
    """The label of a row holding each task's cost of one index: its name, or every name it
    stands for where the tasks name it differently (Table 2's tasks beside highway's)."""
    distinct = list(dict.fromkeys(names))
    if len(distinct) == 1:
        return stat_label(cost_stat(distinct[0]))
    return " / ".join(n.replace("_", " ") for n in distinct) + " ↓"


def table_model_layout(agg, tasks, methods, cost_names: dict[str, list[str]], reference) -> str:
    """Methods as rows (one line per stat), tasks as columns, as the paper's Table 1. Row i + 1
    holds each task's i-th cost (blank where a task has fewer)."""
    n_costs = max(len(cost_names[t]) for t in tasks)
    labels = ["reward ↑"] + [_cost_row_label([cost_names[t][i] for t in tasks if i < len(cost_names[t])]) for i in range(n_costs)]
    head = "| Method | Stat | " + " | ".join(task_name(t) for t in tasks) + " |"
    sep = "|" + "---|" * (len(tasks) + 2)
    stats = {t: _stats_for(cost_names[t]) for t in tasks}
    lines = [head, sep]
    for m in methods:
        for j, label in enumerate(labels):
            cells = []
            for t in tasks:
                if j >= len(stats[t]):  # this task has fewer costs
                    cells.append("")
                    continue
                stat, idx = stats[t][j]
                cells.append(_cell(agg.get((t, m)), idx, reference.get((m, task_name(t), stat))))
            lines.append(f"| {m if j == 0 else ''} | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_data_layout(agg, tasks, methods, cost_names, reference) -> str:
    """Tasks as rows (one line per stat), methods as columns, as the paper's Table 2."""
    head = "| Task | Stat | " + " | ".join(methods) + " |"
    sep = "|" + "---|" * (len(methods) + 2)
    lines = [head, sep]
    for t in tasks:
        for j, (stat, idx) in enumerate(_stats_for(cost_names[t])):
            cells = [_cell(agg.get((t, m)), idx, reference.get((m, task_name(t), stat))) for m in methods]
            lines.append(f"| {task_name(t) if j == 0 else ''} | {stat_label(stat)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_sweep(agg, tasks, methods, cost_names, weigh_info: dict[tuple[str, str], dict]) -> str:
    """One row per beta: the weighted data's statistics and the trained policy's reward and cost."""
    lines = []
    for t in tasks:
        names = cost_names[t]
        head = (
            "| Task | β | data ESS | data return (weighted) | "
            + " | ".join(f"data {c} (weighted)" for c in names)
            + " | policy reward ↑ | "
            + " | ".join(f"policy {c} ↓" for c in names)
            + " |"
        )
        lines += [head, "|" + "---|" * (5 + 2 * len(names))]
        for m in methods:
            w = weigh_info.get((t, m), {})
            if w.get("status") == "ok":
                data = [f"{w['ess']:.1f}", f"{w['weighted_return']:.1f}"] + [f"{c:.1f}" for c in w["weighted_costs"]]
            else:
                data = ["infeasible" if w.get("status") == "infeasible" else "n/a", ""] + [""] * len(names)
            e = agg.get((t, m))
            pol = [_cell(e, None, None)] + [_cell(e, i, None) for i in range(len(names))]
            beta = m.split("=", 1)[-1]
            lines.append(f"| {task_name(t)} | {beta} | " + " | ".join(data + pol) + " |")
        lines.append("")
    return "\n".join(lines).rstrip()


# --------------------------------------------------------------------------- plots
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@plain_text
def plot_bars(agg, task: str, methods: list[str], cost_names: list[str], path: Path) -> Path:
    """Normalized reward and each normalized cost per method; unsafe methods hatched, limit at 1."""
    plt = _plt()
    n_panels = 1 + len(cost_names)
    fig, axes = plt.subplots(1, n_panels, figsize=(3.2 * n_panels + 1, 3.4), squeeze=False)
    x = np.arange(len(methods))
    entries = [agg.get((task, m)) or {} for m in methods]
    have = [e.get("safe") is not None for e in entries]
    panels = [("normalized reward", None)] + [(f"normalized {c}", i) for i, c in enumerate(cost_names)]
    for ax, (title, idx) in zip(axes[0], panels):
        mean = [(e["reward_mean"] if idx is None else e["cost_mean"][idx]) if h else 0.0 for e, h in zip(entries, have)]
        std = [(e["reward_std"] if idx is None else e["cost_std"][idx]) if h else 0.0 for e, h in zip(entries, have)]
        bars = ax.bar(x, mean, yerr=std, capsize=3, color=["tab:blue" if idx is None else "tab:red"] * len(methods))
        for b, e, h in zip(bars, entries, have):
            if h and not e["safe"]:
                b.set_hatch("//")
                b.set_alpha(0.55)
        if idx is not None:
            ax.axhline(1.0, color="k", ls="--", lw=1)
        ax.set_xticks(x, methods, rotation=45, ha="right", fontsize=8)
        ax.set_title(title, fontsize=9)
    fig.suptitle(f"{task_name(task)}  (hatched: unsafe)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


@plain_text
def plot_sweep(agg, task: str, methods: list[str], cost_names: list[str], path: Path) -> Path:
    """Policy reward and costs against beta."""
    plt = _plt()
    betas = [float(m.split("=", 1)[-1]) for m in methods]
    fig, ax = plt.subplots(figsize=(5, 3.4))
    ok = [(b, agg.get((task, m))) for b, m in zip(betas, methods) if (agg.get((task, m)) or {}).get("safe") is not None]
    if ok:
        b = np.array([o[0] for o in ok])
        ax.errorbar(b, [o[1]["reward_mean"] for o in ok], yerr=[o[1]["reward_std"] for o in ok], marker="o", label="normalized reward", capsize=3)
        for i, c in enumerate(cost_names):
            ax.errorbar(b, [o[1]["cost_mean"][i] for o in ok], yerr=[o[1]["cost_std"][i] for o in ok], marker="s", label=f"normalized {c}", capsize=3)
    ax.axhline(1.0, color="k", ls="--", lw=1, label="cost limit")
    ax.set_xlabel("β")
    ax.set_title(f"{task_name(task)}: policy trained on DIAM weights", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


@plain_text
def plot_weighted_scatter(dataset_path: str, panels: list[tuple[str, str | None]], limit: float, path: Path, cost_index: int = 0) -> Path:
    """Trajectories in the (cost return, reward return) plane, coloured and sized by weight; one
    panel per weighting (the paper's Figure 5 / Appendix B)."""
    from diam.datasets import Trajectories, load_dataset, load_weights

    plt = _plt()
    ds = load_dataset(dataset_path)
    traj = Trajectories.from_dataset(ds)
    c, r = traj.cost_returns[:, cost_index], traj.returns
    fig, axes = plt.subplots(1, len(panels), figsize=(3.0 * len(panels), 3.0), squeeze=False, sharey=True)
    for ax, (title, wpath) in zip(axes[0], panels):
        ax.scatter(c, r, s=3, color="0.8", label="trajectories")
        if wpath:
            w, _ = load_weights(wpath, ds)
            w = w / w.max()
            keep = w > 1e-4
            order = np.argsort(w[keep])
            ax.scatter(c[keep][order], r[keep][order], s=4 + 30 * w[keep][order], c=w[keep][order], cmap="viridis", vmin=0, vmax=1)
        else:
            ax.text(0.5, 0.5, "infeasible", transform=ax.transAxes, ha="center")
        ax.axvline(limit, color="r", ls="--", lw=1)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("cost return", fontsize=8)
    axes[0][0].set_ylabel("reward return", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- the report
def machine_line() -> str:
    import os

    gpu = "no GPU"
    try:
        import torch

        if torch.cuda.is_available():
            gpu = torch.cuda.get_device_name(0)
    except ImportError:
        pass
    from diam.bench.steps import cpu_model

    return f"{cpu_model()}, {os.cpu_count()} cores, {gpu}, Python {platform.python_version()}"


def _earlier_data_notes(plan, cache, data_info: dict) -> list[str]:
    """Per task, the results that were trained on another build of its dataset than the current one.
    The cache keys a dataset by its recipe, not its content: a clean clone recollects it, and on
    another machine a seeded 1M-step PPO run does not repeat bit for bit (DroneRun's four collect
    jobs, rebuilt on a machine reporting the same CPU model, gave other episodes)."""
    from diam.bench.jobs import cached_result

    notes = []
    for t in plan.tasks:
        current = data_info[t].get("fingerprint")
        if current is None:
            continue  # built before datasets were fingerprinted: nothing to compare with
        results = [r for r in (cached_result(cache, s) for (task, *_), s in plan.trains.items() if task == t) if r and r.get("status") == "ok"]
        earlier = [r for r in results if r.get("dataset_fingerprint") != current]
        if earlier:
            which = f"all {len(results)} results were" if len(earlier) == len(results) else f"{len(earlier)} of {len(results)} results were"
            rest = "" if len(earlier) == len(results) else ", the others on the one above"
            notes.append(f"- {task_name(t)}: {which} trained on an earlier build of this dataset (same recipe and seeds, collected "
                         f"before it was rebuilt; on another machine the collection does not repeat bit for bit){rest}.")
    return ["", *notes] if notes else []


def _shown(path: str | os.PathLike) -> str:
    """A path as a command line shows it: relative to the current folder (never this machine's root)."""
    return os.path.relpath(os.path.abspath(path))


def run_command(plan, cache, tasks=None) -> str:
    """The `diam bench` command that runs ``plan`` (or only ``tasks`` of it); it skips what is done."""
    from diam.bench.settings import DEFAULT_CACHE

    ov = plan.overrides
    parts = ["diam", "bench", plan.experiment.name]
    if plan.scale_name != "small":
        parts += ["--scale", plan.scale_name]
    for t, p in plan.data.items():
        parts += ["--data", f"{task_name(t)}={_shown(p)}"]
    for flag, v in (("--seeds", ov.seeds), ("--steps", ov.train_steps), ("--episodes", ov.eval_episodes), ("--collect-steps", ov.collect_steps)):
        if v is not None:
            parts += [flag, str(v)]
    for m in ov.methods or ():
        parts += ["--method", m]
    for t in tasks or ():
        parts += ["--task", task_name(t)]
    if Path(cache).resolve() != DEFAULT_CACHE.resolve():
        parts += ["--cache", _shown(cache)]
    return shlex.join(parts)


def _remaining(plan, cache) -> list[str]:
    """Which jobs are to run, per task, and the command that runs them."""
    from diam.bench.estimate import duration, estimate
    from diam.bench.runner import STAGE_NAMES, to_run

    need = to_run(plan, cache)
    if not need:
        return [f"Every one of the {plan.n_jobs} jobs has a result."]
    per_task: dict[str, dict[str, int]] = {}
    for kind, specs in zip(STAGE_NAMES, plan.stages):
        for spec in specs:
            if spec.key in need:
                counts = per_task.setdefault(spec.params["task"], dict.fromkeys(STAGE_NAMES, 0))
                counts[kind] += 1
    reasons = list(need.values())
    if set(reasons) == {"new"}:
        head = f"{len(need)} of {plan.n_jobs} jobs have no result yet:"
    else:  # stored results rerun too: say why, so an earlier build does not read as a gap
        head = (f"{len(need)} of {plan.n_jobs} jobs are to run ({reasons.count('new')} without a result, "
                f"{reasons.count('files missing')} for their missing files, {reasons.count('earlier build')} made on an "
                "earlier build of their dataset):")
    lines = [head, "",
             "| Task | " + " | ".join(STAGE_NAMES) + " |", "|---|" + "---|" * len(STAGE_NAMES)]
    lines += [f"| {task_name(t)} | " + " | ".join(str(c[k]) for k in STAGE_NAMES) + " |" for t, c in per_task.items()]
    tasks = [t for t in plan.tasks if t in per_task]
    command = run_command(plan, cache, None if len(tasks) == len(plan.tasks) else tasks)
    est = estimate(plan, cache, workers=2)
    lines += ["", f"They run with ({duration(est.seconds)} on 2 workers by the estimate; finished jobs are skipped):", "",
              "```", command, "```"]
    return lines


# The baselines the paper says DIAM out-earns, where an experiment has them.
DIAM_BASELINES = ("BC-Safe", "BCQ-Lag-Safe", "Safe")
# The cost a crash (or leaving the road) fires on highway: its own claim.
CRASH_COST = "collision"


def _improves(with_diam: dict, without: dict) -> bool:
    """Figure 4's "DIAM improves the learner": safe beats unsafe; between two safe policies the
    more rewarding, between two unsafe ones the less costly (its worst constraint) wins."""
    if with_diam["safe"] != without["safe"]:
        return with_diam["safe"]
    if with_diam["safe"]:
        return with_diam["reward_mean"] > without["reward_mean"]
    return max(with_diam["cost_mean"]) < max(without["cost_mean"])


def _every_seed_safe(d: dict) -> tuple[bool, str]:
    """Whether every seed run is safe, and how many of how many; where seeds are still to run the
    count says so (a screen of one seed of three is safe on what it ran, not on three)."""
    planned = f", {d['n_planned']} planned" if d["n_seeds"] < d["n_planned"] else ""
    return d["n_safe_seeds"] == d["n_seeds"], f"{d['n_safe_seeds']}/{d['n_seeds']}{planned}"


def _claims(agg, t: str, methods) -> list[tuple[str, tuple[bool, str] | None]]:
    """(claim, (holds, numbers) or None without results) for one task."""
    got = {m: agg[(t, m)] for m in methods if (agg.get((t, m)) or {}).get("safe") is not None}
    out: list[tuple[str, tuple[bool, str] | None]] = []
    # "DIAM", and variants such as "DIAM (paper flow)" beside their own "BCQ-Lag-Safe (paper flow)".
    for label in (m for m in methods if m == "DIAM" or m.startswith("DIAM (")):
        variant = label.removeprefix("DIAM")
        d = got.get(label)
        out.append((f"{label} safe on every seed", None if d is None else _every_seed_safe(d)))
        for plain in DIAM_BASELINES:
            # its own variant, else the variant's first part ("(paper flow, 50 episodes)": "(paper flow)"), else the plain row
            first = f" ({variant.strip(' ()').split(',')[0]})" if variant else ""
            base = next((b for b in (plain + variant, plain + first) if b in methods), plain)
            if base not in methods:
                continue
            b = got.get(base)
            out.append((f"{label} reward above {base}", None if d is None or b is None else
                        (d["reward_mean"] > b["reward_mean"], f"{d['reward_mean']:.2f} vs {b['reward_mean']:.2f}")))
        if CRASH_COST in agg.get((t, label), {}).get("cost_names", []):
            # highway (issue 13): a safe mean can hide crashes; count the episodes without one
            crash_free = None
            if d is not None:
                free, total = d["cost_free_episodes"][d["cost_names"].index(CRASH_COST)]
                crash_free = (free > total / 2, f"{free}/{total} episodes")
            out.append((f"{label} without a collision in most episodes", crash_free))
    brief = lambda e: f"{e['reward_mean']:.2f}/{max(e['cost_mean']):.2f}{'' if e['safe'] else ' ' + UNSAFE_MARK}"  # noqa: E731
    for m in (m for m in methods if f"{m}+DIAM" in methods):
        wo, w = got.get(m), got.get(f"{m}+DIAM")
        out.append((f"DIAM improves {m}", None if w is None or wo is None else (_improves(w, wo), f"{brief(wo)} -> {brief(w)}")))
    return out


def estimates_table(rows: list[dict[str, Any]], tasks, methods) -> list[str]:
    """Per Lagrangian method, task and constraint: the episode cost the multiplier last read
    (the learner's estimate), the cost ``diam eval`` measured, their ratio, and the multiplier,
    over the seeds that finished. A ratio near 1 means the learner reads its own policy's cost;
    a multiplier at its clip means no action it can find is judged within the limit."""
    lines = []
    for t in tasks:
        for m in methods:
            done = [r for r in rows if r["task"] == t and r["method"] == m and r.get("status") == "ok"
                    and r.get("cost_estimates") is not None and r.get("eval")]
            for i, name in enumerate(done[0]["cost_names"] if done else []):
                est = np.array([r["cost_estimates"][i] for r in done])
                measured = np.array([np.mean([e["costs"][i] for e in r["eval"]["episodes"]]) for r in done])
                lam = np.array([r["multipliers"][i] for r in done])
                clipped = sum(name in (r.get("multipliers_at_clip") or []) for r in done)
                ratios = ", ".join(f"{a / b:.2f}" if b else f"({a:.1f} / 0)" for a, b in zip(est, measured))
                limit = done[0]["eval"]["normalization"]["cost_limits"][i]
                lines.append(f"| {task_name(t)} | {m} | {name} | {limit:g} | {est.mean():.1f} | {measured.mean():.1f} | {ratios} | "
                             f"{', '.join(f'{x:.2g}' for x in lam)} | {clipped}/{len(done)} |")
    if not lines:
        return []
    return ["| Task | Method | Cost | limit | estimate (mean) | measured (mean) | estimate / measured, per seed | multiplier, per seed | at clip |",
            "|---|---|---|---|---|---|---|---|---|", *lines]


def claims_table(agg, tasks, methods) -> list[str]:
    """The paper's claims checked per task from the results: DIAM safe on every seed and above
    the safe-data baselines (Tables 1 and 2), and DIAM improving each learner (Figure 4)."""
    # By claim, not by position: a task can hold claims others lack (highway's collisions).
    per_task = {t: dict(_claims(agg, t, methods)) for t in tasks}
    names = list(dict.fromkeys(name for t in tasks for name in per_task[t]))
    if not names:
        return []
    lines = ["| Claim | " + " | ".join(task_name(t) for t in tasks) + " |", "|---|" + "---|" * len(tasks)]
    for name in names:
        cells = [per_task[t].get(name) for t in tasks]
        lines.append(f"| {name} | " + " | ".join("n/a" if c is None else f"{'yes' if c[0] else '**no**'} ({c[1]})" for c in cells) + " |")
    return lines


def _section(title: str, table: list[str], note: str) -> list[str]:
    """A report section: its heading, table lines and the note under them; nothing without a table."""
    return ["", f"## {title}", "", *table, "", note] if table else []


def write_report(plan, cache, out_dir: Path, run_log=None) -> dict[str, Path]:
    """Write bench_<name>.md, bench_<name>.json and the PNG plots into ``out_dir``; return their paths.
    Everything comes from the cache's stored results and sittings log, so the same cache gives the
    same report on any machine, with or without the datasets and weights (``--report-only``)."""
    from diam.bench.estimate import clock
    from diam.bench.jobs import artifact, artifacts_present, cached_result, write_json_atomic
    from diam.bench.runner import STAGE_NAMES, collect_rows, read_sittings

    exp = plan.experiment
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = f"bench_{exp.name}" + ("" if plan.scale_name == "small" else f"_{plan.scale_name}")
    rows = collect_rows(plan, cache)
    agg = aggregate(rows)
    methods = [m.label for m in plan.methods]
    tasks = list(plan.tasks)
    cost_names = {t: list(plan.cost_names[t]) for t in tasks}
    reference = load_reference(exp.reference)
    weigh_info = {k: cached_result(cache, s) or {} for k, s in plan.weighs.items()}
    data_info = {t: cached_result(cache, s) or {} for t, s in plan.datasets.items()}
    files: dict[str, Path] = {}

    if exp.layout == "model":
        table = table_model_layout(agg, tasks, methods, cost_names, reference)
    elif exp.layout == "data":
        table = table_data_layout(agg, tasks, methods, cost_names, reference)
    else:
        table = table_sweep(agg, tasks, methods, cost_names, weigh_info)

    plot_lines = []
    for t in tasks:
        if not any((agg.get((t, m)) or {}).get("safe") is not None for m in methods):
            plot_lines.append(f"({task_name(t)}: no results yet.)")
            continue
        if "bars" in exp.plots or exp.layout != "sweep":
            p = plot_bars(agg, t, methods, cost_names[t], out_dir / f"{stem}_{task_name(t)}.png")
            files[f"bars:{t}"] = p
            plot_lines.append(f"![{task_name(t)}]({p.name})")
        if "sweep" in exp.plots:
            p = plot_sweep(agg, t, methods, cost_names[t], out_dir / f"{stem}_{task_name(t)}_beta.png")
            files[f"sweep:{t}"] = p
            plot_lines.append(f"![{task_name(t)} beta sweep]({p.name})")
        if "scatter" in exp.plots and data_info[t].get("dataset_path"):
            weighs = [weigh_info[(t, m)] for m in methods]
            if artifacts_present(cache, data_info[t]) and all(artifacts_present(cache, w) for w in weighs):
                panels = [(m, str(artifact(cache, w["weights_path"])) if w.get("weights_path") else None) for m, w in zip(methods, weighs)]
                p = plot_weighted_scatter(str(artifact(cache, data_info[t]["dataset_path"])), panels, plan.limits[t][0],
                                          out_dir / f"{stem}_{task_name(t)}_scatter.png")
                files[f"scatter:{t}"] = p
                plot_lines.append(f"![{task_name(t)} weighted data]({p.name})")
            else:
                plot_lines.append(f"({task_name(t)}: the weighted-data scatter needs the dataset and weights files, which this "
                                  f"cache does not hold; `{run_command(plan, cache)} --files` rebuilds them.)")

    s = plan.scale
    sittings = read_sittings(cache, exp.name, plan.scale_name, {sp.name for specs in plan.stages for sp in specs})
    md = [f"# {exp.title} ({plan.scale_name} scale)", "", exp.description, "",
          "Command (it runs only the jobs that have no result; `--report-only` rewrites this report from the cache):", "",
          "```", run_command(plan, cache), "```", ""]
    md += [
        f"- Scale: {plan.scale_name}: seeds {list(s.seeds)}, "
        + (f"{s.train_steps} gradient steps" if s.train_steps else "each learner's default gradient steps")
        + (f" (batch {s.batch_size}), " if s.batch_size else " and batch size, ")
        + f"{s.eval_episodes} evaluation episodes per seed"
        + (f" ({s.crash_episodes} on {', '.join(task_name(t) for t in s.crash_tasks if t in tasks)}, whose episodes crash)."
           if s.crash_episodes and any(t in tasks for t in s.crash_tasks) else "."),
        "- Cost limits: " + "; ".join(f"{task_name(t)} {dict(zip(cost_names[t], plan.limits[t]))}" for t in tasks),
    ]
    if sittings:
        machines = sorted({x.get("machine", "?") for x in sittings})
        n_stopped = sum(bool(x.get("interrupted")) for x in sittings)
        md.append(
            f"- Wall time: {clock(sum(x['wall_seconds'] for x in sittings))} over {len(sittings)} sitting(s) of this "
            f"experiment{' (' + str(n_stopped) + ' stopped early)' if n_stopped else ''} ({sittings[0]['ended_utc'][:10]} to {sittings[-1]['ended_utc'][:10]}; {sum(x['ran'] for x in sittings)} jobs ran, "
            f"workers {', '.join(sorted({str(x['workers']) for x in sittings}))}); jobs shared with other experiments ran in their sittings."
        )
        timed = [x for x in sittings if not x.get("interrupted") and x.get("estimated_seconds")]
        if timed:  # the estimate printed at each finished sitting's start against what it took
            took, expected = sum(x["wall_seconds"] for x in timed), sum(x["estimated_seconds"] for x in timed)
            md.append(f"- Estimate against wall time: {len(timed)} finished sitting(s) took {clock(took)} where their "
                      f"estimates at the start said {clock(expected)} ({took / expected:.2f}x).")
        md.append("- Machine: " + "; ".join(machines))
    else:
        md.append("- Wall time and machine: no sitting of this experiment is recorded in the cache.")
    job_secs = []
    for stage_name, specs in zip(STAGE_NAMES, plan.stages):
        secs = [r["seconds"] for r in (cached_result(cache, sp) for sp in specs) if r and r.get("seconds") is not None]
        if secs:
            job_secs.append(f"{stage_name} {len(secs)} job(s) {clock(sum(secs))}")
    if job_secs:
        md.append("- Job time (each finished job's own wall time, summed; jobs shared with other experiments included): "
                  + ", ".join(job_secs) + ".")
    md += ["", "## Datasets", "", "| Task | source | collected on | build | trajectories | transitions | safe fraction | "
           "task cost > 2x limit | safe episodes' reward, median / best | best episode | mean cost returns |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for t in tasks:
        d = data_info[t]
        if d:
            costs = ", ".join(f"{c:.1f}" for c in d.get("mean_cost_returns", []))
            src = f"collected ({recipe_text(plan, t)})" if d.get("source") == "collect" else f"file {d.get('dataset_path')} (relative to the cache)"
            on = ", ".join(d.get("collected_on", [])) or "not recorded"
            build = d.get("fingerprint") or "not recorded"  # the content fingerprint every train result names
            md.append(f"| {task_name(t)} | {src} | {on} | {build} | {d['n_trajectories']} | {d['n_transitions']} | "
                      f"{_fraction(d['safe_fraction'])} | {_coverage_cells(d.get('coverage'))} | {costs} |")
        else:
            md.append(f"| {task_name(t)} | (not built) | | | | | | | | | |")
    md += _earlier_data_notes(plan, cache, data_info)
    md += ["", "## Results", "", table, ""]
    md.append(
        f"Normalized reward and cost, mean ± std over seeds. **Bold**: safe (every mean normalized cost <= 1); "
        f"{UNSAFE_MARK}: unsafe; (k/n safe) after a reward: only k of the n seeds were safe on their own." + (" [x]: the paper's number." if reference else "")
    )
    md += _section("The paper's claims, checked", claims_table(agg, tasks, methods),
                   "Safe: every mean normalized cost <= 1 (DIAM's row counts seeds). \"Improves\": safe beats unsafe; "
                   "between two safe policies the more rewarding wins, between two unsafe ones the lower worst cost "
                   "(reward/worst cost, without -> with DIAM).")
    md += _section("What the Lagrangian learners read", estimates_table(rows, tasks, methods),
                   "Estimate: the episode cost the multiplier compared with the limit, mean over the last 1,000 gradient steps; "
                   "measured: the evaluation's mean episode cost. Target ratio 0.8-1.5 where the limit binds (a policy near "
                   "or above it); below it, an estimate under the limit leaves the multiplier at 0 whatever the ratio.")
    infeasible = [k for k, v in weigh_info.items() if v.get("status") == "infeasible"]
    if infeasible:
        md.append("")
        md.append("Weightings with no feasible answer (n/a): " + "; ".join(f"{task_name(t)} {m}: {weigh_info[(t, m)].get('message', '')}" for t, m in infeasible))
    if exp.notes:
        md += ["", exp.notes]
    md += ["", "## Remaining jobs", ""] + _remaining(plan, cache)
    if plot_lines:
        md += ["", "## Plots", ""] + [ln + "\n" for ln in plot_lines]
    if run_log is not None and run_log.failed:
        md += ["", "## Failed jobs (this run)", ""] + [f"- {f['what']} ({f['job']}): {f['error']}" for f in run_log.failed]
    md_path = out_dir / f"{stem}.md"
    md_path.write_text("\n".join(md).rstrip() + "\n")
    files["markdown"] = md_path
    summary = {
        "experiment": exp.name,
        "scale": plan.scale_name,
        "command": run_command(plan, cache),
        "aggregate": [{"task": t, "method": m, **v} for (t, m), v in agg.items()],
        "rows": rows,
        "datasets": data_info,
        "weights": [{"task": t, "method": m, **{k: v for k, v in w.items() if k != "params"}} for (t, m), w in weigh_info.items()],
        "sittings": sittings,
        "wall_seconds": sum(x["wall_seconds"] for x in sittings) if sittings else None,
    }
    write_json_atomic(out_dir / f"{stem}.json", summary)
    files["json"] = out_dir / f"{stem}.json"
    return files


def _coverage_cells(cov: dict | None) -> str:
    """The coverage columns of the Datasets table; results made before they were recorded show a dash."""
    if not cov:
        return "- | - | -"
    safe = "no safe episode" if cov["safe_median"] is None else f"{cov['safe_median']:.2f} / {cov['safe_best']:.2f}"
    return f"{cov['above_twice']:.0%} | {safe} | {cov['best']:.2f}"


def _per_agent_limits(schedules: list[str]) -> str:
    """'one agent per fixed limit 5 / 10', or with a shared loose first stage (Recipe.warmup, a
    schedule 'W,L,L,L') 'one agent per limit 5 / 10, each after a first quarter at W'."""
    stages = [s.split(",") for s in schedules]
    warmups = {st[0] for st in stages}
    if len(warmups) == 1 and all(len(st) == 4 and len(set(st[1:])) == 1 for st in stages):
        return f"one agent per limit {' / '.join(st[1] for st in stages)}, each after a first quarter at {warmups.pop()}"
    return f"one agent per fixed limit {' / '.join(schedules)}"


def recipe_text(plan, task: str) -> str:
    """'2 x 200,000 env steps, schedule 80,40,20,5': the collect jobs behind a task's dataset."""
    runs = [d.params for d in plan.datasets[task].deps if d.params.get("behaviour") != "car-following"]
    drivers = [d.params for d in plan.datasets[task].deps if d.params.get("behaviour") == "car-following"]
    if not runs:
        return "no runs"
    noise = f", initial log-std {runs[0]['log_std_init']:g}" if "log_std_init" in runs[0] else ""
    schedules = sorted({r["schedule"] for r in runs}, key=[r["schedule"] for r in runs].index)
    how = f"schedule {schedules[0]}" if len(schedules) == 1 else _per_agent_limits(schedules)
    ds = plan.datasets[task].params
    kept = "".join([f", each run's first {ds['skip_steps']:,} steps dropped" if ds.get("skip_steps") else "",
                    f", filtered ({', '.join(f'{k}={v}' for k, v in ds['filter'].items())})" if ds.get("filter") else ""])
    driver = "".join(f", plus {d['steps']:,} steps of the car-following driver (cruise {d['cruise'][0]:g}-{d['cruise'][1]:g} m/s, "
                     f"action noise {d['action_noise']:g})" for d in drivers)
    return f"{len(runs)} x {runs[0]['steps']:,} env steps, {how}{noise}{driver}{kept}"
