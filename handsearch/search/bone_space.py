"""The bone-rotation search space of Chapter 4.6 for many chains at once (partial PSO).

A layer's partial pose is searched as parameters φ that can only produce kinematically
valid joints, with the energy of eq. 4.7, ``-log(P·Q)`` up to a constant::

    E(φ') = ½ Σ ((φ' − φ) / σ)²  +  E_Ag(L(φ')) / temperature

where φ is the regressor's estimate (the proposal mean) in this space, σ the hand-set
prior spread of :func:`handsearch.energy.kinematic.default_sigma` and ``E_Ag`` the
silver energy of the joints ``L(φ')``. As in the thesis, the search starts from
samples of the prior N(φ, Σ) (the regressor contributes its estimate, not its spread).

* Layer 0 (7 numbers): a unit quaternion and a translation moving the estimated palm
  rigidly about its centroid; φ is the identity.
* Layers 1-3 (15 numbers): per finger, the rotation (a rotation vector, no twist) of the
  new bone in the finger's frame after the earlier layers
  (:meth:`handsearch.hand.LayerParameterization.frames`), the bone length kept.

The thesis takes the palm template and bone lengths from its hand model. Here the hand
shape of a test frame is unknown (synthetic hands vary by ±15 % in size), so both come
from the regressor's estimate of the chain: the palm keeps the estimated palm's shape,
each bone the estimated length. Joint hypotheses enter the space by Kabsch (palm) and
the swing rotation (bones), as :meth:`BoneSpace.encode` does.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from handsearch.energy.kinematic import default_sigma
from handsearch.hand.alignment import kabsch
from handsearch.hand.layer_params import LayerParameterization, swing_rotvecs
from handsearch.hand.skeleton import FINGERS, LAYERS

__all__ = ["BoneSpace"]

_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def _rotate_y(rotvec: np.ndarray) -> np.ndarray:
    """``R(rotvec) @ e_y`` ``(..., 3)`` by Rodrigues' formula (all a bone decode needs)."""
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    axis = rotvec / np.maximum(angle, 1e-12)
    cos, sin = np.cos(angle), np.sin(angle)
    ey = np.array([0.0, 1.0, 0.0])
    return cos * ey + sin * np.cross(axis, ey) + (1.0 - cos) * axis[..., 1:2] * axis


def _quat_matrices(quat: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)`` (w first, normalised here)."""
    q = quat / np.maximum(np.linalg.norm(quat, axis=-1, keepdims=True), 1e-12)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)  # fmt: skip


class BoneSpace:
    """Encode and decode one layer's partial poses for B chains in the bone-rotation space.

    ``fixed`` ``(B, 21, 3)`` mm holds each chain's joints of the earlier layers and
    ``estimate`` ``(B, K, 3)`` mm the regressor's estimate of this layer (its mean).
    """

    def __init__(
        self,
        layer: int,
        fixed: np.ndarray,
        estimate: np.ndarray,
        *,
        temperature_mm: float = 10.0,
        codec: LayerParameterization | None = None,
    ) -> None:
        if layer not in (0, 1, 2, 3):
            raise ValueError(f"layer must be 0, 1, 2 or 3, got {layer}")
        if not temperature_mm > 0:
            raise ValueError(f"temperature_mm must be positive, got {temperature_mm}")
        self.layer, self.temperature_mm = layer, float(temperature_mm)
        self.sigma = default_sigma(layer)
        estimate = np.asarray(estimate, dtype=np.float64)
        k = len(LAYERS[layer])
        if estimate.ndim != 3 or estimate.shape[1:] != (k, 3):
            raise ValueError(f"layer {layer} estimate must have shape (B, {k}, 3), got "
                             f"{estimate.shape}")  # fmt: skip
        if layer == 0:
            self.template = estimate  # (B, 6, 3): the estimated palm, moved rigidly
            self.centroid = estimate.mean(axis=1)
            self.mean = np.broadcast_to(_IDENTITY, (len(estimate), 7)).copy()
            return
        codec = codec or LayerParameterization()
        fixed = np.asarray(fixed, dtype=np.float64)
        self.frames = codec.frames(fixed, layer - 1)  # (B, 5, 3, 3)
        self.parent = fixed[:, [chain[layer - 1] for chain in FINGERS]]  # (B, 5, 3)
        self.lengths = np.linalg.norm(estimate - self.parent, axis=-1)  # (B, 5)
        self.mean = self.encode(estimate[:, None])[:, 0]

    @property
    def dim(self) -> int:
        """Parameters per hypothesis: 7 for the palm, 15 for a finger layer."""
        return 7 if self.layer == 0 else 15

    def encode(self, joints: np.ndarray) -> np.ndarray:
        """Parameters ``(B, P, d)`` of hypotheses ``(B, P, K, 3)`` mm (lengths dropped)."""
        joints = np.asarray(joints, dtype=np.float64)
        b, p = joints.shape[:2]
        if self.layer == 0:
            src = np.repeat(self.template - self.centroid[:, None], p, axis=0)
            dst = (joints - self.centroid[:, None, None]).reshape(b * p, -1, 3)
            rot, trans = kabsch(src, dst)
            quat = Rotation.from_matrix(rot).as_quat(canonical=True, scalar_first=True)
            return np.concatenate([quat, trans], axis=1).reshape(b, p, 7)
        direction = joints - self.parent[:, None]
        direction /= np.maximum(np.linalg.norm(direction, axis=-1, keepdims=True), 1e-9)
        local = (self.frames.swapaxes(-1, -2)[:, None] @ direction[..., None])[..., 0]
        return swing_rotvecs(local).reshape(b, p, 15)

    def decode(self, params: np.ndarray) -> np.ndarray:
        """Joints ``(B, P, K, 3)`` mm of parameters ``(B, P, d)``."""
        params = np.asarray(params, dtype=np.float64)
        b, p = params.shape[:2]
        if self.layer == 0:
            rot = _quat_matrices(params[..., :4])
            local = self.template - self.centroid[:, None]
            moved = local[:, None] @ rot.swapaxes(-1, -2)  # (B, P, 6, 3)
            return moved + (self.centroid[:, None] + params[..., 4:7])[:, :, None]
        local = _rotate_y(params.reshape(b, p, 5, 3))  # the new bones in the finger frames
        bone = (self.frames[:, None] @ local[..., None])[..., 0]
        return self.parent[:, None] + self.lengths[:, None, :, None] * bone

    def prior(self, params: np.ndarray) -> np.ndarray:
        """``½ Σ ((φ' − φ) / σ)²`` ``(B, P)``: the −log of the Gaussian prior P of eq. 4.7."""
        return 0.5 * np.sum(((params - self.mean[:, None]) / self.sigma) ** 2, axis=-1)
