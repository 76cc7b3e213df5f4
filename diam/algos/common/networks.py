"""Small network builders shared by the offline learners."""

from __future__ import annotations

from functools import partial

import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn


def mlp(in_dim: int, out_dim: int, hidden: tuple[int, ...] = (256, 256), squash_output: bool = False) -> nn.Sequential:
    """SB3's ``create_mlp`` as one module: in -> hidden... -> out, ReLU between layers, tanh on
    the output when ``squash_output``."""
    # In place: a Linear's fresh output is safe to overwrite, and it saves one allocation per layer.
    relu = partial(nn.ReLU, inplace=True)
    return nn.Sequential(*create_mlp(in_dim, out_dim, list(hidden), relu, squash_output=squash_output))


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


class EnsembleLinear(nn.Module):
    """``n`` independent linear layers applied in one batched matmul: (n, B, in) -> (n, B, out)."""

    def __init__(self, n: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(th.empty(n, in_dim, out_dim))
        self.bias = nn.Parameter(th.empty(n, 1, out_dim))
        bound = 1.0 / in_dim**0.5
        # Same initialization as nn.Linear, per member.
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.baddbmm(self.bias, x, self.weight)


class EnsembleMLP(nn.Module):
    """``n`` independent MLPs in -> hidden... -> out, evaluated together: (B, in) or (n, B, in) ->
    (n, B, out), ReLU between layers.

    Batching the members turns ``n`` small matmuls into one large one, which is what keeps a
    single CPU thread busy (see the BCQ-Lag speed benchmark).
    """

    def __init__(self, n: int, in_dim: int, out_dim: int, hidden: tuple[int, ...] = (256, 256)) -> None:
        super().__init__()
        self.n = n
        dims = (in_dim, *hidden)
        self.hidden = nn.ModuleList(EnsembleLinear(n, i, o) for i, o in zip(dims[:-1], dims[1:]))
        self.out = EnsembleLinear(n, dims[-1], out_dim)

    def forward(self, x: th.Tensor) -> th.Tensor:
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.n, -1, -1)
        for layer in self.hidden:
            x = th.relu_(layer(x))  # in place on baddbmm's fresh output (autograd-safe)
        return self.out(x)


class EnsembleCritic(EnsembleMLP):
    """``n`` Q-networks Q(s, a) evaluated together; reward and cost critics can share one ensemble."""

    def __init__(self, obs_dim: int, act_dim: int, n: int = 2, hidden: tuple[int, ...] = (256, 256)) -> None:
        super().__init__(n, obs_dim + act_dim, 1, hidden)

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """(B, obs), (B, act) -> (n, B, 1); inputs of shape (n, B, .) give each member its own batch."""
        return super().forward(th.cat([obs, actions], dim=-1))


class VAE(nn.Module):
    """Conditional VAE of the behaviour policy (BCQ, Fujimoto et al. 2019; also used by BEAR and CPQ)."""

    def __init__(self, obs_dim: int, act_dim: int, latent_dim: int | None = None, hidden: tuple[int, ...] = (400, 400),
                 max_latent: float = 0.5) -> None:
        super().__init__()
        self.latent_dim = latent_dim or 2 * act_dim
        self.max_latent = max_latent
        self.encoder = mlp(obs_dim + act_dim, 2 * self.latent_dim, hidden)
        self.decoder = mlp(obs_dim + self.latent_dim, act_dim, hidden, squash_output=True)

    def forward(self, obs: th.Tensor, unit_actions: th.Tensor):
        """Return (reconstruction, mean, std) for actions already scaled to [-1, 1]."""
        mean, log_std = self.encoder(th.cat([obs, unit_actions], dim=-1)).chunk(2, dim=-1)
        std = log_std.clamp(-4, 15).exp()
        z = mean + std * th.randn_like(std)
        return self.decode(obs, z), mean, std

    def decode(self, obs: th.Tensor, z: th.Tensor | None = None) -> th.Tensor:
        if z is None:
            z = th.randn(*obs.shape[:-1], self.latent_dim, device=obs.device).clamp(-self.max_latent, self.max_latent)
        return self.decoder(th.cat([obs, z], dim=-1))

    def loss(self, obs: th.Tensor, unit_actions: th.Tensor) -> th.Tensor:
        """Reconstruction + 0.5 KL, as in BCQ."""
        recon, mean, std = self(obs, unit_actions)
        kl = -0.5 * (1 + th.log(std.pow(2)) - mean.pow(2) - std.pow(2)).mean()
        return ((recon - unit_actions) ** 2).mean() + 0.5 * kl
