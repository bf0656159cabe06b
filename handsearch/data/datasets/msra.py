"""MSRA hand gestures 2015 (Sun et al., CVPR 2015): per-subject, per-gesture ``.bin`` depth.

On disk: ``P0`` ... ``P8`` (subjects), each with gesture folders ``1`` ... ``9``, ``I``,
``IP``, ``L``, ``MP``, ``RP``, ``T``, ``TIP``, ``Y``. A gesture folder has ``joint.txt``
— the frame count on the first line, then one line of 21 joints ``x y z`` per frame —
and ``NNNNNN_depth.bin`` per frame: six little-endian int32 (image width, height,
and the hand's bounding box left, top, right, bottom; right and bottom exclusive),
then the float32 depth (mm) of the box, row by row. Outside the box is background.

``joint.txt`` is in a y-up, z-backwards frame (z < 0 in front of the camera; the
published xyz -> uvd is ``v = cy - fy·y/z``): the reader negates y and z to reach
the OpenCV frame. Joints: wrist, then MCP, PIP, DIP, TIP of index, middle, ring,
little finger and thumb — all 21 of ours in another order.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from handsearch.camera import Camera
from handsearch.data.datasets.base import (
    DatasetError,
    DepthDataset,
    _clean_depth,
    parse_label_lines,
)
from handsearch.data.frame import Frame
from handsearch.data.shards import atomic_write_bytes
from handsearch.hand.joint_map import JointMap

__all__ = [
    "MSRA_GESTURES",
    "MSRA_JOINTS",
    "MsraDataset",
    "read_msra_bin",
    "read_msra_joints",
    "write_msra",
]

MSRA_GESTURES: tuple[str, ...] = (
    *"123456789",
    "I",
    "IP",
    "L",
    "MP",
    "RP",
    "T",
    "TIP",
    "Y",
)
_ORDER = ("index", "middle", "ring", "little", "thumb")
_OURS = {"index": 1, "middle": 2, "ring": 3, "little": 4, "thumb": 0}
MSRA_JOINTS = JointMap(
    dataset="msra",
    names=("wrist", *(f"{f}_{p}" for f in _ORDER for p in ("mcp", "pip", "dip", "tip"))),
    ours=(
        0,
        *(j for f in _ORDER for j in (1 + _OURS[f], *(6 + 3 * _OURS[f] + k for k in range(3)))),
    ),
)
_FLIP = np.array([1.0, -1.0, -1.0])  # MSRA's frame <-> OpenCV (an involution)
_HEADER = struct.Struct("<6i")


def read_msra_joints(path: str | os.PathLike[str]) -> np.ndarray:
    """The labels ``(N, 21, 3)`` of one ``joint.txt``, in the OpenCV camera frame (mm)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: joint.txt not found")
    first = path.read_text().split("\n", 1)[0].strip()
    try:
        count = int(first)
    except ValueError:
        raise DatasetError(
            f"{path} line 1: {first!r}, expected the number of frames (an integer)"
        ) from None
    _, xyz = parse_label_lines(path, MSRA_JOINTS.size, names=False, skip_first=True, what="x y z")
    if len(xyz) != count:
        raise DatasetError(f"{path}: line 1 says {count} frames but {len(xyz)} label lines follow")
    return xyz * _FLIP


def read_msra_bin(path: str | os.PathLike[str], camera: Camera | None = None) -> np.ndarray:
    """One MSRA ``.bin`` depth file as a full ``(H, W)`` float32 image in mm (0 outside the box)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: depth file not found")
    data = path.read_bytes()
    if len(data) < _HEADER.size:
        raise DatasetError(
            f"{path}: {len(data)} bytes, too short for the 24-byte header "
            f"(width, height, left, top, right, bottom)"
        )
    width, height, left, top, right, bottom = _HEADER.unpack_from(data)
    camera = camera or MsraDataset.camera
    if (width, height) != (camera.width, camera.height):
        raise DatasetError(
            f"{path}: header says a {width}x{height} image, the MSRA camera is "
            f"{camera.width}x{camera.height}"
        )
    if not (0 <= left < right <= width and 0 <= top < bottom <= height):
        raise DatasetError(
            f"{path}: box left {left}, top {top}, right {right}, bottom {bottom} does not fit "
            f"the {width}x{height} image (expected 0 <= left < right <= width, "
            f"0 <= top < bottom <= height)"
        )
    need = _HEADER.size + 4 * (right - left) * (bottom - top)
    if len(data) != need:
        raise DatasetError(
            f"{path}: the {right - left}x{bottom - top} box needs {need} bytes "
            f"(header + float32 depth), the file has {len(data)}"
        )
    patch = np.frombuffer(data, dtype="<f4", offset=_HEADER.size)
    depth = np.zeros((height, width), dtype=np.float32)
    depth[top:bottom, left:right] = patch.reshape(bottom - top, right - left)
    return _clean_depth(depth)


def _gesture_order(name: str) -> tuple[int, str]:
    return (MSRA_GESTURES.index(name) if name in MSRA_GESTURES else len(MSRA_GESTURES), name)


def _gesture_dirs(root: Path, subject: str | None) -> list[Path]:
    if not root.is_dir():
        raise DatasetError(f"{root}: no such MSRA directory")
    if subject is not None:
        name = subject if subject.upper().startswith("P") else f"P{subject}"
        subject_dir = root / name.upper()
        if not subject_dir.is_dir():
            raise DatasetError(f"{root}: no subject folder {subject_dir.name}")
        subjects = [subject_dir]
    elif any((d / "joint.txt").is_file() for d in root.iterdir() if d.is_dir()):
        subjects = [root]  # root is one subject's folder
    else:
        subjects = sorted(d for d in root.iterdir() if d.is_dir() and d.name[:1] in "Pp")
    gestures = [
        g
        for s in subjects
        for g in sorted(
            (d for d in s.iterdir() if d.is_dir()), key=lambda d: _gesture_order(d.name)
        )
        if (g / "joint.txt").is_file()
    ]
    if not gestures:
        raise DatasetError(
            f"{root}: not an MSRA 2015 directory: looked for P*/<gesture>/joint.txt "
            f"(and <gesture>/joint.txt) with NNNNNN_depth.bin files"
        )
    return gestures


class MsraDataset(DepthDataset):
    """The frames of MSRA 2015: all subjects, or one (``subject`` ``P3`` or ``3``)."""

    name = "msra"
    camera = Camera.preset("msra")
    joint_map = MSRA_JOINTS

    def __init__(
        self,
        root: str | os.PathLike[str],
        subject: str | None = None,
        *,
        complete: bool = True,
    ) -> None:
        root = Path(root)
        labels, images = [], []
        for gesture in _gesture_dirs(root, subject):
            label_file = gesture / "joint.txt"
            xyz = read_msra_joints(label_file)
            expected = [gesture / f"{i:06d}_depth.bin" for i in range(len(xyz))]
            present = {p.name for p in gesture.glob("*_depth.bin")}
            missing = [p for p in expected if p.name not in present]
            if missing:
                raise DatasetError(
                    f"{label_file}: more labels than images: {len(xyz)} frames labelled, "
                    f"{len(missing)} .bin files missing, first {missing[0]}"
                )
            extra = sorted(present - {p.name for p in expected})
            if extra:
                raise DatasetError(
                    f"{label_file}: fewer labels than images: {len(xyz)} frames labelled "
                    f"but {len(present)} .bin files, first unlabelled {gesture / extra[0]}"
                )
            labels.append(xyz)
            images += expected
        option = f":{subject}" if subject else ""
        super().__init__(
            np.concatenate(labels), images, source=f"msra:{root}{option}", complete=complete
        )

    def read_depth(self, index: int) -> np.ndarray:
        return read_msra_bin(self.images[index], self.camera)


def write_msra(
    directory: str | os.PathLike[str],
    frames: Sequence[Frame],
    *,
    subject: str = "P0",
    gesture: str = "1",
    decimals: int = 4,
) -> Path:
    """Write frames as one MSRA gesture folder ``<subject>/<gesture>/``; returns its joint.txt."""
    folder = Path(directory) / subject / gesture
    camera = MsraDataset.camera
    lines = [str(len(frames))]
    for i, frame in enumerate(frames):
        if frame.camera != camera:
            raise ValueError(f"frame {i} is not in the MSRA camera ({frame.camera})")
        rows, cols = np.nonzero(frame.depth > 0)
        if rows.size:
            top, bottom, left, right = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
        else:
            top, bottom, left, right = 0, 1, 0, 1
        header = _HEADER.pack(camera.width, camera.height, left, top, right, bottom)
        patch = frame.depth[top:bottom, left:right].astype("<f4").tobytes()
        atomic_write_bytes(folder / f"{i:06d}_depth.bin", header + patch)
        xyz = MSRA_JOINTS.from_ours(frame.joints) * _FLIP
        lines.append(" ".join(f"{v:.{decimals}f}" for v in xyz.ravel()))
    path = folder / "joint.txt"
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    return path
