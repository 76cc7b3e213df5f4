"""CDT's network: a small GPT-style causal transformer over (return, costs, state, action) tokens."""

from __future__ import annotations

import math

import torch as th
import torch.nn.functional as F
from stable_baselines3.common.policies import BasePolicy
from torch import nn

from diam.algos.common.networks import ActionScaler

LOG_STD_MIN, LOG_STD_MAX = -5.0, 1.0


class CausalBlock(nn.Module):
    """Pre-LayerNorm transformer block with causal self-attention (GPT-2 layout)."""

    def __init__(self, embed_dim: int, n_heads: int, dropout: float) -> None:
        super().__init__()
        if embed_dim % n_heads:
            raise ValueError(f"embed_dim {embed_dim} is not a multiple of n_heads {n_heads}")
        self.n_heads = n_heads
        self.dropout = dropout
        self.ln1 = nn.LayerNorm(embed_dim)
        self.qkv = nn.Linear(embed_dim, 3 * embed_dim)
        self.proj = nn.Linear(embed_dim, embed_dim)
        self.ln2 = nn.LayerNorm(embed_dim)
        self.mlp = nn.Sequential(nn.Linear(embed_dim, 4 * embed_dim), nn.GELU(), nn.Linear(4 * embed_dim, embed_dim))
        self.drop = nn.Dropout(dropout)

    def forward(self, x: th.Tensor) -> th.Tensor:
        b, t, d = x.shape
        q, k, v = self.qkv(self.ln1(x)).view(b, t, 3, self.n_heads, d // self.n_heads).permute(2, 0, 3, 1, 4)
        att = F.scaled_dot_product_attention(q, k, v, dropout_p=self.dropout if self.training else 0.0, is_causal=True)
        x = x + self.drop(self.proj(att.transpose(1, 2).reshape(b, t, d)))
        return x + self.drop(self.mlp(self.ln2(x)))


class CDTPolicy(BasePolicy):
    """Constrained decision transformer (Liu et al., ICML 2023) with a Gaussian action head.

    Each timestep t contributes four tokens, in this order: the reward return-to-go R_t, the
    vector of cost returns-to-go C_t (all K constraints in one token), the state s_t and the
    action a_t. The action a_t is predicted from the output at s_t's token, so, with causal
    attention, it sees (R, C, s, a) of earlier steps and (R_t, C_t, s_t) of its own. A learned
    embedding of the episode timestep is added to every token (as in the decision transformer).
    Sequences shorter than the context are right-padded: causal attention keeps the padding out
    of every real token's view, so no key mask is needed.

    The action head is a diagonal Gaussian on unit actions with a tanh-bounded mean; its
    entropy has a closed form for the entropy regularization of the paper. Returns and costs
    are divided by scales fixed from the training dataset; observations are standardized.

    With ``cost_head`` an auxiliary linear head reads the output at a_t's token (which has seen
    s_t and a_t) and predicts the step's K costs c(s_t, a_t): the paper's cost-prediction head
    (its section 4), trained only as an auxiliary loss that shapes the shared representation.
    """

    def __init__(self, observation_space, action_space, lr_schedule, n_costs: int = 1, context_len: int = 10,
                 embed_dim: int = 64, n_layers: int = 2, n_heads: int = 4, dropout: float = 0.1,
                 max_episode_len: int = 1000, return_scale: float = 1.0, cost_scales: tuple[float, ...] = (1.0,),
                 cost_head: bool = False, **kwargs) -> None:
        super().__init__(observation_space, action_space, **kwargs)
        self.n_costs = int(n_costs)
        self.context_len = int(context_len)
        self.embed_dim, self.n_layers, self.n_heads = int(embed_dim), int(n_layers), int(n_heads)
        self.dropout = float(dropout)
        self.max_episode_len = int(max_episode_len)
        self.return_scale = float(return_scale)
        self.cost_scales = tuple(float(c) for c in cost_scales)
        self.has_cost_head = bool(cost_head)
        if len(self.cost_scales) != self.n_costs:
            raise ValueError(f"{len(self.cost_scales)} cost scales for {self.n_costs} constraints")
        obs_dim = observation_space.shape[0]
        self.act_dim = action_space.shape[0]
        d = self.embed_dim
        self.embed_return = nn.Linear(1, d)
        self.embed_costs = nn.Linear(self.n_costs, d)
        self.embed_state = nn.Linear(obs_dim, d)
        self.embed_action = nn.Linear(self.act_dim, d)
        self.embed_time = nn.Embedding(self.max_episode_len, d)
        self.embed_ln = nn.LayerNorm(d)
        self.embed_drop = nn.Dropout(self.dropout)
        self.blocks = nn.ModuleList(CausalBlock(d, self.n_heads, self.dropout) for _ in range(self.n_layers))
        self.out_ln = nn.LayerNorm(d)
        self.action_head = nn.Linear(d, 2 * self.act_dim)
        self.cost_head = nn.Linear(d, self.n_costs) if self.has_cost_head else None
        self.apply(self._init_weights)
        # Entropy temperature (SAC-style, tuned toward a target entropy); its own optimizer.
        self.log_temperature = nn.Parameter(th.tensor(math.log(0.1)))
        self.scaler = ActionScaler(action_space.low, action_space.high)
        self.register_buffer("obs_mean", th.zeros(obs_dim))
        self.register_buffer("obs_std", th.ones(obs_dim))
        self.register_buffer("cost_scale_t", th.tensor(self.cost_scales, dtype=th.float32))
        params = [p for n, p in self.named_parameters() if n != "log_temperature"]
        self.optimizer = self.optimizer_class(params, lr=lr_schedule(1), **self.optimizer_kwargs)

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        # GPT-2 initialization: small normal weights, zero biases.
        if isinstance(module, (nn.Linear, nn.Embedding)):
            nn.init.normal_(module.weight, mean=0.0, std=0.02)
            if isinstance(module, nn.Linear) and module.bias is not None:
                nn.init.zeros_(module.bias)

    def set_obs_stats(self, mean, std) -> None:
        self.obs_mean.copy_(th.as_tensor(mean, dtype=th.float32))
        self.obs_std.copy_(th.as_tensor(std, dtype=th.float32).clamp_min(1e-3))

    def forward(self, states: th.Tensor, unit_actions: th.Tensor, returns_to_go: th.Tensor, costs_to_go: th.Tensor,
                timesteps: th.Tensor, with_costs: bool = False):
        """(B, L, obs), (B, L, act), (B, L), (B, L, K), (B, L) int -> action mean and log std (B, L, act).

        ``with_costs``: also return the cost head's raw outputs (B, L, K) (None without a head).
        """
        b, length = states.shape[:2]
        time = self.embed_time(timesteps.clamp(0, self.max_episode_len - 1))
        s = (states.float() - self.obs_mean) / self.obs_std
        tokens = th.stack(
            [
                self.embed_return(returns_to_go.float().unsqueeze(-1) / self.return_scale) + time,
                self.embed_costs(costs_to_go.float() / self.cost_scale_t) + time,
                self.embed_state(s) + time,
                self.embed_action(unit_actions.float()) + time,
            ],
            dim=2,
        ).reshape(b, 4 * length, self.embed_dim)  # R_0, C_0, s_0, a_0, R_1, ...
        x = self.embed_drop(self.embed_ln(tokens))
        for block in self.blocks:
            x = block(x)
        x = self.out_ln(x).reshape(b, length, 4, self.embed_dim)
        mean, log_std = self.action_head(x[:, :, 2]).chunk(2, dim=-1)  # outputs at the state tokens
        mean, log_std = th.tanh(mean), log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
        if not with_costs:
            return mean, log_std
        costs = self.cost_head(x[:, :, 3]) if self.cost_head is not None else None  # at the action tokens
        return mean, log_std, costs

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:
        raise RuntimeError("CDT acts from a context window: call model.predict(obs, state, episode_start)")

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data.update(n_costs=self.n_costs, context_len=self.context_len, embed_dim=self.embed_dim,
                    n_layers=self.n_layers, n_heads=self.n_heads, dropout=self.dropout,
                    max_episode_len=self.max_episode_len, return_scale=self.return_scale, cost_scales=self.cost_scales,
                    cost_head=self.has_cost_head)
        return data
