"""Reinforcement learning for hand pose search: policy files, SB3 observations, PPO training.

Stable-Baselines3 is an optional dependency (the ``rl`` extra); importing this package
does not import it.
"""

from handsearch.rl.observations import MAX_JOINTS, encode_observations, observation_space
from handsearch.rl.policy import PolicyFile, load_policy

__all__ = ["MAX_JOINTS", "PolicyFile", "encode_observations", "load_policy", "observation_space"]
