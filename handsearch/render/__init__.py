"""Depth and part-label rendering of the sphere hand model (fast kernel + reference)."""

from __future__ import annotations

import numpy as np

from handsearch.camera import Camera
from handsearch.hand.shape import HandShape
from handsearch.hand.spheres import build_spheres
from handsearch.render.rasterize import render_spheres
from handsearch.render.visibility import (
    VISIBILITY_THRESHOLD,
    part_pixel_counts,
    reference_part_counts,
    visibility_from_parts,
)

__all__ = [
    "VISIBILITY_THRESHOLD",
    "part_pixel_counts",
    "reference_part_counts",
    "render_poses",
    "render_spheres",
    "visibility_from_parts",
]


def render_poses(
    joints: np.ndarray,
    camera: Camera,
    shape: HandShape | None = None,
    *,
    forearm: bool = False,
    method: str = "fast",
) -> tuple[np.ndarray, np.ndarray]:
    """Depth ``(P, H, W)`` float32 mm and part labels ``(P, H, W)`` int8 of poses ``(P, 21, 3)``.

    Renders the sphere model of each pose in ``camera``'s image; pass a
    :attr:`handsearch.camera.Crop.crop_camera` to render directly in crop space.
    """
    spheres = build_spheres(joints, shape, forearm=forearm)
    return render_spheres(spheres.centers, spheres.radii, spheres.labels, camera, method=method)
