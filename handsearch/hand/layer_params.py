"""The per-layer bone-rotation parameterisation of Chapter 4.6 and its inverse.

Layer 0 (palm, 7 numbers): a unit quaternion ``w, x, y, z`` and a translation that
place the rigid palm template of the hand shape (wrist + 5 MCPs). Layers 1-3 (15
numbers): for each finger, one 3D bone rotation (a rotation vector, rad) of the bone
ending in this layer relative to its parent bone (for layer 1 the parent bone is
wrist -> MCP); bone lengths are kept. Rotations are expressed in a frame carried
along each finger: the palm's rotation times the template frame of the wrist -> MCP
bone, then each layer's rotation applied in turn. The inverse takes the rotation
with no twist about the parent bone (the shortest swing), so joints -> parameters
-> joints is exact and parameters without twist round-trip too.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from handsearch.hand.alignment import kabsch
from handsearch.hand.shape import HandShape
from handsearch.hand.skeleton import FINGERS, LAYERS, NUM_JOINTS, PALM

__all__ = ["LAYER_DIMS", "LayerParameterization", "rotvec_matrices", "swing_rotvecs"]

#: Number of parameters of each layer's partial pose.
LAYER_DIMS: tuple[int, ...] = (7, 15, 15, 15)
_EY = np.array([0.0, 1.0, 0.0])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def swing_rotvecs(d_local: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` of the shortest rotations taking +y to unit ``d_local``."""
    axis = np.cross(_EY, d_local)
    sin = np.linalg.norm(axis, axis=-1)
    cos = np.clip(d_local[..., 1], -1.0, 1.0)
    angle = np.arctan2(sin, cos)
    safe = sin > 1e-12
    axis = np.where(safe[..., None], axis / np.where(safe, sin, 1.0)[..., None], [1.0, 0.0, 0.0])
    return axis * angle[..., None]


def rotvec_matrices(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of rotation vectors ``(..., 3)``."""
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(*rotvec.shape, 3)


class LayerParameterization:
    """Encode joints of one layer to its partial-pose parameters and decode them back.

    ``encode(joints, layer)`` needs the joints of that layer and of every earlier
    layer; ``decode(params, joints, layer)`` uses the earlier layers of ``joints``
    (ignored for layer 0) and returns the layer's joints ``(P, K, 3)`` in the order
    of ``LAYERS[layer]``. Both are batched over P hypotheses.
    """

    dims = LAYER_DIMS

    def __init__(self, shape: HandShape | None = None) -> None:
        self.shape = shape or HandShape.default()
        palm = self.shape.palm
        d = _unit(palm[1:] - palm[0])
        n = np.array([0.0, 0.0, -1.0])
        n = _unit(n - (d @ n)[:, None] * d)
        self._root_frames = np.stack([np.cross(d, n), d, n], axis=2)  # (5, 3, 3)

    # --- helpers ------------------------------------------------------------------
    @staticmethod
    def _check(joints: np.ndarray) -> np.ndarray:
        joints = np.asarray(joints, dtype=np.float64)
        if joints.ndim != 3 or joints.shape[1:] != (NUM_JOINTS, 3):
            raise ValueError(f"joints must have shape (P, {NUM_JOINTS}, 3), got {joints.shape}")
        return joints

    @staticmethod
    def _check_layer(layer: int) -> None:
        if layer not in (0, 1, 2, 3):
            raise ValueError(f"layer must be 0, 1, 2 or 3, got {layer}")

    def palm_rotation(self, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rotation ``(P, 3, 3)`` and translation ``(P, 3)`` of the palm template to the joints."""
        return kabsch(self.shape.palm, self._check(joints)[:, list(PALM)])

    def frames(self, joints: np.ndarray, layer: int) -> np.ndarray:
        """Each finger's frame ``(P, 5, 3, 3)`` after the bones of layers up to ``layer``."""
        joints = self._check(joints)
        rot, _ = self.palm_rotation(joints)
        frames = rot[:, None] @ self._root_frames[None]
        for lyr in range(1, layer + 1):
            frames = frames @ rotvec_matrices(self._relative(joints, frames, lyr))
        return frames

    @staticmethod
    def _relative(joints: np.ndarray, frames: np.ndarray, layer: int) -> np.ndarray:
        parent = np.array([chain[layer - 1] for chain in FINGERS])
        child = np.array([chain[layer] for chain in FINGERS])
        direction = _unit(joints[:, child] - joints[:, parent])
        d_local = np.einsum("pfji,pfj->pfi", frames, direction)
        return swing_rotvecs(d_local)

    # --- public API -----------------------------------------------------------------
    def encode(self, joints: np.ndarray, layer: int) -> np.ndarray:
        """Parameters ``(P, LAYER_DIMS[layer])`` of a layer from joints ``(P, 21, 3)``."""
        self._check_layer(layer)
        joints = self._check(joints)
        if layer == 0:
            rot, trans = self.palm_rotation(joints)
            quat = Rotation.from_matrix(rot).as_quat(canonical=True, scalar_first=True)
            return np.concatenate([quat, trans], axis=1)
        frames = self.frames(joints, layer - 1)
        return self._relative(joints, frames, layer).reshape(len(joints), 15)

    def decode(
        self,
        params: np.ndarray,
        joints: np.ndarray | None = None,
        layer: int = 0,
        lengths: np.ndarray | None = None,
    ) -> np.ndarray:
        """Joints ``(P, K, 3)`` of ``layer`` from its parameters ``(P, LAYER_DIMS[layer])``.

        For layers 1-3, ``joints`` ``(P, 21, 3)`` or ``(21, 3)`` supplies the earlier
        layers, and the bone lengths come from the hand shape unless ``lengths``
        ``(5,)`` or ``(P, 5)`` gives them.
        """
        self._check_layer(layer)
        params = np.asarray(params, dtype=np.float64)
        if params.ndim != 2 or params.shape[1] != LAYER_DIMS[layer]:
            raise ValueError(
                f"layer {layer} parameters must have shape (P, {LAYER_DIMS[layer]}), "
                f"got {params.shape}"
            )
        if not np.all(np.isfinite(params)):
            raise ValueError(f"layer {layer} parameters contain NaN or inf")
        n = params.shape[0]
        if layer == 0:
            quat = params[:, :4]
            norm = np.linalg.norm(quat, axis=1)
            if np.any(norm < 1e-12):
                raise ValueError("layer 0 quaternion has zero norm")
            rot = Rotation.from_quat(quat / norm[:, None], scalar_first=True).as_matrix()
            return np.einsum("pij,kj->pki", rot, self.shape.palm) + params[:, None, 4:7]
        if joints is None:
            raise ValueError(f"decoding layer {layer} needs the joints of the earlier layers")
        joints = np.asarray(joints, dtype=np.float64)
        if joints.ndim == 2:
            joints = np.broadcast_to(joints, (n, *joints.shape))
        joints = self._check(joints)
        if joints.shape[0] != n:
            raise ValueError(f"{n} parameter rows but {joints.shape[0]} joint sets")
        frames = self.frames(joints, layer - 1) @ rotvec_matrices(params.reshape(n, 5, 3))
        if lengths is None:
            lengths = self.shape.bone_lengths[:, layer - 1]
        lengths = np.broadcast_to(np.asarray(lengths, dtype=np.float64), (n, 5))
        parent = joints[:, [chain[layer - 1] for chain in FINGERS]]
        return parent + lengths[..., None] * frames[..., :, 1]

    def encode_all(self, joints: np.ndarray) -> list[np.ndarray]:
        """The four layers' parameters of full poses ``(P, 21, 3)``."""
        return [self.encode(joints, layer) for layer in range(4)]

    def decode_all(self, params: list[np.ndarray], lengths: np.ndarray | None = None) -> np.ndarray:
        """Full poses ``(P, 21, 3)`` from the four layers' parameters, layer after layer.

        ``lengths`` ``(5, 3)`` (or ``(P, 5, 3)``) overrides the shape's finger bone lengths.
        """
        n = np.asarray(params[0]).shape[0]
        joints = np.zeros((n, NUM_JOINTS, 3))
        joints[:, list(LAYERS[0])] = self.decode(params[0], layer=0)
        for layer in (1, 2, 3):
            seg = None if lengths is None else np.asarray(lengths)[..., layer - 1]
            joints[:, list(LAYERS[layer])] = self.decode(params[layer], joints, layer, seg)
        return joints
