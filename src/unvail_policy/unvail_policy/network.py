"""The paper's network: dense 40, 80, 160, 80 with ReLU, then N outputs (softmax at inference).

``BcNetwork`` is a plain ``torch.nn.Module`` of ``nn.Linear`` layers, so its state dict is the
standard one (``layers.<i>.weight`` ``(out, in)``, ``layers.<i>.bias``). ``forward`` returns
logits (what the cross-entropy loss takes); ``probabilities`` applies the softmax. Weights are
initialised as Keras does (the paper's framework): Glorot-uniform weights, zero biases, drawn
from an explicit ``torch.Generator``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import torch
from torch import nn

from .errors import PolicyError

__all__ = ["PAPER_HIDDEN", "NetworkConfig", "BcNetwork", "glorot_init_"]

PAPER_HIDDEN = (40, 80, 160, 80)


@dataclass(frozen=True)
class NetworkConfig:
    """Layer sizes of the MLP: ``input_dim -> hidden... -> output_dim`` (ReLU between)."""

    input_dim: int
    output_dim: int
    hidden: tuple[int, ...] = PAPER_HIDDEN

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        for name, value in (("input_dim", self.input_dim), ("output_dim", self.output_dim)):
            if not isinstance(value, int) or value < 1:
                raise PolicyError(f"network {name} = {value!r}; expected an integer >= 1")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise PolicyError(f"network hidden = {list(self.hidden)}; expected one or more "
                              "layer sizes >= 1, e.g. [40, 80, 160, 80] (the paper's)")

    @property
    def sizes(self) -> tuple[int, ...]:
        """All layer widths, input first."""
        return (self.input_dim, *self.hidden, self.output_dim)

    def to_dict(self) -> dict[str, Any]:
        return {"input_dim": self.input_dim, "output_dim": self.output_dim,
                "hidden": list(self.hidden), "activation": "relu", "output": "softmax"}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> NetworkConfig:
        try:
            return cls(input_dim=int(d["input_dim"]), output_dim=int(d["output_dim"]),
                       hidden=tuple(int(h) for h in d["hidden"]))
        except (KeyError, TypeError, ValueError) as err:
            raise PolicyError(f"network configuration {dict(d)!r} is incomplete or has wrong "
                              f"types: {err}") from err


class BcNetwork(nn.Module):
    """The behavioural-cloning MLP."""

    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        self.config = config
        sizes = config.sizes
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(sizes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits ``(..., output_dim)``."""
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < last:
                x = torch.relu(x)
        return x

    @torch.no_grad()
    def probabilities(self, x: torch.Tensor) -> torch.Tensor:
        """The softmax over the outputs (what the paper's network emits)."""
        return torch.softmax(self.forward(x), dim=-1)

    def numpy_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """``[(W (in, out), b (out,))]`` as contiguous float32 copies, for a numpy forward."""
        return [(np.ascontiguousarray(layer.weight.detach().cpu().numpy().T, dtype=np.float32),
                 np.ascontiguousarray(layer.bias.detach().cpu().numpy(), dtype=np.float32))
                for layer in cast("Iterable[nn.Linear]", self.layers)]


def glorot_init_(network: BcNetwork, generator: torch.Generator) -> BcNetwork:
    """Keras' default initialisation: weights uniform in ``+-sqrt(6 / (fan_in + fan_out))``,
    biases zero. Draws only from ``generator``."""
    with torch.no_grad():
        # Every layer is an nn.Linear; ModuleList types its items as Module.
        for layer in cast("Iterable[nn.Linear]", network.layers):
            fan_out, fan_in = layer.weight.shape
            limit = math.sqrt(6.0 / (fan_in + fan_out))
            u = torch.rand(layer.weight.shape, generator=generator, dtype=layer.weight.dtype)
            layer.weight.copy_(u.mul_(2.0 * limit).sub_(limit))
            layer.bias.zero_()
    return network
