"""Occlusion-aware density regressors of Chapter 6: SGN, MDN and HMDN.

One network for all three (Chapter 6.5): a small U-Net-like encoder–decoder over the
64×64 crop (pooled to 8×8, decoded back to 32×32 with skip connections), read out
at 8×8 and followed by three fully connected layers, whose output is the
parameters of a density per joint — in normalised crop uvd, isotropic (one σ shared
by u, v and d, as Chapter 6.5 does):

========  ======================================  =====================
model     per joint                               outputs
========  ======================================  =====================
``sgn``   one Gaussian: μ, σ                      21 × (3 + 1)
``mdn``   C + 1 Gaussians: ε, s, π (eq. 6.13)     21 × (C + 1) × (3 + 2)
``hmdn``  w; visible μ, σ; C occluded ε, s, π     21 × (C + 1) × (3 + 2)
========  ======================================  =====================

Chapter 6.5 counts HMDN's output as 21 × C × (3 + 2) + 21, which leaves out the
visible Gaussian's four numbers per joint; with them HMDN has exactly the output of
an MDN with C + 1 components — the pairing the thesis compares (eq. 6.13 maps one
onto the other).

Activations (Chapter 6.4.2): σ = exp(a + (b − a)·sigmoid(x)) keeps every standard
deviation in [``SIGMA_MIN``, ``SIGMA_MAX``] — positive as the exponential of the
thesis makes it, and bounded, so that no batch can drive a density to 0 or ∞;
mixture weights are a softmax (log-softmax in the loss), w a sigmoid.

Every regressor is holistic: ``propose`` returns the density of the layer's joints,
the same for every chain. Models are saved as a ``state_dict`` (float16, see
:mod:`handsearch.regressors.weights`) plus plain metadata and loaded with
``torch.load(weights_only=True)``. Training lives in :mod:`handsearch.regressors.mdn_training`
(:func:`~handsearch.regressors.mdn_training.train_mdn`), which imports this module, not the
other way round.
"""

from __future__ import annotations

import io
import math
from abc import abstractmethod
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from scipy.special import expit
from torch import nn

from handsearch.data.shards import atomic_write_bytes
from handsearch.hand.skeleton import LAYERS, NUM_JOINTS
from handsearch.regressors.base import Context, Regressor
from handsearch.regressors.inference import for_inference
from handsearch.regressors.inputs import CropBatch
from handsearch.regressors.mdn_losses import HMDN_LOSSES, hmdn_nll, mixture_nll, sgn_nll
from handsearch.regressors.occlusion_proposal import OcclusionProposal
from handsearch.regressors.pooling import max_pool
from handsearch.regressors.proposals import Gaussian, GaussianMixture, Independent, Proposal
from handsearch.regressors.weights import loaded_state, stored_state
from handsearch.safe_load import load_model_file

__all__ = ["HMDN", "MDN", "SGN", "DensityNet", "HMDNParams", "MixtureParams", "SGNParams"]

FORMAT = "handsearch-mdn"
VERSION = 1
#: Bounds of every standard deviation, normalised crop units (1 = half the cube, 125 mm).
SIGMA_MIN, SIGMA_MAX = 2e-3, 1.0
#: Every σ of an untrained network is about this (25 mm).
SIGMA_INIT = 0.2
_LOG_MIN, _LOG_MAX = math.log(SIGMA_MIN), math.log(SIGMA_MAX)
_CHUNK = 256  # frames per forward pass at inference (bounds the memory)


def _raw_sigma(sigma: float) -> float:
    """The raw output whose activation is ``sigma`` (the inverse of :func:`log_sigma`)."""
    s = (math.log(sigma) - _LOG_MIN) / (_LOG_MAX - _LOG_MIN)
    return math.log(s / (1 - s))


def log_sigma(raw: torch.Tensor) -> torch.Tensor:
    """``log σ`` from raw outputs: σ = exp(a + (b − a)·sigmoid(raw)), in [SIGMA_MIN, SIGMA_MAX]."""
    return _LOG_MIN + (_LOG_MAX - _LOG_MIN) * torch.sigmoid(raw)


class SGNParams(NamedTuple):
    """SGN's decoded output: ``mean`` ``(B, J, 3)``, ``log_std`` ``(B, J)``."""

    mean: torch.Tensor
    log_std: torch.Tensor


class MixtureParams(NamedTuple):
    """MDN's decoded output: normalised ``log_weights`` ``(B, J, C)``, ``means`` ``(B, J, C, 3)``,
    ``log_stds`` ``(B, J, C)``."""

    log_weights: torch.Tensor
    means: torch.Tensor
    log_stds: torch.Tensor


class HMDNParams(NamedTuple):
    """HMDN's decoded output: ``vis_logit`` ``(B, J)``, visible Gaussian, occluded mixture."""

    vis_logit: torch.Tensor
    mean: torch.Tensor
    log_std: torch.Tensor
    log_weights: torch.Tensor
    means: torch.Tensor
    log_stds: torch.Tensor


def _conv(cin: int, cout: int, k: int = 3) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, padding=k // 2), nn.ReLU())


class UNetTrunk(nn.Module):
    """A U-Net-like encoder–decoder over the crop, read out at 8×8.

    A 5×5 stem at 64×64 pooled to 32×32, then encoder 32 → 16 → 8 (channels ``2w, 4w,
    8w``), decoder 8 → 16 → 32 (``4w, 2w``) with skip connections; the 32×32 decoder map
    pooled to 8×8 joins the bottleneck, and a 1×1 convolution reduces both to ``4w``
    channels: ``features = 4w·64``. Double convolutions only at 16×16 and below — at
    64×64 they cost ten times the rest on a CPU (measured).
    """

    def __init__(self, width: int = 8) -> None:
        super().__init__()
        w = width
        self.stem, self.enc2 = _conv(1, w, 5), _conv(w, 2 * w)
        self.enc3 = nn.Sequential(_conv(2 * w, 4 * w), _conv(4 * w, 4 * w))
        self.bottom = nn.Sequential(_conv(4 * w, 8 * w), _conv(8 * w, 8 * w))
        self.up3, self.dec3 = nn.ConvTranspose2d(8 * w, 4 * w, 2, stride=2), _conv(8 * w, 4 * w)
        self.up2, self.dec2 = nn.ConvTranspose2d(4 * w, 2 * w, 2, stride=2), _conv(4 * w, 2 * w)
        self.readout = _conv(10 * w, 4 * w, 1)
        self.features = 4 * w * 8 * 8

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Flat features ``(B, features)`` of images ``(B, 1, 64, 64)``."""
        e2 = self.enc2(max_pool(self.stem(x)))  # 32×32
        e3 = self.enc3(max_pool(e2))  # 16×16
        b = self.bottom(max_pool(e3))  # 8×8
        d3 = self.dec3(torch.cat([self.up3(b), e3], 1))  # 16×16
        d2 = self.dec2(torch.cat([self.up2(d3), e2], 1))  # 32×32
        return self.readout(torch.cat([max_pool(d2, times=2), b], 1)).flatten(1)


#: Outputs per joint of each head, for C components.
def head_outputs(kind: str, components: int) -> int:
    """Number of network outputs per joint of head ``kind`` with ``components`` = C."""
    if kind == "sgn":
        return 4
    if kind in ("mdn", "hmdn"):
        return (components + 1) * 5
    raise ValueError(f"unknown density head {kind!r}; known: sgn, mdn, hmdn")


class DensityNet(nn.Module):
    """U-Net trunk + three fully connected layers -> the density parameters of 21 joints."""

    def __init__(self, kind: str, components: int = 20, width: int = 8, hidden: int = 256) -> None:
        super().__init__()
        self.kind, self.components = kind, int(components)
        self.per_joint = head_outputs(kind, self.components)
        self.trunk = UNetTrunk(width)
        self.head = nn.Sequential(
            nn.Linear(self.trunk.features, hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, NUM_JOINTS * self.per_joint),
        )  # fmt: skip
        # Every σ starts near SIGMA_INIT: wide enough that each component takes part in
        # the likelihood of the first batches (a narrow start leaves components unused).
        with torch.no_grad():
            bias = self.head[-1].bias.view(NUM_JOINTS, self.per_joint)
            bias[:, self._sigma_slots()] += _raw_sigma(SIGMA_INIT)

    def _sigma_slots(self) -> list[int]:
        """Positions of the raw σ outputs within one joint's outputs."""
        if self.kind == "sgn":
            return [3]
        if self.kind == "mdn":
            return [5 * c + 3 for c in range(self.components + 1)]
        return [4] + [5 + 5 * c + 3 for c in range(self.components)]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Raw outputs ``(B, 21, per_joint)`` of images ``(B, 1, S, S)``."""
        return self.head(self.trunk(x)).view(-1, NUM_JOINTS, self.per_joint)

    def decode(self, raw: torch.Tensor) -> SGNParams | MixtureParams | HMDNParams:
        """The density parameters from raw outputs, with the activations applied."""
        if self.kind == "sgn":
            return SGNParams(raw[..., :3], log_sigma(raw[..., 3]))
        c = self.components
        if self.kind == "mdn":
            comp = raw.view(*raw.shape[:-1], c + 1, 5)
            return MixtureParams(F.log_softmax(comp[..., 4], -1), comp[..., :3],
                                 log_sigma(comp[..., 3]))  # fmt: skip
        comp = raw[..., 5:].reshape(*raw.shape[:-1], c, 5)
        return HMDNParams(raw[..., 0], raw[..., 1:4], log_sigma(raw[..., 4]),
                          F.log_softmax(comp[..., 4], -1), comp[..., :3],
                          log_sigma(comp[..., 3]))  # fmt: skip


def density_loss(
    params: SGNParams | MixtureParams | HMDNParams,
    target: torch.Tensor,
    visible: torch.Tensor | None = None,
    mode: str = "soft",
) -> torch.Tensor:
    """The loss ``(B, J)`` per frame and joint of decoded parameters, targets ``(B, J, 3)``."""
    if isinstance(params, SGNParams):
        return sgn_nll(params.mean, params.log_std, target)
    if isinstance(params, MixtureParams):
        return mixture_nll(params.log_weights, params.means, params.log_stds, target)
    if visible is None:
        raise ValueError("the HMDN loss needs visibility labels")
    return hmdn_nll(*params, target, visible, mode)


def _images(batch: CropBatch) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(batch.images, dtype=np.float32))[:, None]


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().numpy().astype(np.float64)


class _DensityRegressor(Regressor):
    """Options, saving, loading and proposals shared by SGN, MDN and HMDN."""

    kind = ""
    hierarchical = False

    def __init__(
        self, *, components: int = 20, width: int = 8, hidden: int = 256, seed: int = 0
    ) -> None:
        self.components, self.width, self.hidden, self.seed = components, width, hidden, seed
        self.net_: DensityNet | None = None

    def get_params(self) -> dict:
        """The constructor options."""
        return {"components": self.components, "width": self.width, "hidden": self.hidden,
                "seed": self.seed}  # fmt: skip

    def _build(self) -> DensityNet:
        """A fresh (untrained) network of this regressor's kind and options."""
        for key in ("components", "width", "hidden"):
            value = getattr(self, key)
            if int(value) != value or value < 1:
                raise ValueError(
                    f"{type(self).__name__} {key} must be an integer >= 1, got {value}"
                )
        return DensityNet(self.kind, int(self.components), int(self.width), int(self.hidden))

    def _check_fitted(self) -> DensityNet:
        if self.net_ is None:
            raise ValueError(f"{type(self).__name__} is not trained; train it or load a model")
        return self.net_

    # --- saving --------------------------------------------------------------------
    def _meta(self) -> dict:
        return {"format": FORMAT, "version": VERSION, "kind": self.kind, **self.get_params()}

    def save(self, path: str | Path) -> None:
        """``state_dict`` (float16) and plain metadata via ``torch.save``, atomically.

        Only the written copy is rounded: the network in hand is left as it is (a training
        run goes on from it after each checkpoint); :meth:`load` gives the rounded weights.
        """
        net = self._check_fitted()
        buffer = io.BytesIO()
        torch.save({"meta": self._meta(), "state": stored_state(net)}, buffer)
        atomic_write_bytes(path, buffer.getvalue())

    @classmethod
    def load(cls, path: str | Path) -> _DensityRegressor:
        """Load a model written by :meth:`save`; refuses other kinds, versions and shapes."""
        path = Path(path)
        # weights_only; refusals name the file
        blob, meta = load_model_file(path, "handsearch mdn file", FORMAT, VERSION, cls.kind)
        try:
            model = cls._from_meta(meta)
            net = model._build()
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: bad {cls.kind} options in the header ({exc})") from exc
        state = blob.get("state")
        if not isinstance(state, dict):
            raise ValueError(f"{path}: no weights in the file")
        try:
            net.load_state_dict(loaded_state(state))
        except (RuntimeError, AttributeError) as exc:
            raise ValueError(f"{path}: weights do not fit the {cls.kind} network ({exc})") from exc
        model.net_ = net.eval()
        return model

    @classmethod
    def _from_meta(cls, meta: dict) -> _DensityRegressor:
        return cls(**{k: int(meta[k]) for k in ("components", "width", "hidden", "seed")})

    # --- inference -----------------------------------------------------------------
    @torch.no_grad()
    def parameters_of(self, batch: CropBatch) -> SGNParams | MixtureParams | HMDNParams:
        """The decoded density parameters of all 21 joints of every frame (float32 tensors)."""
        net = for_inference(self._check_fitted())
        images = _images(batch)
        parts = [net.decode(net(images[i : i + _CHUNK])) for i in range(0, len(images), _CHUNK)]
        return type(parts[0])(*(torch.cat(field) for field in zip(*parts)))

    def joint_proposal(self, batch: CropBatch, joints: list[int] | tuple[int, ...]) -> Proposal:
        """The density of the given joints ``(B,)`` over ``3·len(joints)`` numbers."""
        return self._proposal(self.parameters_of(batch), list(joints))

    def propose(self, batch: CropBatch, context: Context) -> Proposal:
        """The density of ``LAYERS[context.layer]``, the same for every chain ``(B, N)``."""
        chains = context.chains(len(batch))
        proposal = self.joint_proposal(batch, LAYERS[context.layer])
        return _broadcast_chains(proposal, chains)

    def predict(self, batch: CropBatch) -> np.ndarray:
        """The expectation of every joint ``(B, 21, 3)`` (crop uvd), one network pass."""
        mean = self.joint_proposal(batch, range(NUM_JOINTS)).mean
        return mean.reshape(len(batch), NUM_JOINTS, 3)

    @abstractmethod
    def _proposal(self, params, ids: list[int]) -> Proposal:
        """The proposal over joints ``ids`` of decoded parameters (each model's own head)."""


def _broadcast_chains(p: Proposal, chains: int) -> Proposal:
    """A proposal ``(B,)`` repeated over ``chains`` chains: ``(B, chains)`` (views, no copies)."""

    def rep(a: np.ndarray) -> np.ndarray:
        return np.broadcast_to(a[:, None], (a.shape[0], chains, *a.shape[1:]))

    if isinstance(p, Gaussian):
        return Gaussian(rep(p.mean), rep(p.std))
    if isinstance(p, GaussianMixture):
        return GaussianMixture(rep(p.weights), rep(p.means), rep(p.stds))
    if isinstance(p, Independent):
        return Independent([_broadcast_chains(q, chains) for q in p.parts])
    if isinstance(p, OcclusionProposal):
        return OcclusionProposal(rep(p.visibility), rep(p.visible_mean), rep(p.visible_std),
                                 rep(p.weights), rep(p.means), rep(p.stds))  # fmt: skip
    raise TypeError(f"cannot broadcast a {type(p).__name__}")


class SGN(_DensityRegressor):
    """Single Gaussian network: one isotropic Gaussian per joint (the baseline of Chapter 6.6)."""

    name = "sgn"
    kind = "sgn"

    def __init__(self, *, width: int = 8, hidden: int = 256, seed: int = 0) -> None:
        super().__init__(components=1, width=width, hidden=hidden, seed=seed)

    def get_params(self) -> dict:
        return {"width": self.width, "hidden": self.hidden, "seed": self.seed}

    @classmethod
    def _from_meta(cls, meta: dict) -> SGN:
        return cls(**{k: int(meta[k]) for k in ("width", "hidden", "seed")})

    def _proposal(self, params: SGNParams, ids: list[int]) -> Gaussian:
        n = params.mean.shape[0]
        mean = _np(params.mean[:, ids]).reshape(n, -1)
        std = np.repeat(np.exp(_np(params.log_std[:, ids])), 3, axis=1)
        return Gaussian(mean, std)


class MDN(_DensityRegressor):
    """Mixture density network: C + 1 isotropic Gaussians per joint, no visibility (eq. 6.13).

    ``MDN(components=C)`` has C + 1 Gaussians, the size Chapter 6.6 pairs with an HMDN
    of C occluded components.
    """

    name = "mdn"
    kind = "mdn"

    def _proposal(self, params: MixtureParams, ids: list[int]) -> Independent:
        weights = np.exp(_np(params.log_weights[:, ids]))
        means, stds = _np(params.means[:, ids]), np.exp(_np(params.log_stds[:, ids]))
        parts = [
            GaussianMixture(weights[:, k], means[:, k], np.repeat(stds[:, k, :, None], 3, -1))
            for k in range(len(ids))
        ]
        return Independent(parts)


class HMDN(_DensityRegressor):
    """Hierarchical mixture density network (Chapter 6.4): visibility, then Gaussian or mixture.

    ``loss`` is the training mode, ``soft`` (eqs. 6.10-6.11, default) or ``hard``
    (eqs. 6.8-6.9); ``components`` is C, the occluded mixture's size.

    ``routing`` (an attribute, not stored with the model) says how proposals pick a
    joint's branch: ``"sample"`` (default) draws the visibility from Bernoulli(w) for
    every sample, as Chapter 6.4.3 proposes; ``"threshold"`` uses the visible Gaussian
    where w > 0.5 and the occluded mixture elsewhere (its test-time rule).
    """

    name = "hmdn"
    kind = "hmdn"
    routing = "sample"

    def __init__(self, *, components: int = 20, width: int = 8, hidden: int = 256,
                 seed: int = 0, loss: str = "soft") -> None:  # fmt: skip
        super().__init__(components=components, width=width, hidden=hidden, seed=seed)
        if loss not in HMDN_LOSSES:
            raise ValueError(f"HMDN loss must be one of {', '.join(HMDN_LOSSES)}, got {loss!r}")
        self.loss = loss

    def get_params(self) -> dict:
        return {**super().get_params(), "loss": self.loss}

    @classmethod
    def _from_meta(cls, meta: dict) -> HMDN:
        options = {k: int(meta[k]) for k in ("components", "width", "hidden", "seed")}
        return cls(**options, loss=meta.get("loss"))

    def _proposal(self, params: HMDNParams, ids: list[int]) -> OcclusionProposal:
        w = expit(_np(params.vis_logit[:, ids]))
        if self.routing == "threshold":
            w = (w > 0.5).astype(np.float64)
        elif self.routing != "sample":
            raise ValueError(f"HMDN routing must be 'sample' or 'threshold', got {self.routing!r}")
        return OcclusionProposal(
            w, _np(params.mean[:, ids]), np.exp(_np(params.log_std[:, ids])),
            np.exp(_np(params.log_weights[:, ids])), _np(params.means[:, ids]),
            np.exp(_np(params.log_stds[:, ids])),
        )  # fmt: skip
