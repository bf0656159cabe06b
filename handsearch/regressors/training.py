"""Training of the CNN regressors: augmentation, the loop, early stop, spread estimation.

Augmentation (Chapter 6.6.2, :mod:`handsearch.regressors.augment`): in-plane rotation,
translation and scale of the crop, applied to the image (nearest-neighbour, so no depth
is invented at the silhouette) and to the joints alike, every mini-batch anew.
HierCNN's finger networks are trained on ground-truth parents and θ perturbed by
noise, so that they tolerate imperfect earlier layers; HierCNN's palm and Holi_SA are
trained on the sum of their initial and refinement stages' losses (the refinement
reading where the initial stage points). Holi_Derot's two networks are trained one
after the other by :mod:`handsearch.regressors.derot_training`, which uses this
module's pieces.
After training, the Gaussian spread of every joint coordinate is estimated from the
one-step residuals on the held-out frames (earlier layers at the ground truth), i.e.
the spread of the conditional distribution HSO samples from: by default robustly,
1.4826 × their median absolute deviation (``spread="mad"``), since the standard
deviation (``"std"``, the shipped models before the realistic data) is inflated by the
few frames a model gets badly wrong, and HSO then samples most chains too wide — on
realistic third-person frames the MAD halves the palm's spread and takes HS_CO_P from
15.2 to 14.1 mm (11.6 with recombination), 50 frames.
The epochs, early stop and checkpoints are :func:`handsearch.regressors.fit_loop.fit_epochs`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from handsearch.hand.skeleton import FINGERS, LAYERS, NUM_JOINTS
from handsearch.metrics import joint_errors
from handsearch.regressors.augment import ROTATE_DEG, SCALE, TRANSLATE, augment
from handsearch.regressors.base import Context
from handsearch.regressors.cnn import HierCNN, HolisticCNN
from handsearch.regressors.fit_loop import TrainLog, check_lr_schedule, fit_epochs
from handsearch.regressors.holistic_cascade import HoliDerot, HoliSA
from handsearch.regressors.inputs import CropBatch, in_plane_angle, rotation_2d
from handsearch.regressors.transforms import to_patch

__all__ = ["TrainConfig", "TrainLog", "holdout", "layer_errors_mm", "residual_spread", "train_cnn"]


@dataclass
class TrainConfig:
    """Options of a training run (defaults sized for a 2-core CPU)."""

    epochs: int = 30
    batch_size: int = 64
    lr: float = 1e-3
    val_fraction: float = 0.1
    patience: int = 5
    rotate_deg: float = ROTATE_DEG
    translate: float = TRANSLATE
    scale: tuple[float, float] = SCALE
    parent_noise: float = 0.03
    angle_noise: float = 0.1
    own_parents: float = 0.0
    spread: str = "mad"
    lr_schedule: str = "cosine"

    def __post_init__(self) -> None:
        if not 0.0 <= self.own_parents <= 1.0:
            raise ValueError(f"own_parents is a fraction in [0, 1], got {self.own_parents}")
        if self.spread not in SPREADS:
            raise ValueError(f"unknown spread {self.spread!r}; known: {', '.join(SPREADS)}")
        check_lr_schedule(self.lr_schedule)


#: How the proposals' Gaussian spread is estimated from held-out residuals.
SPREADS = ("mad", "std")


def residual_spread(residuals: np.ndarray, how: str = "mad") -> np.ndarray:
    """The spread ``(21, 3)`` of residuals ``(B, 21, 3)``: ``mad`` (1.4826 × the median
    absolute deviation, the σ of the typical frame) or ``std`` (the standard deviation,
    inflated by the frames a model gets badly wrong)."""
    if how == "std":
        return residuals.std(axis=0) + 1e-4
    centre = np.median(residuals, axis=0)
    return 1.4826 * np.median(np.abs(residuals - centre), axis=0) + 1e-4


def layer_errors_mm(pred: np.ndarray, batch: CropBatch) -> np.ndarray:
    """Mean 3D joint error (mm) of each layer for predictions ``(B, 21, 3)`` in crop uvd.

    The per-joint errors are :func:`handsearch.metrics.joint_errors`. A joint whose
    prediction is not finite (a diverged network) has a NaN error, so its layer's mean
    is NaN: a training epoch that predicts NaN counts as no improvement.
    """
    pred = np.asarray(pred, dtype=np.float64)
    finite = np.isfinite(pred).all(axis=-1)
    pred_mm = batch.to_xyz(np.where(finite[..., None], pred, 0.0))
    err = np.where(finite, joint_errors(pred_mm, batch.to_xyz(batch.joints)), np.nan)
    return np.array([err[:, list(layer)].mean() for layer in LAYERS])


def augment_batch(images: torch.Tensor, joints: torch.Tensor, cfg: TrainConfig,
                  gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """A mini-batch warped by :func:`handsearch.regressors.augment.augment`, ``cfg``'s ranges."""
    return augment(images, joints, gen, rotate_deg=cfg.rotate_deg, translate=cfg.translate,
                   scale=cfg.scale)  # fmt: skip


def hier_loss(net, x: torch.Tensor, y: torch.Tensor, cfg: TrainConfig,
              gen: torch.Generator) -> torch.Tensor:  # fmt: skip
    """HierCNN's supervised loss of a minibatch: both palm stages against the labels, and
    each finger layer from noisy true parents and θ (``cfg.parent_noise``, ``angle_noise``),
    or, for a fraction ``cfg.own_parents`` of the fingers, from the network's own estimate
    of the parent (see :func:`_finger_loss`)."""
    initial, refined = net.palm_forward(x)
    palm = y[:, list(LAYERS[0])]
    loss = F.mse_loss(initial, palm) + F.mse_loss(refined, palm)
    return loss + _finger_loss(net, x, y, cfg, gen, refined.detach())


def _finger_loss(net, x, joints, cfg: TrainConfig, gen: torch.Generator,
                 palm: torch.Tensor) -> torch.Tensor:  # fmt: skip
    """Each finger layer's loss given its parents: the truth plus noise or, for a fraction
    ``cfg.own_parents`` of the fingers (the same at all three layers: whole chains), the
    network's own estimate, the refined ``palm`` (``(B, 6, 3)``, detached) for layer 1
    and the layer before's output for layers 2-3. A finger stage so learns to find its
    joint from where the chained hierarchy will put its parent, errors included (the
    chained estimate's fingertips err twice as much as they do from true parents)."""
    n = x.shape[0]
    theta = torch.atan2(joints[:, 3, 0] - joints[:, 0, 0], -(joints[:, 3, 1] - joints[:, 0, 1]))
    loss = x.new_zeros(())
    index = torch.arange(n).repeat_interleave(5)
    finger = torch.arange(5).repeat(n)
    own = palm[:, [c[0] for c in FINGERS]].reshape(-1, 3)
    mine = torch.rand(5 * n, generator=gen) < cfg.own_parents if cfg.own_parents > 0 else None
    for layer in (1, 2, 3):
        parents = [c[layer - 1] for c in FINGERS]
        children = [c[layer] for c in FINGERS]
        parent = joints[:, parents].reshape(-1, 3)
        parent = parent + torch.randn(parent.shape, generator=gen) * cfg.parent_noise
        if mine is not None:
            parent = torch.where(mine[:, None], own, parent)
        th = theta.repeat_interleave(5) + torch.randn(5 * n, generator=gen) * cfg.angle_noise
        pred = net.finger_forward(x, index, parent, th, finger, layer)
        own = pred.detach()
        b = net.b[layer - 1]
        target = to_patch(joints[:, children].reshape(-1, 3), parent, th, b)
        loss = loss + F.mse_loss(to_patch(pred, parent, th, b), target)
    return loss


def _offset_ranges(joints: np.ndarray) -> tuple[float, float, float]:
    """Half-width b of each finger layer: the 99th percentile of |child - parent| in θ's frame."""
    rots = rotation_2d(in_plane_angle(joints))
    out = []
    for layer in (1, 2, 3):
        values = []
        for chain in FINGERS:
            d = joints[:, chain[layer]] - joints[:, chain[layer - 1]]
            uv = np.einsum("nji,nj->ni", rots, d[:, :2])
            values.append(np.abs(np.concatenate([uv, d[:, 2:]], axis=1)))
        out.append(float(np.percentile(np.concatenate(values), 99) * 1.1))
    return tuple(out)


def _one_step_residuals(model, batch: CropBatch) -> np.ndarray:
    """Residuals ``(B, 21, 3)`` of each layer's proposal mean given the true earlier layers."""
    fixed = batch.joints[:, None].astype(np.float64)
    res = np.zeros((len(batch), NUM_JOINTS, 3))
    for layer in range(4):
        ids = list(LAYERS[layer])
        mean = model.propose(batch, Context(layer, fixed)).mean.reshape(len(batch), len(ids), 3)
        res[:, ids] = mean - batch.joints[:, ids]
    return res


def pose_validation(model, val: CropBatch) -> Callable[[], tuple[float, np.ndarray]]:
    """An epoch's validation of a pose regressor: its mean and per-layer error (mm) on ``val``."""

    def validate() -> tuple[float, np.ndarray]:
        val_mm = layer_errors_mm(model.predict(val), val)
        return float(val_mm.mean()), val_mm

    return validate


def set_spread(model, val: CropBatch, spread: str, checkpoint: str | Path | None) -> None:
    """Set ``model``'s proposal spread from its one-step residuals on ``val``; write the
    model to ``checkpoint`` if one is given."""
    model.std_ = residual_spread(_one_step_residuals(model, val), spread)
    if checkpoint is not None:
        model.save(checkpoint)


def spread_checkpoint(
    model, val: CropBatch, spread: str, checkpoint: str | Path | None
) -> Callable[[], None] | None:
    """What a training run does after each improvement: :func:`set_spread` (None: no file)."""
    if checkpoint is None:
        return None
    return lambda: set_spread(model, val, spread, checkpoint)


def seeded_split(
    count: int, cfg: TrainConfig, seed: int | np.random.Generator, split: bool = True
) -> tuple[torch.Generator, np.ndarray | None, int]:
    """Seed a training run from ``seed``: torch's global generator (the networks' initial
    weights), a minibatch generator, and (``split``) the order that holds out
    ``cfg.val_fraction`` of ``count`` crops: ``(generator, order, n_val)``, the first
    ``n_val`` of ``order`` for validation (``None, 0`` without ``split``).

    One home for the draws every network trainer makes, in the same order, so that a
    seed means the same split and the same weights whichever trainer uses it.
    """
    rng = np.random.default_rng(seed)
    torch.manual_seed(int(rng.integers(2**31)))
    gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
    if not split:
        return gen, None, 0
    return gen, rng.permutation(count), max(1, round(cfg.val_fraction * count))


def holdout(
    batch: CropBatch, val: CropBatch | None, cfg: TrainConfig, seed: int | np.random.Generator
) -> tuple[torch.Generator, CropBatch, CropBatch]:
    """The minibatch generator of a training run and its training and validation crops.

    Seeds as :func:`seeded_split` does; holds out ``cfg.val_fraction`` of ``batch``
    unless ``val`` is given. Refuses unlabelled crops.
    """
    if batch.joints is None:
        raise ValueError("training needs labelled crops (joints)")
    gen, order, n_val = seeded_split(len(batch), cfg, seed, split=val is None)
    if order is not None:
        val, batch = batch.subset(order[:n_val]), batch.subset(order[n_val:])
    return gen, batch, val


def train_cnn(
    model: HolisticCNN | HierCNN | HoliSA,
    batch: CropBatch,
    *,
    val: CropBatch | None = None,
    config: TrainConfig | None = None,
    seed: int | np.random.Generator = 0,
    progress: Callable[[int, float, np.ndarray], None] | None = None,
    checkpoint: str | Path | None = None,
    warm_start: bool = False,
) -> TrainLog:
    """Train a HolisticCNN, HierCNN or HoliSA in place on labelled crops; returns the log.

    ``warm_start`` goes on from the trained network in hand (a loaded model: its
    weights, and a HierCNN's output ranges, which its outputs are scaled to) instead of
    a fresh one: new frames fine-tune it.

    Holds out ``val_fraction`` of ``batch`` unless ``val`` is given; stops early after
    ``patience`` epochs without a better mean validation error and keeps the best
    weights; writes the best model to ``checkpoint`` after each improvement (the
    network in hand keeps its float32 weights; the file holds them as float16).
    ``progress(epoch, loss, val_mm_per_layer)`` is called after every epoch.
    """
    cfg = config or TrainConfig()
    if isinstance(model, HoliDerot):
        raise TypeError("a HoliDerot is two networks trained one after the other: train it "
                        "with handsearch.regressors.derot_training.train_holi_derot")  # fmt: skip
    gen, batch, val = holdout(batch, val, cfg, seed)
    hier = isinstance(model, HierCNN)
    if warm_start:
        if getattr(model, "net_", None) is None:
            raise ValueError("a warm start needs a trained model (load one first)")
        net = model.net_
    else:
        if hier:
            model.b = _offset_ranges(batch.joints.astype(np.float64))
        net = model._build()
        model.net_ = net
        model.std_ = np.full((NUM_JOINTS, 3), 0.05)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    images = torch.from_numpy(batch.images[:, None].astype(np.float32))
    joints = torch.from_numpy(batch.joints.astype(np.float32))

    def batch_loss(idx: torch.Tensor) -> torch.Tensor:
        x, y = augment_batch(images[idx], joints[idx], cfg, gen)
        if isinstance(model, HoliSA):  # both stages, as HierCNN's palm
            initial, refined = net(x)
            return F.mse_loss(initial, y) + F.mse_loss(refined, y)
        if not hier:
            out, _ = net(x)
            return F.mse_loss(out, y)
        return hier_loss(net, x, y, cfg, gen)

    log = fit_epochs(
        net, opt, batch_loss, pose_validation(model, val), frames=len(images),
        epochs=cfg.epochs, batch_size=cfg.batch_size, patience=cfg.patience, generator=gen,
        log=TrainLog(), on_improvement=spread_checkpoint(model, val, cfg.spread, checkpoint),
        progress=progress, lr_schedule=cfg.lr_schedule,
    )  # fmt: skip
    set_spread(model, val, cfg.spread, checkpoint)
    return log
