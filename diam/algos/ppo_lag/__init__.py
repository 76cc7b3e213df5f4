"""PPO-Lagrangian on Stable-Baselines3 (K constraints, PID multipliers) and its episode recorder."""

from diam.algos.ppo_lag.buffers import CostRolloutBuffer
from diam.algos.ppo_lag.pid import PIDLagrangian
from diam.algos.ppo_lag.policies import MlpPolicy, PPOLagPolicy
from diam.algos.ppo_lag.ppo_lag import PPOLag
from diam.algos.ppo_lag.recorder import EpisodeRecorder

__all__ = ["CostRolloutBuffer", "EpisodeRecorder", "MlpPolicy", "PIDLagrangian", "PPOLag", "PPOLagPolicy"]
