"""Mixed precision for the offline learners' gradient steps: bf16 matmuls, float32 elsewhere.

``precision="bf16"`` runs each ``train_step`` under torch's autocast, so the networks' matmuls
(``linear``, ``baddbmm``) take bfloat16 inputs, which CPUs with AMX or AVX-512 BF16 (and
Ampere or later GPUs) multiply several times faster than float32. Weights, gradients, optimizer
state and everything outside the networks stay float32: every network's output is cast back at
its boundary, so losses, targets, multipliers and ``predict`` (never autocast) see float32.
"""

from __future__ import annotations

import contextlib

import torch as th
from torch import nn

from diam import checks
from diam.errors import DiamError


def bf16_supported(device: th.device) -> bool:
    """Whether ``device`` multiplies bfloat16 natively (elsewhere bf16 is emulated, and slower)."""
    if device.type == "cuda":
        return th.cuda.is_available() and th.cuda.is_bf16_supported()
    if device.type == "cpu":
        return th.backends.mkldnn.is_available() and bool(th.ops.mkldnn._is_mkldnn_bf16_supported())
    return False


def check_precision(precision: str, device: th.device | str) -> str:
    """``precision`` if it is known and ``device`` runs it natively, else one clear error."""
    checks.choice(precision, checks.PRECISIONS, "precision")
    device = th.device(device)
    if precision == "bf16" and not bf16_supported(device):
        raise DiamError(f"precision bf16 needs native bfloat16 matmuls (a CPU with AMX or AVX-512 BF16, or an "
                        f"Ampere or later GPU); this {device.type} has none: use fp32")
    return precision


def train_autocast(precision: str, device: th.device):
    """The context one gradient step runs in."""
    if precision == "bf16":
        return th.autocast(device.type, dtype=th.bfloat16)
    return contextlib.nullcontext()


def _as_float32(_module, _inputs, output):
    if isinstance(output, th.Tensor):
        return output.float()  # a no-op on a float32 tensor
    if isinstance(output, tuple):
        return tuple(o.float() if isinstance(o, th.Tensor) and o.is_floating_point() else o for o in output)
    return output


# The units whose outputs leave a network: an MLP (SB3's create_mlp gives nn.Sequential), a
# critic ensemble or a lone linear head. Inside them activations may stay bfloat16.
def _is_network(module: nn.Module) -> bool:
    from diam.algos.common.networks import EnsembleMLP

    return isinstance(module, (nn.Sequential, nn.Linear, EnsembleMLP))


def cast_network_outputs(root: nn.Module) -> None:
    """Cast the output of each outermost network under ``root`` to float32 (a forward hook)."""

    def walk(module: nn.Module) -> None:
        for child in module.children():
            if _is_network(child):
                child.register_forward_hook(_as_float32)
            else:
                walk(child)

    walk(root)
