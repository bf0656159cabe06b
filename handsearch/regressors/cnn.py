"""CNN regressors: HolisticCNN (Chapter 4.7's Holi) and the spatial-attention HierCNN (4.5).

Both read the multi-resolution input of the thesis (the 64×64 crop and its /2 and /4
down-samplings) and output Gaussian proposals: the mean from the network, the spread
estimated per layer, joint and coordinate from the residuals on held-out frames
(calibrated by construction and independent of the loss; a learned variance would
need a NLL loss that trades accuracy of the mean for it on small training runs).

HierCNN:

* layer 0 — all palm joints from the whole crop, then one cascaded refinement stage
  (K₀ = 1): the initial stage's feature maps are read in a patch per joint, rotated by
  the palm's θ, centred on the joint's estimate, half-width ``b0`` (eq. 4.1), and a
  residual is regressed in that frame and mapped back by the inverse transform
  (eqs. 4.3-4.4);
* layers 1-3 — for each finger, patches of the input at three scales (``b, 2b, 4b``)
  around the parent joint, rotated by θ (eq. 4.5); the network regresses the child's
  offset in that frame (u, v rotated, d not) and it is mapped back. ``b`` comes from
  the offset range of the training set (its 99th percentile, as Chapter 4.5.3
  advises: the finest patch must contain the child).

With ``rotations`` K > 1 (not in the thesis; an inference option, not written to the
file), HierCNN averages K estimates per layer, turned in-plane over ±``ROTATION_DEG``:
the palm stage reads the crop turned by each angle and its joints are turned back; with
``rotate_fingers``, the finger stages read their patches at each angle added to θ. The
network was trained on crops turned by up to ±30°, so each turned estimate is as good
as the plain one, and their errors partly cancel (the first 100 built-in third-person
test frames: HierCNN 10.9 -> 10.4 mm with K = 3, the shipped model). The palm stage
runs once per frame, the finger stages once per chain, so in a search of N chains
their turns cost K times the network's time there.

Models are saved as a ``state_dict`` (float16, see :mod:`handsearch.regressors.weights`)
plus plain metadata and loaded with ``torch.load(weights_only=True)``. Training lives
in :mod:`handsearch.regressors.training` (:func:`~handsearch.regressors.training.train_cnn`),
which imports this module, not the other way round.
"""

from __future__ import annotations

import contextlib
import io
from abc import abstractmethod
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from handsearch.data.shards import atomic_write_bytes
from handsearch.hand.skeleton import FINGERS, LAYERS, NUM_JOINTS
from handsearch.regressors.augment import warp_images, warp_joints
from handsearch.regressors.base import Context, Regressor
from handsearch.regressors.inference import for_inference
from handsearch.regressors.inputs import CropBatch, in_plane_angle
from handsearch.regressors.patch_inference import (
    SMALL_BATCH,
    from_patch_np,
    patch_offsets,
    without_onednn,
)
from handsearch.regressors.patch_sampler import sample_rotated_patches
from handsearch.regressors.pooling import MaxPool2x2, needs_grad
from handsearch.regressors.proposals import Gaussian, Proposal
from handsearch.regressors.transforms import from_patch, sample_multiscale, sample_patches
from handsearch.regressors.weights import loaded_state, stored_state
from handsearch.safe_load import load_model_file

__all__ = ["HierCNN", "HolisticCNN", "MultiResTrunk", "refine_by_attention", "theta_of"]

FORMAT = "handsearch-cnn"
VERSION = 1
PATCH = 16
#: Half-widths of the three finger patches, relative to the layer's ``b``.
SCALES = (0.5, 1.0, 2.0)
#: Half-range (degrees) of HierCNN's test-time rotations (``rotations`` > 1).
ROTATION_DEG = 10.0


def _pyramid(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    return x, F.avg_pool2d(x, 2), F.avg_pool2d(x, 4)


def _stage(cin: int, cout: int, kernel: int, pool: bool, norm: bool) -> list[nn.Module]:
    """Convolution, batch norm if ``norm``, 2×2 max-pool if ``pool``, ReLU.

    Without ``norm`` the layers (and so a saved ``state_dict``'s keys) are the thesis
    networks' of wave 1.
    """
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, kernel, padding=kernel // 2)]
    if norm:
        layers.append(nn.BatchNorm2d(cout))
    if pool:
        layers.append(MaxPool2x2())
    layers.append(nn.ReLU(inplace=True))
    return layers


class MultiResTrunk(nn.Module):
    """Three convolutional branches over the crop at full, half and quarter resolution."""

    def __init__(self, width: int = 8, norm: bool = False) -> None:
        super().__init__()
        w = width
        first = _stage(1, w, 5, True, norm)
        self._first = len(first)  # the layers up to the map the refinement stage reads
        self.full_res = nn.Sequential(
            *first, *_stage(w, 2 * w, 3, True, norm), *_stage(2 * w, 4 * w, 3, True, norm)
        )
        self.half_res = nn.Sequential(
            *_stage(1, w, 5, True, norm), *_stage(w, 2 * w, 3, True, norm)
        )
        self.quarter_res = nn.Sequential(
            *_stage(1, w, 3, False, norm), *_stage(w, 2 * w, 3, True, norm)
        )
        self.features = (4 * w + 2 * w + 2 * w) * 8 * 8

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Flat features ``(B, features)`` and the first full-resolution feature map."""
        full, half, quarter = _pyramid(x)
        first = self.full_res[: self._first](full)  # (B, w, 32, 32), read by the refinement
        f = self.full_res[self._first :](first)
        return torch.cat([f.flatten(1), self.half_res(half).flatten(1),
                          self.quarter_res(quarter).flatten(1)], 1), first  # fmt: skip


class _GlobalNet(nn.Module):
    """Trunk + fully connected head: the crop to ``joints`` joints (normalised uvd)."""

    def __init__(self, joints: int, width: int = 8, hidden: int = 256, norm: bool = False) -> None:
        super().__init__()
        self.trunk = MultiResTrunk(width, norm)
        self.head = nn.Sequential(nn.Linear(self.trunk.features, hidden), nn.ReLU(),
                                  nn.Linear(hidden, joints * 3))  # fmt: skip
        self.joints = joints

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        feats, first = self.trunk(x)
        return self.head(feats).view(-1, self.joints, 3), first


class _PatchNet(nn.Module):
    """A small CNN on ``channels × 16 × 16`` patches plus a one-hot id -> 3 offsets."""

    def __init__(
        self, channels: int, ids: int, width: int = 8, hidden: int = 128, norm: bool = False
    ) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            *_stage(channels, width, 3, True, norm), *_stage(width, 2 * width, 3, True, norm)
        )
        self.head = nn.Sequential(nn.Linear(2 * width * 16 + ids, hidden), nn.ReLU(),
                                  nn.Linear(hidden, 3))  # fmt: skip
        self.ids = ids

    def forward(self, patches: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
        onehot = F.one_hot(ids, self.ids).to(patches.dtype)
        # Training (torch's pooling) is faster channels-last, inference (MaxPool2x2's
        # maxima) 2.3× faster in plain NCHW (measured on 2,000 patches, one thread).
        training = needs_grad(self.head[0].weight)
        layout = torch.channels_last if training else torch.contiguous_format
        # oneDNN's convolutions cost ~60 µs a call whatever the size: for the few
        # patches of an environment step torch's own kernels are faster
        small = not training and len(patches) <= SMALL_BATCH
        with without_onednn() if small else contextlib.nullcontext():
            features = self.conv(patches.contiguous(memory_format=layout))
        return self.head(torch.cat([features.flatten(1), onehot], 1))


def theta_of(joints: torch.Tensor) -> torch.Tensor:
    """In-plane angle θ of poses ``(n, 21, 3)`` (torch twin of :func:`in_plane_angle`)."""
    vec = joints[:, 3, :2] - joints[:, 0, :2]
    return torch.atan2(vec[:, 0], -vec[:, 1])


def refine_by_attention(
    refine: _PatchNet, first: torch.Tensor, estimate: torch.Tensor, theta: torch.Tensor,
    b0: float,
) -> torch.Tensor:  # fmt: skip
    """One cascaded refinement stage through the spatial attention of eqs. 4.1-4.4.

    For every joint ``j`` of ``estimate`` ``(n, k, 3)`` (crop uvd), a patch of half-width
    ``b0`` is read from the feature map ``first`` ``(n, C, H, W)``, centred on the joint's
    estimate and rotated by the frame's in-plane angle ``theta`` ``(n,)``; ``refine``
    regresses the residual in that frame from the patch and the joint's one-hot id
    ``j``, and it is mapped back by the inverse transform. Returns the refined joints
    ``(n, k, 3)``. HierCNN's palm stage (k = 6) and Holi_SA's stage (k = 21) share it.
    """
    n, k = estimate.shape[:2]
    theta = theta.repeat_interleave(k)
    center = estimate.reshape(n * k, 3)
    index = torch.arange(n).repeat_interleave(k)
    patches = sample_patches(first, index, center[:, :2], theta, b0, PATCH)
    residual = refine(patches, torch.arange(k).repeat(n))
    return from_patch(residual, center, theta, b0).view(n, k, 3)


class HierNet(nn.Module):
    """All networks of HierCNN: the palm stage, its refinement, one patch net per layer."""

    def __init__(
        self, b: tuple[float, float, float], b0: float = 0.15, width: int = 8, norm: bool = False
    ) -> None:
        super().__init__()
        self.palm = _GlobalNet(len(LAYERS[0]), width, norm=norm)
        self.refine = _PatchNet(width, len(LAYERS[0]), width, norm=norm)
        self.fingers = nn.ModuleList([_PatchNet(3, 5, width, norm=norm) for _ in range(3)])
        self.b = tuple(float(x) for x in b)
        self.b0 = float(b0)

    def palm_forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Initial and refined palm joints ``(B, 6, 3)``."""
        initial, first = self.palm(x)
        est = initial.detach()  # cascade: the refinement stage reads where stage 0 points
        pose = torch.zeros(est.shape[0], NUM_JOINTS, 3, dtype=est.dtype)
        pose[:, list(LAYERS[0])] = est
        return initial, refine_by_attention(self.refine, first, est, theta_of(pose), self.b0)

    def finger_forward(
        self, x: torch.Tensor, index: torch.Tensor, parent: torch.Tensor, theta: torch.Tensor,
        finger: torch.Tensor, layer: int,
    ) -> torch.Tensor:  # fmt: skip
        """Child joints ``(n, 3)`` from parents ``(n, 3)`` of images ``x[index]``."""
        if not torch.is_grad_enabled():  # inference: the NumPy path, the same numbers
            arrays = (t.detach().numpy() for t in (x[:, 0], index, parent, theta, finger))
            child = self.finger_infer(*arrays, layer)
            return torch.from_numpy(child).to(parent.dtype)
        b = self.b[layer - 1]
        patches = sample_multiscale(x, index, parent[:, :2], theta, b, SCALES, PATCH)
        offset = self.fingers[layer - 1](patches, finger)
        return from_patch(offset, parent, theta, b)

    def finger_infer(
        self, images: np.ndarray, index: np.ndarray, parent: np.ndarray, theta: np.ndarray,
        finger: np.ndarray, layer: int,
    ) -> np.ndarray:  # fmt: skip
        """:meth:`finger_forward` at inference, NumPy in and out: children ``(n, 3)``
        float64 from parents ``(n, 3)`` of one-channel ``images[index]`` ``(B, H, W)``.

        The patches come from the Numba kernel (twice as fast as ``grid_sample``,
        measured) and go through :func:`~handsearch.regressors.patch_inference.patch_offsets`.
        """
        b = self.b[layer - 1]
        parent = np.asarray(parent, dtype=np.float64)
        theta = np.asarray(theta, dtype=np.float64)
        patches = sample_rotated_patches(images, index, parent[:, :2], theta,
                                         np.multiply(b, SCALES), PATCH)  # fmt: skip
        offset = patch_offsets(self.fingers[layer - 1], patches, finger)
        return from_patch_np(offset, parent, theta, b)


def _images(batch: CropBatch) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(batch.images, dtype=np.float32))[:, None]


class _CNNRegressor(Regressor):
    """Saving, loading and the Gaussian spread shared by the two CNN regressors."""

    kind = ""

    def __init__(self, *, width: int = 8, seed: int = 0) -> None:
        self.width, self.seed = width, seed
        self.net_: nn.Module | None = None
        self.std_: np.ndarray | None = None  # (21, 3) held-out residual std, crop units

    def _check_fitted(self) -> nn.Module:
        if self.net_ is None or self.std_ is None:
            raise ValueError(f"{type(self).__name__} is not trained; train it or load a model")
        return self.net_

    def _meta(self) -> dict:
        return {"format": FORMAT, "version": VERSION, "kind": self.kind, "width": self.width,
                "seed": self.seed}  # fmt: skip

    def save(self, path: str | Path) -> None:
        """``state_dict`` (float16), spread and plain metadata via ``torch.save``, atomically.

        Only the written copy is rounded: the network in hand is left as it is (a training
        run goes on from it after each checkpoint); :meth:`load` gives the rounded weights.
        """
        net = self._check_fitted()
        buffer = io.BytesIO()
        torch.save({"meta": self._meta(), "state": stored_state(net),
                    "std": torch.from_numpy(self.std_.astype(np.float32))}, buffer)  # fmt: skip
        atomic_write_bytes(path, buffer.getvalue())

    @classmethod
    def load(cls, path: str | Path) -> _CNNRegressor:
        """Load a model written by :meth:`save`; refuses other kinds, versions and shapes."""
        path = Path(path)
        # weights_only; refusals name the file
        blob, meta = load_model_file(path, "handsearch CNN file", FORMAT, VERSION, cls.kind)
        model = cls._from_meta(meta)
        net = model._build()
        try:
            net.load_state_dict(loaded_state(blob["state"]))
        except (RuntimeError, KeyError, AttributeError) as exc:
            raise ValueError(f"{path}: weights do not fit the {cls.kind} network ({exc})") from exc
        std = np.asarray(blob.get("std"), dtype=np.float64)
        if std.shape != (NUM_JOINTS, 3):
            raise ValueError(f"{path}: spread has shape {std.shape}, expected (21, 3)")
        model.net_, model.std_ = net.eval(), std
        return model

    @classmethod
    def _from_meta(cls, meta: dict) -> _CNNRegressor:
        return cls(width=int(meta["width"]), seed=int(meta["seed"]))

    @abstractmethod
    def _build(self) -> nn.Module:
        """A fresh (untrained) network of this regressor's kind and options."""

    def _gaussian(self, mean: np.ndarray, layer: int) -> Gaussian:
        std = self.std_[list(LAYERS[layer])].reshape(-1)
        return Gaussian(mean, np.broadcast_to(std, mean.shape))


class HolisticCNN(_CNNRegressor):
    """One network from the multi-resolution crop to all 21 joints."""

    name = "cnn-holistic"
    kind = "cnn-holistic"
    hierarchical = False

    def _build(self) -> nn.Module:
        return _GlobalNet(NUM_JOINTS, self.width)

    @torch.no_grad()
    def predict_all(self, batch: CropBatch) -> np.ndarray:
        """Network output ``(B, 21, 3)`` in normalised crop uvd."""
        net = for_inference(self._check_fitted())
        out, _ = net(_images(batch))
        return out.numpy().astype(np.float64)

    def propose(self, batch: CropBatch, context: Context) -> Proposal:
        chains = context.chains(len(batch))
        mean = self.predict_all(batch)[:, list(LAYERS[context.layer])].reshape(len(batch), 1, -1)
        return self._gaussian(np.broadcast_to(mean, (len(batch), chains, mean.shape[-1])),
                              context.layer)  # fmt: skip


class HierCNN(_CNNRegressor):
    """The spatial-attention hierarchical network Hier_SA of Chapter 4.5."""

    name = "cnn"
    kind = "cnn"
    hierarchical = True

    def __init__(
        self,
        *,
        width: int = 8,
        seed: int = 0,
        b: tuple[float, float, float] = (0.3, 0.2, 0.2),
        b0: float = 0.15,
        norm: bool = False,
        rotations: int = 1,
        rotate_fingers: bool = True,
    ) -> None:
        super().__init__(width=width, seed=seed)
        self.b, self.b0 = tuple(float(x) for x in b), float(b0)
        self.norm = bool(norm)  # batch norm after every convolution (not in the thesis)
        if int(rotations) != rotations or rotations < 1:
            raise ValueError(f"rotations must be an integer >= 1, got {rotations}")
        self.rotations = int(rotations)  # test-time rotations (module docstring)
        self.rotate_fingers = bool(rotate_fingers)

    def angles(self) -> torch.Tensor:
        """The in-plane angles (rad) of the test-time rotations: 0 alone when K = 1."""
        if self.rotations == 1:
            return torch.zeros(1)
        return torch.deg2rad(torch.linspace(-ROTATION_DEG, ROTATION_DEG, self.rotations))

    def _meta(self) -> dict:
        return {**super()._meta(), "b": list(self.b), "b0": self.b0, "norm": self.norm}

    @classmethod
    def _from_meta(cls, meta: dict) -> HierCNN:
        return cls(width=int(meta["width"]), seed=int(meta["seed"]), b=tuple(meta["b"]),
                   b0=float(meta["b0"]), norm=bool(meta.get("norm", False)))  # fmt: skip

    def _build(self) -> nn.Module:
        return HierNet(self.b, self.b0, self.width, self.norm)

    @torch.no_grad()
    def propose(self, batch: CropBatch, context: Context) -> Proposal:
        net = for_inference(self._check_fitted())
        n = len(batch)
        angles = self.angles()
        k = len(angles)
        if context.layer == 0:
            x = _images(batch)
            chains = context.chains(n)
            if k == 1:
                _, refined = net.palm_forward(x)
            else:  # every turned crop in one call; the joints turned back and averaged
                turn = angles.repeat_interleave(n)
                _, turned = net.palm_forward(warp_images(x.repeat(k, 1, 1, 1), turn))
                refined = warp_joints(turned, -turn).view(k, n, -1, 3).mean(0)
            mean = refined.numpy().astype(np.float64).reshape(n, 1, -1)
            return self._gaussian(np.broadcast_to(mean, (n, chains, mean.shape[-1])), 0)
        fixed = context.require_fixed(n)
        chains = fixed.shape[1]
        flat = fixed.reshape(n * chains, NUM_JOINTS, 3)
        parents = [chain[context.layer - 1] for chain in FINGERS]
        parent = flat[:, parents].reshape(-1, 3)  # (n*chains*5, 3), finger fastest
        theta = np.repeat(in_plane_angle(flat), 5)
        index = np.repeat(np.arange(n), chains * 5)
        finger = np.tile(np.arange(5), n * chains)
        if not self.rotate_fingers:
            k = 1
        if k > 1:  # each patch read at every angle, in one call
            theta = (theta[None] + angles.numpy()[:, None]).reshape(-1)
            index, parent, finger = np.tile(index, k), np.tile(parent, (k, 1)), np.tile(finger, k)
        images = np.ascontiguousarray(batch.images, dtype=np.float32)
        child = net.finger_infer(images, index, parent, theta, finger, context.layer)
        mean = child.reshape(k, -1, 3).mean(0).reshape(n, chains, 15)
        return self._gaussian(mean, context.layer)
