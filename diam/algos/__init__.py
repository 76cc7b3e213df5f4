"""Learners with the Stable-Baselines3 API (online PPO-Lagrangian and the offline learners).

``from diam.algos import BCQLag`` works as ``from stable_baselines3 import PPO`` does; each class
is imported on first use, so ``import diam.algos`` (and ``diam --help``) stays free of torch.
"""

from __future__ import annotations

import importlib

_CLASSES = {
    "PPOLag": "diam.algos.ppo_lag",
    "BC": "diam.algos.bc",
    "BCQLag": "diam.algos.bcq_lag",
    "BEARLag": "diam.algos.bear_lag",
    "CPQ": "diam.algos.cpq",
    "COptiDICE": "diam.algos.coptidice",
    "CDT": "diam.algos.cdt",
}

__all__ = list(_CLASSES)


def __getattr__(name: str):
    if name in _CLASSES:
        return getattr(importlib.import_module(_CLASSES[name]), name)
    raise AttributeError(f"module 'diam.algos' has no attribute '{name}'")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
