"""The sphere model of Chapter 3.2, built from joint positions.

A sphere sits on every joint with radius half the joint's thickness; spheres are
interpolated (centres and radii) along every bone; the palm between the metacarpal
lines is filled; an optional forearm extends the wrist. Each sphere carries the part
label of its bone: a bone's spheres are labelled with the joint the bone ends in
(the thesis' "bone corresponding to a joint"), a joint's own sphere with that joint.
Every centre is a fixed linear blend of the joints, so the model of P poses is one
matrix product.

The legacy forearm (``forearm=True``: three spheres of the wrist's radius continuing
the wrist -> middle-MCP line backwards) carries the wrist's label 0. The longer forearm
of the synthetic generator (:func:`forearm_chain`, drawn by
:class:`handsearch.data.scene.ArmModel`) is not part of the hand model: its spheres
carry :data:`FOREARM_LABEL`, which no joint has, so per-joint part counts and
visibility ignore it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from handsearch.hand.shape import HandShape
from handsearch.hand.skeleton import BONES, NUM_JOINTS

__all__ = [
    "FOREARM_LABEL",
    "SphereSet",
    "build_spheres",
    "forearm_chain",
    "sparse_layout",
    "sphere_layout",
]

#: Part label of the forearm spheres of :func:`forearm_chain` (the joints have 0..20).
FOREARM_LABEL = NUM_JOINTS


@dataclass(frozen=True)
class SphereSet:
    """Spheres of P poses: centres ``(P, S, 3)`` mm, radii ``(P, S)`` mm, labels ``(S,)``."""

    centers: np.ndarray
    radii: np.ndarray
    labels: np.ndarray

    @property
    def count(self) -> int:
        """Number of spheres per pose."""
        return int(self.labels.shape[0])


@lru_cache(maxsize=8)
def sphere_layout(
    between: int = 2, forearm: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Blend weights of the model: centres ``(S, 21)``, radii ``(S, 21)`` and labels ``(S,)``.

    ``between`` spheres are interpolated along each bone.
    """
    centre_rows: list[np.ndarray] = []
    radius_rows: list[np.ndarray] = []
    labels: list[int] = []

    def add(weights: dict[int, float], label: int, radius: dict[int, float] | None = None) -> None:
        row = np.zeros(NUM_JOINTS)
        for j, w in weights.items():
            row[j] += w
        rrow = np.zeros(NUM_JOINTS)
        for j, w in (radius or weights).items():
            rrow[j] += w
        centre_rows.append(row)
        radius_rows.append(rrow)
        labels.append(label)

    for j in range(NUM_JOINTS):
        add({j: 1.0}, j)
    for parent, child in BONES:
        for k in range(1, between + 1):
            t = k / (between + 1)
            add({parent: 1 - t, child: t}, child)
    # Palm fill: spheres between neighbouring metacarpal lines (index-middle, middle-ring,
    # ring-pinky) and in the thenar web between thumb root and index MCP.
    for a, b in ((2, 3), (3, 4), (4, 5)):
        for t in (0.35, 0.65, 0.9):
            add({0: 1 - t, a: t / 2, b: t / 2}, a)
    for t in (0.5, 0.8):
        add({0: 1 - t, 1: t / 2, 2: t / 2}, 1)
    if forearm:
        # Extend the wrist away from the middle MCP, keeping the wrist's radius.
        for k in (1, 2, 3):
            s = 0.3 * k
            add({0: 1 + s, 3: -s}, 0, radius={0: 1.0})
    return np.array(centre_rows), np.array(radius_rows), np.array(labels, dtype=np.int8)


@lru_cache(maxsize=8)
def sparse_layout(between: int = 2, forearm: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The centre blend of :func:`sphere_layout` as at most 3 (joint, weight) pairs per sphere.

    Returns joint ids ``(S, 3)`` int64 and weights ``(S, 3)`` (unused slots: joint 0,
    weight 0), for kernels that compute sphere centres on the fly.
    """
    wc, _, _ = sphere_layout(between, forearm)
    idx = np.zeros((wc.shape[0], 3), dtype=np.int64)
    wts = np.zeros((wc.shape[0], 3))
    for s, row in enumerate(wc):
        (nz,) = np.nonzero(row)
        assert nz.size <= 3
        idx[s, : nz.size] = nz
        wts[s, : nz.size] = row[nz]
    return idx, wts


def build_spheres(
    joints: np.ndarray, shape: HandShape | None = None, *, between: int = 2, forearm: bool = False
) -> SphereSet:
    """The sphere model of poses ``(P, 21, 3)`` (or one ``(21, 3)``) of a hand shape."""
    shape = shape or HandShape.default()
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim == 2:
        joints = joints[None]
    if joints.ndim != 3 or joints.shape[1:] != (NUM_JOINTS, 3):
        raise ValueError(f"joints must have shape (P, {NUM_JOINTS}, 3), got {joints.shape}")
    if not np.all(np.isfinite(joints)):
        raise ValueError("joints contain NaN or inf")
    wc, wr, labels = sphere_layout(between, forearm)
    n = joints.shape[0]
    # One matrix product for all poses: (S, 21) @ (21, P*3).
    flat = np.ascontiguousarray(joints.transpose(1, 0, 2)).reshape(joints.shape[1], n * 3)
    centers = np.ascontiguousarray((wc @ flat).reshape(wc.shape[0], n, 3).transpose(1, 0, 2))
    radii = wr @ (shape.thickness / 2)
    return SphereSet(centers, np.broadcast_to(radii, (joints.shape[0], radii.shape[0])), labels)


def forearm_chain(
    wrist: np.ndarray,
    direction: np.ndarray,
    width_axis: np.ndarray,
    length_mm: float,
    *,
    radius: tuple[float, float],
    aspect: tuple[float, float],
    taper_mm: float = 250.0,
    spacing: float = 0.4,
    min_z_mm: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Sphere centres ``(S, 3)`` and radii ``(S,)`` of a forearm leaving the wrist.

    The arm's centre line runs from ``wrist`` along the unit vector ``direction`` for
    ``length_mm``. Its cross-section is a flattened stadium: half-thickness ``r`` and
    half-width ``r·a`` (along ``width_axis``, perpendicular to ``direction``), made by two
    rows of spheres of radius ``r`` offset by ``±r·(a - 1)`` (one row where that is
    under 0.5 mm). ``r`` and ``a`` go linearly from ``radius[0]``, ``aspect[0]`` at the
    wrist to ``radius[1]``, ``aspect[1]`` at ``taper_mm`` and stay there. The first
    spheres sit half a wrist radius from the wrist (inside the hand's wrist sphere), the
    last ones at the far end; consecutive centres are at most ``spacing·radius[0]``
    apart, so the surface ripples by under 2 % of the radius. No spheres when
    ``length_mm`` is shorter than that first step. With ``min_z_mm`` (camera frame), the
    chain ends before the first cross-section whose spheres come nearer than that to
    the camera's plane: the arm has left the sensor's range there.
    """
    wrist = np.asarray(wrist, dtype=np.float64)
    direction = np.asarray(direction, dtype=np.float64)
    width_axis = np.asarray(width_axis, dtype=np.float64)
    r0, r1 = (float(v) for v in radius)
    a0, a1 = (float(v) for v in aspect)
    if not (r0 > 0 and r1 > 0 and a0 >= 1 and a1 >= 1 and taper_mm > 0 and spacing > 0):
        raise ValueError(
            f"forearm radii must be > 0, aspects >= 1, taper and spacing > 0; got radius "
            f"{radius}, aspect {aspect}, taper_mm {taper_mm}, spacing {spacing}"
        )
    if not np.isfinite(length_mm):
        raise ValueError(f"forearm length must be finite, got {length_mm}")
    start = 0.5 * r0
    if length_mm < start:
        return np.zeros((0, 3)), np.zeros(0)
    n = int(np.ceil((length_mm - start) / (spacing * r0))) + 1
    s = np.linspace(start, length_mm, n) if n > 1 else np.array([length_mm])
    t = np.clip(s / taper_mm, 0.0, 1.0)
    r = r0 + (r1 - r0) * t
    offset = r * (a0 + (a1 - a0) * t - 1.0)
    line = wrist + s[:, None] * direction
    side = offset[:, None] * width_axis
    rows = [line] if np.all(offset < 0.5) else [line + side, line - side]
    if min_z_mm is not None:
        near = np.min([c[:, 2] for c in rows], axis=0) - r < min_z_mm
        end = int(np.argmax(near)) if near.any() else s.size
        rows, r = [c[:end] for c in rows], r[:end]
    return np.concatenate(rows), np.concatenate([r] * len(rows))
