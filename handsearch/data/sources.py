"""``--data SPEC``: one string names any source of frames or labels, and this opens it.

=========================  ==========================================================
spec                       frames
=========================  ==========================================================
``synthetic[:view]``       rendered on the fly (view ``third``, ``ego`` or ``full``)
``shards:DIR``             a handsearch shard directory (a bare DIR means the same)
``icvl:DIR[:test|train]``  ICVL label files and ``Depth/`` PNGs (or one label file)
``nyu:DIR[:test|train]``   NYU ``joint_data.mat`` and RGB-packed depth PNGs, kinect 1
``msra:DIR[:subject]``     MSRA 2015, all subjects or one (``P3`` or ``3``)
``bighand:DIR``            BigHand2.2M / HANDS2017 annotations and ``images/``
=========================  ==========================================================

:func:`open_source` gives a lazy sequence of `Frame` (``len``, indexing, iteration,
``camera``, ``info``); :func:`open_labels` gives just the labels, which needs no
images (``icvl:FILE``, ``nyu:FILE`` also take the published label files).
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from handsearch.camera import Camera
from handsearch.data.datasets import (
    BIGHAND_JOINTS,
    ICVL_JOINTS,
    MSRA_JOINTS,
    NYU_EVAL_JOINTS,
    NYU_JOINTS,
    BigHandDataset,
    IcvlDataset,
    JointMap,
    MsraDataset,
    NyuDataset,
    load_joint_data,
    read_bighand_annotations,
    read_icvl_labels,
    read_msra_joints,
    read_nyu_labels,
)
from handsearch.data.frame import Frame
from handsearch.names import SPEC_HELP, VIEWS

__all__ = [
    "SPEC_HELP",
    "SPEC_KINDS",
    "DataSpec",
    "LabelSet",
    "SyntheticSource",
    "open_labels",
    "open_source",
    "parse_spec",
]

SPEC_KINDS = ("synthetic", "shards", "icvl", "nyu", "msra", "bighand")
_SUBJECT = re.compile(r"^[Pp]?\d+$")


@dataclass(frozen=True)
class DataSpec:
    """A parsed spec: ``kind``, ``path`` (None for synthetic), ``option`` (view, split, subject)."""

    kind: str
    path: Path | None = None
    option: str | None = None

    def __str__(self) -> str:
        parts = [self.kind]
        if self.path is not None:
            parts.append(str(self.path))
        if self.option is not None:
            parts.append(self.option)
        return ":".join(parts)


def parse_spec(text: str | DataSpec) -> DataSpec:
    """Parse ``kind[:path][:option]``; a bare existing directory is ``shards:DIR``."""
    if isinstance(text, DataSpec):
        return text
    text = str(text)
    kind, _, rest = text.partition(":")
    if kind not in SPEC_KINDS:
        if Path(text).is_dir() or not rest:  # a bare path: a shard directory
            return DataSpec("shards", Path(text))
        raise ValueError(f"unknown data spec {text!r}; expected {SPEC_HELP}")
    if kind == "synthetic":
        view = rest or "third"
        if view not in VIEWS:
            raise ValueError(
                f"data spec {text!r}: unknown view {view!r}; views: {', '.join(VIEWS)}"
            )
        return DataSpec("synthetic", None, view)
    if not rest:
        raise ValueError(f"data spec {text!r} needs a path: {kind}:DIR")
    path, option = rest, None
    head, _, tail = rest.rpartition(":")
    if head and kind in ("icvl", "nyu") and tail in ("test", "train"):
        path, option = head, tail
    elif head and kind == "msra" and _SUBJECT.match(tail):
        path, option = head, tail.upper() if tail[0] in "Pp" else f"P{tail}"
    if kind == "nyu" and option is None:
        option = "test"
    return DataSpec(kind, Path(path), option)


class SyntheticSource(Sequence[Frame]):
    """The synthetic set as a lazy sequence: frame ``i`` is rendered when asked for."""

    def __init__(self, config: Any, frames: int, seed: int = 0) -> None:
        if frames < 1:
            raise ValueError(f"a synthetic source needs >= 1 frames, got {frames}")
        self.config = config
        self.frames = int(frames)
        self.seed = int(seed)
        self.camera: Camera = config.camera
        self.info = {"generator": "handsearch synthetic", "view": config.view, "seed": self.seed}

    def __len__(self) -> int:
        return self.frames

    def __getitem__(self, index: int) -> Frame:  # type: ignore[override]
        from handsearch.data.synthetic import generate_frames

        if not -self.frames <= index < self.frames:
            raise IndexError(f"frame index {index} out of range for {self.frames} synthetic frames")
        index %= self.frames
        return next(generate_frames(1, self.config, self.seed, start=index))

    def __iter__(self) -> Iterator[Frame]:
        from handsearch.data.synthetic import generate_frames

        yield from generate_frames(self.frames, self.config, self.seed)


def open_source(
    spec: str | DataSpec,
    *,
    frames: int = 1000,
    seed: int = 0,
    camera: str = "icvl",
    poses: Any = None,
    complete: bool = True,
) -> Sequence[Frame]:
    """The frames a spec names, read lazily (``frames``/``seed``/``camera``/``poses``: synthetic).

    Real data sets complete the joints they do not label with a fit of the kinematic
    model unless ``complete`` is False.
    """
    spec = parse_spec(spec)
    if spec.kind == "synthetic":
        from handsearch.data.pose_bank import load_bank
        from handsearch.data.synthetic import SyntheticConfig

        config = SyntheticConfig(
            view=spec.option or "third", camera=Camera.preset(camera), poses=load_bank(poses)
        )
        return SyntheticSource(config, frames, seed)
    if spec.kind == "shards":
        from handsearch.data.shards import ShardDataset

        return ShardDataset(spec.path)
    if spec.kind == "icvl":
        return IcvlDataset(spec.path, spec.option, complete=complete)
    if spec.kind == "nyu":
        return NyuDataset(spec.path, spec.option or "test", complete=complete)
    if spec.kind == "msra":
        return MsraDataset(spec.path, spec.option, complete=complete)
    return BigHandDataset(spec.path, complete=complete)


@dataclass(frozen=True)
class LabelSet:
    """Joint labels of a data set, without images: ``xyz`` ``(N, K, 3)`` mm in our camera frame."""

    dataset: str
    joint_map: JointMap
    xyz: np.ndarray
    camera: Camera
    source: str
    names: list[str] | None = None

    def __len__(self) -> int:
        return len(self.xyz)

    def uvd(self) -> np.ndarray:
        """The labels as pixel column, row and depth ``(N, K, 3)``."""
        return self.camera.xyz_to_uvd(self.xyz)


def open_labels(spec: str | DataSpec) -> LabelSet:
    """The labels a spec names; label files need no images (``icvl:FILE``, ``nyu:FILE``, ...)."""
    from handsearch.data.datasets.icvl import _label_files

    spec = parse_spec(spec)
    text = str(spec)
    path = spec.path
    if spec.kind == "synthetic":
        raise ValueError(f"{text}: synthetic data has no label file; give a real data set")
    if spec.kind == "shards":
        from handsearch.data.shards import ShardDataset

        ds = ShardDataset(path)
        xyz = np.stack([f.joints for f in ds]).astype(np.float64)
        return LabelSet("shards", BIGHAND_JOINTS, xyz, ds.camera, text)
    if spec.kind == "icvl":
        cam = IcvlDataset.camera
        names: list[str] = []
        blocks = []
        for label_file in _label_files(path, spec.option):
            file_names, uvd = read_icvl_labels(label_file)
            names += file_names or []
            blocks.append(uvd)
        uvd = np.concatenate(blocks)
        return LabelSet("icvl", ICVL_JOINTS, cam.uvd_to_xyz(uvd), cam, text, names or None)
    if spec.kind == "nyu":
        cam = NyuDataset.camera
        if path.is_file() and path.suffix != ".mat":
            return LabelSet(
                "nyu", NYU_EVAL_JOINTS, cam.uvd_to_xyz(read_nyu_labels(path)), cam, text
            )
        from handsearch.data.datasets.nyu import _find_mat

        mat = _find_mat(path, spec.option or "test")
        return LabelSet("nyu", NYU_JOINTS, load_joint_data(mat), cam, text)
    if spec.kind == "msra":
        cam = MsraDataset.camera
        if path.is_file():
            return LabelSet("msra", MSRA_JOINTS, read_msra_joints(path), cam, text)
        from handsearch.data.datasets.msra import _gesture_dirs

        xyz = np.concatenate(
            [read_msra_joints(g / "joint.txt") for g in _gesture_dirs(path, spec.option)]
        )
        return LabelSet("msra", MSRA_JOINTS, xyz, cam, text)
    from handsearch.data.datasets.bighand import _annotation_file

    names, xyz = read_bighand_annotations(_annotation_file(path))
    return LabelSet("bighand", BIGHAND_JOINTS, xyz, BigHandDataset.camera, text, names)
