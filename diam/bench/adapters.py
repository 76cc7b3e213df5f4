"""Thin bridges from the benchmark to the library: collection, weighting, evaluation.

Each calls the library function when it is there (``diam.algos.ppo_lag.collect.run_collect``,
``diam.weighting``, ``diam.evaluation``) and keeps a small local fallback where the library's
interface was still being written when this package was (noted in each function).
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import numpy as np

from diam.errors import DiamError


# --------------------------------------------------------------------------- collection
def collect(task: str, steps: int, cost_limit: list[float], seed: int, out: Path) -> dict[str, Any]:
    """One PPO-Lagrangian run through ``diam collect``'s library function (no subprocess)."""
    from diam.algos.ppo_lag.collect import CollectConfig, run_collect

    cfg = CollectConfig(task=task, steps=steps, out=str(out), cost_limit=cost_limit, seed=seed, force=True, device="cpu")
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
def _library_weighting():
    """``diam.weighting``'s one-call entry for every method, if it provides one."""
    try:
        mod = importlib.import_module("diam.weighting")
    except ImportError:
        return None
    for name in ("compute_weights", "trajectory_weights", "weigh"):
        fn = getattr(mod, name, None)
        if callable(fn):
            return fn
    return None


def compute_weights(traj, method: str, limits: list[float], params: dict[str, Any]) -> tuple[np.ndarray | None, dict[str, Any]]:
    """Per-trajectory weights for ``method``; ``(None, info)`` when the method has no feasible answer.

    DIAM goes through ``diam.weighting.solve_diam``; the data-centric baselines are built here from
    ``diam.datasets.filters`` (``diam.weighting``'s baselines were not published yet).
    """
    from diam.datasets.filters import safe_mask, safe_top_mask, top_fraction_mask

    n = traj.n
    if method == "vanilla":
        return np.full(n, 1.0 / n), {}
    if method == "safe":
        mask = safe_mask(traj, limits)
        if not mask.any():
            return None, {"message": "no trajectory is under every cost limit"}
        return mask / mask.sum(), {}
    if method == "top-10":
        mask = top_fraction_mask(traj, float(params.get("fraction", 0.1)))
        return mask / mask.sum(), {}
    if method == "safe-top-10":
        try:
            mask = safe_top_mask(traj, limits, float(params.get("fraction", 0.1)))
        except DiamError as exc:
            return None, {"message": str(exc)}
        return mask / mask.sum(), {}
    if method == "softmax":
        # Return-weighted sampling (Hong et al. 2023a): w_k proportional to exp(R_k / temperature)
        # on returns rescaled to [0, 1].
        r = traj.normalized_returns()
        z = (r - r.max()) / float(params.get("temperature", 0.1))
        w = np.exp(z)
        return w / w.sum(), {}
    if method == "diam":
        from diam.weighting import solve_diam

        res = solve_diam(
            traj.returns,
            traj.cost_returns,
            limits,
            beta=float(params["beta"]),
            support=params.get("support", "safe"),
        )
        info = {"message": res.message, "solver_status": res.status, "iterations": int(res.iterations)}
        if not res.ok:
            return None, info
        return np.asarray(res.weights, dtype=np.float64), info
    raise DiamError(f"unknown weighting '{method}'")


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
