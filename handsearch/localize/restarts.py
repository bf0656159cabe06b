"""Other starts for the centre refiner, kept where the first start lost the hand.

The refiner walks from the depth-only estimate, the centre of the nearest surface.
When that surface is not the hand — a forearm reaching past the camera in an
egocentric view, a background nearer than the hand, a hand half hidden behind its own
arm — the first crop may not show the hand at all, and the walk ends on the arm or
the wall. Those few frames are most of the egocentric error: on 300 egocentric test
frames, 14 had their refined centre more than 30 mm off, and their HierCNN errors
(40-220 mm) lifted its mean from 16.4 to 19.7 mm.

:func:`restarted` therefore asks the refiner whether it has settled: one more step
from its answer moves a centre on the hand by a few millimetres and one on an arm or
a wall by more, since the refiner was trained to walk from such starts to the hand.
Where that step moves more than ``margin_mm``, the refiner walks again from
:func:`other_starts` — the centres of the next depth layers (the image with the
nearest surface, then the next, taken away: the hand behind an arm or in front of a
nearer wall) and the first start pushed further along its ray — and the walk that
settles best is kept if it settles by ``margin_mm`` more than the first, with a
hand-sized blob of depth at its end. ``margin_mm`` = 10, the shipped refiner's own stop,
was chosen on held-out frames (frames 200,000 on of ``synthetic:ego:train`` and
``:third:train``, 300 each: HierCNN 17.27 -> 17.04 and 9.63 -> 9.60 mm at 5 or 10 mm).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from handsearch.camera import Camera, estimate_hand_center
from handsearch.localize.blob import has_hand_near
from handsearch.localize.refiner import CenterRefiner

__all__ = [
    "RESTART_LAYERS",
    "RESTART_MARGIN_MM",
    "RESTART_PUSHES_MM",
    "RESTART_RECIPE",
    "Restarts",
    "other_starts",
    "restarted",
    "settle",
]

#: Depth layers under the nearest surface that give a start each.
RESTART_LAYERS = 2
#: How much further along its ray the first start is pushed for another start each (mm).
RESTART_PUSHES_MM = (100.0, 200.0)
#: Depth within this of a layer's nearest point belongs to that layer (mm; as the
#: depth-only estimate's band).
LAYER_BAND_MM = 150.0
#: A layer with fewer valid pixels than this gives no start.
MIN_LAYER_PIXELS = 50
#: A walk counts as unsettled when one more step moves it more than this (mm), and
#: another replaces it only when that one settles by this much more.
RESTART_MARGIN_MM = 10.0
#: The settings above, for records of what produced a centre (the grid's cell digests).
RESTART_RECIPE = {"layers": RESTART_LAYERS, "pushes_mm": list(RESTART_PUSHES_MM),
                  "band_mm": LAYER_BAND_MM, "margin_mm": RESTART_MARGIN_MM}  # fmt: skip


@dataclass
class Restarts:
    """What :func:`restarted` did: frames walked again, and frames whose centre it changed."""

    walked: int = 0
    moved: int = 0


def other_starts(depth: np.ndarray, camera: Camera, start: np.ndarray) -> np.ndarray:
    """Starts ``(K, 3)`` mm besides ``start``: the next depth layers' centres, then
    ``start`` pushed along its ray by each of :data:`RESTART_PUSHES_MM`."""
    starts = []
    rest = np.where(np.isfinite(depth), depth, 0).astype(np.float64)
    for _ in range(RESTART_LAYERS):
        valid = rest > 0
        if np.count_nonzero(valid) < MIN_LAYER_PIXELS:
            break
        rest[valid & (rest < rest[valid].min() + LAYER_BAND_MM)] = 0.0
        if np.count_nonzero(rest > 0) < MIN_LAYER_PIXELS:
            break
        starts.append(estimate_hand_center(rest, camera))
    start = np.asarray(start, dtype=np.float64)
    starts += [start * (1.0 + push / start[2]) for push in RESTART_PUSHES_MM]
    return np.stack(starts)


def settle(
    refiner: CenterRefiner, depths: Sequence[np.ndarray], cameras: Sequence[Camera],
    centers: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """How far ``(B,)`` mm one more first-stage step would move each centre."""
    if not len(centers):
        return np.zeros(0)
    return np.linalg.norm(refiner.step(depths, cameras, centers) - centers, axis=1)


def restarted(
    refiner: CenterRefiner,
    depths: Sequence[np.ndarray],
    cameras: Sequence[Camera],
    start: np.ndarray,
    refined: np.ndarray,
    *,
    margin_mm: float = RESTART_MARGIN_MM,
) -> tuple[np.ndarray, Restarts]:
    """The refined centres ``(B, 3)`` with the frames that did not settle walked again.

    ``start`` and ``refined`` are each frame's first start and the refiner's answer
    from it. A frame whose answer one more step would move by more than ``margin_mm``
    takes the answer from :func:`other_starts` that settles best, when that one
    settles by ``margin_mm`` more and has a hand at it (module docstring).
    """
    out = np.array(refined, dtype=np.float64)
    first = settle(refiner, depths, cameras, out)
    unsettled = np.flatnonzero(first > margin_mm)
    report = Restarts(walked=len(unsettled))
    if not len(unsettled):
        return out, report
    owner, starts = [], []
    for k in unsettled:
        more = other_starts(depths[k], cameras[k], start[k])
        owner += [k] * len(more)
        starts.append(more)
    owner = np.asarray(owner)
    walked_depths = [depths[k] for k in owner]
    walked_cameras = [cameras[k] for k in owner]
    answers = refiner.refine(walked_depths, walked_cameras, start=np.concatenate(starts))
    moves = settle(refiner, walked_depths, walked_cameras, answers)
    for k in unsettled:
        rows = np.flatnonzero(owner == k)
        rows = rows[np.argsort(moves[rows], kind="stable")]
        for r in rows:
            if moves[r] >= first[k] - margin_mm:
                break  # this and every later row settle no better than the first walk
            if has_hand_near(depths[k], cameras[k], answers[r]):
                out[k] = answers[r]
                report.moved += 1
                break
    return out, report
