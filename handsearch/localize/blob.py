"""Is there a hand at a centre? The check that refuses frames with nothing to crop.

A centre that points at empty space (a refiner gone astray, a centre file of another
data set, a frame without a hand) would give every regressor a crop of background and
a confident, meaningless pose. :func:`hand_problem_at` says why no hand-sized blob of
depth is at a centre (or None when there is one); :func:`check_hand_near` refuses it
with a one-line error naming the frame, and :func:`has_hand_near` answers without
raising, for callers that skip such frames instead.

The test is the one :func:`handsearch.energy.observation.hand_problem` makes of the
depth-only crop, made of the crop at the given centre instead: the cube of side
``cube_mm`` there, resampled to ``size``×``size``, must hold at least
:data:`~handsearch.energy.observation.MIN_HAND_PIXELS` valid depth pixels (scaled to
``size``) and fill at most :data:`~handsearch.energy.observation.MAX_HAND_FILL` of the
crop (more is a wall or table facing the camera). Counting crop pixels does not
depend on the distance: the crop is the cube, whatever its distance.
"""

from __future__ import annotations

import numpy as np

from handsearch.camera import Camera, Crop
from handsearch.energy.observation import MAX_HAND_FILL, MIN_HAND_PIXELS

__all__ = ["NoHandError", "check_hand_near", "hand_problem_at", "has_hand_near"]


class NoHandError(ValueError):
    """A frame's depth has no hand-sized blob near its centre (nothing to crop)."""


def hand_problem_at(
    depth: np.ndarray,
    camera: Camera,
    center: np.ndarray,
    *,
    cube_mm: float = 250.0,
    size: int = 64,
) -> str | None:
    """Why no hand-sized blob of depth is at ``center`` (mm), or None when one is."""
    c = np.asarray(center, dtype=np.float64).reshape(-1)
    if c.shape != (3,) or not np.all(np.isfinite(c)) or c[2] <= 0:
        return f"the centre {np.asarray(center).tolist()} is not a point in front of the camera"
    crop = Crop(camera, c, cube_mm, size)
    crop_depth = crop.crop_depth_mm(depth)
    inside = int(((crop_depth > 0) & (np.abs(crop_depth - c[2]) <= cube_mm / 2)).sum())
    at = ", ".join(f"{x:.0f}" for x in c)
    least = int(np.ceil(MIN_HAND_PIXELS * size * size / 64**2))
    if inside < least:
        return (
            f"no hand near its centre ({at}) mm: {inside} valid depth pixels inside the "
            f"{cube_mm:.0f} mm cube there (a hand has at least {least})"
        )
    fill = inside / crop_depth.size
    if fill > MAX_HAND_FILL:
        return (
            f"depth fills {100 * fill:.0f}% of the {cube_mm:.0f} mm crop at its centre ({at}) mm "
            f"(a hand at most {100 * MAX_HAND_FILL:.0f}%): a wall or surface, not a hand"
        )
    return None


def has_hand_near(
    depth: np.ndarray, camera: Camera, center: np.ndarray, *, cube_mm: float = 250.0
) -> bool:
    """Whether the crop at ``center`` holds a hand-sized blob of depth (see the module doc)."""
    return hand_problem_at(depth, camera, center, cube_mm=cube_mm) is None


def check_hand_near(
    depth: np.ndarray, camera: Camera, center: np.ndarray, what: str, *, cube_mm: float = 250.0
) -> None:
    """Raise :class:`NoHandError` naming ``what`` (e.g. ``frame 12``) when there is no hand."""
    problem = hand_problem_at(depth, camera, center, cube_mm=cube_mm)
    if problem is not None:
        raise NoHandError(f"{what}: {problem}")
