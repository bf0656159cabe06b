"""The 21-joint hand skeleton: joint names and order, parents, fingers, bones and layers.

Joint order is BigHand2.2M / HANDS2017 (docs/design.md): 0 wrist; 1-5 the MCPs of thumb,
index, middle, ring, pinky; then PIP, DIP, TIP of each finger (6-8 thumb, 9-11 index,
12-14 middle, 15-17 ring, 18-20 pinky). For the thumb, joint 1 is its root on the
rigid palm and 6-8 the next three joints, so every finger has the same four-joint
chain ``root -> PIP -> DIP -> TIP``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "BONES",
    "FINGERS",
    "FINGER_NAMES",
    "JOINT_NAMES",
    "LAYERS",
    "NUM_JOINTS",
    "PALM",
    "PARENTS",
    "finger_of",
    "layer_of",
]

NUM_JOINTS = 21
FINGER_NAMES: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")

JOINT_NAMES: tuple[str, ...] = (
    "wrist",
    *(f"{f}_mcp" for f in FINGER_NAMES),
    *(f"{f}_{part}" for f in FINGER_NAMES for part in ("pip", "dip", "tip")),
)

#: Joint ids of each finger's chain, root (MCP) first: ``FINGERS[f] = (mcp, pip, dip, tip)``.
FINGERS: tuple[tuple[int, int, int, int], ...] = tuple(
    (1 + f, 6 + 3 * f, 7 + 3 * f, 8 + 3 * f) for f in range(5)
)

#: Parent joint of each joint (-1 for the wrist).
PARENTS: tuple[int, ...] = tuple([-1, 0, 0, 0, 0, 0] + [p for chain in FINGERS for p in chain[:3]])

#: Bones as (parent, child); bone ``b`` ends at joint ``b + 1`` and carries that joint's part label.
BONES: tuple[tuple[int, int], ...] = tuple((PARENTS[j], j) for j in range(1, NUM_JOINTS))

#: The palm: wrist and the five MCPs, a rigid template in the kinematic model.
PALM: tuple[int, ...] = (0, 1, 2, 3, 4, 5)

#: The four layers of the hierarchy: palm, PIPs, DIPs, TIPs.
LAYERS: tuple[tuple[int, ...], ...] = (
    PALM,
    tuple(chain[1] for chain in FINGERS),
    tuple(chain[2] for chain in FINGERS),
    tuple(chain[3] for chain in FINGERS),
)


def layer_of(joint: int) -> int:
    """The hierarchy layer (0-3) a joint belongs to."""
    for layer, joints in enumerate(LAYERS):
        if joint in joints:
            return layer
    raise ValueError(f"joint id must be in 0..{NUM_JOINTS - 1}, got {joint}")


def finger_of(joint: int) -> int:
    """The finger (0 thumb ... 4 pinky) a joint belongs to; -1 for the wrist."""
    if joint == 0:
        return -1
    for f, chain in enumerate(FINGERS):
        if joint in chain:
            return f
    raise ValueError(f"joint id must be in 0..{NUM_JOINTS - 1}, got {joint}")


def _check() -> None:
    assert len(JOINT_NAMES) == NUM_JOINTS and len(PARENTS) == NUM_JOINTS
    assert sorted(np.concatenate(LAYERS).tolist()) == list(range(NUM_JOINTS))
    assert all(PARENTS[j] < j for j in range(1, NUM_JOINTS))


_check()
