"""Behaviour cloning on (optionally weighted) offline data; BC-Safe is BC on the Safe weights."""

from __future__ import annotations

import torch.nn.functional as F

from diam.algos.bc.policies import BCPolicy
from diam.algos.common.offline import OfflineAlgorithm, OfflineBatch


class BC(OfflineAlgorithm):
    """Regress the dataset's actions (mean-squared error), sampling transitions by trajectory weight."""

    policy_aliases = {"MlpPolicy": BCPolicy}

    def _setup_networks(self) -> None:
        self.policy = self.policy_class(self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs)
        self.policy = self.policy.to(self.device)

    def train_step(self, batch: OfflineBatch) -> dict[str, float]:
        loss = F.mse_loss(self.policy(batch.observations), batch.actions)
        self.policy.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.policy.optimizer.step()
        return {"loss": loss.item()}
