"""Training of SGN, MDN and HMDN: maximum likelihood with Adam, augmentation, early stop.

The epoch loop of :func:`handsearch.regressors.training.train_cnn`
(:func:`handsearch.regressors.fit_loop.fit_epochs`), with its :class:`TrainConfig` and
its augmentation (in-plane rotation, translation and scale of image and joints alike,
Chapter 6.6.2), and the negative log-likelihoods of :mod:`handsearch.regressors.mdn_losses`
as the loss. The augmentation is a
similarity of the image plane, so each joint keeps its visibility label: the labels
travel with their frames unchanged. The validation score that selects the epoch is
the held-out negative log-likelihood (the training objective, without augmentation);
the error of the expectation per layer (mm) is logged beside it.

:class:`~handsearch.regressors.inputs.CropBatch` carries no visibility, so HMDN
takes the labels as an array ``(B, 21)`` next to the crops
(:func:`crops_and_visibility` makes both from frames in one pass); a batch that has
a ``visible`` attribute supplies its own.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from handsearch.data.frame import Frame
from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.regressors.fit_loop import TrainLog, fit_epochs
from handsearch.regressors.inputs import CropBatch
from handsearch.regressors.mdn import _DensityRegressor, density_loss
from handsearch.regressors.mdn_losses import reduce
from handsearch.regressors.training import TrainConfig, augment_batch, layer_errors_mm, seeded_split

__all__ = [
    "MDNTrainConfig",
    "MDNTrainLog",
    "crops_and_visibility",
    "train_mdn",
    "validation_nll",
]

_CHUNK = 256  # frames per forward pass at validation


@dataclass
class MDNTrainConfig(TrainConfig):
    """:class:`TrainConfig` plus a bound on the gradient norm.

    Likelihood gradients grow as 1/σ² where a narrow Gaussian meets a far target;
    clipping keeps one such batch from inflating Adam's moment estimates.
    (``parent_noise`` and ``angle_noise`` are for HierCNN and unused here.)
    """

    grad_clip: float = 10.0


@dataclass
class MDNTrainLog(TrainLog):
    """:class:`TrainLog` plus the validation negative log-likelihood per epoch."""

    val_nll: list[float] = field(default_factory=list)


def crops_and_visibility(
    frames: Iterable[Frame],
    *,
    cube_mm: float = 250.0,
    size: int = 64,
    centers: np.ndarray | None = None,
) -> tuple[CropBatch, np.ndarray]:
    """The crops of labelled frames and their visibility labels ``(B, 21)`` bool, in one pass.

    ``centers`` ``(B, 3)`` mm: the crops' centres (None: the depth-only estimate).
    """
    visible: list[np.ndarray] = []

    def tap() -> Iterable[Frame]:
        for i, frame in enumerate(frames):
            if frame.visible is None:
                where = frame.meta.get("source", f"frame {i}")
                raise ValueError(f"{where}: no visibility labels (HMDN training needs them)")
            visible.append(frame.visible)
            yield frame

    batch = CropBatch.from_frames(tap(), cube_mm=cube_mm, size=size, centers=centers)
    return batch, np.stack(visible).astype(bool)


def _visibility(batch: CropBatch, visible: np.ndarray | None, what: str) -> np.ndarray | None:
    if visible is None:
        visible = getattr(batch, "visible", None)
    if visible is None:
        return None
    visible = np.asarray(visible)
    if visible.shape != (len(batch), NUM_JOINTS):
        raise ValueError(
            f"{what} visibility must have shape ({len(batch)}, {NUM_JOINTS}), got {visible.shape}"
        )
    return visible.astype(bool)


@torch.no_grad()
def validation_nll(
    model: _DensityRegressor, batch: CropBatch, visible: np.ndarray | None = None
) -> float:
    """Mean negative log-likelihood per joint of labelled crops (no augmentation)."""
    net = model._check_fitted().eval()
    total = 0.0
    for start in range(0, len(batch), _CHUNK):
        stop = min(start + _CHUNK, len(batch))
        x = torch.from_numpy(batch.images[start:stop, None].astype(np.float32))
        y = torch.from_numpy(batch.joints[start:stop].astype(np.float32))
        v = None if visible is None else torch.from_numpy(visible[start:stop])
        loss = density_loss(net.decode(net(x)), y, v, getattr(model, "loss", "soft"))
        total += float(loss.sum())
    return total / (len(batch) * NUM_JOINTS)


def train_mdn(
    model: _DensityRegressor,
    batch: CropBatch,
    *,
    visible: np.ndarray | None = None,
    val: CropBatch | None = None,
    val_visible: np.ndarray | None = None,
    config: TrainConfig | None = None,
    seed: int | np.random.Generator = 0,
    progress: Callable[[int, float, np.ndarray], None] | None = None,
    checkpoint: str | Path | None = None,
) -> MDNTrainLog:
    """Train an SGN, MDN or HMDN in place on labelled crops; returns the log.

    ``visible`` ``(B, 21)`` are the visibility labels of ``batch`` (required for HMDN,
    ignored by the others). Holds out ``val_fraction`` of ``batch`` unless ``val`` (with
    ``val_visible`` for HMDN) is given; stops after ``patience`` epochs without a lower
    validation NLL and keeps the best weights; writes the best model to ``checkpoint``
    after each improvement (the network in hand keeps its float32 weights; the file
    holds them as float16). ``progress(epoch, loss, val_mm_per_layer)`` is called after
    every epoch, as by :func:`~handsearch.regressors.training.train_cnn`.
    """
    cfg = config or MDNTrainConfig()
    clip = getattr(cfg, "grad_clip", MDNTrainConfig.grad_clip)
    if batch.joints is None:
        raise ValueError("training needs labelled crops (joints)")
    needs_vis = model.kind == "hmdn"
    visible = _visibility(batch, visible, "training")
    if needs_vis and visible is None:
        raise ValueError(
            "HMDN training needs visibility labels: pass visible=(B, 21) "
            "(crops_and_visibility(frames) makes them)"
        )
    gen, order, n_val = seeded_split(len(batch), cfg, seed, split=val is None)
    if order is not None:
        val, batch = batch.subset(order[:n_val]), batch.subset(order[n_val:])
        if visible is not None:
            visible, val_visible = visible[order[n_val:]], visible[order[:n_val]]
    else:
        if val.joints is None:
            raise ValueError("validation needs labelled crops (joints)")
        val_visible = _visibility(val, val_visible, "validation")
        if needs_vis and val_visible is None:
            raise ValueError("HMDN validation needs visibility labels: pass val_visible")
    if not needs_vis:
        visible = val_visible = None
    net = model._build()
    model.net_ = net
    mode = getattr(model, "loss", "soft")
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    images = torch.from_numpy(batch.images[:, None].astype(np.float32))
    joints = torch.from_numpy(batch.joints.astype(np.float32))
    labels = None if visible is None else torch.from_numpy(visible)
    log = MDNTrainLog()

    def batch_loss(idx: torch.Tensor) -> torch.Tensor:
        x, y = augment_batch(images[idx], joints[idx], cfg, gen)
        v = None if labels is None else labels[idx]
        return reduce(density_loss(net.decode(net(x)), y, v, mode))

    def validate() -> tuple[float, np.ndarray]:
        val_nll = validation_nll(model, val, val_visible)
        log.val_nll.append(val_nll)
        return val_nll, layer_errors_mm(model.predict(val), val)

    def save_checkpoint() -> None:
        model.save(checkpoint)

    fit_epochs(
        net, opt, batch_loss, validate, frames=len(images), epochs=cfg.epochs,
        batch_size=cfg.batch_size, patience=cfg.patience, generator=gen, log=log,
        grad_clip=clip, on_improvement=None if checkpoint is None else save_checkpoint,
        progress=progress, lr_schedule=cfg.lr_schedule,
    )  # fmt: skip
    if checkpoint is not None:
        model.save(checkpoint)
    return log
