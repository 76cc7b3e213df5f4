"""CDT (Liu et al., ICML 2023): the constrained decision transformer."""

from diam.algos.cdt.cdt import CDT, CDTContext, CDTTargetWrapper, SequenceBatch
from diam.algos.cdt.policies import CDTPolicy

__all__ = ["CDT", "CDTContext", "CDTPolicy", "CDTTargetWrapper", "SequenceBatch"]
