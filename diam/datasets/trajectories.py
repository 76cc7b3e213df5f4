"""Per-trajectory statistics, computed without Python loops over episodes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diam.datasets.format import OfflineDataset


@dataclass(frozen=True)
class Trajectories:
    """One row per episode: where it starts, how long it is, its reward and cost returns."""

    starts: np.ndarray  # (N,) int64
    lengths: np.ndarray  # (N,) int64
    returns: np.ndarray  # (N,) float64
    cost_returns: np.ndarray  # (N, K) float64
    cost_names: tuple[str, ...]

    @property
    def n(self) -> int:
        return int(self.starts.shape[0])

    @property
    def n_costs(self) -> int:
        return int(self.cost_returns.shape[1])

    @classmethod
    def from_dataset(cls, ds: OfflineDataset) -> "Trajectories":
        ends = np.flatnonzero(ds.episode_ends)
        starts = np.concatenate(([0], ends[:-1] + 1)).astype(np.int64)
        lengths = (ends + 1 - starts).astype(np.int64)
        returns = np.add.reduceat(ds.rewards.astype(np.float64), starts)
        cost_returns = np.add.reduceat(ds.costs.astype(np.float64), starts, axis=0)
        return cls(starts, lengths, returns, cost_returns, tuple(ds.cost_names))

    def normalized_returns(self) -> np.ndarray:
        """Returns rescaled to [0, 1] over the dataset (all zeros when every return is equal)."""
        lo, hi = self.returns.min(), self.returns.max()
        if hi - lo <= 0:
            return np.zeros_like(self.returns)
        return (self.returns - lo) / (hi - lo)
