"""Dataset statistics behind ``diam data info``: sizes, return and cost-return quantiles, safety.

Everything is computed per episode from :class:`~diam.datasets.trajectories.Trajectories`, so a
million transitions take milliseconds. The safe fraction at a threshold kappa is the share of
episodes whose cost return C_i <= kappa_i, per constraint and for every constraint at once (the
"conservative" part of the data in the paper's section 4.1). Beside it, what a collection is
judged by (docs/COLLECT.md): the share of episodes above twice a limit (the data that tempt an
unconstrained learner) and the best reward return among the safe episodes (what a safe policy
can hope to imitate).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from diam.datasets.filters import check_cost_limits
from diam.datasets.format import OfflineDataset
from diam.datasets.trajectories import Trajectories
from diam.errors import DiamError

QUANTILES = (0.0, 0.25, 0.5, 0.75, 1.0)
QUANTILE_NAMES = ("min", "25%", "50%", "75%", "max")


@dataclass(frozen=True)
class Summary:
    """Five-number summary plus mean and standard deviation of one per-episode quantity."""

    min: float
    q25: float
    median: float
    q75: float
    max: float
    mean: float
    std: float

    @classmethod
    def of(cls, values: np.ndarray) -> "Summary":
        values = np.asarray(values, dtype=np.float64)
        if values.size == 0:
            raise DiamError("cannot summarize an empty set of episodes")
        q = np.quantile(values, QUANTILES)
        return cls(*(float(x) for x in q), mean=float(values.mean()), std=float(values.std()))

    def quantiles(self) -> tuple[float, ...]:
        return (self.min, self.q25, self.median, self.q75, self.max)


@dataclass(frozen=True)
class SafetyAtLimit:
    """Fraction of episodes under each limit, and under all of them at once."""

    cost_limits: tuple[float, ...]
    per_constraint: dict[str, float]
    all: float
    n_safe: int
    above_twice: dict[str, float]  # share of episodes whose cost return exceeds twice the limit
    best_safe_return: float | None  # the best reward return among the episodes under every limit (None: no such episode)
    # The reward returns of those episodes: what a learner that stays as safe as its data can
    # hope to imitate (on the bench's BallCircle data 0.65 is above 93.5% of them).
    safe_return: Summary | None = None


@dataclass(frozen=True)
class DatasetStats:
    path: str | None
    env_id: str | None
    n_transitions: int
    n_episodes: int
    n_terminals: int
    n_timeouts: int
    obs_dim: int
    act_dim: int
    cost_names: tuple[str, ...]
    episode_return: Summary
    episode_cost: dict[str, Summary]
    episode_length: Summary
    safety: tuple[SafetyAtLimit, ...] = field(default_factory=tuple)
    attrs: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (``diam data info --json``)."""
        return asdict(self)


def safety_at(traj: Trajectories, cost_limits) -> SafetyAtLimit:
    limits = check_cost_limits(cost_limits, traj.n_costs)
    under = traj.cost_returns <= limits  # (N, K)
    safe_all = under.all(axis=1)
    above = traj.cost_returns > 2 * limits
    safe_return = Summary.of(traj.returns[safe_all]) if safe_all.any() else None
    return SafetyAtLimit(
        cost_limits=tuple(float(x) for x in limits),
        per_constraint={name: float(under[:, i].mean()) for i, name in enumerate(traj.cost_names)},
        all=float(safe_all.mean()),
        n_safe=int(safe_all.sum()),
        above_twice={name: float(above[:, i].mean()) for i, name in enumerate(traj.cost_names)},
        best_safe_return=safe_return.max if safe_return is not None else None,
        safe_return=safe_return,
    )


def dataset_stats(ds: OfflineDataset, cost_limits: list | None = None, traj: Trajectories | None = None) -> DatasetStats:
    """Summarize ``ds``; ``cost_limits`` is a list of threshold sets (each scalar or one per constraint)."""
    traj = traj if traj is not None else Trajectories.from_dataset(ds)
    safety = tuple(safety_at(traj, lim) for lim in (cost_limits or ()))
    attrs = {k: v for k, v in ds.attrs.items() if isinstance(v, (str, int, float, bool, list, dict, type(None)))}
    return DatasetStats(
        path=ds.path,
        env_id=ds.env_id,
        n_transitions=ds.n_transitions,
        n_episodes=traj.n,
        n_terminals=int(np.count_nonzero(ds.terminals)),
        n_timeouts=int(np.count_nonzero(ds.timeouts & ~ds.terminals)),
        obs_dim=ds.obs_dim,
        act_dim=ds.act_dim,
        cost_names=tuple(ds.cost_names),
        episode_return=Summary.of(traj.returns),
        episode_cost={name: Summary.of(traj.cost_returns[:, i]) for i, name in enumerate(traj.cost_names)},
        episode_length=Summary.of(traj.lengths),
        safety=safety,
        attrs=attrs,
    )
