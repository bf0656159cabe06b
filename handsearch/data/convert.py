"""Convert any frame source (a ``--data`` spec) to a handsearch shard directory, resumably.

Real data sets become shards like synthetic ones: depth in mm, our 21 joints
(unlabelled ones completed by the model fit), estimated part labels and visibility,
the camera. ``dataset.json`` records where the frames came from and which joints are
real labels. The spec, frame count and shard size are kept in ``convert.json`` (for a
built-in synthetic set also the digest of its generator settings, so that frames of a
changed generator never join shards of the old one); a
second run with the same ones keeps the shards already written (each is written to
a temporary name and renamed, so a shard on disk is always whole) and writes the
rest, so an interrupted conversion resumes where it stopped.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from functools import lru_cache, partial
from typing import TYPE_CHECKING, Any

from handsearch.data.builtin import SyntheticSource, source_digest
from handsearch.data.frame import Frame
from handsearch.data.shards import CONVERT_RECIPE, ShardDataset, shard_bytes, write_resumable
from handsearch.data.sources import open_source, parse_spec

if TYPE_CHECKING:
    from handsearch.scale import Backend

__all__ = ["RECIPE_FILE", "convert"]

RECIPE_FILE = CONVERT_RECIPE


def _describe(spec: str) -> str:
    parsed = parse_spec(spec)
    if parsed.path is None:
        return str(parsed)
    return str(type(parsed)(parsed.kind, parsed.path.resolve(), parsed.option))


@lru_cache(maxsize=2)
def _opened(spec: str) -> Sequence[Frame]:
    """The frames of ``spec``, opened once per worker process."""
    return open_source(spec)


def converted_shard(spec: str, skip: int, start: int, count: int) -> bytes:
    """The shard bytes of output frames ``start .. start + count - 1`` (one backend task)."""
    frames = _opened(spec)
    first = skip + start
    return shard_bytes([frames[i] for i in range(first, first + count)], f"frames {first}+")


def convert(
    spec: str,
    out_dir: str | os.PathLike[str],
    *,
    shard_size: int = 250,
    limit: int | None = None,
    skip: int = 0,
    progress: Callable[[int], None] | None = None,
    source: Sequence[Frame] | None = None,
    backend: Backend | None = None,
) -> ShardDataset:
    """Write the frames of ``spec`` (at most ``limit``, from frame ``skip`` on) as shards.

    ``skip`` leaves out the source's first frames, so that a second set holds frames
    the first did not (``synthetic:third:train`` frames 72,000 on, say). ``progress(k)``
    is called after each ``k`` frames written or found. ``source`` may pass the
    already opened frames of ``spec``. With a ``backend`` each missing shard is one
    task on its workers, which open ``spec`` themselves (same bytes as without one).
    """
    if shard_size < 1:
        raise ValueError(f"shard size must be >= 1, got {shard_size}")
    if skip < 0:
        raise ValueError(f"skip must be >= 0, got {skip}")
    frames = source if source is not None else open_source(spec)
    available = max(0, len(frames) - skip)
    total = available if limit is None else min(limit, available)
    if total < 1:
        raise ValueError(f"{spec}: no frames to convert"
                         + (f" after the first {skip:,}" if skip else ""))  # fmt: skip
    recipe: dict[str, Any] = {
        "source": _describe(spec),
        "frames": total,
        "shard_size": shard_size,
    }
    if skip:  # absent when 0, so that the recipes of earlier conversions still match
        recipe["skip"] = skip
    if isinstance(frames, SyntheticSource):  # a changed generator must not resume old shards
        recipe["generator"] = source_digest(frames)
    info = {"converted_from": recipe["source"], **dict(getattr(frames, "info", {}) or {})}
    if skip:
        info["first_source_frame"] = skip
    camera = frames[0].camera if not hasattr(frames, "camera") else frames.camera
    return write_resumable(
        out_dir, total,
        lambda start, count: (frames[i] for i in range(skip + start, skip + start + count)),
        recipe=recipe, recipe_file=RECIPE_FILE, camera=camera, info=info,
        shard_size=shard_size, progress=progress, backend=backend,
        make_shard=partial(converted_shard, spec, skip),
    )  # fmt: skip
