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

__all__ = [
    "FILL_BEHIND_MM",
    "FLAT_RMS_MM",
    "MAX_HAND_FILL",
    "MIN_HAND_PIXELS",
    "NEAR_MODES",
    "SPACES",
    "Observation",
    "check_near",
    "hand_problem",
    "hand_problem_at",
]

SPACES: tuple[str, ...] = ("crop", "sensor")
#: What measured depth nearer than the crop cube's front is (``near=``): ``"occluder"``
#: (something between the camera and the hand — in egocentric views, the forearm — so
#: the hand may be hidden behind it) or ``"background"`` (as outside the cube; wave 1).
NEAR_MODES: tuple[str, ...] = ("occluder", "background")

#: Fewest valid depth pixels of the 64×64 crop inside the cube for a hand (synthetic
#: hands of every view cover 95 to 1150 of the 4096).
MIN_HAND_PIXELS = 20
#: Largest fraction of the crop that depth in front of the centre fills (realistic
#: synthetic hands with forearm, shape and background: at most 0.59 of 300 third-person
#: frames, 0.29 egocentric); more is a surface — a wall, a table — facing the camera.
MAX_HAND_FILL = 0.7
#: The fill counts depth in front of the centre and up to this far behind it (the
#: hand's own surface): a table or body behind the hand does not make it a wall.
FILL_BEHIND_MM = 30.0
#: A crop that fills too much is a wall only if its depth is one plane to this RMS
#: (mm): a hand and forearm reaching towards the camera can fill a crop, flat they are not.
FLAT_RMS_MM = 10.0


def hand_problem(frame: Frame, *, cube_mm: float = 250.0, size: int = 64) -> str | None:
    """Why no hand can be found in a frame's depth, or None when one can.

    The check is the pipeline's own crop: the cube of side ``cube_mm`` around the
    nearest surface (:meth:`Crop.from_depth`), resampled to ``size``×``size``. No hand
    is there when no pixel is measured, when fewer than :data:`MIN_HAND_PIXELS` valid
    pixels (scaled to ``size``) lie inside the cube or in front of the centre (up to
    :data:`FILL_BEHIND_MM` behind it), or when those in front fill more than
    :data:`MAX_HAND_FILL` of the crop and lie on one plane (:data:`FLAT_RMS_MM`): a
    flat surface facing the camera. A surface
    seen at a grazing angle can pass; the test is meant to catch empty and wall frames.
    """
    if not frame.has_hand:
        return "depth image has no valid pixel (all zero)"
    crop = Crop.from_depth(frame.depth, frame.camera, cube_mm=cube_mm, size=size)
    return hand_problem_at(frame.depth, frame.camera, crop.center, cube_mm=cube_mm, size=size)


def _flat(depth: np.ndarray, mask: np.ndarray) -> bool:
    """Whether the depth at ``mask`` is one plane to :data:`FLAT_RMS_MM` (a wall, not a hand)."""
    v, u = np.nonzero(mask)
    design = np.column_stack([u, v, np.ones_like(u)]).astype(np.float64)
    d = depth[v, u].astype(np.float64)
    coef, *_ = np.linalg.lstsq(design, d, rcond=None)
    return bool(np.sqrt(np.mean((design @ coef - d) ** 2)) <= FLAT_RMS_MM)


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
    front = (crop_depth > 0) & (crop_depth >= c[2] - cube_mm / 2)
    front &= crop_depth <= c[2] + FILL_BEHIND_MM
    if int(front.sum()) < least:
        return (
            f"no hand at its centre ({at}) mm: {int(front.sum())} valid depth pixels within "
            f"{FILL_BEHIND_MM:.0f} mm behind it or nearer (a hand has at least {least}); the "
            "depth there is a surface further back"
        )
    cols, rows = crop.sample_pixels()  # the fill is of the crop's pixels inside the image
    in_image = (cols >= 0) & (cols < camera.width) & (rows >= 0) & (rows < camera.height)
    fill = float(front.sum() / max(int(in_image.sum()), 1))
    if fill > MAX_HAND_FILL and _flat(crop_depth, front):
        return (
            f"depth fills {100 * fill:.0f}% of the {cube_mm:.0f} mm crop at its centre ({at}) mm "
            f"(a hand at most {100 * MAX_HAND_FILL:.0f}%): a wall or surface, not a hand"
        )
    return None


@dataclass(frozen=True)
class Observation:
    """Observed depth ``(H, W)`` mm with its camera, foreground and filled silhouette.

    ``depth`` is 0 where nothing was measured or the measurement lies outside the
    crop cube; ``foreground`` is ``depth > 0``; ``silhouette`` is the foreground
    with small gaps closed and enclosed holes filled; ``holes`` = silhouette pixels
    without a measurement; ``occluder`` = pixels measured nearer than the cube's front
    (``near="occluder"``; all False with ``"background"``): whatever the hand does
    there is hidden, so they neither confirm nor contradict a hypothesis.
    """

    depth: np.ndarray
    camera: Camera
    crop: Crop
    space: str
    foreground: np.ndarray
    silhouette: np.ndarray
    occluder: np.ndarray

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
        near: str = "occluder",
    ) -> Observation:
        """The observation of a frame; the crop is estimated from the depth unless given."""
        if space not in SPACES:
            raise ValueError(f"unknown energy space {space!r}; known spaces: {', '.join(SPACES)}")
        check_near(near)
        if not frame.has_hand:
            where = frame.meta.get("source", "frame")
            raise ValueError(f"{where}: depth image is empty (no measured pixel): nothing to fit")
        crop = crop or Crop.from_depth(frame.depth, frame.camera, cube_mm=cube_mm, size=size)
        if space == "crop":
            depth, camera = crop.crop_depth_mm(frame.depth), crop.crop_camera
        else:
            depth, camera = np.asarray(frame.depth, dtype=np.float32), frame.camera
        inside = np.abs(depth - crop.center[2]) <= crop.cube_mm / 2
        occluder = (depth > 0) & (depth < crop.center[2] - crop.cube_mm / 2)
        if near == "background":
            occluder = np.zeros_like(occluder)
        depth = np.where((depth > 0) & inside, depth, 0.0).astype(np.float32)
        foreground = depth > 0
        if not foreground.any():
            where = frame.meta.get("source", "frame")
            raise ValueError(
                f"{where}: no measured pixel inside the {crop.cube_mm:.0f} mm cube around the "
                f"hand centre {np.round(crop.center, 1).tolist()} mm"
            )
        closed = ndimage.binary_closing(foreground, structure=np.ones((3, 3)), border_value=0)
        silhouette = ndimage.binary_fill_holes(closed | foreground)
        return cls(depth, camera, crop, space, foreground, silhouette, occluder)


def check_near(near: object) -> str:
    """``near`` if it is one of :data:`NEAR_MODES`, else a ValueError naming it."""
    if near not in NEAR_MODES:
        raise ValueError(f"unknown near-depth mode {near!r}; known: {', '.join(NEAR_MODES)}")
    return str(near)
