"""Forward kinematics of the 26-DoF hand, its joint limits and a sampler of articulations.

Parameter vector (26 values, batched as ``(P, 26)``):

====== ============================================================
index  meaning
====== ============================================================
0-2    global rotation, rotation vector (axis × angle, rad)
3-5    global translation: the wrist position in the camera frame, mm
6+4f   finger f root flexion (rad; thumb: its root joint 1)
7+4f   finger f root abduction (rad)
8+4f   finger f PIP flexion (rad)
9+4f   finger f DIP flexion (rad)
====== ============================================================

with f = 0 thumb, 1 index, 2 middle, 3 ring, 4 pinky. The rotation vector keeps the
vector at 26 numbers (one per DoF); :func:`quaternion_to_rotvec` and
:func:`rotvec_to_quaternion` convert to the unit quaternion of Chapter 4.6.
Flexion turns a bone towards the palm side; positive abduction turns it towards the
little-finger side. All angles zero is the flat open hand.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from handsearch.hand.shape import HandShape
from handsearch.hand.skeleton import FINGERS, NUM_JOINTS

__all__ = [
    "NUM_PARAMS",
    "PARAM_NAMES",
    "forward_kinematics",
    "joint_limits",
    "quaternion_to_rotvec",
    "rest_frames",
    "rotvec_to_quaternion",
    "sample_articulations",
]

NUM_PARAMS = 26
_FINGER_DOF = ("flex", "abd", "pip", "dip")
PARAM_NAMES: tuple[str, ...] = (
    "rot_x",
    "rot_y",
    "rot_z",
    "tx",
    "ty",
    "tz",
    *(f"{f}_{d}" for f in ("thumb", "index", "middle", "ring", "pinky") for d in _FINGER_DOF),
)

# Joint limits of the finger angles (rad): rows thumb..pinky, columns flex, abd, pip, dip.
_LOWER = np.array(
    [
        [-0.30, -0.50, 0.00, -0.20],
        [-0.30, -0.35, 0.00, 0.00],
        [-0.30, -0.25, 0.00, 0.00],
        [-0.30, -0.25, 0.00, 0.00],
        [-0.30, -0.40, 0.00, 0.00],
    ]
)
_UPPER = np.array(
    [
        [0.90, 0.60, 1.00, 1.30],
        [1.60, 0.35, 1.90, 1.50],
        [1.60, 0.25, 1.90, 1.50],
        [1.60, 0.25, 1.90, 1.50],
        [1.60, 0.40, 1.90, 1.50],
    ]
)


# Abduction (rad) of each finger when the hand is spread wide; positive = little-finger side.
_FAN = np.array([0.0, -0.3, -0.05, 0.15, 0.35])


def joint_limits() -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds ``(26,)`` of every parameter (±inf where unbounded)."""
    lower = np.concatenate([np.full(6, -np.inf), _LOWER.ravel()])
    upper = np.concatenate([np.full(6, np.inf), _UPPER.ravel()])
    return lower, upper


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rest_frames(shape: HandShape) -> np.ndarray:
    """Rest frame of each finger root ``(5, 3, 3)``: columns lateral, bone direction, palm normal.

    Fingers rest along the wrist->MCP direction; the thumb points out and towards the
    palm side and flexes across the palm. Frames are right-handed (lateral = d × n).
    """
    frames = np.zeros((5, 3, 3))
    palm_side = np.array([0.0, 0.0, -1.0])
    for f in range(5):
        if f == 0:
            d = _unit(np.array([0.55, -0.75, -0.35]))
            n = np.array([-0.6, 0.0, -0.8])
        else:
            d = _unit(shape.palm[f + 1] - shape.palm[0])
            n = palm_side
        n = _unit(n - np.dot(n, d) * d)
        frames[f] = np.stack([np.cross(d, n), d, n], axis=1)
    return frames


def _rot_x(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros((*angle.shape, 3, 3))
    out[..., 0, 0] = 1
    out[..., 1, 1], out[..., 1, 2] = c, -s
    out[..., 2, 1], out[..., 2, 2] = s, c
    return out


def _rot_z(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros((*angle.shape, 3, 3))
    out[..., 0, 0], out[..., 0, 1] = c, -s
    out[..., 1, 0], out[..., 1, 1] = s, c
    out[..., 2, 2] = 1
    return out


def forward_kinematics(params: np.ndarray, shape: HandShape | None = None) -> np.ndarray:
    """Joints ``(P, 21, 3)`` in mm (camera frame) of parameter vectors ``(P, 26)``.

    A single ``(26,)`` vector gives ``(21, 3)``.
    """
    shape = shape or HandShape.default()
    params = np.asarray(params, dtype=np.float64)
    single = params.ndim == 1
    params = np.atleast_2d(params)
    if params.ndim != 2 or params.shape[1] != NUM_PARAMS:
        raise ValueError(
            f"kinematic parameters must have shape (P, {NUM_PARAMS}), got {params.shape}"
        )
    if not np.all(np.isfinite(params)):
        raise ValueError("kinematic parameters contain NaN or inf")
    n = params.shape[0]
    local = np.zeros((n, NUM_JOINTS, 3))
    local[:, :6] = shape.palm
    frames = rest_frames(shape)
    angles = params[:, 6:].reshape(n, 5, 4)
    y = np.array([0.0, 1.0, 0.0])
    for f, chain in enumerate(FINGERS):
        rot = frames[f] @ _rot_z(angles[:, f, 1]) @ _rot_x(angles[:, f, 0])
        pos = local[:, chain[0]]
        for k in range(3):
            if k > 0:
                rot = rot @ _rot_x(angles[:, f, k + 1])
            pos = pos + shape.bone_lengths[f, k] * (rot @ y)
            local[:, chain[k + 1]] = pos
    rot_global = Rotation.from_rotvec(params[:, :3]).as_matrix()
    joints = np.einsum("pij,pkj->pki", rot_global, local) + params[:, None, 3:6]
    return joints[0] if single else joints


def rotvec_to_quaternion(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` -> unit quaternions ``(..., 4)`` as w, x, y, z (w >= 0)."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    q = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat(canonical=True, scalar_first=True)
    return q.reshape(*rotvec.shape[:-1], 4)


def quaternion_to_rotvec(quat: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` w, x, y, z (normalised here) -> rotation vectors ``(..., 3)``."""
    quat = np.asarray(quat, dtype=np.float64)
    rv = Rotation.from_quat(quat.reshape(-1, 4), scalar_first=True).as_rotvec()
    return rv.reshape(*quat.shape[:-1], 3)


def sample_articulations(n: int, rng: np.random.Generator | int | None) -> np.ndarray:
    """``(n, 20)`` plausible finger angles within the joint limits.

    Each finger gets a curl in [0, 1]; curls of neighbouring fingers are correlated
    (an AR(1) chain around a hand-wide grip), a few fingers are independently
    extended or curled to give pointing and counting poses, the DIP follows about
    two thirds of the PIP (the tendon coupling of real fingers), and the fingers fan
    out together by a hand-wide spread that closes as they curl.
    """
    rng = np.random.default_rng(rng)
    if n < 0:
        raise ValueError(f"number of articulations must be >= 0, got {n}")
    grip = rng.beta(0.8, 0.8, size=n)
    curl = np.empty((n, 5))
    prev = grip + rng.normal(0, 0.25, size=n)
    for f in range(5):
        prev = 0.6 * prev + 0.4 * grip + rng.normal(0, 0.2, size=n)
        curl[:, f] = prev
    override = rng.random((n, 5)) < 0.15
    curl = np.where(override, rng.choice([0.0, 1.0], size=(n, 5)), curl)
    curl = np.clip(curl, 0.0, 1.0)

    lo, hi = _LOWER[None], _UPPER[None]
    out = np.empty((n, 5, 4))
    out[..., 0] = curl * hi[..., 0] * rng.uniform(0.5, 1.0, size=(n, 5)) + rng.normal(
        0, 0.12, (n, 5)
    )
    # Fingers fan out together (index towards the thumb, ring and pinky away), so
    # neighbours do not cross; the spread closes as a finger curls. The thumb moves freely.
    spread = rng.uniform(-0.2, 1.0, size=(n, 1)) * _FAN[None]
    out[..., 1] = (spread + rng.normal(0, 0.05, (n, 5))) * (1.0 - 0.7 * curl)
    out[:, 0, 1] = rng.uniform(lo[0, 0, 1], hi[0, 0, 1], size=n)
    out[..., 2] = curl * hi[..., 2] * rng.uniform(0.75, 1.05, size=(n, 5)) + rng.normal(
        0, 0.08, (n, 5)
    )
    out[..., 3] = 0.67 * out[..., 2] + rng.normal(0, 0.1, (n, 5))
    out = np.clip(out, lo, hi)
    return out.reshape(n, 20)
