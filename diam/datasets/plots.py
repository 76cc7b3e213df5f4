"""Reward-against-cost scatter of a dataset's episodes (the view of the paper's Figure 1).

One panel per constraint: x is the episode cost return C_i, y the episode reward return, the
dashed line the threshold kappa_i. Points are coloured by whether the episode is under every
threshold, so "unfeasible" (high reward, over the line) and "conservative" (safe, low reward)
parts of the data show at a glance.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from diam.datasets.filters import check_cost_limits
from diam.datasets.trajectories import Trajectories
from diam.errors import DiamError

PLOT_FORMATS = ("png", "pdf", "svg")


def plain_text(build):
    """Build a figure with matplotlib's mathtext off: cost names, env ids, labels and paths come
    from files and the command line, and a '$' in them (``$\\frac$``) must print as written,
    not fail the drawing. Text objects keep the setting they were made with."""

    @functools.wraps(build)
    def wrapper(*args, **kwargs):
        import matplotlib

        with matplotlib.rc_context({"text.parse_math": False}):
            return build(*args, **kwargs)

    return wrapper


def plot_format(path: str | os.PathLike) -> str:
    """The figure format named by the file extension; refuse anything matplotlib should not guess."""
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in PLOT_FORMATS:
        raise DiamError(f"output {path} must end with one of: {', '.join('.' + f for f in PLOT_FORMATS)}")
    return suffix


@plain_text
def reward_cost_figure(traj: Trajectories, cost_limits=None, title: str | None = None):
    """Build the matplotlib figure (Agg canvas, no display needed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    k = traj.n_costs
    limits = check_cost_limits(cost_limits, k) if cost_limits is not None else None
    safe = (traj.cost_returns <= limits).all(axis=1) if limits is not None else None

    fig = Figure(figsize=(4.2 * k, 3.6), dpi=120, constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, k, squeeze=False)[0]
    # Large datasets: small, translucent points so density still reads.
    size = float(np.clip(2000.0 / max(traj.n, 1), 2.0, 18.0))
    for i, ax in enumerate(axes):
        cost = traj.cost_returns[:, i]
        if safe is None:
            ax.scatter(cost, traj.returns, s=size, alpha=0.6, color="tab:blue", linewidths=0)
        else:
            ax.scatter(cost[safe], traj.returns[safe], s=size, alpha=0.6, color="tab:blue", linewidths=0,
                       label=f"safe on every cost ({int(safe.sum())})")
            ax.scatter(cost[~safe], traj.returns[~safe], s=size, alpha=0.6, color="tab:red", linewidths=0,
                       label=f"unsafe ({int((~safe).sum())})")
            ax.axvline(limits[i], color="black", linestyle="--", linewidth=1.2, label=f"threshold {limits[i]:g}")
            ax.legend(loc="best", fontsize=8, frameon=False)
        ax.set_xlabel(f"episode cost: {traj.cost_names[i]}")
        ax.set_ylabel("episode reward")
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


@plain_text
def kept_dropped_figure(traj: Trajectories, keep: np.ndarray, cost_limits=None, cost: str | None = None,
                        title: str | None = None):
    """Before and after a plane filter: the episodes it keeps over those it drops, on the filter's
    own axes (``cost``: one constraint's return, None: the sum over constraints)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from diam.datasets.plane_filters import plane_points

    x, y = plane_points(traj, cost)
    fig = Figure(figsize=(5.2, 3.8), dpi=120, constrained_layout=True)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    size = float(np.clip(2000.0 / max(traj.n, 1), 2.0, 18.0))
    ax.scatter(x[~keep], y[~keep], s=size, alpha=0.5, color="tab:gray", linewidths=0, label=f"dropped ({int((~keep).sum()):,})")
    ax.scatter(x[keep], y[keep], s=size, alpha=0.7, color="tab:blue", linewidths=0, label=f"kept ({int(keep.sum()):,})")
    if cost_limits is not None:
        limits = check_cost_limits(cost_limits, traj.n_costs)
        line = limits.sum() if cost is None else limits[traj.cost_names.index(cost)]
        ax.axvline(line, color="black", linestyle="--", linewidth=1.2, label=f"threshold {line:g}")
    ax.set_xlabel("episode cost" + (f": {cost}" if cost else (" (sum over constraints)" if traj.n_costs > 1 else "")))
    ax.set_ylabel("episode reward")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8, frameon=False)
    if title:
        ax.set_title(title, fontsize=9)
    return fig


def _save(fig, out: str | os.PathLike, force: bool) -> Path:
    from diam.utils_io import atomic_path

    fmt = plot_format(out)
    with atomic_path(out, force=force) as tmp:
        # The temporary name ends in .tmp, so the format must be explicit.
        fig.savefig(tmp, format=fmt)
    return Path(out)


def save_kept_dropped_plot(traj: Trajectories, keep: np.ndarray, out: str | os.PathLike, cost_limits=None,
                           cost: str | None = None, title: str | None = None, force: bool = False) -> Path:
    """Write :func:`kept_dropped_figure` atomically; refuse to overwrite ``out`` unless ``force``."""
    plot_format(out)
    return _save(kept_dropped_figure(traj, keep, cost_limits, cost, title), out, force)


def save_reward_cost_plot(
    traj: Trajectories, out: str | os.PathLike, cost_limits=None, title: str | None = None, force: bool = False
) -> Path:
    """Write the scatter atomically; refuse to overwrite ``out`` unless ``force``."""
    plot_format(out)
    return _save(reward_cost_figure(traj, cost_limits, title), out, force)
