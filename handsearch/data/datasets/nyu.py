"""NYU hand pose (Tompson et al., 2014): ``joint_data.mat``, 36 joints, RGB-packed depth PNGs.

On disk: ``train/`` and ``test/``, each with ``joint_data.mat`` — ``joint_uvd`` and
``joint_xyz``, shape ``(kinects, N, 36, 3)`` — and ``depth_<k>_<NNNNNNN>.png``
(k the kinect, 1-based; N the frame, 1-based): 640×480 8-bit RGB images with the
depth in mm as G·256 + B. ``joint_xyz`` has y pointing up (the published uvd -> xyz
uses fy < 0); the reader uses ``joint_uvd`` (or flips the y of ``joint_xyz``) to put
joints in the OpenCV frame. Kinect 1 (the frontal view) by default.

The 36 joints are, per finger (pinky, ring, middle, index, thumb), six points from
the tip down: ``KNU3_A`` the tip, ``KNU3_B`` the base of the distal phalanx (DIP;
thumb: IP, our 7), ``KNU2_A`` a point on the middle phalanx, ``KNU2_B`` its base
(PIP; thumb: MCP, our 6), ``KNU1_A`` a point on the proximal phalanx, ``KNU1_B`` its
base (MCP; thumb: CMC, our 1); then six palm and wrist points without counterpart.
The community evaluates on 14 of them (:data:`NYU_EVAL_IDS`, pinky tip ... palm).
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from handsearch.camera import Camera
from handsearch.data.datasets.base import (
    DatasetError,
    DepthDataset,
    parse_label_lines,
    read_depth_png_rgb,
    write_depth_png_rgb,
)
from handsearch.data.frame import Frame
from handsearch.data.shards import atomic_write_bytes
from handsearch.hand.joint_map import JointMap
from handsearch.hand.skeleton import FINGERS

__all__ = [
    "NYU_EVAL_IDS",
    "NYU_EVAL_JOINTS",
    "NYU_JOINTS",
    "NyuDataset",
    "read_nyu_labels",
    "write_nyu",
]

_GROUPS = (("F1", 4), ("F2", 3), ("F3", 2), ("F4", 1), ("TH", 0))  # NYU finger -> ours
_POINTS = ("KNU3_A", "KNU3_B", "KNU2_A", "KNU2_B", "KNU1_A", "KNU1_B")


def _nyu_map() -> JointMap:
    names, ours, proxies = [], [], []
    for group, finger in _GROUPS:
        mcp, pip, dip, tip = FINGERS[finger]
        base = len(names)
        names += [f"{group}_{p}" for p in _POINTS]
        ours += [tip, dip, -1, pip, -1, mcp]
        proxies += [(base + 2, ((dip, 0.8), (pip, 0.2))), (base + 4, ((pip, 0.8), (mcp, 0.2)))]
    names += [f"PALM_{i}" for i in range(1, 7)]
    ours += [-1] * 6
    # PALM_1..3 (the two wrist points and the palm point of the 14 evaluation joints) as
    # affine blends of our palm joints: least-squares fits to the model fitted to the NYU
    # test labels (rounded). NYU labels no palm joint of ours, so the fitted palm is only
    # as good as the fingers place it: 20, 20 and 11 mm mean error there.
    proxies += [
        (30, ((0, 2.85), (1, -2.35), (2, 0.95), (3, 0.40), (4, 0.10), (5, -0.95))),
        (31, ((0, 2.55), (1, -1.90), (2, 1.05), (3, 0.50), (4, 0.20), (5, -1.40))),
        (32, ((0, 1.30), (1, -1.30), (2, 0.90), (3, 0.50), (4, 0.20), (5, -0.60))),
    ]
    return JointMap("nyu36", tuple(names), tuple(ours), tuple(proxies))


#: All 36 labelled NYU joints.
NYU_JOINTS = _nyu_map()
#: The 14 joints the community evaluates on, in the order of the published files.
NYU_EVAL_IDS: tuple[int, ...] = (0, 3, 6, 9, 12, 15, 18, 21, 24, 25, 27, 30, 31, 32)
NYU_EVAL_JOINTS = NYU_JOINTS.subset(NYU_EVAL_IDS, dataset="nyu")


def read_nyu_labels(path: str | os.PathLike[str]) -> np.ndarray:
    """The published 14-joint label or prediction file as ``(N, 14, 3)`` uvd."""
    _, uvd = parse_label_lines(path, NYU_EVAL_JOINTS.size, names=False)
    return uvd


def _find_mat(root: Path, split: str) -> Path:
    if root.is_file() and root.suffix == ".mat":
        return root
    for candidate in (root / "joint_data.mat", root / split / "joint_data.mat"):
        if candidate.is_file():
            return candidate
    raise DatasetError(
        f"{root}: not a NYU directory: looked for joint_data.mat in it and in {split}/ below it"
    )


def load_joint_data(path: Path, kinect: int = 1) -> np.ndarray:
    """The 36 labelled joints ``(N, 36, 3)`` of one kinect from ``joint_data.mat``, OpenCV frame."""
    from scipy.io import loadmat
    from scipy.io.matlab import MatReadError

    try:
        mat = loadmat(path)
    except (MatReadError, ValueError, OSError, TypeError, NotImplementedError) as exc:
        raise DatasetError(f"{path}: not a readable MATLAB .mat file ({exc})") from exc
    key = "joint_uvd" if "joint_uvd" in mat else "joint_xyz" if "joint_xyz" in mat else None
    if key is None:
        found = ", ".join(k for k in mat if not k.startswith("__")) or "none"
        raise DatasetError(
            f"{path}: no 'joint_uvd' or 'joint_xyz' variable (found: {found}); expected "
            f"an array (kinects, frames, 36, 3)"
        )
    data = np.asarray(mat[key])
    if data.ndim != 4 or data.shape[2:] != (NYU_JOINTS.size, 3):
        raise DatasetError(
            f"{path}: key {key!r} has shape {data.shape}, expected (kinects, frames, 36, 3)"
        )
    if not 1 <= kinect <= data.shape[0]:
        raise DatasetError(
            f"{path}: kinect {kinect} requested, key {key!r} holds kinects 1..{data.shape[0]}"
        )
    joints = data[kinect - 1].astype(np.float64)
    if not np.all(np.isfinite(joints)):
        raise DatasetError(f"{path}: key {key!r} contains NaN or inf")
    if key == "joint_uvd":
        return NyuDataset.camera.uvd_to_xyz(joints)
    return joints * np.array([1.0, -1.0, 1.0])


class NyuDataset(DepthDataset):
    """The frames of one NYU split (``test`` by default) seen by one kinect (1 by default).

    ``root`` is the NYU folder holding ``train/`` and ``test/``, or one split's folder
    (or its ``joint_data.mat``). Frames carry all 36 labels in ``meta['labels']``;
    :data:`NYU_EVAL_JOINTS` picks the 14 that are evaluated.
    """

    name = "nyu"
    camera = Camera.preset("nyu")
    joint_map = NYU_JOINTS

    def __init__(
        self,
        root: str | os.PathLike[str],
        split: str = "test",
        *,
        kinect: int = 1,
        complete: bool = True,
    ) -> None:
        if split not in ("train", "test"):
            raise DatasetError(f"NYU split must be 'train' or 'test', got {split!r}")
        root = Path(root)
        mat = _find_mat(root, split)
        xyz = load_joint_data(mat, kinect)
        folder = mat.parent
        images = [folder / f"depth_{kinect}_{i + 1:07d}.png" for i in range(len(xyz))]
        present = {p.name for p in folder.glob(f"depth_{kinect}_*.png")}
        missing = [p for p in images if p.name not in present]
        if missing:
            raise DatasetError(
                f"{mat}: more labels than images: {len(xyz)} frames labelled, "
                f"{len(missing)} of their images missing, first {missing[0]}"
            )
        extra = sorted(present - {p.name for p in images})
        if extra:
            raise DatasetError(
                f"{mat}: fewer labels than images: {len(xyz)} frames labelled but "
                f"{len(present)} depth_{kinect}_*.png images, first unlabelled {folder / extra[0]}"
            )
        super().__init__(xyz, images, source=f"nyu:{root}:{split}", complete=complete)
        self.kinect = kinect

    def read_depth(self, index: int) -> np.ndarray:
        return read_depth_png_rgb(self.images[index], self.camera, "NYU")


def write_nyu(
    directory: str | os.PathLike[str], frames: Sequence[Frame], *, kinects: int = 1
) -> Path:
    """Write frames in NYU's layout: ``joint_data.mat`` and ``depth_<k>_<NNNNNNN>.png``.

    Every kinect gets the same images and labels (a fixture, not a multi-view set);
    joints without counterpart or proxy go to the palm centroid. Returns the .mat path.
    """
    from scipy.io import savemat

    directory = Path(directory)
    camera = NyuDataset.camera
    uvd = np.zeros((kinects, len(frames), NYU_JOINTS.size, 3))
    for i, frame in enumerate(frames):
        if frame.camera != camera:
            raise ValueError(f"frame {i} is not in the NYU camera ({frame.camera})")
        uvd[:, i] = camera.xyz_to_uvd(NYU_JOINTS.from_ours(frame.joints, fill_palm=True))
        for k in range(1, kinects + 1):
            write_depth_png_rgb(directory / f"depth_{k}_{i + 1:07d}.png", frame.depth)
    xyz = camera.uvd_to_xyz(uvd) * np.array([1.0, -1.0, 1.0])  # NYU's y points up
    buffer = io.BytesIO()
    savemat(buffer, {"joint_uvd": uvd, "joint_xyz": xyz, "joint_names": np.array(NYU_JOINTS.names)})
    path = directory / "joint_data.mat"
    atomic_write_bytes(path, buffer.getvalue())
    return path
