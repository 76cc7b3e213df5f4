from diam.algos.bcq_lag.bcq_lag import BCQLag
from diam.algos.bcq_lag.policies import BCQLagPolicy

__all__ = ["BCQLag", "BCQLagPolicy"]
