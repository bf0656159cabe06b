"""The hand model: skeleton, shape, 26-DoF kinematics, layer parameters and sphere model."""

from handsearch.hand.alignment import kabsch
from handsearch.hand.kinematics import (
    NUM_PARAMS,
    PARAM_NAMES,
    forward_kinematics,
    joint_limits,
    quaternion_to_rotvec,
    rotvec_to_quaternion,
    sample_articulations,
)
from handsearch.hand.layer_params import LAYER_DIMS, LayerParameterization
from handsearch.hand.shape import HandShape
from handsearch.hand.skeleton import (
    BONES,
    FINGER_NAMES,
    FINGERS,
    JOINT_NAMES,
    LAYERS,
    NUM_JOINTS,
    PALM,
    PARENTS,
)
from handsearch.hand.spheres import SphereSet, build_spheres

__all__ = [
    "BONES",
    "FINGERS",
    "FINGER_NAMES",
    "JOINT_NAMES",
    "LAYERS",
    "LAYER_DIMS",
    "NUM_JOINTS",
    "NUM_PARAMS",
    "PALM",
    "PARAM_NAMES",
    "PARENTS",
    "HandShape",
    "LayerParameterization",
    "SphereSet",
    "build_spheres",
    "forward_kinematics",
    "joint_limits",
    "kabsch",
    "quaternion_to_rotvec",
    "rotvec_to_quaternion",
    "sample_articulations",
]
