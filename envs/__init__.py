"""Gymnasium environments for hand pose search; importing this registers them."""

from gymnasium.envs.registration import register
from handsearch.envs.hierarchical_pose import HierarchicalPoseEnv

__all__ = ["HierarchicalPoseEnv"]

register(
    id="handsearch/HierarchicalPose-v0",
    entry_point="handsearch.envs.hierarchical_pose:HierarchicalPoseEnv",
    max_episode_steps=4,
)
