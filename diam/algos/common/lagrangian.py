"""PID Lagrange multipliers, one per constraint (Stooke, Achiam and Abbeel, ICML 2020).

The plain Lagrangian is the integral term alone; the proportional and derivative terms damp the
oscillation of cost around its limit. State is plain numpy so it pickles with the model.
"""

from __future__ import annotations

import numpy as np


class PIDLagrangian:
    """lambda_i = max(0, Kp e_i + Ki sum(e_i) + Kd max(0, d e_i)), with e_i = cost_i - limit_i."""

    def __init__(
        self,
        cost_limits: np.ndarray,
        kp: float = 0.1,
        ki: float = 0.003,
        kd: float = 0.01,
        init_multiplier: float = 0.0,
        max_multiplier: float = 100.0,
        ema: float = 0.9,
    ) -> None:
        self.cost_limits = np.asarray(cost_limits, dtype=np.float64).reshape(-1)
        self.kp, self.ki, self.kd = kp, ki, kd
        self.max_multiplier = max_multiplier
        self.ema = ema
        k = self.cost_limits.size
        self.integral = np.full(k, init_multiplier / ki if ki > 0 else 0.0)
        self._smoothed_error = np.zeros(k)
        self._previous_cost = None
        self.multipliers = np.full(k, init_multiplier, dtype=np.float64)

    def update(self, costs: np.ndarray) -> np.ndarray:
        """Feed the current cost estimate (K,), get the new multipliers (K,)."""
        costs = np.asarray(costs, dtype=np.float64).reshape(-1)
        error = costs - self.cost_limits
        # The integral is kept non-negative so a long safe stretch cannot bank negative pressure.
        self.integral = np.maximum(0.0, self.integral + error)
        self._smoothed_error = self.ema * self._smoothed_error + (1 - self.ema) * error
        derivative = np.zeros_like(costs) if self._previous_cost is None else np.maximum(0.0, costs - self._previous_cost)
        self._previous_cost = costs
        raw = self.kp * self._smoothed_error + self.ki * self.integral + self.kd * derivative
        self.multipliers = np.clip(raw, 0.0, self.max_multiplier)
        return self.multipliers
