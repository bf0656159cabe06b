"""Training of Holi_Derot (Fig. 4.10): the rotation classifier, then the upright network.

The two networks are trained one after the other, each with the epochs, early stop and
learning-rate schedule of :func:`handsearch.regressors.fit_loop.fit_epochs`:

1. the classifier, by cross-entropy over the 60 bins
   (:data:`~handsearch.regressors.holistic_cascade.ANGLE_BINS`) of the true in-plane
   angle θ, on crops augmented as the other CNNs' are
   (:mod:`handsearch.regressors.augment`: the random rotation widens the range of θ it
   sees); its score is the mean absolute angular error on the held-out frames;
2. the holistic network, on crops turned upright by the **true** angle plus an error
   drawn from the classifier's errors measured on the held-out frames (with random scale
   and shift as augmentation), in one warp, the warp inference makes.

Why the true angle plus the measured error, and not the classifier's predictions on the
training frames (the thesis' other option): the classifier has fit those frames, so its
errors there are smaller than on frames it has not seen, and the upright network would
learn to live with errors smaller than it meets at test time; the held-out errors are
the ones it meets, their heavy tail (a hand read upside down) included, and a fresh draw
per minibatch shows each crop at many plausible misalignments instead of one.
The held-out frames also choose the epoch of each network; only the distribution of the
classifier's errors on them, not their images, enters the second network's training.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from handsearch.hand.skeleton import NUM_JOINTS
from handsearch.regressors.augment import warp
from handsearch.regressors.cnn import theta_of
from handsearch.regressors.fit_loop import TrainLog, fit_epochs
from handsearch.regressors.holistic_cascade import HoliDerot, angle_bin, wrap_angle
from handsearch.regressors.inputs import CropBatch
from handsearch.regressors.training import (
    TrainConfig,
    augment_batch,
    holdout,
    pose_validation,
    set_spread,
    spread_checkpoint,
)

__all__ = ["angle_errors", "train_holi_derot"]


def _tensors(batch: CropBatch) -> tuple[torch.Tensor, torch.Tensor]:
    return (torch.from_numpy(batch.images[:, None].astype(np.float32)),
            torch.from_numpy(batch.joints.astype(np.float32)))  # fmt: skip


@torch.no_grad()
def angle_errors(model: HoliDerot, batch: CropBatch) -> torch.Tensor:
    """The classifier's signed errors ``(B,)`` (rad, wrapped) on labelled crops."""
    images, joints = _tensors(batch)
    net = model._check_fitted().eval()
    return wrap_angle(net.angle.predict(images) - theta_of(joints))


def _upright(
    images: torch.Tensor, joints: torch.Tensor, errors: torch.Tensor, cfg: TrainConfig,
    gen: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """Crops and joints turned upright by θ plus a drawn classifier error, scaled, shifted."""
    n = images.shape[0]
    theta = theta_of(joints) + errors[torch.randint(len(errors), (n,), generator=gen)]
    lo, hi = cfg.scale
    factor = lo + torch.rand(n, generator=gen) * (hi - lo)
    shift = (torch.rand(n, 2, generator=gen) * 2 - 1) * cfg.translate
    return warp(images, joints, -theta, factor, shift)


def train_holi_derot(
    model: HoliDerot,
    batch: CropBatch,
    *,
    val: CropBatch | None = None,
    config: TrainConfig | None = None,
    seed: int | np.random.Generator = 0,
    progress: Callable[[int, float, np.ndarray], None] | None = None,
    angle_progress: Callable[[int, float, np.ndarray], None] | None = None,
    checkpoint: str | Path | None = None,
) -> TrainLog:
    """Train a HoliDerot in place, classifier first; returns the upright network's log.

    As :func:`~handsearch.regressors.training.train_cnn`: holds out
    ``val_fraction`` of ``batch`` unless ``val`` is given, stops each network early,
    writes the model to ``checkpoint`` after each improvement of the second network
    (the first alone is no model) and sets the proposals' spread from the held-out
    residuals. ``angle_progress(epoch, loss, [error_deg])`` follows the classifier's
    epochs, ``progress(epoch, loss, val_mm_per_layer)`` the upright network's;
    ``model.angle_error_deg`` is the classifier's held-out spread.
    """
    cfg = config or TrainConfig()
    gen, batch, val = holdout(batch, val, cfg, seed)
    net = model._build()
    model.net_ = net
    model.std_ = np.full((NUM_JOINTS, 3), 0.05)
    images, joints = _tensors(batch)

    def angle_loss(idx: torch.Tensor) -> torch.Tensor:
        x, y = augment_batch(images[idx], joints[idx], cfg, gen)
        return F.cross_entropy(net.angle(x), angle_bin(theta_of(y), net.angle.bins))

    def angle_validate() -> tuple[float, np.ndarray]:
        error = math.degrees(float(angle_errors(model, val).abs().mean()))
        return error, np.array([error])

    fit_epochs(
        net.angle, torch.optim.Adam(net.angle.parameters(), lr=cfg.lr), angle_loss,
        angle_validate, frames=len(images), epochs=cfg.epochs, batch_size=cfg.batch_size,
        patience=cfg.patience, generator=gen, log=TrainLog(), progress=angle_progress,
        lr_schedule=cfg.lr_schedule,
    )  # fmt: skip
    errors = angle_errors(model, val)
    centre = errors.median()
    model.angle_error_deg = math.degrees(1.4826 * float((errors - centre).abs().median()))

    def pose_loss(idx: torch.Tensor) -> torch.Tensor:
        x, y = _upright(images[idx], joints[idx], errors, cfg, gen)
        out, _ = net.pose(x)
        return F.mse_loss(out, y)

    log = fit_epochs(
        net.pose, torch.optim.Adam(net.pose.parameters(), lr=cfg.lr), pose_loss,
        pose_validation(model, val), frames=len(images), epochs=cfg.epochs,
        batch_size=cfg.batch_size, patience=cfg.patience, generator=gen, log=TrainLog(),
        on_improvement=spread_checkpoint(model, val, cfg.spread, checkpoint),
        progress=progress, lr_schedule=cfg.lr_schedule,
    )  # fmt: skip
    net.eval()
    set_spread(model, val, cfg.spread, checkpoint)
    return log
