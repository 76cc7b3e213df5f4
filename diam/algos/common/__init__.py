"""Pieces every offline learner shares: the SB3-style base class, PID Lagrangian, progress bar,
critic-target helpers (``targets``), networks, the tanh-Gaussian actor and the hyperparameter
rules (``params``). Names load on first use, so ``params`` is importable without torch."""

from __future__ import annotations

from diam.lazy import lazy_exports

__getattr__, __all__ = lazy_exports(__name__, {
    "OfflineAlgorithm": "diam.algos.common.offline",
    "OfflineBatch": "diam.algos.common.offline",
    "PIDLagrangian": "diam.algos.common.lagrangian",
    "ProgressLine": "diam.algos.common.progress",
    "RichProgressCallback": "diam.algos.common.progress",
})
