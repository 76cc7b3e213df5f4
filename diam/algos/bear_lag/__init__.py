from diam.algos.bear_lag.bear_lag import BEARLag
from diam.algos.bear_lag.policies import BEARLagPolicy, TanhGaussianActor

__all__ = ["BEARLag", "BEARLagPolicy", "TanhGaussianActor"]
