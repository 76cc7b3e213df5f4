"""Trajectory filters behind the data-centric baselines (paper section 5)."""

from __future__ import annotations

import numpy as np

from diam import checks
from diam.datasets.trajectories import Trajectories
from diam.errors import DiamError


def check_cost_limits(cost_limits, n_costs: int) -> np.ndarray:
    """Broadcast one limit to every constraint, or check there is one per constraint; all > 0."""
    return np.asarray(checks.cost_limits(cost_limits, n_costs), dtype=np.float64)


def safe_mask(traj: Trajectories, cost_limits) -> np.ndarray:
    """True for trajectories whose cost return is within every limit."""
    limits = check_cost_limits(cost_limits, traj.n_costs)
    return (traj.cost_returns <= limits).all(axis=1)


def top_fraction_mask(traj: Trajectories, fraction: float, among: np.ndarray | None = None) -> np.ndarray:
    """True for the top ``fraction`` of trajectories by return (at least one), optionally among a subset."""
    if not 0 < fraction <= 1:
        raise DiamError(f"fraction must be in (0, 1], got {fraction}")
    candidates = np.flatnonzero(among) if among is not None else np.arange(traj.n)
    if candidates.size == 0:
        raise DiamError("no trajectory left to rank: the subset is empty")
    keep = max(1, int(np.ceil(fraction * candidates.size)))
    order = np.argsort(-traj.returns[candidates], kind="stable")[:keep]
    mask = np.zeros(traj.n, dtype=bool)
    mask[candidates[order]] = True
    return mask


def safe_top_mask(traj: Trajectories, cost_limits, fraction: float) -> np.ndarray:
    """The top ``fraction`` by return among the safe trajectories."""
    safe = safe_mask(traj, cost_limits)
    if not safe.any():
        raise DiamError("no trajectory is under every cost limit: the safe set is empty")
    return top_fraction_mask(traj, fraction, among=safe)
