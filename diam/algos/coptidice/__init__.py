"""COptiDICE (Lee et al., ICLR 2022): offline constrained RL by stationary distribution correction."""

from diam.algos.coptidice.coptidice import COptiDICE
from diam.algos.coptidice.policies import COptiDICEPolicy

__all__ = ["COptiDICE", "COptiDICEPolicy"]
