"""What a regressor looks at: the normalised cube crop of each frame, and its targets.

Every regressor, at training and at test time, sees the same thing: the 64×64 crop
around the hand centre estimated from depth alone (:class:`handsearch.camera.Crop`),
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
        cls, frames: Iterable[Frame], *, cube_mm: float = 250.0, size: int = 64
    ) -> CropBatch:
        """Crop every frame around its depth-estimated hand centre."""
        images, crops, joints = [], [], []
        labelled = True
        for frame in frames:
            crop = Crop.from_depth(frame.depth, frame.camera, cube_mm=cube_mm, size=size)
            crops.append(crop)
            images.append(crop.image(frame.depth))
            if frame.joints is None:
                labelled = False
            else:
                joints.append(crop.xyz_to_crop(frame.joints))
        if not crops:
            raise ValueError("no frames to crop")
        stacked = np.stack(joints).astype(np.float32) if labelled else None
        return cls(np.stack(images), crops, stacked)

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
