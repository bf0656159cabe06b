"""The reference point of the hand: the one point every centre is measured against.

A depth-only centre (the centre of mass of the nearest surface) is not a point of the
hand: it moves with the pose, the view and above all with the forearm. The refiner
learns to find a point fixed to the hand's skeleton instead, and the centre errors of
the README and the benchmarks are distances from it: the centroid of the wrist and the
five MCP joints (joints 0-5, the rigid palm, layer L0). It lies inside the palm for
every articulation, does not depend on the fingers, and real data sets label all six
joints (or complete them by the kinematic fit).
"""

from __future__ import annotations

import numpy as np

from handsearch.data.frame import Frame
from handsearch.hand.skeleton import NUM_JOINTS

__all__ = ["REFERENCE_JOINTS", "frame_label", "reference_point"]

#: The joints whose centroid is the reference point: the wrist and the five MCPs.
REFERENCE_JOINTS: tuple[int, ...] = (0, 1, 2, 3, 4, 5)


def reference_point(joints: np.ndarray) -> np.ndarray:
    """The reference point ``(..., 3)`` mm of poses ``(..., 21, 3)``: centroid of joints 0-5."""
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim < 2 or joints.shape[-2:] != (NUM_JOINTS, 3):
        raise ValueError(f"joints must have shape (..., 21, 3), got {joints.shape}")
    return joints[..., list(REFERENCE_JOINTS), :].mean(axis=-2)


def frame_label(frame: Frame, index: int | None) -> str:
    """How an error names a frame: ``frame 12`` (its index in the data) and its source file.

    Without an index, the source file alone, or just ``frame``.
    """
    source = frame.meta.get("source")
    if index is None:
        return str(source) if source else "frame"
    return f"frame {int(index)} ({source})" if source else f"frame {int(index)}"
