"""Thin bridges from the benchmark to the library: collection (``diam.collection.run``),
weighting (``diam.weighting.weigh``) and evaluation (``diam.evaluation``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from diam.errors import DiamError


# --------------------------------------------------------------------------- collection
def collect(task: str, steps: int, schedule: list[list[float]], seed: int, out: Path) -> dict[str, Any]:
    """One PPO-Lagrangian run through ``diam collect``'s library function (no subprocess), one agent
    meeting the schedule's limits in turn. PPO's small MLPs run on the CPU (SB3's advice for MLP
    policies), whatever the training device."""
    from diam.collection.run import CollectConfig, run_collect

    cfg = CollectConfig(
        task=task, steps=steps, out=str(out), schedule=schedule, schedule_mode="continue", seed=seed, force=True, device="cpu"
    )
    res = run_collect(cfg, progress=False)
    if res.interrupted:
        raise RuntimeError("collection was interrupted")
    return {
        "n_episodes": res.n_episodes,
        "env_steps": res.env_steps,
        "collect_seconds": res.seconds,
        "multipliers": list(res.multipliers),
    }


# --------------------------------------------------------------------------- weighting
# The bench's method names (the paper's) -> diam.weighting's.
_WEIGH_NAMES = {"vanilla": "vanilla", "safe": "safe", "top-10": "top10", "safe-top-10": "safe-top10", "softmax": "softmax", "diam": "diam"}


def compute_weights(traj, method: str, limits: list[float], params: dict[str, Any]) -> tuple[np.ndarray | None, dict[str, Any]]:
    """Per-trajectory weights through ``diam.weighting.weigh``; ``(None, info)`` when the method has
    no answer on this data (e.g. no safe trajectory, or DIAM infeasible), which the report shows as n/a."""
    from diam.weighting import weigh

    if method not in _WEIGH_NAMES:
        raise DiamError(f"unknown weighting '{method}'; choose one of: {', '.join(_WEIGH_NAMES)}")
    try:
        w = weigh(traj, _WEIGH_NAMES[method], cost_limits=limits, **params)
    except DiamError as exc:
        return None, {"message": str(exc)}
    info = {"message": w.message, "solver_status": w.status, "iterations": w.iterations, "weighting_params": w.params}
    return np.asarray(w.weights, dtype=np.float64), info


# --------------------------------------------------------------------------- evaluation
def evaluate(model, task: str, episodes: int, seed: int, cost_limits: list[float], cost_names, reward_range) -> dict[str, Any]:
    """``diam.evaluation.evaluate_model`` on the real task, deterministic, from a seeded reset.

    Normalized reward uses DSRL's range for the Bullet tasks, else ``reward_range`` (the dataset's
    min/max episode return); normalized cost is C_i / kappa_i (DESIGN "Metrics").
    """
    from diam.evaluation.evaluate import evaluate_model
    from diam.evaluation.metrics import make_normalization

    norm = make_normalization(task, cost_limits, cost_names, dataset_reward_range=reward_range)
    res = evaluate_model(model, n_episodes=episodes, seed=100_000 + 1000 * seed, env=task, normalization=norm)
    return {"eval": res.to_dict(), "normalized_reward": res.normalized_reward, "normalized_costs": res.normalized_costs.tolist()}
