from diam.algos.bc.bc import BC
from diam.algos.bc.policies import BCPolicy

__all__ = ["BC", "BCPolicy"]
