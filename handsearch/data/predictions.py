"""Predictions and labels in the community's plain-text format, one file layout per data set.

One frame per line, each joint as ``u v d`` (pixel column, pixel row, depth in mm),
in the data set's own joint order: ICVL 16 joints, NYU the 14 evaluation joints,
MSRA 21 (its order), BigHand/HANDS2017 21 (ours). Published results use these files,
so predictions written here drop into the community's evaluation, and published
predictions evaluate here. uvd is the same in every convention; converting it to
xyz uses each data set's own published intrinsics (:class:`PublishedFormat`; NYU's
has fy < 0). A consistent flip changes no distance, so the errors do not depend on
the convention, and they match the published numbers to three decimals.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from handsearch.camera import Camera
from handsearch.data.datasets import EVAL_JOINT_MAPS, DatasetError, parse_label_lines
from handsearch.data.shards import atomic_write_bytes
from handsearch.hand.joint_map import JointMap
from handsearch.hand.skeleton import NUM_JOINTS

__all__ = [
    "FORMATS",
    "PublishedFormat",
    "format_for",
    "predictions_to_uvd",
    "read_uvd",
    "write_predictions",
    "write_uvd",
]


@dataclass(frozen=True)
class PublishedFormat:
    """A data set's published uvd files: joints, and the intrinsics of its uvd -> xyz.

    ``intrinsics`` are fx, fy, cx, cy exactly as the community evaluation uses them
    (fy negative for NYU, whose xyz has y up); ``camera`` is our (OpenCV) preset.
    """

    dataset: str
    joint_map: JointMap
    intrinsics: tuple[float, float, float, float]
    camera: Camera

    @property
    def joints(self) -> int:
        """Joints per line."""
        return self.joint_map.size

    def uvd_to_xyz(self, uvd: np.ndarray) -> np.ndarray:
        """``(..., 3)`` uvd -> xyz mm in the data set's own convention (its published errors)."""
        uvd = np.asarray(uvd, dtype=np.float64)
        fx, fy, cx, cy = self.intrinsics
        d = uvd[..., 2]
        return np.stack([(uvd[..., 0] - cx) * d / fx, (uvd[..., 1] - cy) * d / fy, d], axis=-1)


FORMATS: dict[str, PublishedFormat] = {
    "icvl": PublishedFormat(
        "icvl", EVAL_JOINT_MAPS["icvl"], (240.99, 240.96, 160.0, 120.0), Camera.preset("icvl")
    ),
    "nyu": PublishedFormat(
        "nyu", EVAL_JOINT_MAPS["nyu"], (588.03, -587.07, 320.0, 240.0), Camera.preset("nyu")
    ),
    "msra": PublishedFormat(
        "msra", EVAL_JOINT_MAPS["msra"], (241.42, 241.42, 160.0, 120.0), Camera.preset("msra")
    ),
    "bighand": PublishedFormat(
        "bighand",
        EVAL_JOINT_MAPS["bighand"],
        (475.065948, 475.065857, 315.944855, 245.287079),
        Camera.preset("bighand"),
    ),
}


def format_for(dataset: str) -> PublishedFormat:
    """The published format of ``icvl``, ``nyu``, ``msra`` or ``bighand``."""
    key = dataset.lower()
    if key not in FORMATS:
        raise ValueError(f"unknown data set {dataset!r}; known: {', '.join(FORMATS)}")
    return FORMATS[key]


def read_uvd(path: str | os.PathLike[str], joints: int, *, what: str = "label file") -> np.ndarray:
    """A prediction or label file as ``(N, joints, 3)`` uvd; bad lines name the file and line.

    A directory, a missing file or a file without a frame is refused naming the file
    and saying what is expected (``what``: ``label file``, ``prediction file``).
    """
    path = Path(path)
    expected = f"one line per frame of {joints} joints × u v d"
    if path.is_dir():
        raise DatasetError(f"{path}: is a directory; expected a {what} ({expected})")
    if not path.exists():
        raise DatasetError(f"{path}: {what} not found")
    _, uvd = parse_label_lines(path, joints, names=False)
    if len(uvd) == 0:
        raise DatasetError(f"{path}: {what} holds no frame; expected {expected}")
    return uvd


def write_uvd(path: str | os.PathLike[str], uvd: np.ndarray, *, decimals: int = 3) -> None:
    """Write ``(N, K, 3)`` uvd as one line per frame, atomically."""
    uvd = np.asarray(uvd, dtype=np.float64)
    if uvd.ndim != 3 or uvd.shape[2] != 3:
        raise ValueError(f"uvd must have shape (N, K, 3), got {uvd.shape}")
    if not np.all(np.isfinite(uvd)):
        raise ValueError(f"{path}: predictions contain NaN or inf")
    lines = [" ".join(f"{v:.{decimals}f}" for v in row) for row in uvd.reshape(len(uvd), -1)]
    atomic_write_bytes(Path(path), ("\n".join(lines) + "\n" if lines else "").encode())


def predictions_to_uvd(joints: np.ndarray, dataset: str) -> np.ndarray:
    """Our 21-joint predictions ``(N, 21, 3)`` (mm, camera frame) -> the data set's uvd.

    Joints without counterpart (ICVL's palm, NYU's wrist and palm points) are written
    from their proxy blends of our joints (see the joint maps).
    """
    fmt = format_for(dataset)
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (NUM_JOINTS, 3):
        raise ValueError(f"predictions must have shape (N, 21, 3), got {joints.shape}")
    return fmt.camera.xyz_to_uvd(fmt.joint_map.from_ours(joints))


def write_predictions(
    path: str | os.PathLike[str], joints: np.ndarray, dataset: str, *, decimals: int = 3
) -> None:
    """Write 21-joint predictions in ``dataset``'s published uvd format, atomically."""
    write_uvd(path, predictions_to_uvd(joints, dataset), decimals=decimals)
