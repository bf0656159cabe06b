"""``--data SPEC``: one string names any source of frames or labels, and this opens it.

=========================  ==========================================================
spec                       frames
=========================  ==========================================================
``synthetic:VIEW:SPLIT``   a built-in synthetic set (:mod:`handsearch.data.builtin`):
                           VIEW ``third``, ``ego`` or ``full``; SPLIT ``test`` (seed 7,
                           1,000 frames, cached) or ``train`` (seed 1, 1,000,000 frames);
                           realistic (forearm, shape, sensors, background) unless
                           ``:plain`` follows (the segmented hand of wave 1)
``shards:DIR``             a handsearch shard directory (a bare DIR means the same)
``icvl:DIR[:test|train]``  ICVL label files and ``Depth/`` PNGs (or one label file)
``nyu:DIR[:test|train]``   NYU ``joint_data.mat`` and RGB-packed depth PNGs, kinect 1
``msra:DIR[:subject]``     MSRA 2015, all subjects or one (``P3`` or ``3``)
``bighand:DIR``            BigHand2.2M / HANDS2017 annotations and ``images/``
=========================  ==========================================================

:func:`open_source` gives a lazy sequence of `Frame` (``len``, indexing, iteration,
``camera``, ``info``); :func:`load_frames` the first frames a command works on (a
count honoured or refused, never cut); :func:`open_labels` gives just the labels,
which needs no images (``icvl:FILE``, ``nyu:FILE`` also take the published label
files).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from handsearch.camera import Camera
from handsearch.data.builtin import (
    SPLITS,
    FirstFrames,
    cached_test_frames,
    set_name,
    synthetic_set,
)
from handsearch.data.counts import FrameCountError, frame_count
from handsearch.data.datasets import (
    BIGHAND_JOINTS,
    ICVL_JOINTS,
    MSRA_JOINTS,
    NYU_EVAL_JOINTS,
    NYU_JOINTS,
    BigHandDataset,
    IcvlDataset,
    MsraDataset,
    NyuDataset,
    load_joint_data,
    read_bighand_annotations,
    read_icvl_labels,
    read_msra_joints,
    read_nyu_labels,
)
from handsearch.data.datasets.bighand import _annotation_file
from handsearch.data.datasets.icvl import _label_files
from handsearch.data.datasets.msra import _gesture_dirs
from handsearch.data.datasets.nyu import _find_mat
from handsearch.data.frame import Frame
from handsearch.data.shards import ShardDataset
from handsearch.hand.joint_map import JointMap
from handsearch.names import RECIPES, SPEC_HELP, VIEWS

__all__ = [
    "SPEC_HELP",
    "SPEC_KINDS",
    "DataSpec",
    "FrameCountError",
    "LabelSet",
    "frame_count",
    "load_frames",
    "open_labels",
    "open_source",
    "parse_spec",
]

SPEC_KINDS = ("synthetic", "shards", "icvl", "nyu", "msra", "bighand")
_SUBJECT = re.compile(r"^[Pp]?\d+$")


@dataclass(frozen=True)
class DataSpec:
    """A parsed spec: ``kind``, ``path`` (None for synthetic), ``option`` (split, subject).

    A synthetic spec has its view in ``option``, its split in ``split`` and its recipe
    in ``recipe`` (``realistic`` or ``plain``).
    """

    kind: str
    path: Path | None = None
    option: str | None = None
    split: str | None = None
    recipe: str = "realistic"

    def __str__(self) -> str:
        if self.kind == "synthetic":
            return set_name(str(self.option), str(self.split), self.recipe)
        parts = [self.kind]
        if self.path is not None:
            parts.append(str(self.path))
        if self.option is not None:
            parts.append(self.option)
        if self.split is not None:
            parts.append(self.split)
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
        view, _, split = rest.partition(":")
        split, _, recipe = split.partition(":")
        if view not in VIEWS:
            views = ", ".join(VIEWS)
            raise ValueError(f"data spec {text!r}: unknown view {view!r}; expected "
                             f"synthetic:VIEW:SPLIT with VIEW one of {views}")  # fmt: skip
        if split not in SPLITS:
            raise ValueError(f"data spec {text!r}: say which built-in set, "
                             f"synthetic:{view}:test (seed 7, 1,000 frames) or "
                             f"synthetic:{view}:train (seed 1, for training)")  # fmt: skip
        if recipe and recipe not in RECIPES[1:]:
            raise ValueError(f"data spec {text!r}: unknown recipe {recipe!r}; expected "
                             f"synthetic:{view}:{split} (realistic), "
                             f"synthetic:{view}:{split}:plain (the segmented hand) or "
                             f"synthetic:{view}:{split}:free-arm (realistic, the forearm "
                             f"unlimited)")  # fmt: skip
        return DataSpec("synthetic", None, view, split, recipe or "realistic")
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


def open_source(spec: str | DataSpec, *, complete: bool = True) -> Sequence[Frame]:
    """The frames a spec names, read lazily (a synthetic set is rendered frame by frame).

    Real data sets complete the joints they do not label with a fit of the kinematic
    model unless ``complete`` is False.
    """
    spec = parse_spec(spec)
    if spec.kind == "synthetic":
        return synthetic_set(spec.option, spec.split, spec.recipe)
    if spec.kind == "shards":
        return ShardDataset(spec.path)
    if spec.kind == "icvl":
        return IcvlDataset(spec.path, spec.option, complete=complete)
    if spec.kind == "nyu":
        return NyuDataset(spec.path, spec.option or "test", complete=complete)
    if spec.kind == "msra":
        return MsraDataset(spec.path, spec.option, complete=complete)
    return BigHandDataset(spec.path, complete=complete)


def load_frames(
    spec: str | DataSpec, frames: int | None = None, *, default: int | None = None,
    flag: str = "--frames", complete: bool = True,
) -> Sequence[Frame]:  # fmt: skip
    """The first frames of a data spec that a command works on (see :func:`frame_count`).

    The built-in test sets come from their cache (rendered once); everything else is
    read lazily. The result has exactly the frames counted, in order.
    """
    spec = parse_spec(spec)
    source = open_source(spec, complete=complete)
    count = frame_count(frames, len(source), default=default, flag=flag, data=str(spec))
    if spec.kind == "synthetic" and spec.split == "test":
        return cached_test_frames(spec.option, count, spec.recipe)
    return FirstFrames(source, count, str(spec))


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
    spec = parse_spec(spec)
    text = str(spec)
    path = spec.path
    if spec.kind == "synthetic":
        raise ValueError(f"{text}: synthetic data has no label file; give a real data set")
    if spec.kind == "shards":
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
        mat = _find_mat(path, spec.option or "test")
        return LabelSet("nyu", NYU_JOINTS, load_joint_data(mat), cam, text)
    if spec.kind == "msra":
        cam = MsraDataset.camera
        if path.is_file():
            return LabelSet("msra", MSRA_JOINTS, read_msra_joints(path), cam, text)
        xyz = np.concatenate(
            [read_msra_joints(g / "joint.txt") for g in _gesture_dirs(path, spec.option)]
        )
        return LabelSet("msra", MSRA_JOINTS, xyz, cam, text)
    names, xyz = read_bighand_annotations(_annotation_file(path))
    return LabelSet("bighand", BIGHAND_JOINTS, xyz, BigHandDataset.camera, text, names)
