"""Weighted transition sampling: trajectory k with probability w_k, then a step uniformly in it."""

from __future__ import annotations

import numpy as np

from diam.datasets.trajectories import Trajectories
from diam.errors import DiamError


class WeightedTransitionSampler:
    """Draws transition indices; with uniform-by-length weights it equals uniform transition sampling."""

    def __init__(self, traj: Trajectories, weights: np.ndarray | None = None, seed: int | None = None) -> None:
        if weights is None:
            # No weights: every transition equally likely, as a plain replay buffer.
            weights = traj.lengths.astype(np.float64)
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != (traj.n,):
            raise DiamError(f"got {weights.shape[0] if weights.ndim else 0} weights for {traj.n} trajectories")
        if not np.isfinite(weights).all() or (weights < 0).any():
            raise DiamError("weights must be finite and >= 0")
        if weights.max() <= 0:
            raise DiamError("weights sum to 0: no trajectory can be sampled")
        # Normalize the running sum by its own last entry: the last positive-weight trajectory then
        # ends at exactly 1.0 and trailing zero-weight ones can never be drawn (u < 1).
        self._cdf = np.cumsum(weights / weights.max())  # (scaled first so huge weights cannot overflow)
        self._cdf /= self._cdf[-1]
        self._starts = traj.starts
        self._lengths = traj.lengths
        self.rng = np.random.default_rng(seed)

    @property
    def trajectory_probabilities(self) -> np.ndarray:
        """The probability of drawing each trajectory (sums to 1)."""
        return np.diff(self._cdf, prepend=0.0)

    def sample(self, batch_size: int) -> np.ndarray:
        """Return ``batch_size`` transition indices (int64)."""
        u = self.rng.random((2, batch_size))
        k = np.searchsorted(self._cdf, u[0], side="right")
        np.minimum(k, self._cdf.size - 1, out=k)
        lengths = self._lengths[k]
        step = (u[1] * lengths).astype(np.int64)
        np.minimum(step, lengths - 1, out=step)  # guard against u * L rounding up to L
        return self._starts[k] + step
