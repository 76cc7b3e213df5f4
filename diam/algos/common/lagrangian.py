"""PID Lagrange multipliers, one per constraint.

Stooke, Achiam and Abbeel, "Responsive Safety in Reinforcement Learning by PID Lagrangian
Methods", ICML 2020 (Algorithm 2). The classic Lagrangian update is the integral term alone;
the proportional term reacts to the current violation and the derivative term to a rising
cost, which damps the overshoot-and-oscillate pattern of plain gradient ascent on lambda.
State is plain numbers and numpy arrays, so a model file stores it as JSON.
"""

from __future__ import annotations

import numpy as np

from diam import checks


class PIDLagrangian:
    """``lambda_i = clip(Kp * e_i + I_i + Kd * max(0, dJ_i), 0, max)`` with ``e_i = J_i - d_i``.

    ``J_i`` is the mean episode cost of constraint ``i`` over the last batch of episodes and
    ``d_i`` its limit. ``I_i = max(0, I_i + Ki * e_i)`` never goes negative, so a long safe
    stretch cannot bank negative pressure. The proportional and derivative inputs are
    smoothed by exponential moving averages (``ema_p``, ``ema_d``), as in the paper.
    """

    def __init__(
        self,
        cost_limits,
        kp: float = 0.05,
        ki: float = 0.01,
        kd: float = 0.05,
        ema_p: float = 0.9,
        ema_d: float = 0.9,
        init_multiplier: float = 0.0,
        max_multiplier: float = 100.0,
    ) -> None:
        self.cost_limits = np.asarray(checks.cost_limits(cost_limits), dtype=np.float64)
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.ema_p, self.ema_d = float(ema_p), float(ema_d)
        self.max_multiplier = float(max_multiplier)
        k = self.cost_limits.size
        self.integral = np.full(k, float(init_multiplier))
        self.multipliers = np.full(k, float(init_multiplier))
        self._smoothed_error: np.ndarray | None = None
        self._smoothed_cost: np.ndarray | None = None
        self._previous_smoothed_cost: np.ndarray | None = None

    @property
    def n_constraints(self) -> int:
        return int(self.cost_limits.size)

    def set_cost_limits(self, cost_limits) -> None:
        self.cost_limits = np.asarray(checks.cost_limits(cost_limits, self.n_constraints, broadcast=False), dtype=np.float64)

    def update(self, episode_costs) -> np.ndarray:
        """Feed the mean episode cost per constraint (K,); returns the new multipliers (K,)."""
        cost = np.asarray(episode_costs, dtype=np.float64).reshape(-1)
        error = cost - self.cost_limits
        self.integral = np.maximum(0.0, self.integral + self.ki * error)
        if self._smoothed_error is None:
            self._smoothed_error, self._smoothed_cost = error.copy(), cost.copy()
        else:
            self._smoothed_error = self.ema_p * self._smoothed_error + (1 - self.ema_p) * error
            self._smoothed_cost = self.ema_d * self._smoothed_cost + (1 - self.ema_d) * cost
        if self._previous_smoothed_cost is None:
            derivative = np.zeros_like(cost)
        else:
            derivative = np.maximum(0.0, self._smoothed_cost - self._previous_smoothed_cost)
        self._previous_smoothed_cost = self._smoothed_cost.copy()
        raw = self.kp * self._smoothed_error + self.integral + self.kd * derivative
        self.multipliers = np.clip(raw, 0.0, self.max_multiplier)
        return self.multipliers.copy()
