"""ICVL (Tang et al., CVPR 2014): label lines of 16 joints in uvd and 16-bit depth PNGs.

On disk: ``Training/labels.txt`` and ``Testing/test_seq_1.txt``, ``test_seq_2.txt``,
one frame per line — the image path relative to the ``Depth/`` folder next to the
label file, then 16 joints as ``u v d`` (pixel column, row, depth in mm) — and
``Depth/<path>`` 320×240 16-bit PNGs in mm. The published test labels
(``icvl_test_groundtruth_label.txt``) are the same lines without the image path.

Joints: palm centre, then root, mid and tip of thumb, index, middle, ring and pinky.
The roots sit rigidly on the palm (their distance to the palm centre varies by
under 3 mm across the test set), so they are our MCPs (for the thumb, our joint 1);
mid is the PIP (thumb: joint 6) and tip the TIP; the palm centre has no counterpart.
ICVL's skeleton has short fingers (root -> mid 29 mm for the index, ours 42 mm) and
its labelled hands are mirror images of a right hand in the camera frame: fitted
unmirrored, the model leaves 12.3 mm of residual; mirrored, 7.6 mm, and 4.6 mm with
the calibrated skeleton. So the joint map is marked ``mirrored``.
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

__all__ = ["ICVL_JOINTS", "IcvlDataset", "read_icvl_labels", "write_icvl"]

_FINGERS = ("thumb", "index", "middle", "ring", "pinky")
ICVL_JOINTS = JointMap(
    dataset="icvl",
    names=("palm", *(f"{f}_{p}" for f in _FINGERS for p in ("root", "mid", "tip"))),
    ours=(-1, 1, 6, 8, 2, 9, 11, 3, 12, 14, 4, 15, 17, 5, 18, 20),
    # The palm centre as an affine blend of our palm joints: a least-squares fit to the
    # model fitted to the ICVL test labels (rounded; 4.2 mm mean error there).
    proxies=((0, ((0, 0.70), (1, -0.20), (2, 0.25), (3, 0.10), (4, 0.05), (5, 0.10))),),
    mirrored=True,
)
_SPLITS = {"train": ("Training", ("labels.txt",)), "test": ("Testing", ("test_seq_*.txt",))}


def read_icvl_labels(path: str | os.PathLike[str]) -> tuple[list[str] | None, np.ndarray]:
    """Image names (or None for the published test file) and labels ``(N, 16, 3)`` in uvd."""
    return parse_label_lines(path, ICVL_JOINTS.size)


def _label_files(root: Path, split: str | None) -> list[Path]:
    if root.is_file():
        return [root]
    if not root.is_dir():
        raise DatasetError(f"{root}: no such ICVL directory or label file")
    found: list[Path] = []
    for pattern in ("labels.txt", "test_seq_*.txt"):
        found += sorted(root.glob(pattern))
    if found and split is None:
        return found
    if found:
        wanted = _SPLITS[split][1][0]
        chosen = [p for p in found if p.match(wanted)]
        if chosen:
            return chosen
    for name in ("test", "train") if split is None else (split,):
        folder, patterns = _SPLITS[name]
        chosen = sorted(p for pattern in patterns for p in (root / folder).glob(pattern))
        if chosen:
            return chosen
    raise DatasetError(
        f"{root}: not an ICVL directory: looked for labels.txt or test_seq_*.txt in it, "
        f"and Training/labels.txt, Testing/test_seq_*.txt below it"
    )


class IcvlDataset(DepthDataset):
    """The frames of an ICVL directory (or one label file whose lines name their images).

    ``root`` is a folder holding ``labels.txt`` or ``test_seq_*.txt`` with their
    ``Depth/`` folder, the ICVL root holding ``Training/`` and ``Testing/`` (``split``
    picks one, default test), or a label file. Labels are read at once (small);
    images when a frame is asked for.
    """

    name = "icvl"
    camera = Camera.preset("icvl")
    joint_map = ICVL_JOINTS

    def __init__(
        self, root: str | os.PathLike[str], split: str | None = None, *, complete: bool = True
    ) -> None:
        if split not in (None, "train", "test"):
            raise DatasetError(f"ICVL split must be 'train' or 'test', got {split!r}")
        root = Path(root)
        names: list[str] = []
        labels = []
        images: list[Path] = []
        for label_file in _label_files(root, split):
            file_names, uvd = read_icvl_labels(label_file)
            if file_names is None:
                raise DatasetError(
                    f"{label_file}: label lines have no image names (the published test-label "
                    f"format); frames need the ICVL label files that name their depth images"
                )
            depth_dir = label_file.parent / "Depth"
            image_root = depth_dir if depth_dir.is_dir() else label_file.parent
            images += check_images_match_labels(label_file, image_root, file_names)
            names += file_names
            labels.append(uvd)
        uvd = np.concatenate(labels) if labels else np.zeros((0, ICVL_JOINTS.size, 3))
        super().__init__(
            self.camera.uvd_to_xyz(uvd), images, source=f"icvl:{root}", complete=complete
        )
        self.names = names

    def read_depth(self, index: int) -> np.ndarray:
        return read_depth_png16(self.images[index], self.camera, "ICVL")


def write_icvl(
    directory: str | os.PathLike[str],
    frames: Sequence[Frame],
    *,
    sequence: str = "test_seq_1",
    decimals: int = 3,
) -> Path:
    """Write frames in ICVL's layout: ``<sequence>.txt`` and ``Depth/<sequence>/image_NNNN.png``.

    The palm centre is written from its proxy blend. Returns the label file. Used
    by the tests, and to hand synthetic frames to tools that read ICVL.
    """
    directory = Path(directory)
    camera = IcvlDataset.camera
    lines = []
    for i, frame in enumerate(frames):
        if frame.camera != camera:
            raise ValueError(f"frame {i} is not in the ICVL camera ({frame.camera})")
        name = f"{sequence}/image_{i:04d}.png"
        write_depth_png16(directory / "Depth" / name, frame.depth)
        uvd = camera.xyz_to_uvd(ICVL_JOINTS.from_ours(frame.joints))
        lines.append(" ".join([name, *(f"{v:.{decimals}f}" for v in uvd.ravel())]))
    label_file = directory / f"{sequence}.txt"
    atomic_write_bytes(label_file, ("\n".join(lines) + "\n").encode())
    return label_file
