"""Differentiable spatial transforms of Chapter 4.5 (eqs. 4.1-4.5): rotated, scaled patches.

A patch of half-width ``b`` (normalised crop units) centred on a point ``t`` and
rotated by the in-plane angle θ is read from an image or feature map with
``affine_grid``/``grid_sample``; points map between the crop frame and the patch
frame by ``x_patch = R(θ)ᵀ (x_crop - t) / b`` and back by ``x_crop = t + b R(θ) x_patch``.
Training and inference share these functions.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = [
    "from_patch",
    "patch_affine",
    "rotation",
    "sample_multiscale",
    "sample_patches",
    "to_patch",
]


def rotation(theta: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 2, 2)`` turning image-up into the direction of θ."""
    c, s = torch.cos(theta), torch.sin(theta)
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)


def patch_affine(
    center: torch.Tensor, theta: torch.Tensor, b: float | torch.Tensor
) -> torch.Tensor:
    """Affine matrices ``(n, 2, 3)`` for ``affine_grid``: patch coordinates -> crop coordinates.

    ``center`` ``(n, 2)`` in normalised crop units (u right, v down), ``theta`` ``(n,)``.
    """
    rot = rotation(theta) * torch.as_tensor(b, dtype=center.dtype).reshape(-1, 1, 1)
    return torch.cat([rot, center[:, :, None]], dim=2)


def sample_patches(
    images: torch.Tensor,
    index: torch.Tensor,
    center: torch.Tensor,
    theta: torch.Tensor,
    b: float | torch.Tensor,
    size: int,
) -> torch.Tensor:
    """Patches ``(n, C, size, size)`` read from ``images[index]`` ``(B, C, H, W)``; outside = 1.

    Background outside the crop reads as 1, the normalised background depth.
    """
    n = center.shape[0]
    grid = F.affine_grid(patch_affine(center, theta, b), (n, 1, size, size), align_corners=False)
    frames, per = images.shape[0], n // max(images.shape[0], 1)
    if per * frames == n and torch.equal(index, torch.arange(frames).repeat_interleave(per)):
        # Every image has the same number of consecutive patches (the usual case: chains
        # and fingers of each frame): one grid per image, no copy of the image per patch.
        grouped = grid.view(frames, per * size, size, 2)
        out = F.grid_sample(images - 1.0, grouped, mode="bilinear", padding_mode="zeros",
                            align_corners=False)  # fmt: skip
        c = images.shape[1]
        return out.view(frames, c, per, size, size).transpose(1, 2).reshape(n, c, size, size) + 1.0
    return F.grid_sample(images[index] - 1.0, grid, mode="bilinear", padding_mode="zeros",
                         align_corners=False) + 1.0  # fmt: skip


def sample_multiscale(
    images: torch.Tensor,
    index: torch.Tensor,
    center: torch.Tensor,
    theta: torch.Tensor,
    b: float,
    scales: tuple[float, ...],
    size: int,
) -> torch.Tensor:
    """Patches at several half-widths ``b·s`` as channels ``(n, len(scales), size, size)``.

    Same as concatenating :func:`sample_patches` per scale; for one-channel images with
    an equal number of consecutive patches per image, all scales are read in one call.
    """
    n, frames = center.shape[0], images.shape[0]
    per = n // max(frames, 1)
    grouped = images.shape[1] == 1 and per * frames == n
    if not grouped or not torch.equal(index, torch.arange(frames).repeat_interleave(per)):
        return torch.cat([sample_patches(images, index, center, theta, b * s, size)
                          for s in scales], 1)  # fmt: skip
    k = len(scales)
    widths = torch.tensor([b * s for s in scales], dtype=center.dtype).repeat_interleave(n)
    affine = patch_affine(center.repeat(k, 1), theta.repeat(k), widths)
    grid = F.affine_grid(affine, (k * n, 1, size, size), align_corners=False)
    grid = grid.view(k, frames, per, size, size, 2).transpose(0, 1)
    out = F.grid_sample(images - 1.0, grid.reshape(frames, k * per * size, size, 2),
                        mode="bilinear", padding_mode="zeros", align_corners=False)  # fmt: skip
    out = out.view(frames, k, per, size, size).transpose(1, 2).reshape(n, k, size, size)
    return out + 1.0


def to_patch(x: torch.Tensor, center: torch.Tensor, theta: torch.Tensor, b: float) -> torch.Tensor:
    """Crop uvd ``(n, 3)`` -> patch frame: uv rotated into the patch and divided by ``b``, d / b."""
    rot = rotation(theta)
    uv = torch.einsum("nji,nj->ni", rot, x[:, :2] - center[:, :2]) / b
    return torch.cat([uv, (x[:, 2:] - center[:, 2:]) / b], dim=1)


def from_patch(
    y: torch.Tensor, center: torch.Tensor, theta: torch.Tensor, b: float
) -> torch.Tensor:
    """Inverse of :func:`to_patch`: patch-frame offsets ``(n, 3)`` -> crop uvd."""
    rot = rotation(theta)
    uv = center[:, :2] + b * torch.einsum("nij,nj->ni", rot, y[:, :2])
    return torch.cat([uv, center[:, 2:] + b * y[:, 2:]], dim=1)
