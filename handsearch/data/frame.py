"""`Frame`: one depth image with its camera and, when known, its labels."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from handsearch.camera import Camera
from handsearch.hand.shape import HandShape
from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.hand.spheres import FOREARM_LABEL

__all__ = ["Frame"]


@dataclass
class Frame:
    """A depth image (mm, 0 = no measurement) with its camera and optional labels.

    ``joints`` ``(21, 3)`` mm in the camera frame, ``visible`` ``(21,)`` bool,
    ``parts`` ``(H, W)`` int8 part labels (-1 background, 21 forearm), ``shape`` the hand shape,
    ``params`` the 26 kinematic parameters it was rendered from (synthetic data),
    ``meta`` free metadata (source file, view, ...), and ``alt_joints`` ``(A, 21, 3)``
    mm alternative labels: other poses that render to the same image, which differ
    from ``joints`` only at occluded joints (see :mod:`handsearch.data.alternatives`;
    ``None`` when not computed, ``A = 0`` when computed and none exist). Arrays are
    validated and converted to the documented dtypes on construction.
    """

    depth: np.ndarray
    camera: Camera
    joints: np.ndarray | None = None
    visible: np.ndarray | None = None
    parts: np.ndarray | None = None
    shape: HandShape | None = None
    params: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    alt_joints: np.ndarray | None = None

    def __post_init__(self) -> None:
        where = self.meta.get("source", "frame")
        depth = np.asarray(self.depth)
        if depth.shape != self.camera.shape:
            raise ValueError(
                f"{where}: depth has shape {depth.shape}, the camera expects {self.camera.shape}"
            )
        if not np.issubdtype(depth.dtype, np.number):
            raise ValueError(f"{where}: depth must be numeric, got dtype {depth.dtype}")
        depth = depth.astype(np.float32, copy=False)
        if not np.all(np.isfinite(depth)):
            raise ValueError(f"{where}: depth contains NaN or inf (use 0 for missing pixels)")
        if np.any(depth < 0):
            raise ValueError(f"{where}: depth has negative values (mm expected, 0 = missing)")
        self.depth = depth
        if self.joints is not None:
            joints = np.asarray(self.joints, dtype=np.float32)
            if joints.shape != (NUM_JOINTS, 3):
                raise ValueError(f"{where}: joints must have shape (21, 3), got {joints.shape}")
            if not np.all(np.isfinite(joints)):
                raise ValueError(f"{where}: joints contain NaN or inf")
            self.joints = joints
        if self.visible is not None:
            visible = np.asarray(self.visible)
            if visible.shape != (NUM_JOINTS,):
                raise ValueError(f"{where}: visible must have shape (21,), got {visible.shape}")
            self.visible = visible.astype(bool)
        if self.parts is not None:
            parts = np.asarray(self.parts)
            if parts.shape != depth.shape:
                raise ValueError(f"{where}: parts has shape {parts.shape}, depth has {depth.shape}")
            if parts.size and (parts.min() < -1 or parts.max() > FOREARM_LABEL):
                raise ValueError(
                    f"{where}: part labels must be in -1..{FOREARM_LABEL} "
                    f"(-1 background, 0..20 joints, {FOREARM_LABEL} forearm)"
                )
            self.parts = parts.astype(np.int8)
        if self.params is not None:
            params = np.asarray(self.params, dtype=np.float32).reshape(-1)
            if params.shape != (26,):
                raise ValueError(f"{where}: params must have 26 values, got {params.shape}")
            self.params = params
        if self.alt_joints is not None:
            alt = np.asarray(self.alt_joints)
            if alt.ndim != 3 or alt.shape[1:] != (NUM_JOINTS, 3):
                raise ValueError(
                    f"{where}: alt_joints must have shape (A, 21, 3) mm, got {alt.shape}"
                )
            if not np.issubdtype(alt.dtype, np.number):
                raise ValueError(f"{where}: alt_joints must be numeric, got dtype {alt.dtype}")
            alt = alt.astype(np.float32, copy=False)
            if not np.all(np.isfinite(alt)):
                raise ValueError(f"{where}: alt_joints contain NaN or inf")
            self.alt_joints = alt

    @property
    def has_hand(self) -> bool:
        """Whether the depth image has any measured pixel."""
        return bool(np.any(self.depth > 0))

    def joints_uvd(self) -> np.ndarray:
        """The joints as pixel column, row and depth ``(21, 3)`` (the community's format)."""
        if self.joints is None:
            raise ValueError(f"{self.meta.get('source', 'frame')}: frame has no joint labels")
        return self.camera.xyz_to_uvd(self.joints)
