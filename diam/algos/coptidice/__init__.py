"""COptiDICE (Lee et al., ICLR 2022): offline constrained RL by stationary distribution correction."""

from diam.algos.coptidice.coptidice import DEFAULT_TRAIN_STEPS, COptiDICE
from diam.algos.coptidice.policies import COptiDICEPolicy

__all__ = ["COptiDICE", "COptiDICEPolicy", "DEFAULT_TRAIN_STEPS"]
