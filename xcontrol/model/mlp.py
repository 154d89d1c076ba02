"""The multilayer perceptron every xcontrol network is built from.

The paper (Section IV-A) builds the human encoder, the cross-embodiment encoder and decoder and
both c-VAE networks from the same block: ``layers`` fully connected layers of ``hidden`` units
with ELU between them, and optionally a Tanh at the output to bound the result to [-1, 1].
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn
from torch.nn import functional as F

#: Output activations an :class:`MLP` accepts, by name.
OUT_ACTIVATIONS: tuple[str | None, ...] = (None, "tanh")


class MLP(nn.Module):
    """``layers`` linear layers in total (``layers - 1`` hidden ones plus the output layer).

    ``MLP(42, 80)`` is the paper's 8 x 256 block: Linear(42, 256), ELU, six times
    Linear(256, 256), ELU, and Linear(256, 80). With ``layers=1`` it is a single Linear.

    Args:
        in_dim: Input features.
        out_dim: Output features.
        hidden: Units of every hidden layer.
        layers: Linear layers in total, >= 1.
        activation: Factory of the activation module placed between linear layers.
        out_activation: ``None`` (unbounded output) or ``"tanh"`` (output in [-1, 1]).

    Raises:
        ValueError: A dimension or layer count is not a positive integer, or ``out_activation``
            is not one of :data:`OUT_ACTIVATIONS`.
    """

    def __init__(self, in_dim: int, out_dim: int, hidden: int = 256, layers: int = 8,
                 activation: Callable[[], nn.Module] = nn.ELU,
                 out_activation: str | None = None) -> None:
        super().__init__()
        for field, value in (("in_dim", in_dim), ("out_dim", out_dim), ("hidden", hidden),
                             ("layers", layers)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"MLP {field} must be a positive integer, got {value!r}")
        if out_activation not in OUT_ACTIVATIONS:
            raise ValueError(f"MLP out_activation {out_activation!r} is not one of "
                             f"{', '.join(repr(a) for a in OUT_ACTIVATIONS)}")
        self.in_dim = in_dim
        self.out_dim = out_dim
        self.hidden = hidden
        self.layers = layers
        self.out_activation = out_activation
        dims = [in_dim] + [hidden] * (layers - 1) + [out_dim]
        modules: list[nn.Module] = []
        for i in range(layers):
            modules.append(nn.Linear(dims[i], dims[i + 1]))
            if i < layers - 1:
                modules.append(activation())
        if out_activation == "tanh":
            modules.append(nn.Tanh())
        self.net = nn.Sequential(*modules)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Apply the network.

        Args:
            x: Input, shape ``(B, in_dim)``.

        Returns:
            Output, shape ``(B, out_dim)``; in [-1, 1] when ``out_activation == "tanh"``.
        """
        return self.net(x)

    def linears(self) -> list[nn.Linear]:
        """The linear layers, input side first (used to build fused inference functions)."""
        return [m for m in self.net if isinstance(m, nn.Linear)]

    def hidden_activation(self) -> nn.Module | None:
        """The activation module between linear layers, or ``None`` for a single-layer MLP."""
        return self.net[1] if self.layers > 1 else None

    def extra_repr(self) -> str:
        return (f"in_dim={self.in_dim}, out_dim={self.out_dim}, hidden={self.hidden}, "
                f"layers={self.layers}, out_activation={self.out_activation!r}")


# ---------------------------------------------------------------------------------- fused form
#: Activation codes of a fused step.
ACT_NONE, ACT_ELU, ACT_TANH = 0, 1, 2
#: A fused layer: (weight, bias, activation code).
FusedStep = tuple[torch.Tensor, torch.Tensor, int]


def fused_steps(mlp: MLP) -> list[FusedStep]:
    """Detached copies of ``mlp``'s layers as :data:`FusedStep` s, for a real-time path that
    skips ``nn.Module`` dispatch (see :func:`run_fused`).

    Raises:
        ValueError: if the hidden activation is not ELU.
    """
    if mlp.layers > 1 and not isinstance(mlp.hidden_activation(), nn.ELU):
        raise ValueError("fused_steps supports only ELU networks")
    linears = mlp.linears()
    steps = []
    for i, lin in enumerate(linears):
        last = i == len(linears) - 1
        act = (ACT_TANH if mlp.out_activation == "tanh" else ACT_NONE) if last else ACT_ELU
        steps.append((lin.weight.detach().clone(), lin.bias.detach().clone(), act))
    return steps


def run_fused(h: torch.Tensor, steps: list[FusedStep]) -> torch.Tensor:
    """Apply fused layers to ``h`` (B, in) -> (B, out)."""
    for w, b, act in steps:
        h = F.linear(h, w, b)
        if act == ACT_ELU:
            h = F.elu(h)
        elif act == ACT_TANH:
            h = torch.tanh(h)
    return h
