"""2×2 max pooling as two element-wise maxima: the same numbers as ``F.max_pool2d(x, 2)``.

PyTorch's CPU ``max_pool2d`` kernel is slow on the small, many-channel images of
these networks: 2,000 patches of 8 × 16 × 16 take 42 ms in NCHW and 6 ms in
channels-last on one thread, against 1.3 and 3.0 ms for the maxima of strided views
(``torch.maximum``), which give bit-identical outputs (max is exact) in either
memory format. Their backward pass is slower than torch's, though, so
:class:`MaxPool2x2` uses them only where no gradient is wanted (inference) and
torch's kernel in training. It carries no parameters, so swapping it into a network
changes no ``state_dict`` key.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["MaxPool2x2", "max_pool", "max_pool2x2", "needs_grad"]


def max_pool2x2(x: torch.Tensor, times: int = 1) -> torch.Tensor:
    """``F.max_pool2d(x, 2 ** times)`` of ``(..., H, W)`` (a trailing odd row or column
    is dropped, as there)."""
    for _ in range(times):
        h, w = x.shape[-2] // 2 * 2, x.shape[-1] // 2 * 2
        rows = torch.maximum(x[..., 0:h:2, :w], x[..., 1:h:2, :w])
        x = torch.maximum(rows[..., 0::2], rows[..., 1::2])
    return x


def needs_grad(x: torch.Tensor) -> bool:
    """Whether autograd will record an operation on ``x`` (training, not inference)."""
    return torch.is_grad_enabled() and x.requires_grad


def max_pool(x: torch.Tensor, times: int = 1) -> torch.Tensor:
    """``F.max_pool2d(x, 2 ** times)``: :func:`max_pool2x2` in inference, torch's kernel
    in training."""
    return F.max_pool2d(x, 2**times) if needs_grad(x) else max_pool2x2(x, times)


class MaxPool2x2(nn.Module):
    """``nn.MaxPool2d(2)`` by :func:`max_pool`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return max_pool(x)
