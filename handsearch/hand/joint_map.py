"""Which of our 21 joints each joint of another skeleton (a data set's labels) is.

A :class:`JointMap` is the correspondence between a data set's labelled joints and
the hand model's joints (BigHand order, see ``docs/design.md``): the readers use it
to convert labels, the kinematic fit (:mod:`handsearch.hand.fitting`) to know which
joints it fits, and the prediction writers to write 21 joints in a data set's format.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from handsearch.hand.skeleton import NUM_JOINTS, PALM, layer_of

__all__ = ["JointMap"]


@dataclass(frozen=True)
class JointMap:
    """Which of our 21 joints each of a data set's labelled joints is.

    ``names`` are the dataset's joints in file order; ``ours[k]`` is our joint id of
    dataset joint ``k``, or -1 when it has no counterpart. ``proxies`` gives, for
    joints without a counterpart, an affine blend ``((our joint, weight), ...)`` of
    our joints that approximates it, so 21-joint predictions can be written in the
    dataset's format. ``mirrored`` says the labelled hands are mirror images of our
    right-hand model in the camera frame (fits are made on the mirror image x -> -x).
    """

    dataset: str
    names: tuple[str, ...]
    ours: tuple[int, ...]
    proxies: tuple[tuple[int, tuple[tuple[int, float], ...]], ...] = ()
    mirrored: bool = False

    def __post_init__(self) -> None:
        if len(self.names) != len(self.ours):
            raise ValueError(f"{self.dataset}: {len(self.names)} names but {len(self.ours)} ids")
        mapped = [j for j in self.ours if j >= 0]
        if any(j >= NUM_JOINTS for j in mapped) or len(set(mapped)) != len(mapped):
            raise ValueError(f"{self.dataset}: joint ids must be distinct and in 0..20 (or -1)")
        for k, blend in self.proxies:
            if self.ours[k] >= 0:
                raise ValueError(f"{self.dataset}: joint {self.names[k]} has a counterpart")
            if abs(sum(w for _, w in blend) - 1.0) > 1e-6:
                raise ValueError(f"{self.dataset}: proxy of {self.names[k]} must sum to 1")

    @property
    def size(self) -> int:
        """Number of dataset joints."""
        return len(self.names)

    @cached_property
    def mapped(self) -> np.ndarray:
        """``(K,)`` bool: which dataset joints have a counterpart among ours."""
        return np.array([j >= 0 for j in self.ours])

    @cached_property
    def dataset_ids(self) -> np.ndarray:
        """Indices of the dataset joints that have a counterpart."""
        return np.flatnonzero(self.mapped)

    @cached_property
    def our_ids(self) -> np.ndarray:
        """Our joint id of each of :attr:`dataset_ids`."""
        return np.array([self.ours[k] for k in self.dataset_ids], dtype=np.int64)

    @cached_property
    def labelled(self) -> np.ndarray:
        """``(21,)`` bool: which of our joints the data set labels."""
        mask = np.zeros(NUM_JOINTS, dtype=bool)
        mask[self.our_ids] = True
        return mask

    @cached_property
    def layers(self) -> np.ndarray:
        """``(K,)`` hierarchy layer of each dataset joint (joints without counterpart: 0, palm)."""
        return np.array([layer_of(j) if j >= 0 else 0 for j in self.ours], dtype=np.int64)

    @cached_property
    def proxy_weights(self) -> np.ndarray:
        """``(K, 21)`` weights: one-hot rows for mapped joints, the proxy blend otherwise (NaN)."""
        weights = np.full((self.size, NUM_JOINTS), np.nan)
        weights[self.mapped] = 0.0
        weights[self.dataset_ids, self.our_ids] = 1.0
        for k, blend in self.proxies:
            weights[k] = 0.0
            for j, w in blend:
                weights[k, j] += w
        return weights

    def to_ours(self, labels: np.ndarray) -> np.ndarray:
        """Dataset joints ``(..., K, 3)`` -> our joints ``(..., 21, 3)``, NaN where unlabelled."""
        labels = np.asarray(labels, dtype=np.float64)
        if labels.shape[-2:] != (self.size, 3):
            raise ValueError(
                f"{self.dataset} labels must have shape (..., {self.size}, 3), got {labels.shape}"
            )
        out = np.full((*labels.shape[:-2], NUM_JOINTS, 3), np.nan)
        out[..., self.our_ids, :] = labels[..., self.dataset_ids, :]
        return out

    def from_ours(self, joints: np.ndarray, *, fill_palm: bool = False) -> np.ndarray:
        """Our joints ``(..., 21, 3)`` -> the dataset's ``(..., K, 3)``.

        Joints without counterpart take their proxy blend; one without a proxy is an
        error unless ``fill_palm``, which puts it at the palm centroid (for writing
        test fixtures, not predictions).
        """
        joints = np.asarray(joints, dtype=np.float64)
        if joints.shape[-2:] != (NUM_JOINTS, 3):
            raise ValueError(f"joints must have shape (..., 21, 3), got {joints.shape}")
        weights = self.proxy_weights.copy()
        missing = np.isnan(weights).any(axis=1)
        if missing.any():
            if not fill_palm:
                names = ", ".join(self.names[k] for k in np.flatnonzero(missing))
                raise ValueError(
                    f"{self.dataset}: no counterpart or proxy for joint(s) {names}; "
                    f"cannot write them from 21 joints"
                )
            weights[missing] = 0.0
            weights[np.ix_(missing, list(PALM))] = 1.0 / len(PALM)
        return np.einsum("kj,...jc->...kc", weights, joints)

    def subset(self, indices: Sequence[int], dataset: str | None = None) -> JointMap:
        """The map restricted to some dataset joints (in the given order)."""
        indices = [int(i) for i in indices]
        position = {k: n for n, k in enumerate(indices)}
        proxies = tuple((position[k], blend) for k, blend in self.proxies if k in position)
        return JointMap(
            dataset or self.dataset,
            tuple(self.names[i] for i in indices),
            tuple(self.ours[i] for i in indices),
            proxies,
            self.mirrored,
        )
