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

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from handsearch.data.frame import Frame
from handsearch.data.shards import (
    ShardDataset,
    ShardError,
    atomic_write_bytes,
    read_shard,
    write_dataset_index,
    write_shard,
)
from handsearch.data.sources import open_source, parse_spec

__all__ = ["RECIPE_FILE", "convert"]

RECIPE_FILE = "convert.json"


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
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    recipe: dict[str, Any] = {
        "source": _describe(spec),
        "frames": total,
        "shard_size": shard_size,
    }
    recipe_path = out / RECIPE_FILE
    if recipe_path.is_file():
        try:
            previous = json.loads(recipe_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            previous = None
        if previous != recipe:
            raise ShardError(
                f"{out}: holds a conversion with other settings ({RECIPE_FILE}); "
                f"choose another --out or delete the directory"
            )
    else:
        atomic_write_bytes(recipe_path, (json.dumps(recipe, indent=2) + "\n").encode())
    shards: list[tuple[str, int]] = []
    for k, start in enumerate(range(0, total, shard_size)):
        count = min(shard_size, total - start)
        name = f"shard-{k:05d}.npz"
        path = out / name
        if path.is_file():
            try:
                if len(read_shard(path)) == count:
                    shards.append((name, count))
                    if progress:
                        progress(count)
                    continue
            except ShardError:
                pass  # corrupt or partial: write it again
        batch = []
        for i in range(start, start + count):
            batch.append(frames[i])
            if progress:
                progress(1)
        write_shard(path, batch)
        shards.append((name, count))
    info = {"converted_from": recipe["source"], **dict(getattr(frames, "info", {}) or {})}
    camera = frames[0].camera if not hasattr(frames, "camera") else frames.camera
    write_dataset_index(out, shards, camera, info)
    return ShardDataset(out)
