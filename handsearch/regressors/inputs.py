"""What a regressor looks at: the normalised cube crop of each frame, and its targets.

Every regressor, at training and at test time, sees the same thing: the 64×64 crop
around the hand centre (:class:`handsearch.camera.Crop`) — by default the one estimated
from depth alone, or the centres a caller gives (:mod:`handsearch.localize`) —
depth normalised to [-1, 1] with background 1, and joints in normalised crop uvd.
Proposals are distributions in those coordinates; :meth:`CropBatch.to_xyz` maps them
back to millimetres for the energies.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from handsearch.camera import Crop
from handsearch.data.frame import Frame
from handsearch.hand.skeleton import LAYERS

__all__ = ["CropBatch", "in_plane_angle", "layer_slice", "rotation_2d"]


@dataclass
class CropBatch:
    """Crops of B frames: images ``(B, S, S)`` float32 and, when known, joints ``(B, 21, 3)``."""

    images: np.ndarray
    crops: list[Crop]
    joints: np.ndarray | None = None

    @classmethod
    def from_frames(
        cls,
        frames: Iterable[Frame],
        *,
        cube_mm: float | Sequence[float] | np.ndarray = 250.0,
        size: int = 64,
        centers: np.ndarray | None = None,
    ) -> CropBatch:
        """Crop every frame around its hand centre.

        ``centers`` ``(B, 3)`` mm gives the centre of each frame (see
        :mod:`handsearch.localize.centers` for where they come from); without it, each
        frame's depth-only estimate (:meth:`Crop.from_depth`), as every shipped model
        was trained. ``cube_mm`` is the cube's side, one for all frames or one per frame
        (:mod:`handsearch.localize.hand_size`).
        """
        given = None if centers is None else np.asarray(centers, dtype=np.float64)
        if given is not None and (given.ndim != 2 or given.shape[1] != 3):
            raise ValueError(f"centers must have shape (frames, 3) mm, got {given.shape}")
        cubes = np.asarray(cube_mm, dtype=np.float64)
        if cubes.ndim > 1:
            raise ValueError(f"cube_mm must be one size or one per frame, got shape {cubes.shape}")
        images, crops, joints = [], [], []
        labelled = True
        for i, frame in enumerate(frames):
            if cubes.ndim and i >= len(cubes):
                raise ValueError(f"{len(cubes)} cube sizes for more frames than that")
            cube = float(cubes[i] if cubes.ndim else cubes)
            if given is None:
                crop = Crop.from_depth(frame.depth, frame.camera, cube_mm=cube, size=size)
            else:
                if i >= len(given):
                    raise ValueError(f"{len(given)} centres for more frames than that")
                try:
                    crop = Crop(frame.camera, given[i], cube, size)
                except ValueError as exc:
                    raise ValueError(f"frame {i} of the batch: {exc}") from None
            crops.append(crop)
            images.append(crop.image(frame.depth))
            if frame.joints is None:
                labelled = False
            else:
                joints.append(crop.xyz_to_crop(frame.joints))
        if not crops:
            raise ValueError("no frames to crop")
        if given is not None and len(given) != len(crops):
            raise ValueError(f"{len(given)} centres for {len(crops)} frames")
        if cubes.ndim and len(cubes) != len(crops):
            raise ValueError(f"{len(cubes)} cube sizes for {len(crops)} frames")
        stacked = np.stack(joints).astype(np.float32) if labelled else None
        return cls(np.stack(images), crops, stacked)

    @classmethod
    def concat(cls, batches: Sequence[CropBatch]) -> CropBatch:
        """One batch of the frames of several, in order (joints only if every one has them)."""
        if not batches:
            raise ValueError("no batches to join")
        joints = None
        if all(b.joints is not None for b in batches):
            joints = np.concatenate([b.joints for b in batches])
        crops = [c for b in batches for c in b.crops]
        return cls(np.concatenate([b.images for b in batches]), crops, joints)

    def __len__(self) -> int:
        return len(self.crops)

    def subset(self, index: Sequence[int] | np.ndarray) -> CropBatch:
        """The crops of the given frames."""
        index = np.asarray(index)
        joints = None if self.joints is None else self.joints[index]
        return CropBatch(self.images[index], [self.crops[i] for i in index], joints)

    def to_xyz(self, uvd_n: np.ndarray) -> np.ndarray:
        """Normalised crop uvd ``(B, ..., 3)`` of each frame -> camera-frame mm, same shape."""
        uvd_n = np.asarray(uvd_n, dtype=np.float64)
        if uvd_n.shape[0] != len(self) or uvd_n.shape[-1] != 3:
            raise ValueError(f"expected ({len(self)}, ..., 3) crop coordinates, got {uvd_n.shape}")
        return np.stack([crop.crop_to_xyz(x) for crop, x in zip(self.crops, uvd_n)])


def layer_slice(joints: np.ndarray, layer: int) -> np.ndarray:
    """The joints of one layer ``(..., K, 3)`` of full poses ``(..., 21, 3)``."""
    return np.asarray(joints)[..., list(LAYERS[layer]), :]


def in_plane_angle(joints: np.ndarray) -> np.ndarray:
    """In-plane rotation θ (rad) of poses ``(..., 21, 3)``: wrist -> middle MCP against image-up.

    θ = 0 when the middle MCP is straight above the wrist; positive when it leans to
    the right of the image.
    """
    joints = np.asarray(joints)
    vec = joints[..., 3, :2] - joints[..., 0, :2]
    return np.arctan2(vec[..., 0], -vec[..., 1])


def rotation_2d(theta: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 2, 2)`` turning image-up into the direction of θ."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
