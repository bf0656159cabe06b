"""What the real data set readers share: errors, image and label files, lazy frames.

Each public benchmark labels its own set of joints in its own coordinate convention.
A :class:`~handsearch.hand.joint_map.JointMap` says which of our 21 joints (BigHand
order, ``docs/design.md``) each dataset joint is, or that it has none (ICVL's palm
centre, NYU's wrist and palm points); readers convert coordinates to the OpenCV
camera frame in mm and give :class:`~handsearch.data.frame.Frame` objects with our
21 joints. Joints a data set does not label are completed from a least-squares fit
of the kinematic model (:mod:`handsearch.hand.fitting`); ``frame.meta["labelled"]``
says which joints are real labels and ``frame.meta["labels"]`` holds the dataset's
own joints. Part labels and visibility are estimated from the labelled skeleton
(each hand pixel takes the part of the nearest sphere of the sphere model), so a
real frame can be stored in a shard and summarised like a synthetic one.
"""

from __future__ import annotations

import io
import os
from abc import abstractmethod
from collections.abc import Iterator, Sequence
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from handsearch.camera import Camera
from handsearch.data.frame import Frame
from handsearch.data.shards import atomic_write_bytes
from handsearch.hand.fitting import calibrate_skeleton, fit_labels
from handsearch.hand.joint_map import JointMap
from handsearch.hand.shape import HandShape
from handsearch.hand.spheres import build_spheres
from handsearch.render.visibility import visibility_from_parts

__all__ = [
    "INVALID_DEPTH_MM",
    "DatasetError",
    "DepthDataset",
    "JointMap",
    "label_parts",
    "parse_label_lines",
    "read_depth_png16",
    "read_depth_png_rgb",
    "write_depth_png16",
    "write_depth_png_rgb",
]

#: Depth values at or above this are "no measurement" codes of the sensors' exports
#: (32001 in ICVL, NYU and MSRA); readers turn them into 0, "no measurement".
INVALID_DEPTH_MM = 32001


class DatasetError(ValueError):
    """A data set file or directory is missing, malformed, or not the data set it claims to be."""


# --- label text files -------------------------------------------------------------------
def parse_label_lines(
    path: str | os.PathLike[str],
    joints: int,
    *,
    names: bool | None = None,
    values_per_joint: int = 3,
    skip_first: bool = False,
    what: str = "u v d",
) -> tuple[list[str] | None, np.ndarray]:
    """Read a label file: one frame per line, optionally an image name, then ``joints`` triples.

    ``names=None`` detects whether lines start with an image name. Returns the names
    (or None) and an ``(N, joints, 3)`` float64 array. A line with the wrong number
    of values or a value that is not a number is an error naming the file and line.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: label file not found")
    try:
        text = path.read_text()
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: not a text label file ({exc})") from exc
    lines = text.splitlines()
    start = 1 if skip_first else 0
    while len(lines) > start and not lines[-1].strip():
        lines.pop()
    expected = joints * values_per_joint
    frame_names: list[str] = []
    values = np.empty((max(len(lines) - start, 0), expected))
    for n, line in enumerate(lines[start:]):
        lineno = n + start + 1
        tokens = line.split()
        if names is None:
            names = bool(tokens) and not _is_number(tokens[0])
        if names:
            if not tokens:
                raise DatasetError(f"{path} line {lineno}: empty line, expected an image name")
            frame_names.append(tokens[0])
            tokens = tokens[1:]
        if len(tokens) != expected:
            lead = "an image name and " if names else ""
            raise DatasetError(
                f"{path} line {lineno}: {len(tokens)} values, expected {lead}{expected} "
                f"({joints} joints × {what})"
            )
        try:
            values[n] = [float(t) for t in tokens]
        except ValueError:
            bad = next(t for t in tokens if not _is_number(t))
            raise DatasetError(f"{path} line {lineno}: {bad!r} is not a number") from None
    if not np.all(np.isfinite(values)):
        row = int(np.flatnonzero(~np.isfinite(values).all(axis=1))[0])
        raise DatasetError(f"{path} line {row + start + 1}: NaN or inf in the labels")
    return (frame_names if names else None), values.reshape(-1, joints, values_per_joint)


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def check_images_match_labels(
    label_file: Path, image_root: Path, names: Sequence[str], *, pattern: str = "*.png"
) -> list[Path]:
    """The image paths named by label lines, after checking that labels and images agree.

    A label naming a missing image ("more labels than images") or an image in the
    labelled folders that no label names ("fewer labels than images") is an error
    giving the count and the first case.
    """
    paths = [image_root / name for name in names]
    folders: dict[Path, set[str]] = {}
    for p in paths:
        folders.setdefault(p.parent, set()).add(p.name)
    for folder, wanted in folders.items():
        present = {p.name for p in folder.glob(pattern)} if folder.is_dir() else set()
        missing = wanted - present
        if missing:
            first = next(i for i, p in enumerate(paths) if p.parent == folder and p.name in missing)
            raise DatasetError(
                f"{label_file}: more labels than images: {len(missing)} label line(s) name "
                f"images that do not exist, first line {first + 1}: {paths[first]}"
            )
        extra = sorted(present - wanted)
        if extra:
            raise DatasetError(
                f"{label_file}: fewer labels than images: {len(extra)} image(s) in {folder} "
                f"have no label line, first {folder / extra[0]}"
            )
    return paths


# --- depth images -----------------------------------------------------------------------
def _open_png(path: Path) -> Any:
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise DatasetError(f"{path}: image file not found")
    try:
        image = Image.open(path)
    except UnidentifiedImageError:
        raise DatasetError(f"{path}: not a PNG image (unrecognised file contents)") from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot open the image ({exc})") from exc
    if image.format != "PNG":
        raise DatasetError(f"{path}: not a PNG image (it is {image.format})")
    try:
        image.load()
    except (OSError, SyntaxError, ValueError) as exc:
        raise DatasetError(f"{path}: truncated or corrupt PNG ({exc})") from exc
    return image


def _check_size(path: Path, array: np.ndarray, camera: Camera | None, dataset: str) -> None:
    if camera is not None and array.shape != camera.shape:
        raise DatasetError(
            f"{path}: image is {array.shape[1]}x{array.shape[0]}, the {dataset} camera "
            f"expects {camera.width}x{camera.height}"
        )


def _clean_depth(depth: np.ndarray) -> np.ndarray:
    depth = depth.astype(np.float32)
    depth[(depth >= INVALID_DEPTH_MM) | ~np.isfinite(depth) | (depth < 0)] = 0.0
    return depth


def read_depth_png16(
    path: str | os.PathLike[str], camera: Camera | None = None, dataset: str = "data set"
) -> np.ndarray:
    """A 16-bit single-channel depth PNG (mm) as ``(H, W)`` float32; no-measurement codes -> 0."""
    path = Path(path)
    image = _open_png(path)
    if image.mode not in ("I;16", "I;16B", "I;16L", "I"):
        bits = "8-bit" if image.mode in ("L", "P", "1", "LA", "RGB", "RGBA") else "non-16-bit"
        raise DatasetError(
            f"{path}: {bits} image (mode {image.mode}), expected a 16-bit single-channel "
            f"depth PNG in mm"
        )
    depth = np.asarray(image)
    if image.mode == "I" and depth.size and (depth.min() < 0 or depth.max() > 65535):
        raise DatasetError(f"{path}: values outside 0..65535, expected 16-bit depth in mm")
    _check_size(path, depth, camera, dataset)
    return _clean_depth(depth)


def read_depth_png_rgb(
    path: str | os.PathLike[str], camera: Camera | None = None, dataset: str = "NYU"
) -> np.ndarray:
    """An NYU-style depth PNG: 8-bit RGB with depth = G·256 + B in mm, as ``(H, W)`` float32."""
    path = Path(path)
    image = _open_png(path)
    if image.mode != "RGB":
        raise DatasetError(
            f"{path}: mode {image.mode} image, expected an 8-bit RGB PNG with the depth in "
            f"its green (high byte) and blue (low byte) channels"
        )
    rgb = np.asarray(image).astype(np.int32)
    _check_size(path, rgb[..., 0], camera, dataset)
    return _clean_depth(rgb[..., 1] * 256 + rgb[..., 2])


def _depth_to_uint16(depth: np.ndarray, path: Path) -> np.ndarray:
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"{path}: depth must be a 2-D image, got shape {depth.shape}")
    rounded = np.round(np.nan_to_num(depth, nan=0.0))
    if rounded.size and (rounded.min() < 0 or rounded.max() > 65535):
        raise ValueError(f"{path}: depth must be 0..65535 mm to be stored in 16 bits")
    return rounded.astype(np.uint16)


def _png_bytes(array: np.ndarray) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return buffer.getvalue()


def write_depth_png16(path: str | os.PathLike[str], depth: np.ndarray) -> None:
    """Write depth (mm, rounded to integers) as a 16-bit grayscale PNG, atomically."""
    path = Path(path)
    atomic_write_bytes(path, _png_bytes(_depth_to_uint16(depth, path)))


def write_depth_png_rgb(path: str | os.PathLike[str], depth: np.ndarray) -> None:
    """Write depth (mm) as NYU does: an RGB PNG with G = depth // 256, B = depth % 256, R = 0."""
    path = Path(path)
    d = _depth_to_uint16(depth, path)
    rgb = np.zeros((*d.shape, 3), dtype=np.uint8)
    rgb[..., 1] = d >> 8
    rgb[..., 2] = d & 0xFF
    atomic_write_bytes(path, _png_bytes(rgb))


# --- part labels from a skeleton --------------------------------------------------------
def label_parts(
    depth: np.ndarray,
    camera: Camera,
    joints: np.ndarray,
    shape: HandShape | None = None,
    *,
    margin_mm: float = 12.0,
) -> np.ndarray:
    """Part labels ``(H, W)`` int8 of a real depth image from its labelled skeleton.

    Each measured pixel whose 3D point lies within ``margin_mm`` of the surface of a
    sphere of the sphere model (built from ``joints``) takes that sphere's part; all
    other pixels are -1. This is an estimate: the data sets label joints, not parts.
    """
    depth = np.asarray(depth, dtype=np.float64)
    parts = np.full(depth.shape, -1, dtype=np.int8)
    spheres = build_spheres(joints, shape)
    centers, radii, labels = spheres.centers[0], spheres.radii[0], spheres.labels
    if np.any(centers[:, 2] <= 0):
        return parts
    uvd = camera.xyz_to_uvd(centers)
    reach = camera.fx * (radii + margin_mm) / np.maximum(centers[:, 2] - radii - margin_mm, 1.0)
    u0 = max(int(np.floor((uvd[:, 0] - reach).min())), 0)
    u1 = min(int(np.ceil((uvd[:, 0] + reach).max())) + 1, camera.width)
    v0 = max(int(np.floor((uvd[:, 1] - reach).min())), 0)
    v1 = min(int(np.ceil((uvd[:, 1] + reach).max())) + 1, camera.height)
    if u0 >= u1 or v0 >= v1:
        return parts
    window = depth[v0:v1, u0:u1]
    rows, cols = np.nonzero(window > 0)
    if rows.size == 0:
        return parts
    points = camera.uvd_to_xyz(np.stack([cols + u0, rows + v0, window[rows, cols]], axis=-1))
    best = np.full(points.shape[0], np.inf)
    label = np.full(points.shape[0], -1, dtype=np.int8)
    for s in range(centers.shape[0]):  # 72 spheres; vectorised over pixels
        dist = np.linalg.norm(points - centers[s], axis=1) - radii[s]
        closer = dist < best
        best[closer] = dist[closer]
        label[closer] = labels[s]
    keep = best <= margin_mm
    parts[rows[keep] + v0, cols[keep] + u0] = label[keep]
    return parts


# --- the lazy frame sequence ------------------------------------------------------------
class DepthDataset(Sequence[Frame]):
    """A labelled real depth data set, read lazily: ``len``, indexing and iteration give `Frame`s.

    Subclasses set ``name``, ``camera`` and ``joint_map``, load the labels (``(N, K, 3)``
    xyz mm in our camera frame) and image paths in ``__init__``, and implement
    :meth:`read_depth`. Images are read only when a frame is asked for.
    """

    name: str = "dataset"
    camera: Camera
    joint_map: JointMap

    def __init__(
        self,
        labels: np.ndarray,
        images: Sequence[Path],
        *,
        source: str,
        complete: bool = True,
    ) -> None:
        labels = np.asarray(labels, dtype=np.float64)
        if labels.ndim != 3 or labels.shape[1:] != (self.joint_map.size, 3):
            raise DatasetError(
                f"{source}: labels have shape {labels.shape}, "
                f"expected (N, {self.joint_map.size}, 3)"
            )
        if len(images) != len(labels):
            raise DatasetError(f"{source}: {len(labels)} labels but {len(images)} images")
        self.labels = labels
        self.images = [Path(p) for p in images]
        self.source = source
        self.complete = complete

    @abstractmethod
    def read_depth(self, index: int) -> np.ndarray:
        """The depth image ``(H, W)`` float32 mm of frame ``index`` (each format its own)."""

    @property
    def info(self) -> dict[str, Any]:
        """What the data set is, for ``dataset.json`` and ``data info``."""
        return {
            "dataset": self.name,
            "source": self.source,
            "joints": list(self.joint_map.names),
            "labelled_joints": [int(j) for j in np.flatnonzero(self.joint_map.labelled)],
            "completed_by_fit": bool(self.complete and not self.joint_map.labelled.all()),
        }

    def labels_uvd(self) -> np.ndarray:
        """The labels ``(N, K, 3)`` as pixel column, row and depth (the community's uvd)."""
        return self.camera.xyz_to_uvd(self.labels)

    @cached_property
    def skeleton(self) -> HandShape:
        """The data set's own hand skeleton, calibrated from its labels (``hand.fitting``)."""
        step = max(1, len(self.labels) // 2000)
        return calibrate_skeleton(self.labels[::step], self.joint_map)

    def __len__(self) -> int:
        return len(self.labels)

    def __getitem__(self, index: int) -> Frame:  # type: ignore[override]
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"frame index {index} out of range for {n} frames in {self.source}")
        index %= n
        depth = self.read_depth(index)
        return self.make_frame(index, depth)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def make_frame(self, index: int, depth: np.ndarray) -> Frame:
        """The frame of ``index`` from its depth: 21 joints, estimated parts and visibility."""
        labels = self.labels[index]
        joints = self.joint_map.to_ours(labels)
        params = None
        shape = self.skeleton
        if self.complete and np.isnan(joints).any():
            fit = fit_labels(labels[None], self.joint_map, skeleton=shape)
            joints = np.where(np.isnan(joints), fit.joints[0], joints)
            # A mirrored data set's fit describes the mirror image: no params for this hand.
            params = None if self.joint_map.mirrored else fit.params[0]
            shape = shape.scaled(float(fit.scale[0]))
        elif np.isnan(joints).any():
            # Not completed: put unlabelled joints at the labelled joints' centroid.
            joints = np.where(np.isnan(joints), np.nanmean(joints, axis=0), joints)
        parts = label_parts(depth, self.camera, joints, shape)
        visible = visibility_from_parts(parts, depth, self.camera, self.skeleton)
        image = self.images[index]
        return Frame(
            depth=depth,
            camera=self.camera,
            joints=joints,
            visible=visible,
            parts=parts,
            shape=shape,
            params=params,
            meta={
                "source": str(image),
                "dataset": self.name,
                "index": index,
                "labels": labels.copy(),
                "labelled": self.joint_map.labelled.copy(),
            },
        )
