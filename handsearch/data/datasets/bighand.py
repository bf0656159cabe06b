"""BigHand2.2M / HANDS2017 (Yuan et al., CVPR 2017): annotation lines of 21 xyz joints, 16-bit PNGs.

On disk: ``Training_Annotation.txt`` (or another ``*Annotation*.txt``), one frame per
line — the image name (``image_D00000001.png``) then 21 joints ``x y z`` in mm in the
OpenCV camera frame — and ``images/`` with the 640×480 16-bit depth PNGs in mm. The
joints are ours, in our order (this project took the BigHand order), so the map is
the identity.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from handsearch.camera import Camera
from handsearch.data.datasets.base import (
    DatasetError,
    DepthDataset,
    check_images_match_labels,
    parse_label_lines,
    read_depth_png16,
    write_depth_png16,
)
from handsearch.data.frame import Frame
from handsearch.data.shards import atomic_write_bytes
from handsearch.hand.joint_map import JointMap
from handsearch.hand.skeleton import NUM_JOINTS

__all__ = ["BIGHAND_JOINTS", "BigHandDataset", "read_bighand_annotations", "write_bighand"]

BIGHAND_JOINTS = JointMap(
    dataset="bighand",
    names=(
        "Wrist",
        *(f"{f}MCP" for f in "TIMRP"),
        *(f"{f}{p}" for f in "TIMRP" for p in ("PIP", "DIP", "TIP")),
    ),
    ours=tuple(range(NUM_JOINTS)),
)


def read_bighand_annotations(path: str | os.PathLike[str]) -> tuple[list[str], np.ndarray]:
    """Image names and joints ``(N, 21, 3)`` xyz mm of an annotation file."""
    names, xyz = parse_label_lines(path, NUM_JOINTS, names=True, what="x y z")
    return names or [], xyz


def _annotation_file(root: Path) -> Path:
    if root.is_file():
        return root
    if not root.is_dir():
        raise DatasetError(f"{root}: no such BigHand directory or annotation file")
    preferred = root / "Training_Annotation.txt"
    if preferred.is_file():
        return preferred
    found = sorted(root.glob("*Annotation*.txt"))
    if len(found) == 1:
        return found[0]
    if found:
        names = ", ".join(p.name for p in found)
        raise DatasetError(f"{root}: several annotation files ({names}); name one in the spec")
    raise DatasetError(
        f"{root}: not a BigHand/HANDS2017 directory: looked for Training_Annotation.txt "
        f"or *Annotation*.txt, with the depth PNGs in images/"
    )


class BigHandDataset(DepthDataset):
    """The frames of a BigHand2.2M / HANDS2017 folder (or one annotation file)."""

    name = "bighand"
    camera = Camera.preset("bighand")
    joint_map = BIGHAND_JOINTS

    def __init__(self, root: str | os.PathLike[str], *, complete: bool = True) -> None:
        root = Path(root)
        label_file = _annotation_file(root)
        names, xyz = read_bighand_annotations(label_file)
        image_dir = label_file.parent / "images"
        image_root = image_dir if image_dir.is_dir() else label_file.parent
        images = check_images_match_labels(label_file, image_root, names)
        super().__init__(xyz, images, source=f"bighand:{root}", complete=complete)
        self.names = names

    def read_depth(self, index: int) -> np.ndarray:
        return read_depth_png16(self.images[index], self.camera, "BigHand")


def write_bighand(
    directory: str | os.PathLike[str], frames: Sequence[Frame], *, decimals: int = 4
) -> Path:
    """Write frames as ``Training_Annotation.txt`` and ``images/image_DNNNNNNNN.png``."""
    directory = Path(directory)
    camera = BigHandDataset.camera
    lines = []
    for i, frame in enumerate(frames):
        if frame.camera != camera:
            raise ValueError(f"frame {i} is not in the BigHand camera ({frame.camera})")
        name = f"image_D{i + 1:08d}.png"
        write_depth_png16(directory / "images" / name, frame.depth)
        lines.append(" ".join([name, *(f"{v:.{decimals}f}" for v in frame.joints.ravel())]))
    path = directory / "Training_Annotation.txt"
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    return path
