"""HierarchicalPose-v0 observations in the forms Stable-Baselines3's policies take, batched.

The environment observes a ``Dict`` (depth crop, pose fixed so far, mask, layer, M
proposal samples). SB3 accepts images only as ``uint8`` and other ``Dict`` entries only
as flat vectors, so the depth is quantised and the rest flattened into ``state``:
``pose`` (63), ``fixed`` (21), the ``layer`` one-hot (4), ``proposals`` (M × 18) and,
with ``spread=True``, the proposals' per-coordinate mean and standard deviation (2 × 18).
``form="image"`` gives ``Dict(depth=(1, 64, 64) uint8, state)`` for
``"MultiInputPolicy"``; ``form="flat"`` one float vector for ``"MlpPolicy"``.

The same encoding serves the :class:`~handsearch.envs.wrappers.SB3Observation` wrapper
(one observation) and the ``rl`` optimizer inside HSO (every chain of a layer at once).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.rl.actions import proposal_spread

__all__ = [
    "FORMS",
    "MAX_JOINTS",
    "depth_to_uint8",
    "encode_observations",
    "observation_space",
    "state_width",
]

MAX_JOINTS = 6  # layer 0 has 6 joints, layers 1-3 have 5; actions are padded to 18 numbers
LAYERS_N = 4
FORMS = ("image", "flat")


def state_width(samples: int, spread: bool = False) -> int:
    """Length of the flat ``state`` vector for M proposal samples (and their spread)."""
    width = NUM_JOINTS * 3 + NUM_JOINTS + LAYERS_N + samples * MAX_JOINTS * 3
    return width + (2 * MAX_JOINTS * 3 if spread else 0)


def _check_form(form: str) -> str:
    if form not in FORMS:
        raise ValueError(f"unknown form {form!r}; known forms: {', '.join(FORMS)}")
    return form


def observation_space(
    samples: int, form: str = "image", size: int = 64, spread: bool = False
) -> spaces.Space:
    """The SB3-ready observation space for M proposal samples and ``size``² depth crops."""
    width = state_width(samples, spread)
    if _check_form(form) == "image":
        return spaces.Dict(
            {
                "depth": spaces.Box(0, 255, (1, size, size), np.uint8),
                "state": spaces.Box(-1.0, 1.0, (width,), np.float32),
            }
        )
    return spaces.Box(-1.0, 1.0, (size * size + width,), np.float32)


def encode_observations(
    depth: np.ndarray,
    pose: np.ndarray,
    fixed: np.ndarray,
    layer: np.ndarray | int,
    proposals: np.ndarray,
    form: str = "image",
    spread: bool = False,
) -> Any:
    """Batched encoding: ``depth (B, H, W)``, ``pose (B, 21, 3)``, ``fixed (B, 21)``,
    ``layer`` ``(B,)`` or one int, ``proposals (B, M, 18)`` -> SB3 observations with a
    leading batch axis (a dict of arrays for ``"image"``, an array for ``"flat"``).
    ``spread`` appends the proposals' mean and standard deviation
    (:func:`handsearch.rl.actions.proposal_spread`) to ``state``.

    The depth is quantised as ``round((d + 1) · 127.5)``: background (1) is 255, the
    cube's near face (-1) is 0.
    """
    _check_form(form)
    depth = np.asarray(depth, dtype=np.float32)
    b = depth.shape[0]
    onehot = np.zeros((b, LAYERS_N), dtype=np.float32)
    onehot[np.arange(b), np.broadcast_to(np.asarray(layer, dtype=int), (b,))] = 1.0
    proposals = np.clip(np.asarray(proposals, dtype=np.float32), -1, 1)
    parts = [
        np.clip(np.asarray(pose, dtype=np.float32).reshape(b, -1), -1, 1),
        np.asarray(fixed, dtype=np.float32).reshape(b, -1),
        onehot,
        proposals.reshape(b, -1),
    ]
    if spread:
        parts.extend(proposal_spread(proposals))
    state = np.concatenate(parts, axis=1)
    if form == "flat":
        return np.concatenate([depth.reshape(b, -1), state], axis=1)
    return {"depth": depth_to_uint8(depth)[:, None], "state": state}


def depth_to_uint8(depth: np.ndarray) -> np.ndarray:
    """Normalised crop depth in [-1, 1] as SB3's image input: ``round((d + 1) · 127.5)``."""
    return np.rint((np.clip(depth, -1.0, 1.0) + 1.0) * 127.5).astype(np.uint8)
