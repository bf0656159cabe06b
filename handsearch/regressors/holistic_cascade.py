"""Chapter 4's two holistic baselines beside Holi (HolisticCNN): Holi_SA and Holi_Derot.

Both estimate all 21 joints at once (no hierarchy) from the multi-resolution crop and
propose a Gaussian per layer, the spread from held-out residuals, as HolisticCNN does.

* :class:`HoliSA` (``cnn-holi-sa``, Fig. 4.11) — the cascade of Chapter 4.5.2 without
  the hierarchy: an initial network estimates the whole pose, then one refinement stage
  refines every joint through the spatial attention of HierCNN's palm stage
  (:func:`~handsearch.regressors.cnn.refine_by_attention`: a patch of the initial
  stage's first feature map per joint, rotated by θ of the initial pose, centred on the
  joint's estimate; a residual regressed in that frame and mapped back). The patch
  half-width ``b0`` defaults to 0.25 rather than HierCNN's 0.15: the fingertips' initial
  errors are about twice the palm's (the shipped Holi: ~30 against ~14 mm), and 0.25
  (±31 mm of the 250 mm cube) reads the 32×32 feature map at its own resolution. This
  is a choice, not a tuned value.
* :class:`HoliDerot` (``cnn-holi-derot``, Fig. 4.10) — a classifier puts the crop's
  in-plane rotation θ (:func:`~handsearch.regressors.inputs.in_plane_angle`) into one of
  :data:`ANGLE_BINS` bins; the crop is turned upright by the predicted bin's centre
  (:func:`~handsearch.regressors.augment.warp_images`, nearest-neighbour about the crop
  centre, as the training augmentation warps); a holistic network estimates the joints
  on the upright crop and they are turned back by the same angle. Training is
  :func:`handsearch.regressors.derot_training.train_holi_derot`.

Files are the CNN files of :mod:`handsearch.regressors.cnn` (``state_dict`` in
float16, plain metadata, loaded with ``weights_only=True``), each refusing the others'
kinds by name.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.regressors.augment import warp_images, warp_joints
from handsearch.regressors.cnn import (
    HolisticCNN,
    MultiResTrunk,
    _GlobalNet,
    _images,
    _PatchNet,
    refine_by_attention,
    theta_of,
)
from handsearch.regressors.inference import for_inference
from handsearch.regressors.inputs import CropBatch

__all__ = [
    "ANGLE_BINS",
    "AngleNet",
    "DerotNet",
    "HoliDerot",
    "HoliSA",
    "HoliSANet",
    "angle_bin",
    "bin_angle",
    "wrap_angle",
]

#: In-plane rotation classes of Holi_Derot (Fig. 4.10): 60 bins of 6° over [-π, π).
ANGLE_BINS = 60


def wrap_angle(theta: torch.Tensor) -> torch.Tensor:
    """Angles (rad) wrapped into [-π, π): the signed difference of two angles."""
    return torch.remainder(theta + math.pi, 2 * math.pi) - math.pi


def angle_bin(theta: torch.Tensor, bins: int = ANGLE_BINS) -> torch.Tensor:
    """The bin (long) of in-plane angles θ (rad, any turn): bin ``i`` covers
    ``[-π + i w, -π + (i + 1) w)``, ``w = 2π / bins``."""
    width = 2 * math.pi / bins
    return torch.floor(wrap_angle(theta) / width + bins / 2).long() % bins


def bin_angle(index: torch.Tensor, bins: int = ANGLE_BINS) -> torch.Tensor:
    """The centre (rad) of angle bins: the inverse of :func:`angle_bin` up to half a bin."""
    width = 2 * math.pi / bins
    return -math.pi + (index.to(torch.float32) + 0.5) * width


class HoliSANet(nn.Module):
    """Holi_SA's networks: the initial holistic stage and its attention refinement."""

    def __init__(self, b0: float = 0.25, width: int = 8) -> None:
        super().__init__()
        self.initial = _GlobalNet(NUM_JOINTS, width)
        self.refine = _PatchNet(width, NUM_JOINTS, width)
        self.b0 = float(b0)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Initial and refined poses ``(B, 21, 3)`` (normalised crop uvd)."""
        initial, first = self.initial(x)
        est = initial.detach()  # cascade: the refinement stage reads where stage 0 points
        return initial, refine_by_attention(self.refine, first, est, theta_of(est), self.b0)


class AngleNet(nn.Module):
    """The rotation classifier of Holi_Derot: the crop to :data:`ANGLE_BINS` logits."""

    def __init__(self, width: int = 8, hidden: int = 128, bins: int = ANGLE_BINS) -> None:
        super().__init__()
        self.trunk = MultiResTrunk(width)
        self.head = nn.Sequential(nn.Linear(self.trunk.features, hidden), nn.ReLU(),
                                  nn.Linear(hidden, bins))  # fmt: skip
        self.bins = bins

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits ``(B, bins)`` of the crop's in-plane rotation bin."""
        feats, _ = self.trunk(x)
        return self.head(feats)

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """The predicted θ ``(B,)`` (rad): the centre of the most likely bin."""
        return bin_angle(self(x).argmax(1), self.bins)


class DerotNet(nn.Module):
    """Holi_Derot's two networks: the rotation classifier and the upright holistic net."""

    def __init__(self, width: int = 8, bins: int = ANGLE_BINS) -> None:
        super().__init__()
        self.angle = AngleNet(width, bins=bins)
        self.pose = _GlobalNet(NUM_JOINTS, width)

    @staticmethod
    def upright(x: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        """Crops ``(B, 1, S, S)`` of in-plane angle ``theta`` turned upright (rotated by -θ)."""
        return warp_images(x, -theta)

    @staticmethod
    def rotate_back(joints: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        """Joints ``(B, J, 3)`` of an upright crop in the frame of the crop turned by θ."""
        return warp_joints(joints, theta)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Poses ``(B, 21, 3)`` (crop uvd of ``x``) and the predicted θ ``(B,)``."""
        theta = self.angle.predict(x)
        upright, _ = self.pose(self.upright(x, theta))
        return self.rotate_back(upright, theta), theta


class HoliSA(HolisticCNN):
    """Holi_SA: a holistic initial stage refined joint by joint by spatial attention."""

    name = "cnn-holi-sa"
    kind = "cnn-holi-sa"
    hierarchical = False

    def __init__(self, *, width: int = 8, seed: int = 0, b0: float = 0.25) -> None:
        super().__init__(width=width, seed=seed)
        self.b0 = float(b0)

    def _meta(self) -> dict:
        return {**super()._meta(), "b0": self.b0}

    @classmethod
    def _from_meta(cls, meta: dict) -> HoliSA:
        return cls(width=int(meta["width"]), seed=int(meta["seed"]), b0=float(meta["b0"]))

    def _build(self) -> nn.Module:
        return HoliSANet(self.b0, self.width)

    @torch.no_grad()
    def predict_all(self, batch: CropBatch) -> np.ndarray:
        """The refined poses ``(B, 21, 3)`` in normalised crop uvd."""
        _, refined = for_inference(self._check_fitted())(_images(batch))
        return refined.numpy().astype(np.float64)


class HoliDerot(HolisticCNN):
    """Holi_Derot: classify the in-plane rotation, estimate upright, rotate back.

    ``angle_error_deg`` is the rotation classifier's spread on the held-out frames
    (1.4826 × the median absolute wrapped error, degrees), set by training.
    """

    name = "cnn-holi-derot"
    kind = "cnn-holi-derot"
    hierarchical = False

    def __init__(self, *, width: int = 8, seed: int = 0, bins: int = ANGLE_BINS) -> None:
        super().__init__(width=width, seed=seed)
        self.bins = int(bins)
        self.angle_error_deg = math.nan

    def _meta(self) -> dict:
        return {**super()._meta(), "bins": self.bins, "angle_error_deg": self.angle_error_deg}

    @classmethod
    def _from_meta(cls, meta: dict) -> HoliDerot:
        model = cls(width=int(meta["width"]), seed=int(meta["seed"]), bins=int(meta["bins"]))
        model.angle_error_deg = float(meta["angle_error_deg"])
        return model

    def _build(self) -> nn.Module:
        return DerotNet(self.width, self.bins)

    @torch.no_grad()
    def predict_all(self, batch: CropBatch) -> np.ndarray:
        """Poses ``(B, 21, 3)`` in normalised crop uvd, rotated back from upright."""
        pose, _ = for_inference(self._check_fitted())(_images(batch))
        return pose.numpy().astype(np.float64)

    @torch.no_grad()
    def predict_angle(self, batch: CropBatch) -> np.ndarray:
        """The classifier's in-plane angle θ ``(B,)`` (rad) of each crop (a bin centre)."""
        net = for_inference(self._check_fitted())
        return net.angle.predict(_images(batch)).numpy().astype(np.float64)
