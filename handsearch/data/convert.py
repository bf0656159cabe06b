"""Convert any frame source (a ``--data`` spec) to a handsearch shard directory, resumably.

Real data sets become shards like synthetic ones: depth in mm, our 21 joints
(unlabelled ones completed by the model fit), estimated part labels and visibility,
the camera. ``dataset.json`` records where the frames came from and which joints are
real labels. The spec, frame count and shard size are kept in ``convert.json``; a
second run with the same ones keeps the shards already written (each is written to
a temporary name and renamed, so a shard on disk is always whole) and writes the
rest, so an interrupted conversion resumes where it stopped.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

from handsearch.data.frame import Frame
from handsearch.data.shards import CONVERT_RECIPE, ShardDataset, write_resumable
from handsearch.data.sources import open_source, parse_spec

__all__ = ["RECIPE_FILE", "convert"]

RECIPE_FILE = CONVERT_RECIPE


def _describe(spec: str) -> str:
    parsed = parse_spec(spec)
    if parsed.path is None:
        return str(parsed)
    return str(type(parsed)(parsed.kind, parsed.path.resolve(), parsed.option))


def convert(
    spec: str,
    out_dir: str | os.PathLike[str],
    *,
    shard_size: int = 250,
    limit: int | None = None,
    progress: Callable[[int], None] | None = None,
    source: Sequence[Frame] | None = None,
) -> ShardDataset:
    """Write the frames of ``spec`` (at most ``limit``) as shards in ``out_dir``; returns them.

    ``progress(k)`` is called after each ``k`` frames written or found. ``source``
    may pass the already opened frames of ``spec``.
    """
    if shard_size < 1:
        raise ValueError(f"shard size must be >= 1, got {shard_size}")
    frames = source if source is not None else open_source(spec)
    total = len(frames) if limit is None else min(limit, len(frames))
    if total < 1:
        raise ValueError(f"{spec}: no frames to convert")
    recipe: dict[str, Any] = {
        "source": _describe(spec),
        "frames": total,
        "shard_size": shard_size,
    }
    info = {"converted_from": recipe["source"], **dict(getattr(frames, "info", {}) or {})}
    camera = frames[0].camera if not hasattr(frames, "camera") else frames.camera
    return write_resumable(
        out_dir, total, lambda start, count: (frames[i] for i in range(start, start + count)),
        recipe=recipe, recipe_file=RECIPE_FILE, camera=camera, info=info,
        shard_size=shard_size, progress=progress,
    )  # fmt: skip
