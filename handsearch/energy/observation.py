"""The observed depth an energy compares against, in crop space or sensor space.

Both energies go through this one place: it picks the image (the frame's sensor
image, or its cube crop through :class:`handsearch.camera.Crop`), the camera that
projects into it, keeps only the measurements inside the crop cube, and marks the
hand silhouette with its sensor holes filled — so a hole is never mistaken for
background inside the hand.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from handsearch.camera import Camera, Crop
from handsearch.data.frame import Frame

__all__ = ["SPACES", "Observation"]

SPACES: tuple[str, ...] = ("crop", "sensor")


@dataclass(frozen=True)
class Observation:
    """Observed depth ``(H, W)`` mm with its camera, foreground and filled silhouette.

    ``depth`` is 0 where nothing was measured or the measurement lies outside the
    crop cube; ``foreground`` is ``depth > 0``; ``silhouette`` is the foreground
    with small gaps closed and enclosed holes filled; ``holes`` = silhouette pixels
    without a measurement.
    """

    depth: np.ndarray
    camera: Camera
    crop: Crop
    space: str
    foreground: np.ndarray
    silhouette: np.ndarray

    @property
    def holes(self) -> np.ndarray:
        """Silhouette pixels with no measurement (sensor holes inside the hand)."""
        return self.silhouette & ~self.foreground

    @classmethod
    def from_frame(
        cls,
        frame: Frame,
        *,
        space: str = "crop",
        crop: Crop | None = None,
        cube_mm: float = 250.0,
        size: int = 64,
    ) -> Observation:
        """The observation of a frame; the crop is estimated from the depth unless given."""
        if space not in SPACES:
            raise ValueError(f"unknown energy space {space!r}; known spaces: {', '.join(SPACES)}")
        if not frame.has_hand:
            where = frame.meta.get("source", "frame")
            raise ValueError(f"{where}: depth image is empty (no measured pixel): nothing to fit")
        crop = crop or Crop.from_depth(frame.depth, frame.camera, cube_mm=cube_mm, size=size)
        if space == "crop":
            depth, camera = crop.crop_depth_mm(frame.depth), crop.crop_camera
        else:
            depth, camera = np.asarray(frame.depth, dtype=np.float32), frame.camera
        inside = np.abs(depth - crop.center[2]) <= crop.cube_mm / 2
        depth = np.where((depth > 0) & inside, depth, 0.0).astype(np.float32)
        foreground = depth > 0
        if not foreground.any():
            raise ValueError(
                f"no measured pixel inside the {crop.cube_mm:.0f} mm cube around the hand centre "
                f"{np.round(crop.center, 1).tolist()} mm"
            )
        closed = ndimage.binary_closing(foreground, structure=np.ones((3, 3)), border_value=0)
        silhouette = ndimage.binary_fill_holes(closed | foreground)
        return cls(depth, camera, crop, space, foreground, silhouette)
