"""Per-joint visibility from rendered part labels (Chapter 3.2).

A joint is occluded when the bone ending in it has (almost) no pixels in the depth
image. Following the thesis, each part's pixel count is normalised for the hand's
distance and then by the count of the same part on an open hand facing the sensor,
and compared with a threshold (0.01). The thesis says "normalised by the mean
depth"; a part's pixel count falls with the *square* of its distance, so we scale it
by the squared mean depth of the hand pixels, which makes the ratio independent of
distance (and, as the reference is rendered with the same camera, of focal length).
Pixels of other labels — the forearm's (21) and the background's (-1) — count for no
joint and not in the hand's mean depth.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from handsearch.camera import Camera
from handsearch.hand.kinematics import forward_kinematics
from handsearch.hand.shape import HandShape
from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.render.poses import render_poses

__all__ = [
    "VISIBILITY_THRESHOLD",
    "part_pixel_counts",
    "reference_part_counts",
    "visibility_from_parts",
]

VISIBILITY_THRESHOLD = 0.01
_REFERENCE_DEPTH_MM = 400.0


def part_pixel_counts(parts: np.ndarray) -> np.ndarray:
    """Pixels per part ``(P, 21)`` of part-label images ``(P, H, W)``.

    Labels outside 0..20 (-1 background, 21 forearm) are not counted.
    """
    parts = np.asarray(parts)
    if parts.ndim == 2:
        parts = parts[None]
    if parts.ndim != 3:
        raise ValueError(f"part labels must have shape (P, H, W), got {parts.shape}")
    flat = parts.reshape(parts.shape[0], -1).astype(np.int64)
    flat = np.where((flat >= 0) & (flat < NUM_JOINTS), flat, NUM_JOINTS)
    offsets = np.arange(parts.shape[0])[:, None] * (NUM_JOINTS + 1)
    counts = np.bincount((flat + offsets).ravel(), minlength=parts.shape[0] * (NUM_JOINTS + 1))
    return counts.reshape(parts.shape[0], NUM_JOINTS + 1)[:, :NUM_JOINTS]


def _normalised_counts(parts: np.ndarray, depth: np.ndarray) -> np.ndarray:
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim == 2:
        depth = depth[None]
    counts = part_pixel_counts(parts).astype(np.float64)
    labels = np.asarray(parts).reshape(depth.shape)
    hand = (labels >= 0) & (labels < NUM_JOINTS)  # the hand's pixels: not the forearm's 21
    hand &= depth > 0
    total = hand.sum(axis=(1, 2))
    mean_depth = np.where(total > 0, (depth * hand).sum(axis=(1, 2)) / np.maximum(total, 1), 0.0)
    return counts * mean_depth[:, None] ** 2


@lru_cache(maxsize=32)
def _reference_cached(camera: Camera, shape_key: bytes) -> np.ndarray:
    shape = HandShape.from_vector(np.frombuffer(shape_key, dtype=np.float32))
    params = np.zeros(26)
    local = forward_kinematics(params, shape)
    # Put the open hand's joint centroid on the optical axis at the reference depth.
    params[3:6] = np.array([0.0, 0.0, _REFERENCE_DEPTH_MM]) - local.mean(axis=0)
    depth, parts = render_poses(forward_kinematics(params, shape)[None], camera, shape)
    ref = _normalised_counts(parts, depth)[0]
    if np.any(ref <= 0):
        raise ValueError(
            f"the open reference hand does not fit in the {camera.width}x{camera.height} image "
            f"at {_REFERENCE_DEPTH_MM:.0f} mm; visibility cannot be normalised"
        )
    return ref


def reference_part_counts(camera: Camera, shape: HandShape | None = None) -> np.ndarray:
    """Normalised pixel counts ``(21,)`` of the open hand facing ``camera`` (cached)."""
    shape = shape or HandShape.default()
    return _reference_cached(camera, shape.to_vector().tobytes())


def visibility_from_parts(
    parts: np.ndarray,
    depth: np.ndarray,
    camera: Camera,
    shape: HandShape | None = None,
    *,
    threshold: float = VISIBILITY_THRESHOLD,
) -> np.ndarray:
    """Visible joints ``(P, 21)`` bool from part labels and depth ``(P, H, W)`` (or one image).

    ``parts`` must label only measured pixels (sensor holes as -1), as the data
    generator stores them.
    """
    ratio = _normalised_counts(parts, depth) / reference_part_counts(camera, shape)
    visible = ratio >= threshold
    return visible[0] if np.asarray(parts).ndim == 2 else visible
