"""HierCNN fine-tuned through its own sampling by policy gradient (thesis, Chapter 7.2.1).

HierCNN is trained layer by layer: each finger network sees the true parent plus a
little noise. HSO uses it otherwise: every layer is drawn from the proposal Gaussian
given the joints drawn before it, so a chain's errors compound down the hierarchy and
no loss ever saw that. Chapter 7.2.1 sketches the remedy — train the hierarchy through
its sampling, with the final pose error as the reward (after Ranzato et al. and Mnih
et al.) — and :func:`finetune_reinforce` is it: REINFORCE with a baseline.

Per minibatch of training crops (augmented as in training), ``samples`` chains per crop
are drawn as HSO draws them (:func:`draw_chains`: the palm from its Gaussian, then each
finger layer from the network's mean given the drawn parents, the model's proposal
spread). A chain's log-probability is the sum of its draws' Gaussian log densities;
its gradient reaches the network's means only — parents and θ are inputs, so the
score-function estimator needs no gradient through the patch sampling. Credit follows
the hierarchy: a palm draw is charged the mean error of the whole chain, a finger
joint's draw the mean error of that finger's joints from its layer on (the only joints
that depend on it). The baseline of a chain is the mean reward of the other chains of
its crop (leave one out); advantages are divided by their minibatch standard deviation.
``anchor`` × the supervised loss of :func:`handsearch.regressors.training.train_cnn`
keeps the means where the noisy reward does not say much.

Validation is what the fine-tune optimises: the mean error (mm) of ``samples`` chains
per held-out crop, drawn from a fixed seed and with the starting spread every epoch, so
that epochs compare with each other and with the model the fine-tune starts from. An
epoch must beat the start to be kept (none does: the model is left as it was); the
spread is then re-estimated from held-out one-step residuals, as for every CNN.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from handsearch.hand.skeleton import FINGERS, LAYERS, NUM_JOINTS
from handsearch.regressors.cnn import HierCNN, HierNet, theta_of
from handsearch.regressors.fit_loop import TrainLog, fit_epochs
from handsearch.regressors.inputs import CropBatch
from handsearch.regressors.training import (
    TrainConfig,
    augment_batch,
    hier_loss,
    holdout,
    set_spread,
)

__all__ = [
    "FinetuneLog",
    "ReinforceConfig",
    "chain_validation",
    "draw_chains",
    "finetune_reinforce",
    "policy_gradient_loss",
]

#: The seed of the validation chains (the same draws every epoch).
VALIDATION_SEED = 12345
#: Held-out crops per forward pass when validating (bounds the patches in memory).
VALIDATION_CHUNK = 128


@dataclass
class ReinforceConfig(TrainConfig):
    """Options of a fine-tune: :class:`TrainConfig`'s (augmentation, split, early stop,
    schedule), smaller steps, ``samples`` chains per crop, the supervised ``anchor``, and
    ``draw_scale``, the training draws' spread as a multiple of the proposal spread
    (below 1: parents nearer the truth, as HSO's search leaves them, than one draw does)."""

    epochs: int = 3
    batch_size: int = 32
    lr: float = 1e-4
    patience: int = 2
    samples: int = 16
    anchor: float = 1.0
    draw_scale: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.samples < 2:
            raise ValueError(f"samples must be >= 2 (the baseline of a chain is the other "
                             f"chains of its crop), got {self.samples}")  # fmt: skip
        if not self.anchor >= 0:
            raise ValueError(f"anchor must be >= 0, got {self.anchor}")
        if not self.draw_scale > 0:
            raise ValueError(f"draw_scale must be > 0, got {self.draw_scale}")


@dataclass
class FinetuneLog(TrainLog):
    """A fine-tune's log: :class:`TrainLog`'s, and the validation of the model it started
    from (``best_epoch`` -1: no epoch beat it, the start was kept)."""

    start_score: float = float("nan")
    start_mm: list[float] = field(default_factory=list)


def draw_chains(
    net: HierNet, x: torch.Tensor, sigma: torch.Tensor, samples: int, gen: torch.Generator
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """``samples`` chains per image drawn down the hierarchy, and their log densities.

    ``x`` ``(n, 1, H, W)`` crops, ``sigma`` ``(21, 3)`` the proposal spread (crop units).
    Returns the chains ``(n, samples, 21, 3)`` (no gradient) and the log densities of
    the draws given the network's means — ``(n, samples)`` for the palm, then
    ``(n, samples, 5)`` per finger layer — which carry the gradient when it is enabled.
    """
    n = x.shape[0]
    palm = list(LAYERS[0])
    _, refined = net.palm_forward(x)
    mean = refined[:, None].expand(n, samples, len(palm), 3)
    draw = mean.detach() + torch.randn(mean.shape, generator=gen) * sigma[palm]
    logps = [_log_density(draw, mean, sigma[palm]).sum((-1, -2))]
    pose = torch.zeros(n, samples, NUM_JOINTS, 3)
    pose[:, :, palm] = draw
    theta = theta_of(pose.reshape(n * samples, NUM_JOINTS, 3)).repeat_interleave(5)
    index = torch.arange(n).repeat_interleave(samples * 5)
    finger = torch.arange(5).repeat(n * samples)
    for layer in (1, 2, 3):
        parents = [chain[layer - 1] for chain in FINGERS]
        children = [chain[layer] for chain in FINGERS]
        parent = pose[:, :, parents].reshape(-1, 3)  # (n * samples * 5, 3), finger fastest
        mean = net.finger_forward(x, index, parent, theta, finger, layer).view(n, samples, 5, 3)
        draw = mean.detach() + torch.randn(mean.shape, generator=gen) * sigma[children]
        logps.append(_log_density(draw, mean, sigma[children]).sum(-1))
        pose[:, :, children] = draw
    return pose, logps


def _log_density(draw: torch.Tensor, mean: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Gaussian log density per coordinate, up to a constant."""
    return -0.5 * ((draw - mean) / sigma) ** 2


def _rewards(chains: torch.Tensor, truth: torch.Tensor) -> list[torch.Tensor]:
    """Each draw's reward: minus the mean error of the joints that depend on it.

    ``chains`` ``(n, k, 21, 3)``, ``truth`` ``(n, 21, 3)``; shaped as :func:`draw_chains`'
    log densities: the palm ``(n, k)`` (every joint), then per layer ``(n, k, 5)`` (the
    finger's joints from that layer on).
    """
    err = torch.linalg.norm(chains - truth[:, None], dim=-1)  # (n, k, 21)
    out = [-err.mean(-1)]
    for layer in (1, 2, 3):
        out.append(-torch.stack([err[:, :, list(chain[layer:])].mean(-1) for chain in FINGERS],
                                dim=-1))  # fmt: skip
    return out


def _advantages(rewards: list[torch.Tensor]) -> list[torch.Tensor]:
    """Rewards minus the mean of the other chains of the same crop (dim 1), over their std."""
    out = []
    for r in rewards:
        k = r.shape[1]
        centred = r - (r.sum(1, keepdim=True) - r) / (k - 1)
        out.append(centred)
    scale = torch.cat([a.reshape(-1) for a in out]).std() + 1e-8
    return [a / scale for a in out]


def policy_gradient_loss(
    net: HierNet, x: torch.Tensor, y: torch.Tensor, sigma: torch.Tensor, samples: int,
    gen: torch.Generator,
) -> torch.Tensor:  # fmt: skip
    """The REINFORCE surrogate of a minibatch: its gradient estimates that of minus the
    expected reward (the chains' hierarchical credit, :func:`_rewards`)."""
    chains, logps = draw_chains(net, x, sigma, samples, gen)
    advantages = _advantages(_rewards(chains, y))
    terms = [-(a.detach() * lp).sum(tuple(range(1, lp.ndim))).mean() / samples
             for a, lp in zip(advantages, logps)]  # fmt: skip
    return torch.stack(terms).sum()


def chain_validation(
    model: HierCNN, val: CropBatch, samples: int, seed: int = VALIDATION_SEED,
    scale: float = 1.0,
) -> Callable[[], tuple[float, np.ndarray]]:  # fmt: skip
    """An epoch's validation: the mean and per-layer error (mm) of ``samples`` chains
    per crop of ``val``, drawn from ``seed`` (the same draws every epoch) with ``scale``
    × the model's spread at the start."""
    images = torch.from_numpy(val.images[:, None].astype(np.float32))
    truth_mm = val.to_xyz(val.joints)[:, None]
    sigma = torch.from_numpy(model.std_.astype(np.float32)) * scale  # the start's spread

    @torch.no_grad()  # the caller's loop runs it with gradients on: no graph, the fast sampler
    def validate() -> tuple[float, np.ndarray]:
        gen = torch.Generator().manual_seed(seed)
        chains = np.concatenate([
            draw_chains(model.net_, images[i:i + VALIDATION_CHUNK], sigma, samples, gen)[0]
            .numpy() for i in range(0, len(images), VALIDATION_CHUNK)
        ])  # fmt: skip
        err = np.linalg.norm(val.to_xyz(chains.astype(np.float64)) - truth_mm, axis=-1)
        per_layer = np.array([err[..., list(layer)].mean() for layer in LAYERS])
        return float(err.mean()), per_layer

    return validate


def finetune_reinforce(
    model: HierCNN,
    batch: CropBatch,
    *,
    val: CropBatch | None = None,
    config: ReinforceConfig | None = None,
    seed: int | np.random.Generator = 0,
    progress: Callable[[int, float, np.ndarray], None] | None = None,
    checkpoint: str | Path | None = None,
) -> FinetuneLog:
    """Fine-tune a trained HierCNN in place by REINFORCE on labelled crops; returns the log.

    Holds out ``val_fraction`` of ``batch`` unless ``val`` is given; validates, stops
    early and checkpoints as :func:`~handsearch.regressors.training.train_cnn` does, on
    the chains' error (:func:`chain_validation`); the spread is re-estimated at the end.
    ``progress(epoch, loss, val_mm_per_layer)`` is called after every epoch.
    """
    cfg = config or ReinforceConfig()
    if not isinstance(model, HierCNN) or model.net_ is None or model.std_ is None:
        raise ValueError("the policy-gradient fine-tune starts from a trained HierCNN")
    gen, batch, val = holdout(batch, val, cfg, seed)
    validate = chain_validation(model, val, cfg.samples, scale=cfg.draw_scale)
    start_score, start_mm = validate()
    if progress:
        progress(-1, float("nan"), start_mm)  # the model as it starts: epoch -1
    net = model.net_.train()
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    images = torch.from_numpy(batch.images[:, None].astype(np.float32))
    joints = torch.from_numpy(batch.joints.astype(np.float32))
    sigma = torch.from_numpy(model.std_.astype(np.float32)) * cfg.draw_scale

    def batch_loss(idx: torch.Tensor) -> torch.Tensor:
        x, y = augment_batch(images[idx], joints[idx], cfg, gen)
        loss = policy_gradient_loss(net, x, y, sigma, cfg.samples, gen)
        if cfg.anchor > 0:
            loss = loss + cfg.anchor * hier_loss(net, x, y, cfg, gen)
        return loss

    save = None if checkpoint is None else (lambda: model.save(checkpoint))
    log = fit_epochs(
        net, opt, batch_loss, validate, frames=len(images), epochs=cfg.epochs,
        batch_size=cfg.batch_size, patience=cfg.patience, generator=gen,
        log=FinetuneLog(start_score=start_score, start_mm=start_mm.tolist()),
        on_improvement=save, progress=progress, lr_schedule=cfg.lr_schedule,
        start_score=start_score,
    )  # fmt: skip
    set_spread(model, val, cfg.spread, checkpoint)
    return log
