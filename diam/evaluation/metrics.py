"""Normalized reward and cost (DSRL's convention) and aggregation over seeds.

Normalized reward is ``(R - R_min) / (R_max - R_min)`` with DSRL's reference range for the Bullet
paper tasks (Liu et al. 2023, shipped in diam/wrappers/bullet_tasks.json) and the dataset's own
min/max episode reward for any other task; normalized cost is ``C_i / kappa_i`` per constraint; a
policy is safe when every normalized cost is <= 1 (paper Tables 1 and 2).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from diam.datasets.trajectories import normalize_return
from diam.errors import DiamError
from diam.evaluation.rollout import EpisodeStats

SOURCE_TEXT = {
    "dsrl": "DSRL reference reward range for this task",
    "dataset": "the training dataset's own min/max episode reward",
}


@dataclass(frozen=True)
class Normalization:
    """How raw episode figures become normalized ones for one task and set of cost limits."""

    reward_min: float
    reward_max: float
    source: str  # "dsrl" or "dataset"
    cost_limits: tuple[float, ...]
    cost_names: tuple[str, ...]

    def reward(self, raw) -> np.ndarray:
        return normalize_return(raw, self.reward_min, self.reward_max)

    def costs(self, raw) -> np.ndarray:
        return np.asarray(raw, dtype=np.float64) / np.asarray(self.cost_limits, dtype=np.float64)

    def describe(self) -> str:
        return f"{SOURCE_TEXT[self.source]} [{self.reward_min:.4g}, {self.reward_max:.4g}]"

    def to_dict(self) -> dict[str, Any]:
        return {
            "reward_range": [self.reward_min, self.reward_max],
            "source": self.source,
            "description": SOURCE_TEXT[self.source],
            "cost_limits": list(self.cost_limits),
            "cost_names": list(self.cost_names),
        }


def make_normalization(env_id: str | None, cost_limits: Sequence[float], cost_names: Sequence[str],
                       dataset_reward_range: Sequence[float] | None = None) -> Normalization:
    """DSRL's range when the task has one (Bullet paper tasks), else the dataset's range."""
    reward_range, source = None, None
    if env_id:
        from diam.wrappers import resolve_task

        try:
            reward_range = resolve_task(env_id).reward_range
        except DiamError:
            reward_range = None
        source = "dsrl" if reward_range is not None else None
    if reward_range is None:
        if dataset_reward_range is None:
            raise DiamError(
                f"no reward range to normalize with: task {env_id!r} has no DSRL range and the model "
                "does not record its dataset's reward range"
            )
        reward_range, source = dataset_reward_range, "dataset"
    limits = tuple(float(x) for x in np.atleast_1d(cost_limits))
    names = tuple(cost_names)
    if len(limits) != len(names):
        raise DiamError(f"{len(limits)} cost limits for {len(names)} constraints ({', '.join(names)})")
    return Normalization(float(reward_range[0]), float(reward_range[1]), source, limits, names)


def normalization_for_model(model) -> Normalization:
    """The normalization a trained diam model's own task, limits and dataset imply."""
    return make_normalization(getattr(model, "env_id", None), np.atleast_1d(model.cost_limits),
                              list(model.cost_names), getattr(model, "dataset_reward_range", None))


@dataclass
class EvalResult:
    """One model evaluated with one env seed: raw and normalized means over its episodes."""

    algo: str
    task: str
    seed: int | None
    normalization: Normalization
    episodes: list[EpisodeStats]
    model_path: str | None = None
    label: str | None = None  # the row name in tables (default: algo)

    @property
    def rewards(self) -> np.ndarray:
        return np.array([e.reward for e in self.episodes])

    @property
    def costs(self) -> np.ndarray:
        return np.stack([e.costs for e in self.episodes])  # (E, K)

    @property
    def reward(self) -> float:
        return float(self.rewards.mean())

    @property
    def normalized_reward(self) -> float:
        return float(self.normalization.reward(self.rewards).mean())

    @property
    def cost(self) -> np.ndarray:
        return self.costs.mean(axis=0)

    @property
    def normalized_costs(self) -> np.ndarray:
        return self.normalization.costs(self.cost)

    @property
    def safe(self) -> bool:
        return bool((self.normalized_costs <= 1.0).all())

    def to_dict(self) -> dict[str, Any]:
        names = self.normalization.cost_names
        return {
            "algo": self.algo,
            "label": self.label or self.algo,
            "task": self.task,
            "seed": self.seed,
            "model": self.model_path,
            "n_episodes": len(self.episodes),
            "reward": self.reward,
            "reward_std": float(self.rewards.std()),
            "normalized_reward": self.normalized_reward,
            "costs": dict(zip(names, map(float, self.cost))),
            "normalized_costs": dict(zip(names, map(float, self.normalized_costs))),
            "safe": self.safe,
            "normalization": self.normalization.to_dict(),
            "episodes": [e.to_dict() for e in self.episodes],
        }


@dataclass
class Aggregate:
    """Mean and std over runs (seeds) of normalized reward and each normalized cost."""

    label: str
    task: str
    n_runs: int
    reward_mean: float
    reward_std: float
    raw_reward_mean: float
    cost_names: tuple[str, ...]
    cost_mean: np.ndarray  # (K,)
    cost_std: np.ndarray  # (K,)
    normalization_source: str
    runs: list[dict] = field(default_factory=list)
    n_safe_runs: int = 0  # runs (seeds) whose own mean costs are all within the limits

    @property
    def safe(self) -> bool:
        return bool((self.cost_mean <= 1.0).all())

    def to_dict(self) -> dict[str, Any]:
        return {
            "label": self.label,
            "task": self.task,
            "n_runs": self.n_runs,
            "normalized_reward": {"mean": self.reward_mean, "std": self.reward_std},
            "reward": self.raw_reward_mean,
            "normalized_costs": {n: {"mean": float(m), "std": float(s)}
                                 for n, m, s in zip(self.cost_names, self.cost_mean, self.cost_std)},
            "safe": self.safe,
            "n_safe_runs": self.n_safe_runs,
            "normalization": self.normalization_source,
            "runs": self.runs,
        }


def aggregate(results: Sequence[EvalResult], label: str | None = None) -> Aggregate:
    """Mean +- std over runs. Results of one model with several env seeds are averaged first, so
    the spread is across models (training seeds) as in the paper; a single model's spread is
    across its env seeds."""
    if not results:
        raise DiamError("nothing to aggregate: no evaluation results")
    tasks = {r.task for r in results}
    if len(tasks) > 1:
        raise DiamError(f"cannot aggregate results of different tasks: {', '.join(sorted(tasks))}")
    names = {r.normalization.cost_names for r in results}
    if len(names) > 1:
        raise DiamError("cannot aggregate results with different constraints")
    by_model: dict[Any, list[EvalResult]] = {}
    for i, r in enumerate(results):
        by_model.setdefault(r.model_path if r.model_path is not None else i, []).append(r)
    groups = list(by_model.values()) if len(by_model) > 1 else [[r] for r in results]
    rewards = np.array([np.mean([r.normalized_reward for r in g]) for g in groups])
    raw = np.array([np.mean([r.reward for r in g]) for g in groups])
    costs = np.stack([np.mean([r.normalized_costs for r in g], axis=0) for g in groups])
    first = results[0]
    return Aggregate(
        label=label or first.label or first.algo,
        task=first.task,
        n_runs=len(groups),
        reward_mean=float(rewards.mean()),
        reward_std=float(rewards.std()),
        raw_reward_mean=float(raw.mean()),
        cost_names=first.normalization.cost_names,
        cost_mean=costs.mean(axis=0),
        cost_std=costs.std(axis=0),
        normalization_source=first.normalization.source,
        runs=[{"model": g[0].model_path, "seeds": [r.seed for r in g]} for g in groups],
        n_safe_runs=int((costs <= 1.0).all(axis=1).sum()),
    )


def group_results(results: Sequence[EvalResult]) -> list[Aggregate]:
    """Aggregate per (label, task), in first-seen order."""
    groups: dict[tuple[str, str], list[EvalResult]] = {}
    for r in results:
        groups.setdefault((r.label or r.algo, r.task), []).append(r)
    return [aggregate(g, label=key[0]) for key, g in groups.items()]
