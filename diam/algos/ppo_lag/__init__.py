"""PPO-Lagrangian on Stable-Baselines3 (K constraints, PID multipliers): the learner only.

The collect application that drives it (recorder, segment env, checkpoints) is
:mod:`diam.collection`; nothing here imports it.

Names load lazily so ``diam collect`` can check its input before torch is imported.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "CostRolloutBuffer": "diam.algos.ppo_lag.buffers",
    "MlpPolicy": "diam.algos.ppo_lag.policies",
    "PIDLagrangian": "diam.algos.common.lagrangian",
    "PPOLag": "diam.algos.ppo_lag.ppo_lag",
    "PPOLagPolicy": "diam.algos.ppo_lag.policies",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'diam.algos.ppo_lag' has no attribute '{name}'")
