"""Pieces every offline learner shares: the SB3-style base class, PID Lagrangian, progress bar,
critic-target helpers (``targets``) and networks."""

from diam.algos.common.lagrangian import PIDLagrangian
from diam.algos.common.offline import OfflineAlgorithm, OfflineBatch
from diam.algos.common.progress import ProgressLine, RichProgressCallback

__all__ = ["OfflineAlgorithm", "OfflineBatch", "PIDLagrangian", "ProgressLine", "RichProgressCallback"]
