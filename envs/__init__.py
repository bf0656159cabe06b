"""Gymnasium environments for hand pose search; importing this registers them."""

from gymnasium.envs.registration import register
from handsearch.envs.hierarchical_pose import HierarchicalPoseEnv
from handsearch.envs.hierarchical_pose_vector import HierarchicalPoseVectorEnv
from handsearch.envs.pose_refine import PoseRefineEnv
from handsearch.envs.wrappers import DiscreteProposals, SB3Observation

__all__ = [
    "DiscreteProposals",
    "HierarchicalPoseEnv",
    "HierarchicalPoseVectorEnv",
    "PoseRefineEnv",
    "SB3Observation",
]

register(
    id="handsearch/HierarchicalPose-v0",
    entry_point="handsearch.envs.hierarchical_pose:HierarchicalPoseEnv",
    vector_entry_point="handsearch.envs.hierarchical_pose_vector:HierarchicalPoseVectorEnv",
    max_episode_steps=4,
)

register(
    id="handsearch/PoseRefine-v0",
    entry_point="handsearch.envs.pose_refine:PoseRefineEnv",
    vector_entry_point="handsearch.envs.pose_refine_vector:PoseRefineVectorEnv",
    max_episode_steps=10,
)
