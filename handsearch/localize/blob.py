"""Is there a hand at a centre? The check that refuses frames with nothing to crop.

A centre that points at empty space (a frame without a hand, a refiner gone astray, a
centre file of another data set) would give every regressor a crop of background and
a confident, meaningless pose. :func:`check_hand_near` refuses it with a one-line
error naming the frame; :func:`has_hand_near` answers the same question without
raising, for callers that skip such frames instead.

"Hand-sized" is measured as surface area, not pixels, so that it does not depend on
the distance or the sensor: each valid depth pixel inside the crop cube around the
centre covers ``(z / fx) · (z / fy)`` mm² of surface facing the camera, and the cube
must hold at least :data:`MIN_HAND_AREA_MM2`. The smallest hand of 200 egocentric
synthetic frames with a forearm shows 1,350 mm² inside the cube around its reference
point (a fist seen edge-on, fingers hidden; 5th percentile 3,200 mm², median 7,200);
a third of that still passes, to allow for sensor holes. A finger tip alone, a few
flying pixels or the edge of a table in the corner of the cube do not.
"""

from __future__ import annotations

import numpy as np

from handsearch.camera import Camera

__all__ = ["MIN_HAND_AREA_MM2", "NoHandError", "check_hand_near", "hand_area_near", "has_hand_near"]

#: The visible surface (mm²) inside the crop cube that counts as a hand.
MIN_HAND_AREA_MM2 = 500.0


class NoHandError(ValueError):
    """A frame's depth has no hand-sized blob near its centre (nothing to crop)."""


def hand_area_near(
    depth: np.ndarray, camera: Camera, center: np.ndarray, *, cube_mm: float = 250.0
) -> float:
    """Visible surface (mm²) of the depth pixels inside the cube of side ``cube_mm`` at ``center``.

    Only the pixels of the cube's image box are read (not the whole image).
    """
    depth = np.asarray(depth)
    if depth.shape != camera.shape:
        raise ValueError(f"depth image has shape {depth.shape}, camera expects {camera.shape}")
    center = np.asarray(center, dtype=np.float64).reshape(-1)
    if center.shape != (3,) or not np.all(np.isfinite(center)) or center[2] <= 0:
        return 0.0
    half = cube_mm / 2
    if center[2] - half <= 0:  # the cube reaches the camera: read the whole image
        rows, cols = slice(0, camera.height), slice(0, camera.width)
    else:  # the image box of the cube: the extremes of its eight corners
        corners = center + half * np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
        uv = camera.xyz_to_uvd(corners)[:, :2]
        lo, hi = np.floor(uv.min(axis=0)).astype(int), np.ceil(uv.max(axis=0)).astype(int) + 1
        cols = slice(min(max(lo[0], 0), camera.width), min(max(hi[0], 0), camera.width))
        rows = slice(min(max(lo[1], 0), camera.height), min(max(hi[1], 0), camera.height))
    box = depth[rows, cols].astype(np.float64)
    if box.size == 0:
        return 0.0
    v, u = np.mgrid[rows, cols]
    z = box
    x = (u - camera.cx) * z / camera.fx
    y = (v - camera.cy) * z / camera.fy
    inside = (
        np.isfinite(z)
        & (z > 0)
        & (np.abs(z - center[2]) <= half)
        & (np.abs(x - center[0]) <= half)
        & (np.abs(y - center[1]) <= half)
    )
    zz = z[inside]
    return float((zz * zz).sum() / (camera.fx * camera.fy))


def has_hand_near(
    depth: np.ndarray,
    camera: Camera,
    center: np.ndarray,
    *,
    cube_mm: float = 250.0,
    min_area_mm2: float = MIN_HAND_AREA_MM2,
) -> bool:
    """Whether the cube at ``center`` holds a hand-sized blob of depth (see the module doc)."""
    return hand_area_near(depth, camera, center, cube_mm=cube_mm) >= min_area_mm2


def check_hand_near(
    depth: np.ndarray,
    camera: Camera,
    center: np.ndarray,
    what: str,
    *,
    cube_mm: float = 250.0,
    min_area_mm2: float = MIN_HAND_AREA_MM2,
) -> None:
    """Raise :class:`NoHandError` naming ``what`` (e.g. ``frame 12``) when there is no hand."""
    area = hand_area_near(depth, camera, center, cube_mm=cube_mm)
    if area < min_area_mm2:
        c = np.asarray(center, dtype=np.float64).reshape(-1)
        at = ", ".join(f"{x:.0f}" for x in c) if c.size == 3 else repr(center)
        raise NoHandError(
            f"{what}: no hand near its centre ({at}) mm: {area:.0f} mm² of depth inside the "
            f"{cube_mm:.0f} mm cube, a hand shows at least {min_area_mm2:.0f}"
        )
