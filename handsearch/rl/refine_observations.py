"""PoseRefine-v0 observations in the forms Stable-Baselines3's policies take, batched.

PoseRefine-v0 observes the depth crop, the current hypothesis rendered into the same
crop, its joints in crop coordinates, with ``action_space="params"`` its 26 kinematic
parameters, and the step. For SB3 the two crops become one two-channel ``uint8``
image (observed, rendered: the network sees where they disagree) and the rest one
flat ``state`` vector in about [-1, 1]: the joints (63), the parameters scaled by
their bounds (26, ``params`` only) and the fraction of the episode gone (1).
``form="image"`` gives ``Dict(depth=(2, 64, 64) uint8, state)`` for
``"MultiInputPolicy"``; ``form="flat"`` one float vector for ``"MlpPolicy"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from handsearch.hand.kinematics import NUM_PARAMS
from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.rl.actions import REFINE_ACTIONS, REFINE_PARTS, REFINE_SEARCH_WIDTH
from handsearch.rl.observations import _check_form, depth_to_uint8

__all__ = [
    "encode_refine",
    "refine_action_space",
    "refine_action_width",
    "refine_observation_space",
    "refine_state_width",
]


def _check_action(action_space: str) -> str:
    if action_space not in REFINE_ACTIONS:
        raise ValueError(f"unknown PoseRefine-v0 action space {action_space!r}; known: "
                         f"{', '.join(REFINE_ACTIONS)}")  # fmt: skip
    return action_space


def refine_action_width(action_space: str) -> int:
    """Numbers per action: 26 parameter steps, 63 joint steps, a search form's 52, or
    the ``parts`` form's one part index."""
    widths = {"params": NUM_PARAMS, "joints": NUM_JOINTS * 3, "search": REFINE_SEARCH_WIDTH,
              "parts": 1}  # fmt: skip
    return widths[_check_action(action_space)]


def refine_action_space(action_space: str) -> spaces.Space:
    """One copy's action space: ``Box(-1, 1, (width,))``, or ``Discrete(7)`` for ``parts``."""
    if _check_action(action_space) == "parts":
        return spaces.Discrete(len(REFINE_PARTS))
    return spaces.Box(-1.0, 1.0, (refine_action_width(action_space),), np.float32)


def refine_state_width(action_space: str) -> int:
    """Length of the flat ``state`` vector: joints, (parameters), episode fraction."""
    return NUM_JOINTS * 3 + (NUM_PARAMS if _check_action(action_space) != "joints" else 0) + 1


def refine_observation_space(
    action_space: str, form: str = "image", size: int = 64
) -> spaces.Space:
    """The SB3-ready observation space of PoseRefine-v0 with ``size``² crops."""
    width = refine_state_width(action_space)
    if _check_form(form) == "image":
        return spaces.Dict(
            {
                "depth": spaces.Box(0, 255, (2, size, size), np.uint8),
                "state": spaces.Box(-1.0, 1.0, (width,), np.float32),
            }
        )
    return spaces.Box(-1.0, 1.0, (2 * size * size + width,), np.float32)


def encode_refine(
    obs: dict[str, np.ndarray],
    max_steps: int,
    form: str = "image",
    params_bounds: tuple[np.ndarray, np.ndarray] | None = None,
) -> Any:
    """Batched encoding of the vector env's observation ``obs`` (``depth``/``rendered``
    ``(B, H, W)``, ``joints (B, 21, 3)``, ``step (B,)``, and ``params (B, 26)`` when
    present, scaled to [-1, 1] by ``params_bounds`` = the ``params`` space's low and
    high) -> SB3 observations with a leading batch axis."""
    _check_form(form)
    depth = np.asarray(obs["depth"], dtype=np.float32)
    rendered = np.asarray(obs["rendered"], dtype=np.float32)
    b = depth.shape[0]
    parts = [np.clip(np.asarray(obs["joints"], dtype=np.float32).reshape(b, -1), -1, 1)]
    if "params" in obs:
        if params_bounds is None:
            raise ValueError("encode_refine: a params observation needs params_bounds")
        low, high = (np.asarray(x, dtype=np.float32) for x in params_bounds)
        scaled = 2.0 * (np.asarray(obs["params"], dtype=np.float32) - low) / (high - low) - 1.0
        parts.append(np.clip(scaled, -1, 1))
    steps = np.asarray(obs["step"], dtype=np.float32).reshape(b, 1)
    parts.append(steps / float(max_steps))
    state = np.concatenate(parts, axis=1).astype(np.float32)
    if form == "flat":
        return np.concatenate([depth.reshape(b, -1), rendered.reshape(b, -1), state], axis=1)
    return {"depth": np.stack([depth_to_uint8(depth), depth_to_uint8(rendered)], 1),
            "state": state}  # fmt: skip
