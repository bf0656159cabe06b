"""The regressor protocol: propose a distribution over the next partial pose, save, predict.

``propose(batch, context)`` answers for every frame of a :class:`CropBatch` and every
hierarchy chain at once: ``context.fixed`` holds, per frame and chain, the joints
already fixed by earlier layers (normalised crop uvd), and the returned
:class:`Proposal` has batch shape ``(frames, chains)`` over the flattened joints of
``context.layer`` (``3 × K`` numbers, joints in the order of ``LAYERS[layer]``).

Training is not part of the protocol: the forests learn with their own ``fit(batch)``;
the networks are trained by :func:`handsearch.regressors.training.train_cnn` and
:func:`handsearch.regressors.mdn_training.train_mdn`, which import the models (a model
module never imports its trainer).

:func:`chained_mean` is the regressor's deterministic estimate — layer by layer the
proposal's mean, each layer conditioned on the means of the earlier ones — that
``Regressor.predict``, ``HSO(regressor, optimizer=None)`` and the starting pose of
``PoseRefine-v0`` share.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from handsearch.hand.skeleton import LAYERS, NUM_JOINTS
from handsearch.regressors.inputs import CropBatch
from handsearch.regressors.proposals import Proposal

__all__ = ["Context", "Regressor", "chained_mean"]


@dataclass(frozen=True)
class Context:
    """Which layer to propose, and the joints fixed so far ``(B, N, 21, 3)`` (crop uvd).

    Joints of layers after ``layer - 1`` are ignored. ``fixed`` may be None for
    layer 0 (one chain per frame) or for holistic regressors.
    """

    layer: int
    fixed: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.layer not in (0, 1, 2, 3):
            raise ValueError(f"context layer must be 0, 1, 2 or 3, got {self.layer}")
        if self.fixed is not None:
            fixed = np.asarray(self.fixed, dtype=np.float64)
            if fixed.ndim != 4 or fixed.shape[2:] != (NUM_JOINTS, 3):
                raise ValueError(f"context.fixed must have shape (B, N, 21, 3), got {fixed.shape}")
            object.__setattr__(self, "fixed", fixed)

    def chains(self, frames: int) -> int:
        """Number of chains N (1 without fixed joints); checks the frame count."""
        if self.fixed is None:
            return 1
        if self.fixed.shape[0] != frames:
            raise ValueError(f"context.fixed has {self.fixed.shape[0]} frames, batch has {frames}")
        return self.fixed.shape[1]

    def require_fixed(self, frames: int) -> np.ndarray:
        """The fixed joints, required for layers 1-3 of a hierarchical regressor."""
        if self.fixed is None:
            raise ValueError(f"layer {self.layer} needs the joints fixed by the earlier layers")
        self.chains(frames)
        return self.fixed


class Regressor(ABC):
    """A discriminative model that proposes distributions over partial poses."""

    #: Registered name (``cnn``, ``cnn-holistic``, ``forest``, ``forest-holistic``, ...).
    name: str = ""
    #: Whether proposals depend on the joints fixed by earlier layers.
    hierarchical: bool = False

    @abstractmethod
    def propose(self, batch: CropBatch, context: Context) -> Proposal:
        """The proposal ``(B, N)`` over the joints of ``context.layer``."""

    @abstractmethod
    def save(self, path: str | Path) -> None:
        """Write the model to a file that loads without executing code."""

    def predict(self, batch: CropBatch) -> np.ndarray:
        """Deterministic full poses ``(B, 21, 3)`` (crop uvd): :func:`chained_mean`."""
        return chained_mean(self, batch)


def chained_mean(regressor: Regressor, batch: CropBatch) -> np.ndarray:
    """The deterministic hierarchical estimate ``(B, 21, 3)`` (crop uvd), one chain per frame.

    Layer by layer, the mean of the proposal given the earlier layers fixed at the means
    proposed for them (joints of later layers are zero while they are not yet proposed).
    """
    n = len(batch)
    pose = np.zeros((n, 1, NUM_JOINTS, 3))
    for layer in range(4):
        mean = np.asarray(regressor.propose(batch, Context(layer, pose)).mean)
        pose[:, :, list(LAYERS[layer])] = mean.reshape(n, 1, len(LAYERS[layer]), 3)
    return pose[:, 0]
