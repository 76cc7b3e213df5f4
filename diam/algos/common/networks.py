"""Small network builders shared by the offline learners."""

from __future__ import annotations

import torch as th
from torch import nn


def mlp(in_dim: int, out_dim: int, hidden: tuple[int, ...] = (256, 256), activation: type[nn.Module] = nn.ReLU,
        output_activation: type[nn.Module] | None = None) -> nn.Sequential:
    """in -> hidden... -> out, with ``activation`` between layers."""
    layers: list[nn.Module] = []
    last = in_dim
    for h in hidden:
        layers += [nn.Linear(last, h), activation()]
        last = h
    layers.append(nn.Linear(last, out_dim))
    if output_activation is not None:
        layers.append(output_activation())
    return nn.Sequential(*layers)


class ActionScaler(nn.Module):
    """Map a tanh output in [-1, 1] onto the action space's box (and back)."""

    def __init__(self, low, high) -> None:
        super().__init__()
        low = th.as_tensor(low, dtype=th.float32)
        high = th.as_tensor(high, dtype=th.float32)
        self.register_buffer("center", (high + low) / 2)
        self.register_buffer("half_range", (high - low) / 2)

    def forward(self, unit_action: th.Tensor) -> th.Tensor:
        return self.center + self.half_range * unit_action

    def to_unit(self, action: th.Tensor) -> th.Tensor:
        return ((action - self.center) / self.half_range).clamp(-1.0, 1.0)
