"""Inference-time twin of ``grid_sample`` for rotated multi-scale patches (Numba).

At inference HierCNN reads 3 scales × 16 × 16 points for every finger of every chain
(≈ 400k bilinear reads per layer for 100 chains); ``affine_grid`` + ``grid_sample``
spend more time on that than the patch network spends on its convolutions. This
kernel computes the same numbers (bilinear, ``align_corners=False``, outside the
image reads the background 1) without building the grid. Training keeps the
differentiable torch path of :mod:`handsearch.regressors.transforms`; a test checks
that both agree.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["sample_rotated_patches"]


@numba.njit(parallel=True, cache=True, fastmath=True)
def _sample(images, index, center, cos, sin, widths, size, out):  # pragma: no cover - jit
    n = center.shape[0]
    h, w = images.shape[1], images.shape[2]
    step = 2.0 / size
    for p in numba.prange(n):
        img = images[index[p]]
        for k in range(widths.shape[0]):
            b = widths[k]
            # pixel coordinates of the patch origin and their increments along j and i
            bc, bs = b * cos[p] * step * 0.5 * w, b * sin[p] * step * 0.5 * h
            bsx, bcy = b * sin[p] * step * 0.5 * w, b * cos[p] * step * 0.5 * h
            x0 = step * 0.5 - 1.0
            fx0 = ((b * (cos[p] * x0 - sin[p] * x0) + center[p, 0] + 1.0) * w - 1.0) * 0.5
            fy0 = ((b * (sin[p] * x0 + cos[p] * x0) + center[p, 1] + 1.0) * h - 1.0) * 0.5
            for i in range(size):
                fx = fx0 - bsx * i
                fy = fy0 + bcy * i
                for j in range(size):
                    xf = np.floor(fx)
                    yf = np.floor(fy)
                    ax = fx - xf
                    ay = fy - yf
                    xi = int(xf)
                    yi = int(yf)
                    if xi >= 0 and yi >= 0 and xi + 1 < w and yi + 1 < h:
                        acc = (1.0 - ay) * (
                            (1.0 - ax) * (img[yi, xi] - 1.0) + ax * (img[yi, xi + 1] - 1.0)
                        )
                        acc += ay * (
                            (1.0 - ax) * (img[yi + 1, xi] - 1.0) + ax * (img[yi + 1, xi + 1] - 1.0)
                        )
                    else:
                        acc = 0.0
                        for dy in range(2):
                            yy = yi + dy
                            if yy < 0 or yy >= h:
                                continue
                            wy = ay if dy == 1 else 1.0 - ay
                            for dx in range(2):
                                xx = xi + dx
                                if xx < 0 or xx >= w:
                                    continue
                                wx = ax if dx == 1 else 1.0 - ax
                                acc += wy * wx * (img[yy, xx] - 1.0)
                    out[p, k, i, j] = acc + 1.0
                    fx += bc
                    fy += bs


def sample_rotated_patches(
    images: np.ndarray,
    index: np.ndarray,
    center: np.ndarray,
    theta: np.ndarray,
    widths: np.ndarray,
    size: int,
) -> np.ndarray:
    """Patches ``(n, len(widths), size, size)`` float32 of one-channel ``images`` ``(B, H, W)``.

    Patch ``p`` is centred on ``center[p]`` (normalised crop uv), rotated by
    ``theta[p]`` and has half-width ``widths[k]`` in channel ``k`` — exactly what
    :func:`handsearch.regressors.transforms.sample_multiscale` returns.
    """
    images = np.ascontiguousarray(images, dtype=np.float32)
    index = np.ascontiguousarray(index, dtype=np.int64)
    if images.ndim != 3:
        raise ValueError(f"images must have shape (B, H, W), got {images.shape}")
    if index.size and (index.min() < 0 or index.max() >= images.shape[0]):
        raise ValueError(f"patch image index out of range for {images.shape[0]} images")
    center = np.ascontiguousarray(center, dtype=np.float64).reshape(-1, 2)
    theta = np.asarray(theta, dtype=np.float64).reshape(-1)
    widths = np.ascontiguousarray(widths, dtype=np.float64).reshape(-1)
    out = np.empty((center.shape[0], widths.shape[0], size, size), dtype=np.float32)
    _sample(images, index, center, np.cos(theta), np.sin(theta), widths, int(size), out)
    return out
