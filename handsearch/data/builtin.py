"""The built-in synthetic data sets: one name, one data set, everywhere.

``synthetic:VIEW:SPLIT[:RECIPE]`` names a fixed sequence of synthetic frames (``VIEW``
is ``third``, ``ego`` or ``full``). The recipe is ``realistic`` unless named:
``SyntheticConfig.realistic(VIEW)`` — a forearm of 0-300 mm, per-bone hand shape, a
real-sensor preset per frame and a background plane in 30 % of the frames, because
every real depth frame shows a wrist and an arm. ``plain`` is the segmented hand of
wave 1 (``SyntheticConfig(view=VIEW)``: no arm, one sensor model, as in MSRA or
BigHand), kept by name for the results and models that were measured on it, and
``free-arm`` is the realistic recipe before 2026-12-25, whose forearm could hide the
whole hand (:class:`~handsearch.data.scene.ArmModel` ``max_hidden=1``; the earlier
shipped models' training frames):

========  ======  ===============  ===================================================
split     seed    frames           use
========  ======  ===============  ===================================================
``test``  7       1,000            evaluation: ``run``, ``grid``, ``eval-dist``, envs
``train`` 1       1,000,000        training: ``train``, RL training; never cached
========  ======  ===============  ===================================================

Frame *i* of a split is drawn from ``numpy.random.default_rng([seed, i])`` with the
view's default :class:`~handsearch.data.synthetic.SyntheticConfig`, so the first *k*
frames of a split are the same whatever *k* a command asks for, and the two splits
never share a frame. A command that asks for more frames than a split has is
refused, never cut quietly. The test split is rendered once and cached as shards
(``~/.cache/handsearch``, or ``$HANDSEARCH_CACHE``) in whole blocks of
:data:`CACHE_BLOCK` frames as far as it has been asked for; training frames are
cheaper to render than to store and are generated on the fly.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

from tqdm import tqdm

from handsearch.camera import Camera
from handsearch.data.frame import Frame
from handsearch.data.shards import ShardDataset, ShardError
from handsearch.data.synthetic import (
    VIEWS,
    SyntheticConfig,
    generate_frames,
    synthesis_recipe,
    synthesize,
)
from handsearch.names import RECIPES

__all__ = [
    "CACHE_BLOCK",
    "DEFAULT_TEST",
    "SPLITS",
    "FirstFrames",
    "SyntheticSource",
    "cache_dir",
    "cached_test_frames",
    "recipe_config",
    "set_name",
    "source_digest",
    "synthetic_set",
]

#: The built-in splits: name -> (seed, number of frames).
SPLITS: dict[str, tuple[int, int]] = {"test": (7, 1000), "train": (1, 1_000_000)}
#: The data every evaluating command uses when given no ``--data``.
DEFAULT_TEST = "synthetic:third:test"
#: The cache holds the test split in blocks of this many frames (one shard each).
CACHE_BLOCK = 100


def cache_dir() -> Path:
    """Where cached test frames live: ``$HANDSEARCH_CACHE`` or ``~/.cache/handsearch``."""
    root = os.environ.get("HANDSEARCH_CACHE") or Path.home() / ".cache" / "handsearch"
    return Path(root)


class SyntheticSource(Sequence[Frame]):
    """A synthetic set as a lazy sequence: frame ``i`` is rendered when asked for."""

    def __init__(self, config: SyntheticConfig, frames: int, seed: int, name: str = "") -> None:
        if frames < 1:
            raise ValueError(f"a synthetic source needs >= 1 frames, got {frames}")
        self.config = config
        self.frames = int(frames)
        self.seed = int(seed)
        self.name = name or f"synthetic:{config.view} (seed {seed})"
        self.camera: Camera = config.camera
        self.info = {"generator": "handsearch synthetic", "view": config.view, "seed": self.seed}

    def __len__(self) -> int:
        return self.frames

    def __getitem__(self, index: int) -> Frame:  # type: ignore[override]
        if not -self.frames <= index < self.frames:
            raise IndexError(f"frame index {index} out of range for the {self.frames} frames "
                             f"of {self.name}")  # fmt: skip
        index %= self.frames
        return next(generate_frames(1, self.config, self.seed, start=index))

    def __iter__(self) -> Iterator[Frame]:
        yield from generate_frames(self.frames, self.config, self.seed)


class FirstFrames(Sequence[Frame]):
    """The first ``count`` frames of a sequence, as a sequence of its own."""

    def __init__(self, source: Sequence[Frame], count: int, name: str = "") -> None:
        if not 0 <= count <= len(source):
            raise ValueError(f"{name or 'data'}: {count} frames asked of {len(source)}")
        self.source, self.count, self.name = source, int(count), name
        self.camera = getattr(source, "camera", None)
        self.info = getattr(source, "info", {})

    def __len__(self) -> int:
        return self.count

    def __getitem__(self, index: int) -> Frame:  # type: ignore[override]
        if not -self.count <= index < self.count:
            raise IndexError(f"frame index {index} out of range for {self.count} frames "
                             f"of {self.name or 'the data'}")  # fmt: skip
        return self.source[index % self.count]


def recipe_config(view: str, recipe: str = "realistic") -> SyntheticConfig:
    """The generator settings of a built-in recipe for ``view`` (see the module doc)."""
    if view not in VIEWS:
        raise ValueError(f"unknown synthetic view {view!r}; views: {', '.join(VIEWS)}")
    if recipe not in RECIPES:
        raise ValueError(f"unknown synthetic recipe {recipe!r}; recipes: {', '.join(RECIPES)}")
    if recipe == "plain":
        return SyntheticConfig(view=view)
    config = SyntheticConfig.realistic(view)
    if recipe == "free-arm":  # before the arm's limit (handsearch.data.scene)
        return dataclasses.replace(config, arm=dataclasses.replace(config.arm, max_hidden=1.0))
    return config


def set_name(view: str, split: str, recipe: str = "realistic") -> str:
    """The spec that names a built-in set (the default recipe is not written)."""
    return f"synthetic:{view}:{split}" + ("" if recipe == "realistic" else f":{recipe}")


def synthetic_set(view: str, split: str, recipe: str = "realistic") -> SyntheticSource:
    """The built-in split ``split`` of ``view`` as a lazy, uncached sequence."""
    config = recipe_config(view, recipe)
    if split not in SPLITS:
        raise ValueError(f"unknown synthetic split {split!r}; splits: {', '.join(SPLITS)}")
    seed, frames = SPLITS[split]
    return SyntheticSource(config, frames, seed, set_name(view, split, recipe))


def source_digest(source: SyntheticSource) -> str:
    """A short digest of everything that makes a synthetic source's frames what they are.

    It changes whenever the frames would (generator settings, seed, renderer version):
    the cache directory and the grid's cells are keyed by it.
    """
    settings = synthesis_recipe(source.config, source.seed, CACHE_BLOCK)
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:10]


def _cache_key(source: SyntheticSource, recipe: str) -> str:
    """A name for the cache directory that changes whenever the frames would."""
    return f"{source.config.view}-test-{recipe}-seed{source.seed}-{source_digest(source)}"


def cached_test_frames(view: str, count: int, recipe: str = "realistic") -> Sequence[Frame]:
    """The first ``count`` frames of ``synthetic:VIEW:test[:RECIPE]``, rendered once and cached.

    Identical to ``synthetic_set(view, "test", recipe)[:count]``; a progress bar shows
    the first rendering when standard error is a terminal.
    """
    source = synthetic_set(view, "test", recipe)
    if not 1 <= count <= len(source):
        raise ValueError(f"{source.name} has {len(source)} frames, {count} asked")
    blocks = -(-count // CACHE_BLOCK) * CACHE_BLOCK
    directory = cache_dir() / _cache_key(source, recipe)
    try:
        cached: Sequence[Frame] = ShardDataset(directory)
        if len(cached) >= count:
            return FirstFrames(cached, count, source.name)
    except ShardError:
        pass  # no cache yet, or an unfinished one: synthesize() below completes it
    with tqdm(total=blocks, desc=f"rendering {source.name} (cached for next time)",
              unit="frame", disable=None, leave=False) as bar:  # fmt: skip
        cached = synthesize(directory, blocks, source.config, source.seed,
                            shard_size=CACHE_BLOCK, progress=bar.update)  # fmt: skip
    return FirstFrames(cached, count, source.name)
