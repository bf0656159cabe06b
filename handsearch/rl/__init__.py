"""Reinforcement learning for hand pose search: policy files, SB3 observations, PPO training.

Stable-Baselines3 is an optional dependency (the ``rl`` extra); importing this package
does not import it.
"""

from handsearch.rl.observations import MAX_JOINTS, encode_observations, observation_space
from handsearch.rl.policy import PolicyFile, load_policy
from handsearch.rl.refine_observations import encode_refine, refine_observation_space

__all__ = [
    "MAX_JOINTS",
    "PolicyFile",
    "encode_observations",
    "encode_refine",
    "load_policy",
    "observation_space",
    "refine_observation_space",
]
