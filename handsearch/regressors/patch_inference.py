"""A patch network's inference with NumPy in and out: the same numbers, less per call.

HierCNN's finger stages run once per layer on every chain's five patches: 2,000
patches a layer in HSO (4 frames × 100 chains), five in an environment step. At five
patches the network's arithmetic is about 200 µs and what surrounds it (module calls,
autograd's bookkeeping, a dozen small torch tensors for indices, angles and the
one-hot ids, the inverse patch transform in torch) was as much again. Here the
layers are applied as plain functions on a tensor that shares the patches' memory,
the one-hot input of the first fully connected layer is a column lookup instead of a
concatenation, and everything around the convolutions is NumPy.

:func:`patch_offsets` gives what ``_PatchNet.forward`` gives (to float32 rounding:
the first layer's sum runs in another order); training keeps the module path.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from handsearch.regressors.pooling import MaxPool2x2, max_pool2x2

__all__ = ["INFERENCE_CHUNK", "SMALL_BATCH", "from_patch_np", "patch_offsets", "without_onednn"]

#: Patches per forward pass of a finger network at inference. One pass over all of
#: HSO's patches (4 frames × N chains × 5 fingers) leaves the cache: on two threads,
#: 4,000 patches took 48 ms in one pass and 26 ms in passes of 500 (2,000: 14 / 13 ms).
INFERENCE_CHUNK = 512
#: Up to this many patches a patch network infers with torch's native convolutions, not
#: oneDNN's: one finger network on 5 patches (an environment step) took 190 against 230 µs,
#: on 16 patches 1,080-1,280 against 330-400 (two threads; the two are level at about 10).
SMALL_BATCH = 8


@contextlib.contextmanager
def without_onednn() -> Iterator[None]:
    """oneDNN's kernels off inside the block (``torch.backends.mkldnn.flags`` also resets
    the TF32 setting, with a warning on every CPU build)."""
    before = torch.backends.mkldnn.set_flags(False, None, None, None)[0]
    try:
        yield
    finally:
        torch.backends.mkldnn.set_flags(before, None, None, None)


def _apply(layer: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """One layer of a convolutional stage in eval mode, called as a function."""
    if type(layer) is nn.Conv2d:
        return F.conv2d(x, layer.weight, layer.bias, layer.stride, layer.padding,
                        layer.dilation, layer.groups)  # fmt: skip
    if type(layer) is MaxPool2x2:
        return max_pool2x2(x)
    if type(layer) is nn.ReLU:
        return x.relu_()
    return layer(x)  # batch norm and anything else: the module itself


def patch_offsets(net: nn.Module, patches: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """The offsets ``(n, 3)`` float32 a ``_PatchNet`` regresses from ``patches``
    ``(n, C, 16, 16)`` float32 with part ids ``ids`` ``(n,)``, without autograd.

    Runs in passes of :data:`INFERENCE_CHUNK` patches; a pass of at most
    :data:`SMALL_BATCH` patches uses torch's own convolutions instead of oneDNN's.
    """
    first, last = net.head[0], net.head[2]
    features = first.in_features - net.ids
    with torch.no_grad():
        w_features = first.weight[:, :features].t()
        w_ids = first.weight[:, features:].t()  # one-hot input: its column per id
        ids = torch.from_numpy(np.ascontiguousarray(ids, dtype=np.int64))
        patches = np.ascontiguousarray(patches, dtype=np.float32)
        out = np.empty((len(patches), last.out_features), dtype=np.float32)
        for start in range(0, len(patches), INFERENCE_CHUNK):
            x = torch.from_numpy(patches[start : start + INFERENCE_CHUNK])
            with without_onednn() if len(x) <= SMALL_BATCH else contextlib.nullcontext():
                for layer in net.conv:
                    x = _apply(layer, x)
            hidden = torch.addmm(first.bias, x.flatten(1), w_features)
            hidden += w_ids[ids[start : start + len(x)]]
            out[start : start + len(x)] = torch.addmm(last.bias, hidden.relu_(),
                                                      last.weight.t()).numpy()  # fmt: skip
    return out


def from_patch_np(y: np.ndarray, center: np.ndarray, theta: np.ndarray, b: float) -> np.ndarray:
    """:func:`~handsearch.regressors.transforms.from_patch` in NumPy: patch-frame offsets
    ``(n, 3)`` about ``center`` ``(n, 3)``, turned by ``theta`` ``(n,)`` -> crop uvd."""
    y = np.asarray(y, dtype=np.float64)
    c, s = np.cos(theta), np.sin(theta)
    out = np.array(center, dtype=np.float64)
    out[:, 0] += b * (c * y[:, 0] - s * y[:, 1])
    out[:, 1] += b * (s * y[:, 0] + c * y[:, 1])
    out[:, 2] += b * y[:, 2]
    return out
