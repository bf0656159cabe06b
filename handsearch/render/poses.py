"""Render whole hand poses: joints -> sphere model -> depth and part labels."""

from __future__ import annotations

import numpy as np

from handsearch.camera import Camera
from handsearch.hand.shape import HandShape
from handsearch.hand.spheres import build_spheres
from handsearch.render.rasterize import render_spheres

__all__ = ["hand_inside", "render_poses"]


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


def hand_inside(
    centers: np.ndarray, radii: np.ndarray, camera: Camera, margin: float = 2.0
) -> np.ndarray:
    """Whether every sphere ``(..., S)`` lies ``margin`` pixels inside the image, 50 mm away.

    ``centers`` ``(..., S, 3)`` mm and ``radii`` ``(..., S)``; returns ``(...)`` bool.
    """
    z = centers[..., 2]
    near = z - radii < 50.0
    z = np.where(near, 1.0e3, z)  # those fail below; keep the projection finite
    u = camera.fx * centers[..., 0] / z + camera.cx
    v = camera.fy * centers[..., 1] / z + camera.cy
    ru = camera.fx * radii / (z - radii)
    rv = camera.fy * radii / (z - radii)
    inside = (
        ~near
        & (u - ru >= margin)
        & (u + ru <= camera.width - 1 - margin)
        & (v - rv >= margin)
        & (v + rv <= camera.height - 1 - margin)
    )
    return np.all(inside, axis=-1)
