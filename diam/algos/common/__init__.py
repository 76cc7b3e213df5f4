"""Pieces every offline learner shares: the SB3-style base class, PID Lagrangian, progress bar."""

from diam.algos.common.lagrangian import PIDLagrangian
from diam.algos.common.offline import OfflineAlgorithm, OfflineBatch
from diam.algos.common.progress import RichProgressCallback

__all__ = ["OfflineAlgorithm", "OfflineBatch", "PIDLagrangian", "RichProgressCallback"]
