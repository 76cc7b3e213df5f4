"""PPO-Lagrangian on Stable-Baselines3 (K constraints, PID multipliers): the learner only.

The collect application that drives it (recorder, segment env, checkpoints) is
:mod:`diam.collection`; nothing here imports it.

Names load lazily so ``diam collect`` can check its input before torch is imported.
"""

from __future__ import annotations

from diam.lazy import lazy_exports

_EXPORTS = {
    "CostRolloutBuffer": "diam.algos.ppo_lag.buffers",
    "MlpPolicy": "diam.algos.ppo_lag.policies",
    "PIDLagrangian": "diam.algos.common.lagrangian",
    "PPOLag": "diam.algos.ppo_lag.ppo_lag",
    "PPOLagPolicy": "diam.algos.ppo_lag.policies",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)
