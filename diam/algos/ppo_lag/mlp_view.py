"""One view of a plain MLP actor-critic: its layers as named (weight, bias, activation) entries.

:func:`mlp_view` reads them from an SB3 policy, and it is the only place that decides whether a
policy is a plain MLP. Its users all run the same forward (:func:`forward`) on these entries:

* :class:`~diam.algos.ppo_lag.policies.PPOLagPolicy`'s fused torch passes (no nn.Module calls),
* :class:`~diam.algos.ppo_lag.policies.NumpyMlpActor` (a numpy copy for rollouts),
* :class:`~diam.algos.ppo_lag.fast_update.FlatMlpUpdate` (both trunks stacked in flat buffers).

The diagonal-Gaussian log-probability and entropy are written once here too, for numpy arrays
and torch tensors alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Callable, NamedTuple

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional as F

LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


class Layer(NamedTuple):
    """``activation(x @ weight.T + bias)``; weight (out, in), bias (out,). FlatMlpUpdate stacks the
    policy and value trunks: weight (2, out, in), bias (2, out)."""

    name: str
    weight: Any
    bias: Any
    activation: str | None  # "tanh", "relu", or None for a linear head


@dataclass(frozen=True)
class MlpView:
    """A plain MLP policy: the policy and value trunks, the linear heads and the Gaussian's log_std."""

    pi: tuple[Layer, ...]
    vf: tuple[Layer, ...]
    action: Layer
    value: Layer
    cost: Layer
    log_std: Any

    def map(self, fn: Callable[[Any], Any]) -> "MlpView":
        """The same layers with every weight, bias and log_std passed through ``fn``."""

        def one(layer: Layer) -> Layer:
            return layer._replace(weight=fn(layer.weight), bias=fn(layer.bias))

        return replace(
            self,
            pi=tuple(map(one, self.pi)),
            vf=tuple(map(one, self.vf)),
            action=one(self.action),
            value=one(self.value),
            cost=one(self.cost),
            log_std=fn(self.log_std),
        )


_ACTIVATION_NAMES = {nn.Tanh: "tanh", nn.ReLU: "relu"}


def mlp_view(policy) -> MlpView | None:
    """The layers of ``policy`` when it is a plain MLP, else None.

    Plain: diagonal-Gaussian actions (no gSDE, no squashing), flat Box observations through one
    shared ``FlattenExtractor``, and trunks that are non-empty ``Sequential`` stacks of
    (``Linear`` with bias, ``Tanh`` or ``ReLU``); the action, value and cost heads are ``Linear``
    with bias. The entries are the policy's own parameters (no copies).
    """
    from gymnasium import spaces
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if not (
        isinstance(policy.action_dist, DiagGaussianDistribution)
        and not policy.use_sde
        and not policy.squash_output
        and policy.share_features_extractor
        and isinstance(policy.features_extractor, FlattenExtractor)
        and isinstance(policy.observation_space, spaces.Box)
        and len(policy.observation_space.shape) == 1  # images would need SB3's /255 scaling
    ):
        return None
    trunks = []
    for prefix, net in (("pi", policy.mlp_extractor.policy_net), ("vf", policy.mlp_extractor.value_net)):
        mods = list(net) if isinstance(net, nn.Sequential) else []
        pairs = list(zip(mods[::2], mods[1::2]))
        if not mods or len(mods) % 2 or not all(
            isinstance(lin, nn.Linear) and lin.bias is not None and type(act) in _ACTIVATION_NAMES for lin, act in pairs
        ):
            return None
        trunks.append(tuple(
            Layer(f"{prefix}.{i}", lin.weight, lin.bias, _ACTIVATION_NAMES[type(act)]) for i, (lin, act) in enumerate(pairs)
        ))
    heads = {"action": policy.action_net, "value": policy.value_net, "cost": getattr(policy, "cost_value_net", None)}
    if not all(isinstance(m, nn.Linear) and m.bias is not None for m in heads.values()):
        return None
    return MlpView(
        pi=trunks[0],
        vf=trunks[1],
        log_std=policy.log_std,
        **{name: Layer(name, m.weight, m.bias, None) for name, m in heads.items()},
    )


# -- the forward, in numpy or torch -----------------------------------------------------------
class Ops(NamedTuple):
    linear: Callable  # (x, weight, bias) -> x @ weight.T + bias
    activations: dict[str, Callable]


def _np_relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0)


def _stacked_linear(x: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
    # (2, B, in) @ (2, out, in)^T + (2, 1, out): both trunks' layer in one batched matmul.
    return th.baddbmm(bias.unsqueeze(1), x, weight.mT)


NUMPY = Ops(lambda x, w, b: x @ w.T + b, {"tanh": np.tanh, "relu": _np_relu})
TORCH = Ops(F.linear, {"tanh": th.tanh, "relu": th.relu})
TORCH_STACKED = Ops(_stacked_linear, TORCH.activations)


def apply(layer: Layer, x, ops: Ops):
    y = ops.linear(x, layer.weight, layer.bias)
    return y if layer.activation is None else ops.activations[layer.activation](y)


def forward(layers: tuple[Layer, ...], x, ops: Ops) -> list:
    """Every layer's output in turn (the last is the trunk's latent; backward needs the rest)."""
    outs = []
    for layer in layers:
        x = apply(layer, x, ops)
        outs.append(x)
    return outs


# -- the diagonal Gaussian ---------------------------------------------------------------------
def gaussian_log_prob(z, log_std):
    """log N(a; mean, diag(exp(log_std))^2) summed over the action's A entries, from the
    standardized ``z = (a - mean) / exp(log_std)`` (N, A); numpy or torch, gives (N,)."""
    return -0.5 * (z * z).sum(-1) - log_std.sum(-1) - z.shape[-1] * LOG_SQRT_2PI


def gaussian_entropy(log_std):
    """Entropy of the diagonal Gaussian, summed over the last axis of ``log_std``."""
    return (log_std + (0.5 + LOG_SQRT_2PI)).sum(-1)
