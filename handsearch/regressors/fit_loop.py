"""The epoch loop of the network trainers: minibatches, validation, early stop, checkpoints.

:func:`~handsearch.regressors.training.train_cnn` and
:func:`~handsearch.regressors.mdn_training.train_mdn` differ in their loss and their
validation score only; both hand those to :func:`fit_epochs` as callables. Each epoch
draws a permutation of the training frames from ``generator``, takes one Adam step per
minibatch, then scores the validation frames with the network in eval mode; the best
weights so far are kept (and ``on_improvement`` called, e.g. to write a checkpoint),
and the loop stops after ``patience`` epochs without a lower score.

The learning rate follows ``lr_schedule``: ``constant`` (the optimizer's own), or
``cosine`` — annealed per minibatch from the optimizer's rate to 1 % of it over the
planned ``epochs`` (``torch.optim.lr_scheduler.CosineAnnealingLR``), so the last
epochs take small steps and settle instead of jumping about the minimum.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

__all__ = ["LR_SCHEDULES", "TrainLog", "check_lr_schedule", "fit_epochs"]

#: How the learning rate changes over a training run (:func:`fit_epochs`).
LR_SCHEDULES: tuple[str, ...] = ("constant", "cosine")
#: The cosine schedule's last rate, as a fraction of the first.
COSINE_FLOOR = 0.01


def check_lr_schedule(name: str) -> None:
    """Refuse a learning-rate schedule that is not one of :data:`LR_SCHEDULES`, by name."""
    if name not in LR_SCHEDULES:
        raise ValueError(f"unknown lr_schedule {name!r}; known: {', '.join(LR_SCHEDULES)}")


@dataclass
class TrainLog:
    """Per-epoch training loss and validation error per layer (mm); the best epoch (0-based)."""

    loss: list[float] = field(default_factory=list)
    val_mm: list[list[float]] = field(default_factory=list)
    best_epoch: int = -1


def fit_epochs(
    net: nn.Module,
    optimizer: torch.optim.Optimizer,
    batch_loss: Callable[[torch.Tensor], torch.Tensor],
    validate: Callable[[], tuple[float, np.ndarray]],
    *,
    frames: int,
    epochs: int,
    batch_size: int,
    patience: int,
    generator: torch.Generator,
    log: TrainLog,
    grad_clip: float | None = None,
    on_improvement: Callable[[], None] | None = None,
    progress: Callable[[int, float, np.ndarray], None] | None = None,
    lr_schedule: str = "constant",
    start_score: float | None = None,
) -> TrainLog:
    """Train ``net`` in place for at most ``epochs`` epochs; leaves it at its best weights.

    ``batch_loss(indices)`` is the mean loss of the training frames ``indices`` (called
    with the network in train mode); ``validate()`` returns the score to minimise and the
    validation error per layer (mm), with the network in eval mode. A minibatch's
    gradient norm is clipped to ``grad_clip`` when given. ``on_improvement()`` runs
    after each epoch with a lower score, ``progress(epoch, loss, val_mm)`` after every
    epoch. Fills and returns ``log``; raises ValueError if no epoch has a finite score
    (the network diverged), rather than keep weights no epoch validated, and if there are
    no training ``frames``, ``epochs`` or a ``batch_size`` below 1.

    ``start_score`` (a fine-tune) is the score of the weights ``net`` starts from: an
    epoch must beat it to count as an improvement, and if none does, ``net`` is left at
    its starting weights (``log.best_epoch`` -1).
    """
    for name, value in (("frames", frames), ("epochs", epochs), ("batch_size", batch_size)):
        if value < 1:
            raise ValueError(f"training needs {name} >= 1, got {value}")
    check_lr_schedule(lr_schedule)
    scheduler = None
    if lr_schedule == "cosine":
        steps = epochs * math.ceil(frames / batch_size)
        floor = COSINE_FLOOR * optimizer.param_groups[0]["lr"]
        scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, steps, eta_min=floor)
    best, best_state, stale = math.inf, None, 0
    if start_score is not None:
        best = float(start_score)
        best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
    for epoch in range(epochs):
        net.train()
        perm = torch.randperm(frames, generator=generator)
        total, count = 0.0, 0
        for start in range(0, len(perm), batch_size):
            idx = perm[start : start + batch_size]
            loss = batch_loss(idx)
            optimizer.zero_grad()
            loss.backward()
            if grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(net.parameters(), grad_clip)
            optimizer.step()
            if scheduler is not None:
                scheduler.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        net.eval()
        score, val_mm = validate()
        log.loss.append(total / count)
        log.val_mm.append(val_mm.tolist())
        if score < best:
            best, stale, log.best_epoch = float(score), 0, epoch
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            if on_improvement is not None:
                on_improvement()
        else:
            stale += 1
        if progress:
            progress(epoch, total / count, val_mm)
        if stale >= patience:
            break
    if best_state is None:
        raise ValueError(
            f"training diverged: no epoch of {len(log.loss)} gave a finite validation score"
        )
    net.load_state_dict(best_state)
    net.eval()
    return log
