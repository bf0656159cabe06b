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

# No max_episode_steps: an episode has one end. HierarchicalPose-v0 terminates after its
# four layers; PoseRefine-v0 truncates itself after its own max_steps. A registered
# TimeLimit would flag HierarchicalPose's last step truncated as well as terminated, and
# cut PoseRefine at its registered length whatever max_steps says.
register(
    id="handsearch/HierarchicalPose-v0",
    entry_point="handsearch.envs.hierarchical_pose:HierarchicalPoseEnv",
    vector_entry_point="handsearch.envs.hierarchical_pose_vector:HierarchicalPoseVectorEnv",
)

register(
    id="handsearch/PoseRefine-v0",
    entry_point="handsearch.envs.pose_refine:PoseRefineEnv",
    vector_entry_point="handsearch.envs.pose_refine_vector:PoseRefineVectorEnv",
)
