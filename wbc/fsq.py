"""Finite scalar quantization (FSQ) with a straight-through gradient.

Each latent dimension is bounded with ``tanh`` to (-1, 1), mapped to ``[0, levels - 1]``, rounded,
and mapped back to ``[-1, 1]``: exactly ``levels`` values per dimension. The forward pass returns
the quantized values; the backward pass treats the rounding as the identity (straight-through), so
gradients flow into the bounded latent.
"""

from __future__ import annotations

import torch
from torch import nn


def fsq_quantize(z: torch.Tensor, levels: int = 32) -> torch.Tensor:
    """Quantize every element of `z` to one of `levels` values in [-1, 1] (straight-through)."""
    if levels < 2:
        raise ValueError("FSQ needs at least 2 levels")
    half = (levels - 1) / 2.0
    # Shrink the bound a little so that tanh never reaches the outermost rounding boundary.
    u = (torch.tanh(z) * (1.0 - 1e-6) + 1.0) * half          # in (0, levels - 1)
    q = u + (torch.round(u) - u).detach()                    # straight-through rounding
    return q / half - 1.0


def fsq_codes(z: torch.Tensor, levels: int = 32) -> torch.Tensor:
    """Integer code in [0, levels - 1] per element (no gradient)."""
    half = (levels - 1) / 2.0
    return torch.round((torch.tanh(z) * (1.0 - 1e-6) + 1.0) * half).long()


class FSQ(nn.Module):
    """`fsq_quantize` as a module (no parameters)."""

    def __init__(self, levels: int = 32):
        super().__init__()
        self.levels = levels

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return fsq_quantize(z, self.levels)

    def extra_repr(self) -> str:
        return f"levels={self.levels}"
