"""Image augmentation of training crops (Chapter 6.6.2), shared by the CNNs and the forests.

One random similarity per crop — an in-plane rotation about the crop centre, a scale
and a translation, ``x' = s R x + t`` in normalised crop uv — applied to the image
(nearest-neighbour, so no depth is invented at the silhouette; what comes in from
outside the crop is background, 1) and to the joints' u, v alike; depth is left as
it is. The CNNs warp every mini-batch (:mod:`handsearch.regressors.training`); the
forests add warped copies of their training crops (:func:`augmented_copies`).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from handsearch._resources import check_fits
from handsearch.regressors.transforms import rotation

__all__ = [
    "ROTATE_DEG",
    "SCALE",
    "TRANSLATE",
    "augment",
    "augmented_copies",
    "warp",
    "warp_images",
    "warp_joints",
]

#: Default ranges: rotation ±30°, translation ±0.08 of the half-crop, scale 0.9-1.1.
ROTATE_DEG = 30.0
TRANSLATE = 0.08
SCALE = (0.9, 1.1)

#: Crops warped per call by :func:`augmented_copies` (bounds the sampling grid's memory).
_CHUNK = 1024


def augment(
    images: torch.Tensor,
    joints: torch.Tensor,
    gen: torch.Generator,
    *,
    rotate_deg: float = ROTATE_DEG,
    translate: float = TRANSLATE,
    scale: tuple[float, float] = SCALE,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp crops ``(n, 1, S, S)`` and their joints ``(n, J, 3)`` by one random similarity each.

    Draws the angles, then the scales, then the shifts from ``gen`` (uniform in
    ±``rotate_deg``, ``scale``, ±``translate``).
    """
    n = images.shape[0]
    angle = (torch.rand(n, generator=gen) * 2 - 1) * math.radians(rotate_deg)
    lo, hi = scale
    factor = lo + torch.rand(n, generator=gen) * (hi - lo)
    shift = (torch.rand(n, 2, generator=gen) * 2 - 1) * translate
    return warp(images, joints, angle, factor, shift)


def warp(
    images: torch.Tensor,
    joints: torch.Tensor,
    angle: torch.Tensor,
    factor: torch.Tensor | None = None,
    shift: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Crops ``(n, 1, S, S)`` and joints ``(n, J, 3)`` under the similarity ``x' = s R x + t``.

    ``angle`` ``(n,)`` rad turns image-up towards the direction of the in-plane angle
    θ = ``angle`` (:func:`handsearch.regressors.transforms.rotation`), about the crop
    centre; ``factor`` ``(n,)`` is ``s`` and ``shift`` ``(n, 2)`` is ``t`` (defaults 1
    and 0: a pure rotation). :func:`augment` draws these; Holi_Derot turns its crops
    upright with them and its joints back with :func:`warp_joints`.
    """
    return warp_images(images, angle, factor, shift), warp_joints(joints, angle, factor, shift)


def _similarity(
    angle: torch.Tensor, factor: torch.Tensor | None, shift: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``R``, ``s`` and ``t`` of a similarity, the missing ``s`` as 1 and ``t`` as 0."""
    n = angle.shape[0]
    if factor is None:
        factor = torch.ones(n, dtype=angle.dtype)
    if shift is None:
        shift = torch.zeros(n, 2, dtype=angle.dtype)
    return rotation(angle), factor, shift


def warp_images(
    images: torch.Tensor,
    angle: torch.Tensor,
    factor: torch.Tensor | None = None,
    shift: torch.Tensor | None = None,
) -> torch.Tensor:
    """The crops of :func:`warp`: nearest-neighbour (no depth is invented at the
    silhouette), background 1 where the source lies outside the crop."""
    rot, factor, shift = _similarity(angle, factor, shift)
    inv = rot.transpose(1, 2) / factor[:, None, None]
    affine = torch.cat([inv, -(inv @ shift[:, :, None])], dim=2)
    grid = F.affine_grid(affine, images.shape, align_corners=False)
    return F.grid_sample(images - 1, grid, mode="nearest", padding_mode="zeros",
                         align_corners=False) + 1  # fmt: skip


def warp_joints(
    joints: torch.Tensor,
    angle: torch.Tensor,
    factor: torch.Tensor | None = None,
    shift: torch.Tensor | None = None,
) -> torch.Tensor:
    """The joints of :func:`warp`: u, v moved by the similarity, depth left as it is."""
    rot, factor, shift = _similarity(angle, factor, shift)
    uv = factor[:, None, None] * torch.einsum("nij,nkj->nki", rot, joints[..., :2])
    return torch.cat([uv + shift[:, None], joints[..., 2:]], dim=-1)


def augmented_copies(
    images: np.ndarray, joints: np.ndarray, copies: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """The crops ``(n, S, S)`` and joints ``(n, J, 3)`` followed by ``copies`` warped copies.

    Returns ``((copies + 1) n, S, S)`` float32 images and their joints: the originals
    first, then copy 1 of every crop, copy 2, ... Each copy is drawn by :func:`augment`
    with the default ranges from one generator seeded with ``seed``, so the result is
    deterministic. The output is allocated once (after a memory check naming
    ``augment``) and filled ``_CHUNK`` crops at a time, so the warp's temporaries stay
    small whatever the number of crops.
    """
    if copies == 0:
        return images, joints
    n = images.shape[0]
    total = (copies + 1) * n
    check_fits("augment", copies, total * (images[0].nbytes + joints[0].nbytes))
    out_images = np.empty((total, *images.shape[1:]), dtype=np.float32)
    out_joints = np.empty((total, *joints.shape[1:]), dtype=np.float32)
    out_images[:n], out_joints[:n] = images, joints
    gen = torch.Generator().manual_seed(seed)
    for copy in range(1, copies + 1):
        for lo in range(0, n, _CHUNK):
            hi = min(lo + _CHUNK, n)
            x = torch.from_numpy(np.ascontiguousarray(images[lo:hi], dtype=np.float32))
            y = torch.from_numpy(np.ascontiguousarray(joints[lo:hi], dtype=np.float32))
            warped, moved = augment(x[:, None], y, gen)
            out_images[copy * n + lo : copy * n + hi] = warped[:, 0].numpy()
            out_joints[copy * n + lo : copy * n + hi] = moved.numpy()
    return out_images, out_joints
