from diam.algos.bear_lag.bear_lag import BEARLag
from diam.algos.bear_lag.policies import BEARLagPolicy
from diam.algos.common.actors import TanhGaussianActor

__all__ = ["BEARLag", "BEARLagPolicy", "TanhGaussianActor"]
