"""Training curves from SB3 logs: reward, cost, multiplier and cost estimate against steps.

Every diam learner logs through SB3's logger, so ``progress.csv`` holds, per dump, the training
figures (``train/...``), the Lagrangian ones under one scheme for every learner
(``lagrangian/multiplier/<cost>``, ``lagrangian/cost_estimate/<cost>`` in episode-cost units) and
the periodic evaluations (``eval/normalized_reward``, ``eval/cost/<cost>``). One figure, one row
per quantity, one line per run: the measured cost sits beside the learner's estimate of it, on
the same axis, with the limit drawn.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

from diam.datasets.plots import plain_text
from diam.errors import DiamError


def read_progress(path: str | os.PathLike) -> dict[str, list[tuple[float, float]]]:
    """``progress.csv`` (or a folder holding one) -> column -> [(step, value)] for the filled cells."""
    path = Path(path)
    if path.is_dir():
        path = path / "progress.csv"
    if not path.is_file():
        raise DiamError(f"no training log at {path} (an SB3 progress.csv, e.g. <out>_logs/progress.csv)")
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DiamError(f"cannot read {path} as an SB3 progress.csv: {exc}") from None
    if not rows:
        return {}  # a run that has not logged yet
    # csv puts a row's extra fields under None: a row longer than the header (two runs writing
    # one log at once, or a damaged file) is not a row of these columns.
    bad = next((i for i, row in enumerate(rows, start=2) if None in row), None)
    if bad is not None:
        raise DiamError(f"{path} line {bad} has more fields than its header: the log is damaged "
                        "(two runs writing into one log folder at once?)")
    step_key = next((k for k in ("time/gradient_steps", "time/total_timesteps") if rows and k in rows[0]), None)
    if step_key is None:
        raise DiamError(f"{path} has no step column (time/gradient_steps or time/total_timesteps)")
    out: dict[str, list[tuple[float, float]]] = {}
    last_step = 0.0
    for row in rows:
        step = _number(row.get(step_key))
        # Evaluation rows are dumped by the callback with the step in SB3's index only; carry
        # the last known step forward.
        last_step = step if step is not None else last_step
        for key, text in row.items():
            value = _number(text)
            if value is not None and key != step_key:
                out.setdefault(key, []).append((last_step, value))
    return out


def _number(text: str | None) -> float | None:
    try:
        value = float(text) if text not in (None, "") else None
    except ValueError:
        return None
    return value if value is not None and math.isfinite(value) else None


# Panels: title, the column prefixes drawn in it (a prefix ending in / or _ matches one column
# per cost name). A log without evaluations (a `diam collect` log: PPOLag's rollouts) draws its
# rollout means in the reward and cost panels instead.
PANELS = (
    ("normalized reward (eval)", ("eval/normalized_reward",)),
    ("episode cost: measured (eval, solid) and estimated (dashed)", ("eval/cost/", "lagrangian/cost_estimate/")),
    ("Lagrange multiplier", ("lagrangian/multiplier/",)),
)
MARKERS = ("o", "s", "^", "v", "D", "x")
ROLLOUT_PANELS = (
    ("episode reward (rollout mean)", ("rollout/ep_rew_mean",)),
    ("episode cost: rollout mean", ("rollout/ep_cost_mean_",)),
    ("Lagrange multiplier", ("lagrangian/multiplier/",)),
)


def _panels(columns: dict) -> tuple:
    """The panels of one run: evaluations where it has them, else its rollout means."""
    has_eval = any(k.startswith("eval/") for k in columns)
    return PANELS if has_eval or "rollout/ep_rew_mean" not in columns else ROLLOUT_PANELS


# The y axis of each panel row, per kind of log.
Y_LABELS = {id(PANELS): ("normalized reward", "episode cost", "multiplier"),
            id(ROLLOUT_PANELS): ("episode reward", "episode cost", "multiplier")}


def _draw_column(axes, logs: dict, kinds: dict, cost_limits: dict[str, float] | None) -> int:
    """One column of panels (one kind of log: the same x axis); returns the lines drawn."""
    colors = [f"C{i}" for i in range(10)]
    drawn = 0
    cost_names: dict[str, int] = {"": 0}  # cost name -> its color (one run) or marker (several)
    several = len(logs) > 1
    for row, ax in enumerate(axes):
        titles: list[str] = []
        costs_here: list[str] = []
        for i, (label, columns) in enumerate(logs.items()):
            panel, prefixes = kinds[label][row]
            titles += [panel] if panel not in titles else []
            named = False  # several runs: the legend names each run once, each cost by its marker
            for key, points in sorted(columns.items()):
                match = next((p for p in prefixes if key == p or key.startswith(p)), None)
                if match is None or not points:
                    continue
                cost = key[len(match):] if match.endswith(("/", "_")) else ""
                style = "--" if match.startswith("lagrangian/cost_estimate") else "-"
                steps, values = zip(*points)
                # One run: a color per cost. Several: a color per run, a marker per cost.
                k = cost_names.setdefault(cost, len(cost_names))
                costs_here += [cost] if cost and cost not in costs_here else []
                if several:
                    name = label if style == "-" and not named else None
                    named = named or name is not None
                else:
                    name = f"{label} {cost}".strip() if style == "-" else None
                ax.plot(steps, values, style, color=colors[(i if several else k) % 10],
                        marker=(MARKERS[k % len(MARKERS)] if several else ".") if len(points) < 30 else None,
                        markersize=4 if several else 6, label=name)
                drawn += 1
        if several and len(costs_here) > 1:
            for cost in costs_here:
                ax.plot([], [], ls="", color="gray", marker=MARKERS[cost_names[cost] % len(MARKERS)], label=cost)
        panel = "; ".join(titles)
        if "cost" in panel and cost_limits:
            by_value: dict[float, list[str]] = {}  # equal limits share one line
            for name, limit in cost_limits.items():
                by_value.setdefault(float(limit), []).append(name)
            for limit, names in by_value.items():
                ax.axhline(limit, color="k", lw=0.8, ls=":", label=f"limit {', '.join(names)} {limit:g}")
        ax.set_title(panel, fontsize=10)
        ax.set_ylabel(Y_LABELS[id(kinds[next(iter(logs))])][row])
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best")
    return drawn


@plain_text
def plot_training_curves(runs: dict[str, str | os.PathLike], out: str | os.PathLike,
                         cost_limits: dict[str, float] | None = None, title: str | None = None) -> Path:
    """Draw ``runs`` (label -> progress.csv or log folder) into one PNG/PDF/SVG at ``out``.

    Training logs (against gradient steps, normalized reward) and collect logs (against env
    steps, raw rollout reward) never share an axis: each kind gets its own column of panels."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from diam.datasets.plots import plot_format
    from diam.utils_io import atomic_path

    fmt = plot_format(out)
    logs = {label: read_progress(p) for label, p in runs.items()}
    kinds = {label: _panels(columns) for label, columns in logs.items()}
    groups = [g for g in (PANELS, ROLLOUT_PANELS) if any(k is g for k in kinds.values())]
    fig = Figure(figsize=(8 * len(groups), 9), constrained_layout=True)
    FigureCanvasAgg(fig)
    grid = fig.subplots(len(PANELS), len(groups), sharex="col", squeeze=False)
    drawn = 0
    for col, group in enumerate(groups):
        members = {label: columns for label, columns in logs.items() if kinds[label] is group}
        drawn += _draw_column(grid[:, col], members, kinds, cost_limits)
        grid[-1, col].set_xlabel("env steps (collect)" if group is ROLLOUT_PANELS else "gradient steps (train)")
    if not drawn:
        raise DiamError("the logs hold none of the plotted figures (eval/..., lagrangian/..., rollout/...)")
    if title:
        fig.suptitle(title, fontsize=9)
    out = Path(out)
    with atomic_path(out, force=True) as tmp:
        fig.savefig(tmp, format=fmt, dpi=110)
    return out
