"""Where the crop goes: one protocol for every way of choosing a frame's hand centre.

``center=`` (``--center`` on the command line) takes:

=============  ===========================================================================
``depth``      the depth-only estimate (:func:`handsearch.camera.estimate_hand_center`),
               what every shipped regressor was trained on; the default
``refined``    the shipped refiner (:mod:`handsearch.localize.refiner`) from the depth
               estimate, walked again from other starts where it did not settle
               (:mod:`handsearch.localize.restarts`); ``refined:FILE.pt`` another
               refiner's model file
``gt``         the reference point of the labels (centroid of joints 0-5), for
               ablations; refused on a frame without labels
``FILE``       a centre file: one line per frame of the data, ``u v d`` (pixels, mm) in
               the frames' camera, line *i* = frame *i*; the form of the community's
               published centre files
=============  ===========================================================================

:func:`resolve_center` turns the name into a :class:`CenterSource`, whose
``centers(frames, indices)`` gives the ``(B, 3)`` mm centres of a batch; ``indices``
are the frames' positions in the data (a centre file needs them; the others ignore
them). ``refined`` and file centres are checked for a hand-sized blob of depth
(:func:`~handsearch.localize.blob.check_hand_near`), and a frame without one is
refused by name.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from handsearch.camera import estimate_hand_center
from handsearch.data.frame import Frame
from handsearch.data.shards import atomic_write_bytes
from handsearch.localize.blob import NoHandError, check_hand_near, has_hand_near
from handsearch.localize.reference import frame_label, reference_point
from handsearch.localize.refiner import CenterRefiner, load_localizer
from handsearch.localize.restarts import Restarts, restarted
from handsearch.names import DEFAULT_CENTER

__all__ = [
    "CENTER_CHOICES",
    "CENTER_HELP",
    "DEFAULT_CENTER",
    "CenterFileError",
    "CenterSource",
    "DepthCenters",
    "FileCenters",
    "RefinedCenters",
    "TruthCenters",
    "center_name",
    "read_center_file",
    "resolve_center",
    "write_center_file",
]

CENTER_CHOICES = ("depth", "refined", "gt")
CENTER_HELP = (
    "hand centre of each crop: depth (depth-only estimate), refined (the shipped "
    "refiner; refined:FILE.pt another), gt (labels' centroid of wrist and MCPs), or a "
    "centre FILE (one 'u v d' line per frame of the data)"
)


class CenterFileError(ValueError):
    """A centre file that cannot be used: unreadable, wrong line count, non-finite values."""


@runtime_checkable
class CenterSource(Protocol):
    """Gives the hand centre of each frame of a batch."""

    name: str

    def centers(self, frames: Sequence[Frame], indices: Sequence[int] | None) -> np.ndarray:
        """Centres ``(B, 3)`` mm (camera frame) of ``frames``, at ``indices`` of the data."""
        ...


def _indices(frames: Sequence[Frame], indices: Sequence[int] | None) -> list[int | None]:
    if indices is None:
        return [None] * len(frames)
    indices = [int(i) for i in indices]
    if len(indices) != len(frames):
        raise ValueError(f"{len(frames)} frames but {len(indices)} frame indices")
    return indices


class DepthCenters:
    """The depth-only estimate: the centre of mass of the nearest surface (today's crop)."""

    name = "depth"

    def __init__(self, cube_mm: float = 250.0) -> None:
        self.cube_mm = float(cube_mm)

    def centers(self, frames: Sequence[Frame], indices: Sequence[int] | None) -> np.ndarray:
        out = []
        for frame, index in zip(frames, _indices(frames, indices)):
            try:
                out.append(estimate_hand_center(frame.depth, frame.camera, cube_mm=self.cube_mm))
            except ValueError as exc:
                raise NoHandError(f"{frame_label(frame, index)}: {exc}") from None
        return np.stack(out) if out else np.zeros((0, 3))


class RefinedCenters:
    """The learned refiner's centres, from the depth-only estimate; each checked for a hand.

    With ``restarts`` (the default) a frame where the refiner has not settled is walked
    again from other starts, the next depth layers and deeper along the ray
    (:mod:`handsearch.localize.restarts`; counted in ``restarts.walked`` and, where
    that changed the centre, ``restarts.moved``). Where the refined centre has no
    hand-sized blob of depth (the refiner went astray, onto a background surface say)
    the depth-only start is kept if it has one, and counted in ``fallbacks``; a frame
    with a hand at neither is refused (:class:`NoHandError`, naming the frame).
    """

    def __init__(
        self, refiner: CenterRefiner | str | os.PathLike[str] | None = None, *,
        restarts: bool = True,
    ) -> None:  # fmt: skip
        if isinstance(refiner, CenterRefiner):
            self.refiner, self.name = refiner, "refined"
        else:
            self.refiner = load_localizer(refiner)
            self.name = "refined" if refiner is None else f"refined:{refiner}"
        self._depth = DepthCenters()
        self.fallbacks = 0
        self.use_restarts = bool(restarts)
        self.restarts = Restarts()

    def centers(self, frames: Sequence[Frame], indices: Sequence[int] | None) -> np.ndarray:
        start = self._depth.centers(frames, indices)
        if not len(start):
            return start
        out = self.refiner.refine(frames, start=start)
        if self.use_restarts:
            out, report = restarted(self.refiner, [f.depth for f in frames],
                                    [f.camera for f in frames], start, out)  # fmt: skip
            self.restarts.walked += report.walked
            self.restarts.moved += report.moved
        for k, (frame, index) in enumerate(zip(frames, _indices(frames, indices))):
            if has_hand_near(frame.depth, frame.camera, out[k]):
                continue
            # the refiner left the hand (onto a background, say): keep the depth start
            check_hand_near(frame.depth, frame.camera, start[k], frame_label(frame, index))
            out[k] = start[k]
            self.fallbacks += 1
        return out


class TruthCenters:
    """The reference point of each frame's labels (for ablations); unlabelled frames refused."""

    name = "gt"

    def centers(self, frames: Sequence[Frame], indices: Sequence[int] | None) -> np.ndarray:
        out = []
        for frame, index in zip(frames, _indices(frames, indices)):
            if frame.joints is None:
                raise ValueError(
                    f"{frame_label(frame, index)}: no joint labels; --center gt "
                    "needs labelled frames (use depth or refined)"
                )
            out.append(reference_point(frame.joints))
        return np.stack(out) if out else np.zeros((0, 3))


def read_center_file(path: str | os.PathLike[str]) -> np.ndarray:
    """The ``(N, 3)`` ``u v d`` rows of a centre file; each bad line refused by its number.

    One centre per line, three numbers separated by white space; blank lines and lines
    starting with ``#`` are not allowed between centres (line *i* is frame *i*), only
    trailing blank lines are ignored. ``d`` must be a positive depth in mm.
    """
    path = Path(path)
    if path.is_dir():
        raise CenterFileError(f"{path}: is a directory, expected a centre file")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise CenterFileError(f"{path}: not a text centre file (u v d per line)") from None
    lines = text.rstrip("\n\r\t ").splitlines() if text.strip() else []
    if not lines:
        raise CenterFileError(f"{path}: empty centre file (expected one 'u v d' line per frame)")
    rows = np.empty((len(lines), 3))
    for number, line in enumerate(lines, start=1):
        fields = line.split()
        if len(fields) != 3:
            raise CenterFileError(
                f"{path}:{number}: expected 3 numbers 'u v d', got "
                f"{len(fields)} field(s) {line.strip()[:60]!r}"
            )
        try:
            values = [float(f) for f in fields]
        except ValueError:
            raise CenterFileError(f"{path}:{number}: not numbers: {line.strip()[:60]!r}") from None
        if not all(math.isfinite(v) for v in values):
            raise CenterFileError(f"{path}:{number}: non-finite centre {line.strip()[:60]!r}")
        if values[2] <= 0:
            raise CenterFileError(f"{path}:{number}: depth d must be > 0 mm, got {values[2]:g}")
        rows[number - 1] = values
    return rows


def write_center_file(path: str | os.PathLike[str], uvd: np.ndarray) -> None:
    """Write centres ``(N, 3)`` ``u v d`` one per line (the form :func:`read_center_file` reads)."""
    uvd = np.asarray(uvd, dtype=np.float64)
    if uvd.ndim != 2 or uvd.shape[1] != 3 or not np.all(np.isfinite(uvd)):
        raise ValueError(f"centres must be finite (N, 3) u v d rows, got shape {uvd.shape}")
    text = "".join(f"{u:.4f} {v:.4f} {d:.4f}\n" for u, v, d in uvd)
    atomic_write_bytes(path, text.encode())


class FileCenters:
    """Centres read from a file of ``u v d`` lines, line *i* the centre of frame *i* of the data.

    ``count``, when given, is the number of frames of the data: a file with another
    number of lines is refused. The centres are back-projected with each frame's camera
    and checked for a hand.
    """

    def __init__(self, path: str | os.PathLike[str], count: int | None = None) -> None:
        self.path = Path(path)
        self.name = str(path)
        self.uvd = read_center_file(self.path)
        if count is not None and len(self.uvd) != count:
            raise CenterFileError(
                f"{self.path}: {len(self.uvd)} centres, but the data has "
                f"{count} frames (one line per frame)"
            )

    def centers(self, frames: Sequence[Frame], indices: Sequence[int] | None) -> np.ndarray:
        if indices is None:
            raise ValueError(
                f"centre file {self.path}: the frames' indices in the data are "
                "needed to pick their lines"
            )
        out = []
        for frame, index in zip(frames, _indices(frames, indices)):
            if not 0 <= index < len(self.uvd):
                raise CenterFileError(
                    f"{self.path}: no line for frame {index}: the file has {len(self.uvd)} centres"
                )
            center = frame.camera.uvd_to_xyz(self.uvd[index])
            where = f"{frame_label(frame, index)} (centre at {self.path}:{index + 1})"
            check_hand_near(frame.depth, frame.camera, center, where)
            out.append(center)
        return np.stack(out) if out else np.zeros((0, 3))


def resolve_center(
    center: str | os.PathLike[str] | CenterSource | None,
    *,
    count: int | Callable[[], int] | None = None,
) -> CenterSource:
    """The :class:`CenterSource` a ``center=`` argument names (None: :data:`DEFAULT_CENTER`).

    ``count`` is the number of frames of the data (or a function giving it, called only
    for a centre file), to refuse a centre file of another length. A name that is
    neither a choice nor an existing file is refused, saying both.
    """
    if center is None:
        center = DEFAULT_CENTER
    if isinstance(center, CenterSource) and not isinstance(center, (str, os.PathLike)):
        return center
    if not isinstance(center, (str, os.PathLike)):
        raise TypeError(
            f"center must be depth, refined, gt or a centre file path, got "
            f"{center!r} ({type(center).__name__})"
        )
    text = os.fspath(center)
    if text == "depth":
        return DepthCenters()
    if text == "gt":
        return TruthCenters()
    if text == "refined":
        return RefinedCenters()
    if text.startswith("refined:"):
        return RefinedCenters(text.removeprefix("refined:"))
    if Path(text).is_file():
        return FileCenters(text, count() if callable(count) else count)
    raise ValueError(
        f"unknown center {text!r}: expected depth, refined, refined:FILE.pt, gt "
        f"or a centre file (no file {text!r})"
    )


def center_name(center: str | os.PathLike[str] | CenterSource | None) -> str:
    """What a run's configuration records for a ``center=`` argument."""
    if center is None:
        return DEFAULT_CENTER
    if isinstance(center, (str, os.PathLike)):
        return os.fspath(center)
    return str(getattr(center, "name", type(center).__name__))
