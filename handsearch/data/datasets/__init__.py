"""Readers and writers of the public depth benchmarks: ICVL, NYU, MSRA 2015, BigHand/HANDS2017."""

from handsearch.data.datasets.base import (
    INVALID_DEPTH_MM,
    DatasetError,
    DepthDataset,
    label_parts,
    parse_label_lines,
    read_depth_png16,
    read_depth_png_rgb,
    write_depth_png16,
    write_depth_png_rgb,
)
from handsearch.data.datasets.bighand import (
    BIGHAND_JOINTS,
    BigHandDataset,
    read_bighand_annotations,
    write_bighand,
)
from handsearch.data.datasets.icvl import ICVL_JOINTS, IcvlDataset, read_icvl_labels, write_icvl
from handsearch.data.datasets.msra import (
    MSRA_GESTURES,
    MSRA_JOINTS,
    MsraDataset,
    read_msra_bin,
    read_msra_joints,
    write_msra,
)
from handsearch.data.datasets.nyu import (
    NYU_EVAL_IDS,
    NYU_EVAL_JOINTS,
    NYU_JOINTS,
    NyuDataset,
    load_joint_data,
    read_nyu_labels,
    write_nyu,
)
from handsearch.hand.joint_map import JointMap

#: The joint map of each data set's published (evaluated) joints.
EVAL_JOINT_MAPS: dict[str, JointMap] = {
    "icvl": ICVL_JOINTS,
    "nyu": NYU_EVAL_JOINTS,
    "msra": MSRA_JOINTS,
    "bighand": BIGHAND_JOINTS,
}

__all__ = [
    "BIGHAND_JOINTS",
    "EVAL_JOINT_MAPS",
    "ICVL_JOINTS",
    "INVALID_DEPTH_MM",
    "MSRA_GESTURES",
    "MSRA_JOINTS",
    "NYU_EVAL_IDS",
    "NYU_EVAL_JOINTS",
    "NYU_JOINTS",
    "BigHandDataset",
    "DatasetError",
    "DepthDataset",
    "IcvlDataset",
    "JointMap",
    "MsraDataset",
    "NyuDataset",
    "label_parts",
    "load_joint_data",
    "parse_label_lines",
    "read_bighand_annotations",
    "read_depth_png16",
    "read_depth_png_rgb",
    "read_icvl_labels",
    "read_msra_bin",
    "read_msra_joints",
    "read_nyu_labels",
    "write_bighand",
    "write_depth_png16",
    "write_depth_png_rgb",
    "write_icvl",
    "write_msra",
    "write_nyu",
]
