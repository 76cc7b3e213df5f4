"""Learners with the Stable-Baselines3 API (online PPO-Lagrangian and the offline learners).

``from diam.algos import BCQLag`` works as ``from stable_baselines3 import PPO`` does; each class
is imported on first use, so ``import diam.algos`` (and ``diam --help``) stays free of torch.
"""

from __future__ import annotations

from diam.lazy import lazy_exports

_EXPORTS = {
    "PPOLag": "diam.algos.ppo_lag",
    "BC": "diam.algos.bc",
    "BCQLag": "diam.algos.bcq_lag",
    "BEARLag": "diam.algos.bear_lag",
    "CPQ": "diam.algos.cpq",
    "COptiDICE": "diam.algos.coptidice",
    "CDT": "diam.algos.cdt",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)
