"""PPO-Lagrangian's minibatch update with hand-written gradients, for plain MLP policies.

With SB3's default network (two 64-unit tanh trunks, batch 64) a minibatch of the autograd
loop in :meth:`PPOLag.train` costs about 1.25 ms of CPU, nearly all of it per-op dispatch, the
autograd engine, and an optimizer and gradient clip that loop over 11 tensors: small ops, not
arithmetic. This module computes the same loss and its gradient (derived by hand below) in
about 0.28 ms, with no autograd graph:

* all trainable parameters live in one flat float32 buffer (the gradient and Adam's moments in
  three more), laid out so that the policy and value trunks' same-shaped layers sit side by
  side: the first layers of both trunks run as one matmul, later layers as one batched matmul
  (``bmm``) of two, the value and cost heads as one, and every gradient is written in place
  into its slice of the flat gradient;
* gradient clipping is one norm of the flat gradient, and Adam is one ``torch.optim.Adam`` step
  on the flat buffer (same options as the policy's optimizer, so the same kernel);
* the logged losses are per-sample sums written into one buffer, averaged at the end; constants
  are 0-d tensors (a Python number costs a conversion per op); nothing syncs inside the loop.

The layers come from the policy's :class:`~diam.algos.ppo_lag.mlp_view.MlpView` and are
addressed by name in the flat buffers (:class:`FlatMlp`); the forward is the view's
:func:`~diam.algos.ppo_lag.mlp_view.forward` on the stacked trunks.

The numbers match the autograd loop to float32 rounding (summation order differs);
``tests/test_ppo_lag.py`` checks weights, Adam's state and the logs after two updates against
it. Parameters and Adam's state are copied into the flat buffers at the start of
:meth:`PPOLag.train` and back at its end, so the policy, its optimizer, ``save``/``load`` and
``predict`` are SB3's unchanged. :meth:`FlatMlpUpdate.build` returns None for anything else
(other networks or action distributions, trunks of different shapes, other optimizers or Adam
options, gSDE), and ``train`` then runs the autograd loop.

Gradients, for a minibatch of B samples with Lagrangian advantage ``adv`` (constants here):

* policy term ``-mean(min(adv * r, adv * clip(r)))`` with ``r = exp(logp - old_logp)``: torch's
  ``minimum`` splits ties half and half and ``clamp`` passes the gradient inside its range, so
  d/dr is ``-adv / B`` where ``adv * r <= adv * clip(r)`` and 0 elsewhere (the two branches
  differ only where ``r`` is outside the range, where the clipped branch has no gradient);
  d/dlogp = ``r`` d/dr;
* diagonal Gaussian ``logp = -0.5 sum z^2 - sum log_std - A log sqrt(2 pi)``,
  ``z = (a - mean) / std``: d logp/d mean = ``z / std``, d logp/d log_std = ``z^2 - 1``;
  the entropy term ``-ent_coef * mean(entropy)`` adds ``-ent_coef`` per log_std entry;
* value terms ``c * mean((v - ret)^2)``: ``2 c (v - ret) / n`` (times the clip mask with
  ``clip_range_vf``); then the usual linear / tanh (``1 - h^2``) / ReLU (``h > 0``) chain rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch as th
from torch.nn import functional as F

from diam.algos.ppo_lag.mlp_view import TORCH_STACKED, Layer, MlpView, forward, gaussian_entropy, gaussian_log_prob


def _tanh_backward(grad: th.Tensor, out: th.Tensor) -> th.Tensor:
    return grad * (1 - out * out)


def _relu_backward(grad: th.Tensor, out: th.Tensor) -> th.Tensor:
    return grad * (out > 0)


# The gradient through each activation, from the gradient of its output and the output itself.
_BACKWARD = {"tanh": _tanh_backward, "relu": _relu_backward}


@dataclass(frozen=True)
class FlatMlp:
    """Named views into one flat buffer: both trunks stacked layer by layer (weight (2, out, in),
    policy then value), the action head, the critic (the value and cost heads as one (1 + K, H)
    layer, value row first) and log_std."""

    trunk: tuple[Layer, ...]
    action: Layer
    critic: Layer
    log_std: th.Tensor


def _layout(view: MlpView) -> list[tuple[str, tuple[int, ...], list]]:
    """(name, shape in the flat buffer, [(policy parameter, its index in that slice or None)])."""
    entries: list[tuple[str, tuple[int, ...], list]] = []
    for i, (pl, vl) in enumerate(zip(view.pi, view.vf)):
        for part in ("weight", "bias"):
            a, b = getattr(pl, part), getattr(vl, part)
            entries.append((f"trunk.{i}.{part}", (2, *a.shape), [(a, 0), (b, 1)]))
    for part in ("weight", "bias"):
        action = getattr(view.action, part)
        entries.append((f"action.{part}", tuple(action.shape), [(action, None)]))
    rows = 1 + view.cost.weight.shape[0]
    for part in ("weight", "bias"):
        value, cost = getattr(view.value, part), getattr(view.cost, part)
        entries.append((f"critic.{part}", (rows, *value.shape[1:]), [(value, slice(0, 1)), (cost, slice(1, None))]))
    entries.append(("log_std", tuple(view.log_std.shape), [(view.log_std, None)]))
    return entries


class FlatMlpUpdate:
    """The flat buffers and the fused minibatch step for one :class:`PPOLagPolicy`."""

    def __init__(self, view: MlpView, optimizer: th.optim.Adam) -> None:
        self.optimizer = optimizer
        dev = view.log_std.device
        self.layout = _layout(view)
        sizes = [int(np.prod(shape)) for _, shape, _ in self.layout]
        offsets = np.cumsum([0, *sizes])
        total = int(offsets[-1])
        self.flat = th.zeros(total, device=dev)
        self.grad = th.zeros(total, device=dev)
        self.exp_avg = th.zeros(total, device=dev)
        self.exp_avg_sq = th.zeros(total, device=dev)

        def named(buf: th.Tensor) -> dict[str, th.Tensor]:
            return {name: buf[offsets[i] : offsets[i + 1]].view(shape) for i, (name, shape, _) in enumerate(self.layout)}

        self._named = {key: named(getattr(self, key)) for key in ("flat", "grad", "exp_avg", "exp_avg_sq")}

        def flat_mlp(d: dict[str, th.Tensor]) -> FlatMlp:
            trunk = tuple(
                Layer(f"trunk.{i}", d[f"trunk.{i}.weight"], d[f"trunk.{i}.bias"], layer.activation)
                for i, layer in enumerate(view.pi)
            )
            return FlatMlp(
                trunk,
                Layer("action", d["action.weight"], d["action.bias"], None),
                Layer("critic", d["critic.weight"], d["critic.bias"], None),
                d["log_std"],
            )

        self.p, self.g = flat_mlp(self._named["flat"]), flat_mlp(self._named["grad"])
        self.act_dim = int(view.log_std.shape[-1])
        self.n_costs = int(view.cost.weight.shape[0])
        self.hidden = int(view.pi[-1].weight.shape[0])
        # Adam on the flat buffer with the policy optimizer's options: the same update, one call.
        group = optimizer.param_groups[0]
        on_device = bool(group.get("fused")) or bool(group.get("capturable"))
        self.flat.grad = self.grad
        self._adam = th.optim.Adam(
            [self.flat], lr=group["lr"], betas=group["betas"], eps=group["eps"], foreach=group.get("foreach"),
            fused=group.get("fused"), capturable=bool(group.get("capturable")),
        )  # fmt: skip
        self._adam.state[self.flat] = {
            "step": th.zeros((), dtype=th.float32, device=dev if on_device else "cpu"),
            "exp_avg": self.exp_avg,
            "exp_avg_sq": self.exp_avg_sq,
        }

    # -- construction and copies ----------------------------------------------------------
    @classmethod
    def build(cls, policy, optimizer) -> "FlatMlpUpdate | None":
        """The fused update for ``policy`` and its ``optimizer``, or None where it does not apply."""
        view = policy.mlp_view()
        if view is None or not (isinstance(optimizer, th.optim.Adam) and len(optimizer.param_groups) == 1):
            return None
        group = optimizer.param_groups[0]
        if group.get("weight_decay", 0) != 0 or group.get("amsgrad") or group.get("maximize") or group.get("differentiable"):
            return None
        if th.is_tensor(group["lr"]) or any(th.is_tensor(b) for b in group["betas"]):
            return None
        if len(view.pi) != len(view.vf) or any(
            a.weight.shape != b.weight.shape or a.activation != b.activation for a, b in zip(view.pi, view.vf)
        ):
            return None  # the trunks are stacked layer by layer: they must have the same shapes
        params = [param for _, _, members in _layout(view) for param, _ in members]
        group_params = group["params"]
        if {id(p) for p in params} != {id(p) for p in group_params} or len(params) != len(group_params):
            return None
        if not all(p.dtype == th.float32 and p.device == view.log_std.device for p in params):
            return None
        state = [optimizer.state.get(p, {}) for p in params]
        started = [len(s) > 0 for s in state]
        if any(started) and not all(started):
            return None
        if all(started) and len({float(s["step"]) for s in state}) != 1:
            return None
        self = cls(view, optimizer)
        self.load()
        return self

    def _slots(self):
        """(flat entry name, policy parameter, index into the entry or None) for every parameter."""
        for name, _, members in self.layout:
            for param, index in members:
                yield name, param, index

    def _slice(self, buffer: str, name: str, index):
        view = self._named[buffer][name]
        return view if index is None else view[index]

    def gradients(self) -> list[tuple[th.Tensor, th.Tensor]]:
        """(policy parameter, its gradient from the last :meth:`minibatch`, shaped like it)."""
        return [(param, self._slice("grad", name, index).view_as(param)) for name, param, index in self._slots()]

    @property
    def step(self) -> int:
        return int(float(self._adam.state[self.flat]["step"]))

    def load(self) -> None:
        """Parameters and Adam's state into the flat buffers."""
        state = self.optimizer.state
        with th.no_grad():
            for name, param, index in self._slots():
                self._slice("flat", name, index).copy_(param)
                s = state.get(param)
                if s:
                    self._slice("exp_avg", name, index).copy_(s["exp_avg"])
                    self._slice("exp_avg_sq", name, index).copy_(s["exp_avg_sq"])
                    self._adam.state[self.flat]["step"].fill_(float(s["step"]))

    def store(self) -> None:
        """The flat buffers back into the parameters and Adam's state."""
        opt = self.optimizer
        group = opt.param_groups[0]
        on_device = bool(group.get("fused")) or bool(group.get("capturable"))
        step = self.step
        with th.no_grad():
            for name, param, index in self._slots():
                param.copy_(self._slice("flat", name, index).view_as(param))
                if step == 0:
                    continue
                s = opt.state[param]
                if not s:
                    s["step"] = th.zeros((), dtype=th.float32, device=param.device if on_device else "cpu")
                    s["exp_avg"] = th.zeros_like(param)
                    s["exp_avg_sq"] = th.zeros_like(param)
                s["step"].fill_(float(step))
                s["exp_avg"].copy_(self._slice("exp_avg", name, index).view_as(param))
                s["exp_avg_sq"].copy_(self._slice("exp_avg_sq", name, index).view_as(param))

    # -- the update -------------------------------------------------------------------------
    def begin(
        self, clip_range: float, clip_range_vf: float | None, vf_coef: float, cost_vf_coef: float, ent_coef: float, max_grad_norm: float
    ) -> None:
        """Set the coefficients of the next minibatches (once per update).

        Constants enter the ops as 0-d tensors: a Python number costs a conversion per op
        (about 1.5 us each, a tenth of a minibatch in all)."""
        dev = self.flat.device
        t = lambda x: th.tensor(x, dtype=th.float32, device=dev)  # noqa: E731
        self.clip_range, self.clip_range_vf = clip_range, clip_range_vf
        self.vf_coef, self.cost_vf_coef = vf_coef, cost_vf_coef
        self._one, self._clip = t(1.0), t(clip_range)
        self._max_norm, self._norm_eps = t(max_grad_norm), t(1e-6)
        self._ent = t(ent_coef)
        self._per_size: dict[int, tuple] = {}
        self._adam.param_groups[0]["lr"] = self.optimizer.param_groups[0]["lr"]  # SB3's schedule sets it per update

    def _buffers(self, b: int) -> tuple:
        """Per-minibatch-size constants and scratch buffers."""
        if b not in self._per_size:
            k, dev = self.n_costs, self.flat.device
            coefs = th.tensor([2.0 * self.vf_coef / b] + [2.0 * self.cost_vf_coef / (b * k)] * k, device=dev)
            self._per_size[b] = (
                coefs,
                th.tensor(-1.0 / b, device=dev),
                th.empty((b, 4 + k), device=dev),  # per-sample log terms
                th.empty((2, b, self.hidden), device=dev),  # gradient of the last hidden layers
            )
        return self._per_size[b]

    def minibatch(self, obs, actions, old_log_prob, adv, returns, old_values):
        """Loss statistics and the gradient (into ``self.grad``) of one minibatch.

        ``old_log_prob`` (B,) from the rollout; ``adv`` (B,) the Lagrangian advantage;
        ``returns`` / ``old_values`` (B, 1 + K) reward then cost columns. Returns sums over the
        minibatch of ``min(adv r, adv clip(r))``, ``r - 1 - log r``, ``|r - 1| > clip_range`` and
        the squared errors of the 1 + K critics, (4 + K,), and the policy's entropy (see
        :meth:`loss_stats`).
        """
        p, g = self.p, self.g
        coefs, neg_inv_b, terms, g_h = self._buffers(obs.shape[0])
        # Forward: both trunks read the observation; each layer of the two is one batched matmul.
        x = obs.expand(2, *obs.shape)
        hs = forward(p.trunk, x, TORCH_STACKED)
        h_pi, h_vf = hs[-1]
        mean = F.linear(h_pi, p.action.weight, p.action.bias)
        vc = F.linear(h_vf, p.critic.weight, p.critic.bias)
        inv_std = th.exp(-p.log_std)
        z = (actions - mean) * inv_std
        log_ratio = gaussian_log_prob(z, p.log_std).sub_(old_log_prob)
        ratio = th.exp(log_ratio)
        p1 = adv * ratio
        p2 = adv * th.clamp(ratio, 1 - self.clip_range, 1 + self.clip_range)
        clip_vf = self.clip_range_vf
        if clip_vf is None:
            diff = vc - returns
        else:
            dv = vc - old_values
            diff = (old_values + th.clamp(dv, -clip_vf, clip_vf)).sub_(returns)
        # Per-sample terms of the logs, summed here; the means are taken at the end of the update.
        d = ratio - self._one
        th.minimum(p1, p2, out=terms[:, 0])
        th.sub(d, log_ratio, out=terms[:, 1])
        th.gt(d.abs_(), self._clip, out=terms[:, 2])
        th.mul(diff, diff, out=terms[:, 3:])
        stats = terms.sum(dim=0)

        # Backward (the module docstring derives each line).
        g_log_prob = p1.masked_fill_(p1 > p2, 0.0).mul_(neg_inv_b)
        g_mean = (g_log_prob.unsqueeze(1) * z).mul_(inv_std)
        th.mv((z * z).t(), g_log_prob, out=g.log_std)  # d logp / d log_std = z^2 - 1, entropy adds -ent_coef
        g.log_std.sub_(g_log_prob.sum().add_(self._ent))
        g_vc = diff.mul_(coefs)
        if clip_vf is not None:
            g_vc.mul_((dv >= -clip_vf) & (dv <= clip_vf))
        th.mm(g_mean.t(), h_pi, out=g.action.weight)
        th.sum(g_mean, dim=0, out=g.action.bias)
        th.mm(g_vc.t(), h_vf, out=g.critic.weight)
        th.sum(g_vc, dim=0, out=g.critic.bias)
        th.mm(g_mean, p.action.weight, out=g_h[0])
        th.mm(g_vc, p.critic.weight, out=g_h[1])
        for i in range(len(p.trunk) - 1, -1, -1):
            layer, grad = p.trunk[i], g.trunk[i]
            g_z = _BACKWARD[layer.activation](g_h, hs[i])
            th.bmm(g_z.mT, hs[i - 1] if i > 0 else x, out=grad.weight)
            th.sum(g_z, dim=1, out=grad.bias)
            if i > 0:
                g_h = th.bmm(g_z, layer.weight)
        return stats, gaussian_entropy(p.log_std)

    def loss_stats(self, stats: th.Tensor, entropies: th.Tensor, sizes: th.Tensor) -> th.Tensor:
        """Per-minibatch (policy loss, value loss, cost value loss, entropy loss, clip fraction,
        approx KL), (M, 6), from :meth:`minibatch`'s (M, 3 + 1 + K) sums, (M,) entropies and (M,)
        minibatch sizes."""
        return th.stack(
            [
                -stats[:, 0] / sizes,
                stats[:, 3] / sizes,
                stats[:, 4:].sum(dim=1) / (sizes * self.n_costs),
                -entropies,
                stats[:, 2] / sizes,
                stats[:, 1] / sizes,
            ],
            dim=1,
        )

    def clip_and_step(self) -> None:
        """SB3's gradient-norm clip, then one Adam step, on the flat buffers."""
        grad = self.grad
        norm = th.linalg.vector_norm(grad).add_(self._norm_eps)
        grad.mul_(th.div(self._max_norm, norm).clamp_(max=1.0))
        self._adam.step()
