"""Every trajectory-weighting method behind one call, and the report numbers shared by all.

Methods (weights are per trajectory; a learner then samples trajectory k with probability w_k
and a step uniformly inside it, see ``diam.datasets.WeightedTransitionSampler``):

* ``diam``        the DIAM solver (paper section 4.3), ``solver.solve_diam``;
* ``vanilla``     uniform over all trajectories;
* ``safe``        uniform over the trajectories under every cost limit (BC-Safe's data);
* ``top10``       uniform over the top ``fraction`` (default 10%) by return;
* ``safe-top10``  uniform over the top ``fraction`` by return among the safe ones (paper section 5);
* ``softmax``     return-weighted sampling w_k ∝ exp(R_k / temperature) with R normalized to
                  [0, 1] (Hong et al. 2023a, "Harnessing mixed offline RL datasets via
                  trajectory weighting").
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from diam.datasets.filters import check_cost_limits, safe_mask, safe_top_mask, top_fraction_mask
from diam.datasets.trajectories import Trajectories
from diam.errors import DiamError
from diam.weighting.result import Weighting
from diam.weighting.solver import DEFAULT_SUPPORT, normalize_returns, solve_diam
from diam.weighting.stats import effective_sample_size, safety_ratio, weighted_moments

METHODS = ("diam", "vanilla", "safe", "top10", "safe-top10", "softmax")
NEEDS_LIMITS = ("diam", "safe", "safe-top10")


def _uniform(mask: np.ndarray) -> np.ndarray:
    return mask / mask.sum()


def weigh(
    traj: Trajectories,
    method: str,
    cost_limits=None,
    beta: float = 0.4,
    support: str = DEFAULT_SUPPORT,
    solver: str = "fast",
    fraction: float = 0.1,
    temperature: float = 0.1,
) -> Weighting:
    """Weights for ``traj`` by ``method``; raises DiamError when the method cannot produce any."""
    if method not in METHODS:
        raise DiamError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    limits = None if cost_limits is None else check_cost_limits(cost_limits, traj.n_costs)
    if method in NEEDS_LIMITS and limits is None:
        raise DiamError(f"method {method} needs --cost-limit (one value, or one per constraint: {', '.join(traj.cost_names)})")
    if method == "diam":
        # The solver's result already holds every report number.
        res = solve_diam(traj.returns, traj.cost_returns, limits, beta, support=support, solver=solver,
                         cost_names=traj.cost_names)
        if not res.ok:
            raise DiamError(f"DIAM found no feasible weights: {res.message}")
        return res
    t0 = time.perf_counter()
    params: dict[str, Any] = {}
    if method == "vanilla":
        w = np.full(traj.n, 1.0 / traj.n)
    elif method == "safe":
        mask = safe_mask(traj, limits)
        if not mask.any():
            raise DiamError("no trajectory is under every cost limit: the safe set is empty")
        w = _uniform(mask)
    elif method == "top10":
        params = {"fraction": float(fraction)}
        w = _uniform(top_fraction_mask(traj, fraction))
    elif method == "safe-top10":
        params = {"fraction": float(fraction)}
        w = _uniform(safe_top_mask(traj, limits, fraction))
    else:  # softmax
        if not np.isfinite(temperature) or temperature <= 0:
            raise DiamError(f"temperature must be a finite number > 0, got {temperature}")
        params = {"temperature": float(temperature)}
        z = normalize_returns(traj.returns) / temperature
        w = np.exp(z - z.max())
        w /= w.sum()
    return summarize(traj, method, params, w, limits, time.perf_counter() - t0)


def summarize(
    traj: Trajectories,
    method: str,
    params: dict[str, Any],
    w: np.ndarray,
    limits: np.ndarray | None,
    solve_time: float,
    status: str = "ok",
    message: str = "",
    objective: float | None = None,
    iterations: int | None = None,
    extra: dict[str, Any] | None = None,
) -> Weighting:
    """The report numbers of any weighting: ESS, weighted return and cost, ratio vs the safe reference."""
    mean, std = weighted_moments(w, traj.cost_returns)
    ratios = ref = rm = None
    if limits is not None:
        ratios = safety_ratio(mean, std, limits)
        safe = safe_mask(traj, limits)
        if safe.any():
            rm, rs = weighted_moments(_uniform(safe), traj.cost_returns)
            ref = safety_ratio(rm, rs, limits)
    return Weighting(
        method=method,
        params=params,
        weights=w,
        cost_names=traj.cost_names,
        cost_limits=limits,
        ess=effective_sample_size(w),
        mean_return=float(w @ traj.returns),
        mean_normalized_return=float(w @ normalize_returns(traj.returns)),
        mean_costs=mean,
        std_costs=std,
        ratios=ratios,
        reference_ratios=ref,
        reference_mean_costs=rm,
        n_trajectories=traj.n,
        n_carrying=int((w > 0).sum()),
        solve_time=solve_time,
        status=status,
        message=message,
        objective=objective,
        iterations=iterations,
        extra=extra or {},
    )
