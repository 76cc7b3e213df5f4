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
* gradient clipping is one norm of the flat gradient, and Adam is one call of the kernel that
  ``torch.optim.Adam(fused=True)`` runs (or its formula in six elementwise ops) on the flat
  buffers;
* the logged losses are per-sample sums written into one buffer, averaged at the end; constants
  are 0-d tensors (a Python number costs a conversion per op); nothing syncs inside the loop.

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

import math

import numpy as np
import torch as th
from torch import nn

from diam.algos.ppo_lag.policies import is_plain_gaussian_mlp

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def _relu_backward(grad: th.Tensor, out: th.Tensor) -> th.Tensor:
    return th.ops.aten.threshold_backward(grad, out, 0)


# activation: (forward, backward from the gradient and the activation's output)
_ACTS = {nn.Tanh: (th.tanh, th.ops.aten.tanh_backward), nn.ReLU: (th.relu, _relu_backward)}


class FlatMlpUpdate:
    """The flat buffers and the fused minibatch step for one :class:`PPOLagPolicy`."""

    def __init__(self, policy, trunks, heads, acts) -> None:
        self.policy = policy
        dev = policy.log_std.device
        pi_layers, vf_layers = trunks
        self.acts = acts
        action_net, value_net, cost_net, log_std = heads
        self.n_layers = len(pi_layers)
        self.hidden = [lin.out_features for lin, _ in pi_layers]
        self.in_dim = pi_layers[0][0].in_features
        self.act_dim = action_net.out_features
        self.n_costs = cost_net.out_features
        # (flat slice shape, [(module parameter, index into the slice or None)])
        layout: list[tuple[tuple[int, ...], list]] = []
        for l in range(self.n_layers):
            (pl, _), (vl, _) = pi_layers[l], vf_layers[l]
            layout.append(((2, *pl.weight.shape), [(pl.weight, 0), (vl.weight, 1)]))
            layout.append(((2, pl.out_features), [(pl.bias, 0), (vl.bias, 1)]))
        layout.append((tuple(action_net.weight.shape), [(action_net.weight, None)]))
        layout.append((tuple(action_net.bias.shape), [(action_net.bias, None)]))
        h = self.hidden[-1]
        layout.append(((1 + self.n_costs, h), [(value_net.weight, slice(0, 1)), (cost_net.weight, slice(1, None))]))
        layout.append(((1 + self.n_costs,), [(value_net.bias, slice(0, 1)), (cost_net.bias, slice(1, None))]))
        layout.append((tuple(log_std.shape), [(log_std, None)]))
        sizes = [int(np.prod(s)) for s, _ in layout]
        total = sum(sizes)
        self.flat = th.zeros(total, device=dev)
        self.grad = th.zeros(total, device=dev)
        self.exp_avg = th.zeros(total, device=dev)
        self.exp_avg_sq = th.zeros(total, device=dev)
        offsets = np.cumsum([0, *sizes])

        def views(buf: th.Tensor) -> list[th.Tensor]:
            return [buf[offsets[i] : offsets[i + 1]].view(s) for i, (s, _) in enumerate(layout)]

        self.layout = layout
        self.views = views
        self.p, self.g = views(self.flat), views(self.grad)
        self.m, self.v = views(self.exp_avg), views(self.exp_avg_sq)
        self.step = 0

    # -- construction and copies ----------------------------------------------------------
    @classmethod
    def build(cls, policy, optimizer) -> "FlatMlpUpdate | None":
        """The fused update for ``policy`` and its ``optimizer``, or None where it does not apply."""
        if not (
            is_plain_gaussian_mlp(policy)
            and isinstance(optimizer, th.optim.Adam)
            and len(optimizer.param_groups) == 1
        ):
            return None
        group = optimizer.param_groups[0]
        if group.get("weight_decay", 0) != 0 or group.get("amsgrad") or group.get("maximize") or group.get("differentiable"):
            return None
        if th.is_tensor(group["lr"]) or any(th.is_tensor(b) for b in group["betas"]):
            return None
        trunks = []
        for net in (policy.mlp_extractor.policy_net, policy.mlp_extractor.value_net):
            mods = list(net) if isinstance(net, nn.Sequential) else None
            if not mods or len(mods) % 2:
                return None
            pairs = list(zip(mods[::2], mods[1::2]))
            if not all(isinstance(lin, nn.Linear) and lin.bias is not None and type(act) in _ACTS for lin, act in pairs):
                return None
            trunks.append([(lin, type(act)) for lin, act in pairs])
        pi, vf = trunks
        if len(pi) != len(vf) or any(
            a.weight.shape != b.weight.shape or ta is not tb for (a, ta), (b, tb) in zip(pi, vf)
        ):
            return None  # the trunks are stacked layer by layer: they must have the same shapes
        heads = (policy.action_net, policy.value_net, policy.cost_value_net, policy.log_std)
        if not all(isinstance(m, nn.Linear) and m.bias is not None for m in heads[:3]):
            return None
        params = [p for lin, _ in pi + vf for p in (lin.weight, lin.bias)]
        params += [p for m in heads[:3] for p in (m.weight, m.bias)] + [policy.log_std]
        group_params = group["params"]
        if {id(p) for p in params} != {id(p) for p in group_params} or len(params) != len(group_params):
            return None
        if not all(p.dtype == th.float32 and p.device == policy.log_std.device for p in params):
            return None
        state = [optimizer.state.get(p, {}) for p in params]
        started = [len(s) > 0 for s in state]
        if any(started) and not all(started):
            return None
        if all(started) and len({float(s["step"]) for s in state}) != 1:
            return None
        self = cls(policy, (pi, vf), heads, [_ACTS[t] for _, t in pi])
        self.optimizer = optimizer
        self.load()
        return self

    def _pairs(self):
        for i, (_, members) in enumerate(self.layout):
            for param, index in members:
                yield i, param, index

    def load(self) -> None:
        """Parameters and Adam's state into the flat buffers."""
        state = self.optimizer.state
        with th.no_grad():
            for i, param, index in self._pairs():
                dst = (lambda b: b[i] if index is None else b[i][index])
                dst(self.p).copy_(param)
                s = state.get(param)
                if s:
                    dst(self.m).copy_(s["exp_avg"])
                    dst(self.v).copy_(s["exp_avg_sq"])
                    self.step = int(float(s["step"]))

    def store(self) -> None:
        """The flat buffers back into the parameters and Adam's state."""
        opt = self.optimizer
        fused = bool(opt.param_groups[0].get("fused"))
        capturable = bool(opt.param_groups[0].get("capturable"))
        with th.no_grad():
            for i, param, index in self._pairs():
                src = (lambda b: b[i] if index is None else b[i][index])
                param.copy_(src(self.p).view_as(param))
                if self.step == 0:
                    continue
                s = opt.state[param]
                if not s:
                    on_device = fused or capturable
                    s["step"] = th.zeros((), dtype=th.float32, device=param.device if on_device else "cpu")
                    s["exp_avg"] = th.zeros_like(param)
                    s["exp_avg_sq"] = th.zeros_like(param)
                s["step"].fill_(float(self.step))
                s["exp_avg"].copy_(src(self.m).view_as(param))
                s["exp_avg_sq"].copy_(src(self.v).view_as(param))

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
        group = self.optimizer.param_groups[0]
        self._fused = bool(group.get("fused")) and hasattr(th, "_fused_adam_")
        self._step_t = th.tensor(float(self.step), dtype=th.float32, device=dev)

    def _buffers(self, b: int) -> tuple:
        """Per-minibatch-size constants and scratch buffers."""
        if b not in self._per_size:
            k, dev = self.n_costs, self.flat.device
            coefs = th.tensor([2.0 * self.vf_coef / b] + [2.0 * self.cost_vf_coef / (b * k)] * k, device=dev)
            self._per_size[b] = (
                coefs,
                th.tensor(-1.0 / b, device=dev),
                th.empty((b, 4 + k), device=dev),  # per-sample log terms
                th.empty((2, b, self.hidden[-1]), device=dev),  # gradient of the last hidden layers
            )
        return self._per_size[b]

    def neg_log_prob_offset(self, old_log_prob: th.Tensor) -> th.Tensor:
        """``-(old_log_prob + A log sqrt(2 pi))``: the rollout's part of ``-log_ratio``,
        computed once per update (:meth:`minibatch` takes it instead of the log-probabilities)."""
        return -(old_log_prob + self.act_dim * _LOG_SQRT_2PI)

    def minibatch(self, obs, actions, neg_old, adv, returns, old_values):
        """Loss statistics and the gradient (into ``self.grad``) of one minibatch.

        ``neg_old`` (B,) from :meth:`neg_log_prob_offset`; ``adv`` (B,) the Lagrangian
        advantage; ``returns`` / ``old_values`` (B, 1 + K) reward then cost columns. Returns
        sums over the minibatch of ``min(adv r, adv clip(r))``, ``r - 1 - log r``,
        ``|r - 1| > clip_range`` and the squared errors of the 1 + K critics, (4 + K,), and
        ``sum(log_std)`` (see :meth:`loss_stats`).
        """
        p, g = self.p, self.g
        n_layers, B = self.n_layers, obs.shape[0]
        coefs, neg_inv_b, terms, g_h = self._buffers(B)
        # Forward: both trunks' first layers as one (B, 2H) matmul, later layers as a bmm of two.
        w0 = p[0].view(-1, p[0].shape[-1])
        h = self.acts[0][0](th.addmm(p[1].view(-1), obs, w0.t())).view(B, 2, -1).transpose(0, 1)
        hs = [h]
        for l in range(1, n_layers):
            h = self.acts[l][0](th.baddbmm(p[2 * l + 1].unsqueeze(1), h, p[2 * l].mT))
            hs.append(h)
        k = 2 * n_layers
        w_a, b_a, w_vc, b_vc, log_std = p[k], p[k + 1], p[k + 2], p[k + 3], p[k + 4]
        mean = th.addmm(b_a, h[0], w_a.t())
        vc = th.addmm(b_vc, h[1], w_vc.t())
        inv_std = th.exp(-log_std)
        z = (actions - mean) * inv_std
        z2 = z * z
        log_std_sum = log_std.sum()
        # log r = -0.5 sum z^2 - sum log_std - A log sqrt(2 pi) - old log-prob
        log_ratio = th.add(neg_old, z2.sum(dim=1), alpha=-0.5).sub_(log_std_sum)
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

        # Backward.
        g_log_prob = p1.masked_fill_(p1 > p2, 0.0).mul_(neg_inv_b)
        g_mean = (g_log_prob.unsqueeze(1) * z).mul_(inv_std)
        th.mv(z2.t(), g_log_prob, out=g[k + 4])
        g[k + 4].sub_(g_log_prob.sum().add_(self._ent))
        g_vc = diff.mul_(coefs)
        if clip_vf is not None:
            g_vc.mul_((dv >= -clip_vf) & (dv <= clip_vf))
        th.mm(g_mean.t(), h[0], out=g[k])
        th.sum(g_mean, dim=0, out=g[k + 1])
        th.mm(g_vc.t(), h[1], out=g[k + 2])
        th.sum(g_vc, dim=0, out=g[k + 3])
        th.mm(g_mean, w_a, out=g_h[0])
        th.mm(g_vc, w_vc, out=g_h[1])
        for l in range(n_layers - 1, -1, -1):
            g_z = self.acts[l][1](g_h, hs[l])
            if l > 0:
                th.bmm(g_z.mT, hs[l - 1], out=g[2 * l])
                th.sum(g_z, dim=1, out=g[2 * l + 1])
                g_h = th.bmm(g_z, p[2 * l])
            else:
                th.bmm(g_z.mT, obs.expand(2, *obs.shape), out=g[0])
                th.sum(g_z, dim=1, out=g[1])
        return stats, log_std_sum

    def loss_stats(self, stats: th.Tensor, log_std_sums: th.Tensor, sizes: th.Tensor) -> th.Tensor:
        """Per-minibatch (policy loss, value loss, cost value loss, entropy loss, clip fraction,
        approx KL), (M, 6), from :meth:`minibatch`'s (M, 3 + 1 + K) sums, (M,) log-std sums and
        (M,) minibatch sizes."""
        return th.stack(
            [
                -stats[:, 0] / sizes,
                stats[:, 3] / sizes,
                stats[:, 4:].sum(dim=1) / (sizes * self.n_costs),
                -(log_std_sums + self.act_dim * (0.5 + _LOG_SQRT_2PI)),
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
        group = self.optimizer.param_groups[0]
        lr, (beta1, beta2), eps = group["lr"], group["betas"], group["eps"]
        self.step += 1
        if self._fused:  # the kernel torch.optim.Adam(fused=True) runs, on one tensor
            self._step_t.add_(self._one)
            th._fused_adam_(
                [self.flat], [grad], [self.exp_avg], [self.exp_avg_sq], [], [self._step_t],
                lr=lr, beta1=beta1, beta2=beta2, weight_decay=0.0, eps=eps, amsgrad=False, maximize=False,
            )  # fmt: skip
            return
        self.exp_avg.lerp_(grad, 1 - beta1)
        self.exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        bias_correction1 = 1 - beta1**self.step
        bias_correction2 = 1 - beta2**self.step
        denom = (self.exp_avg_sq.sqrt() / math.sqrt(bias_correction2)).add_(eps)
        self.flat.addcdiv_(self.exp_avg, denom, value=-lr / bias_correction1)
