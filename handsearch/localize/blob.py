"""Is there a hand at a centre? The check that refuses frames with nothing to crop.

A centre that points at empty space (a refiner gone astray, a centre file of another
data set, a frame without a hand) would give every regressor a crop of background and
a confident, meaningless pose. :func:`hand_problem_at` says why no hand-sized blob of
depth is at a centre (or None when there is one); :func:`check_hand_near` refuses it
with a one-line error naming the frame, and :func:`has_hand_near` answers without
raising, for callers that skip such frames instead.

The test lives in :func:`handsearch.energy.observation.hand_problem_at`, which
:func:`~handsearch.energy.observation.hand_problem` applies to the depth-only crop:
the cube of side ``cube_mm`` there, resampled to ``size``×``size``, must hold at least
:data:`~handsearch.energy.observation.MIN_HAND_PIXELS` valid depth pixels (scaled to
``size``), and the depth in front of the centre (up to
:data:`~handsearch.energy.observation.FILL_BEHIND_MM` behind it) may fill at most
:data:`~handsearch.energy.observation.MAX_HAND_FILL` of the crop (more is a wall or table
facing the camera, when its depth is also one plane; a surface behind the hand does
not count). Counting crop pixels does not
depend on the distance: the crop is the cube, whatever its distance.
"""

from __future__ import annotations

import numpy as np

from handsearch.camera import Camera
from handsearch.energy.observation import hand_problem_at

__all__ = ["NoHandError", "check_hand_near", "has_hand_near"]


class NoHandError(ValueError):
    """A frame's depth has no hand-sized blob near its centre (nothing to crop)."""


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
