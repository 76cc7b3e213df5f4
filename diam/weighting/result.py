"""The one result type of every weighting method, the DIAM solver included."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Weighting:
    """Weights of one method on one dataset, with the numbers the report prints.

    ``weights`` is None only when no feasible weighting exists (DIAM's status "infeasible"); the
    numbers are then left at their defaults and ``message`` says why.
    """

    method: str
    weights: np.ndarray | None
    params: dict[str, Any] = field(default_factory=dict)
    cost_names: tuple[str, ...] = ()
    cost_limits: np.ndarray | None = None
    ess: float = float("nan")
    mean_return: float = float("nan")
    mean_normalized_return: float = float("nan")
    mean_costs: np.ndarray | None = None
    std_costs: np.ndarray | None = None
    ratios: np.ndarray | None = None
    reference_ratios: np.ndarray | None = None
    reference_mean_costs: np.ndarray | None = None
    n_trajectories: int = 0
    n_carrying: int = 0
    support_size: int | None = None  # DIAM: how many trajectories were allowed to carry weight
    solve_time: float = 0.0
    status: str = "ok"  # DIAM: "converged", "max_iter", "stalled" (all feasible) or "infeasible"
    message: str = ""
    objective: float | None = None
    iterations: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.weights is not None

    def meta(self) -> dict[str, Any]:
        """JSON-able metadata for the weights file."""

        def arr(x):
            # +inf (std 0 below the limit) is stored as the string "inf" to stay valid JSON.
            return None if x is None else [_json_num(v) for v in np.asarray(x)]

        return {
            "method": self.method,
            "params": self.params,
            "cost_names": list(self.cost_names),
            "cost_limits": None if self.cost_limits is None else [float(v) for v in self.cost_limits],
            "report": {
                "ess": self.ess,
                "n_trajectories": self.n_trajectories,
                "n_carrying": self.n_carrying,
                "mean_return": self.mean_return,
                "mean_normalized_return": self.mean_normalized_return,
                "mean_costs": arr(self.mean_costs),
                "std_costs": arr(self.std_costs),
                "ratios": arr(self.ratios),
                "reference_ratios": arr(self.reference_ratios),
                "solve_time_s": self.solve_time,
                "status": self.status,
                "message": self.message,
                "objective": self.objective,
                "iterations": self.iterations,
            },
        }


def _json_num(v: float) -> float | str:
    v = float(v)
    if np.isposinf(v):
        return "inf"
    if np.isneginf(v):
        return "-inf"
    return v
