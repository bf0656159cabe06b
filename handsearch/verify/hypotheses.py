"""What a verifier learns from: HSO's chains on labelled frames, rendered into their crops.

For each frame, an HSO pipeline (by default the thesis' HS_CO_P, N = 100, M = 150)
keeps its N full-pose chains; each is rendered into the frame's crop (the crop HSO
itself read: the refined centre and the cube sized for the hand), and its mean joint
error against the labels is the target. The golden energy of every chain comes along,
so a verifier can be compared with it on the same hypotheses.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from handsearch.data.frame import Frame
from handsearch.regressors.inputs import CropBatch
from handsearch.search.variants import build
from handsearch.verify.verifier import render_hypotheses

__all__ = ["Hypotheses", "collect_hypotheses"]

#: Frames per HSO call while collecting.
BATCH = 20


@dataclass
class Hypotheses:
    """``observed`` ``(F, S, S)`` float32 crops, ``rendered`` ``(F, N, S, S)`` float16
    renders of each frame's N chains, their mean joint errors ``errors`` ``(F, N)`` mm
    and golden energies ``golden`` ``(F, N)``."""

    observed: np.ndarray
    rendered: np.ndarray
    errors: np.ndarray
    golden: np.ndarray

    def __len__(self) -> int:
        return len(self.observed)

    def subset(self, index: np.ndarray) -> Hypotheses:
        """The hypotheses of the frames ``index``."""
        return Hypotheses(self.observed[index], self.rendered[index], self.errors[index],
                          self.golden[index])  # fmt: skip


def collect_hypotheses(
    frames: Sequence[Frame],
    *,
    variant: str = "HS_CO_P",
    chains: int = 100,
    samples: int = 150,
    seed: int = 0,
    on_frame: Callable[[], None] | None = None,
) -> Hypotheses:
    """The chains of ``variant`` (``chains`` × ``samples``) on labelled ``frames``, seeded.

    Raises ValueError naming the frame if one has no labels. Frames HSO cannot crop
    (no hand in the depth) raise as they do in HSO.
    """
    for i, frame in enumerate(frames):
        if frame.joints is None:
            raise ValueError(f"frame {i} has no joint labels; a verifier trains on labelled "
                             "frames")  # fmt: skip
    pipeline, _ = build(variant, chains=chains, samples=samples)
    center = pipeline.center
    observed, rendered, errors, golden = [], [], [], []
    for start in range(0, len(frames), BATCH):
        part = list(frames[start : start + BATCH])
        indices = list(range(start, start + len(part)))
        estimates = pipeline.estimate(part, rng=seed + start, indices=indices)
        batch = CropBatch.from_frames(part, centers=center.centers(part, indices))
        scales = [e.crop_scale for e in estimates]
        if any(scale != 1.0 for scale in scales):  # the cube HSO sized for the hand
            batch = CropBatch.from_frames(
                part, centers=np.stack([c.center for c in batch.crops]),
                cube_mm=[c.cube_mm * scale for c, scale in zip(batch.crops, scales)],
            )  # fmt: skip
        for i, (frame, est) in enumerate(zip(part, estimates)):
            observed.append(batch.images[i].astype(np.float32))
            rendered.append(render_hypotheses(est.chains, batch.crops[i]).astype(np.float16))
            errors.append(np.linalg.norm(est.chains - frame.joints, axis=-1).mean(axis=-1))
            golden.append(est.golden)
            if on_frame is not None:
                on_frame()
    return Hypotheses(np.stack(observed), np.stack(rendered),
                      np.stack(errors).astype(np.float32), np.stack(golden))  # fmt: skip
