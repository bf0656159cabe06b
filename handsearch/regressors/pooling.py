"""2×2 max pooling as two element-wise maxima: the same numbers as ``F.max_pool2d(x, 2)``.

PyTorch's CPU ``max_pool2d`` kernel is slow on the small, many-channel images of
these networks: 2,000 patches of 8 × 16 × 16 take 42 ms in NCHW and 6 ms in
channels-last on one thread, against 1.3 and 3.0 ms for the maxima of strided views
(``torch.maximum``), which give bit-identical outputs (max is exact) in either
memory format. Their backward pass is slower than torch's, though, so
:class:`MaxPool2x2` uses them only where no gradient is wanted (inference) and
torch's kernel in training. It carries no parameters, so swapping it into a network
changes no ``state_dict`` key. A contiguous float32 image stack (NCHW, what the
networks infer in) goes through one compiled pass over its planes instead
(:func:`_pool_planes`, the same maxima): 2,000 patches of 12 × 16 × 16 took 0.7 ms
against 1.4 for the strided maxima on two threads.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["MaxPool2x2", "max_pool", "max_pool2x2", "needs_grad"]


#: Stacks of fewer values than this keep the strided maxima: the compiled pass's threads
#: cost more than they save on an environment step's few patches.
COMPILED_MIN = 1 << 16


@numba.njit(cache=True, inline="always")
def _larger(a, b):
    """``torch.maximum`` of two numbers: the larger, NaN if either is."""
    return a if (a > b) | (a != a) else b


@numba.njit(parallel=True, cache=True)
def _pool_planes(x, out):
    """2×2 maxima of each plane of ``x`` ``(P, H, W)`` into ``out`` ``(P, H // 2, W // 2)``."""
    planes, rows, cols = out.shape
    for p in numba.prange(planes):
        for r in range(rows):
            top, bottom, o = x[p, 2 * r], x[p, 2 * r + 1], out[p, r]
            for c in range(cols):
                o[c] = _larger(_larger(top[2 * c], bottom[2 * c]),
                               _larger(top[2 * c + 1], bottom[2 * c + 1]))  # fmt: skip


def max_pool2x2(x: torch.Tensor, times: int = 1) -> torch.Tensor:
    """``F.max_pool2d(x, 2 ** times)`` of ``(..., H, W)`` (a trailing odd row or column
    is dropped, as there)."""
    for _ in range(times):
        h, w = x.shape[-2] // 2 * 2, x.shape[-1] // 2 * 2
        if (x.numel() >= COMPILED_MIN and x.dtype == torch.float32 and x.is_contiguous()
                and not x.requires_grad and h and w):  # fmt: skip
            planes = x.reshape(-1, x.shape[-2], x.shape[-1]).numpy()
            out = np.empty((planes.shape[0], h // 2, w // 2), dtype=np.float32)
            _pool_planes(planes, out)
            x = torch.from_numpy(out).reshape(*x.shape[:-2], h // 2, w // 2)
            continue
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
