"""The paper's Figure 5 / Appendix B: trajectories in the reward-cost plane with the sampled distribution over them."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from diam.datasets.plots import plain_text
from diam.datasets.trajectories import Trajectories


@plain_text
def plot_weight_rows(
    traj: Trajectories,
    rows: list[tuple[str, np.ndarray]],
    cost_limits: np.ndarray | None,
    path: str | os.PathLike,
    force: bool = False,
) -> Path:
    """One row per weighting (e.g. per beta), one panel per constraint; PNG written atomically.

    Every trajectory is a grey dot at (cost return, reward return); the weighting is drawn over
    it with dot area and colour growing with the weight, the cost limit as a dashed line and the
    weighted mean as a red cross.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from diam.utils_io import atomic_path

    k = traj.n_costs
    fig, axes = plt.subplots(len(rows), k, figsize=(4.4 * k + 1, 3.4 * len(rows)), squeeze=False, layout="constrained")
    for r, (label, w) in enumerate(rows):
        w = np.asarray(w, dtype=np.float64)
        rel = w / w.max() if w.max() > 0 else w
        order = np.argsort(rel)  # heaviest drawn last, on top
        for i in range(k):
            ax = axes[r, i]
            x = traj.cost_returns[:, i]
            ax.scatter(x, traj.returns, s=4, c="0.8", linewidths=0)
            on = order[rel[order] > 1e-3]
            sc = ax.scatter(x[on], traj.returns[on], s=4 + 60 * rel[on], c=rel[on], cmap="viridis", vmin=0, vmax=1, linewidths=0)
            if cost_limits is not None:
                ax.axvline(cost_limits[i], color="k", ls="--", lw=1, label="cost limit")
            ax.plot(w @ x, w @ traj.returns, "rx", ms=9, mew=2, label="weighted mean")
            ax.set_xlabel(f"cost return ({traj.cost_names[i]})")
            ax.set_ylabel("reward return")
            ax.set_title(label if k == 1 else f"{label}: {traj.cost_names[i]}", fontsize=10)
            if r == 0 and i == 0:
                ax.legend(loc="lower right", fontsize=8)
        fig.colorbar(sc, ax=axes[r, :].tolist(), label="weight / max weight", shrink=0.9)
    path = Path(path)
    with atomic_path(path, force) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return path
