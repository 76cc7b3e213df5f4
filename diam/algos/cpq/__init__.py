from diam.algos.cpq.cpq import CPQ
from diam.algos.cpq.policies import CPQPolicy

__all__ = ["CPQ", "CPQPolicy"]
