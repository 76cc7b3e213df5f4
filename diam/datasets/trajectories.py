"""Per-trajectory statistics, computed without Python loops over episodes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diam.datasets.format import OfflineDataset


def normalize_return(raw, lo: float, hi: float) -> np.ndarray:
    """DSRL's normalized return ``(R - lo) / (hi - lo)``; zeros where the range is empty."""
    raw = np.asarray(raw, dtype=np.float64)
    return (raw - lo) / (hi - lo) if hi > lo else np.zeros_like(raw)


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
        return normalize_return(self.returns, self.returns.min(), self.returns.max())


def discounted_to_go(values: np.ndarray, traj: Trajectories, gamma: float, timed_out: np.ndarray) -> np.ndarray:
    """Per-step discounted sums ``G_t = sum_{j>=t} gamma^(j-t) v_j`` within each episode.

    ``values`` is (T,) or (T, K). An episode cut by its time limit (``timed_out[i]``) did not end,
    so its tail is bootstrapped as if the episode's mean per-step value went on forever
    (``gamma^(L-t) * mean / (1 - gamma)``): the infinite-horizon value a critic that bootstraps
    through time-outs converges to. Used to warm-start critics on Monte-Carlo targets.
    """
    from scipy.signal import lfilter

    v = np.asarray(values, dtype=np.float64)
    flat = v.reshape(v.shape[0], -1)
    out = np.empty_like(flat)
    tail = 1.0 / (1.0 - gamma) if gamma < 1 else 0.0
    for start, length, cut in zip(traj.starts, traj.lengths, timed_out):
        seg = flat[start : start + length]
        # Reverse-time IIR filter y_t = v_t + gamma * y_{t+1}: the discounted sum, per column.
        g = lfilter([1.0], [1.0, -gamma], seg[::-1], axis=0)[::-1]
        if cut:
            g = g + np.power(gamma, np.arange(length, 0, -1))[:, None] * seg.mean(axis=0) * tail
        out[start : start + length] = g
    return out.reshape(v.shape)
