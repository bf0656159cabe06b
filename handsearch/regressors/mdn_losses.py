"""Negative log-likelihoods of SGN, MDN and HMDN (Chapter 6.4.3, eqs. 6.6-6.11, 6.13).

Every density here is per joint and isotropic in 3D (one σ per Gaussian, shared by
u, v and d, as Chapter 6.5 does to keep the output small). The functions take the
*decoded* network outputs in log space — ``log σ``, log mixture weights, the
visibility logit — so that each log density is a sum of finite terms and mixtures
are combined with log-sum-exp; nothing is exponentiated and then logged again.
They compute in float64 (the inputs are cast; gradients flow back to float32
networks), and the squared distance in a Gaussian's exponent is capped at 10¹²
(|y − μ| > 10⁶ σ, far outside any crop), so no loss and no gradient can overflow.
Each returns the loss per frame and joint ``(B, J)``; :func:`reduce` averages it.

HMDN's two training modes:

* ``hard`` (eqs. 6.6-6.9): the visibility label picks the branch,
  ``L = BCE(w, v) + v·NLL_visible + (1 - v)·NLL_occluded``;
* ``soft`` (eqs. 6.10-6.11, the default): the branch losses are weighted by the
  predicted ``w`` instead of the label. The thesis derives the weights as the mean of
  visibility samples drawn from Bernoulli(w); drawn samples carry no gradient, so the
  weights are ``w`` *detached*: w itself is learned from the visibility loss alone and
  cannot trade the labels for likelihood (which would turn HMDN into an MDN, eq. 6.12).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

__all__ = [
    "HMDN_LOSSES",
    "gaussian_log_prob",
    "hmdn_nll",
    "mixture_log_prob",
    "mixture_nll",
    "reduce",
    "sgn_nll",
]

#: The two HMDN training modes; ``soft`` is the default.
HMDN_LOSSES = ("soft", "hard")

_LOG_2PI = math.log(2 * math.pi)
_MAX_Z2 = 1e12  # squared Mahalanobis distance at which a Gaussian's log density stops


def _f64(*tensors: torch.Tensor) -> list[torch.Tensor]:
    return [t.to(torch.float64) for t in tensors]


def gaussian_log_prob(
    target: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor
) -> torch.Tensor:
    """``log N(target; mean, σ² I₃)`` for targets ``(..., 3)`` and ``log σ`` ``(...)``."""
    dim = target.shape[-1]
    z = (target - mean) * torch.exp(-log_std)[..., None]
    # Capped where no label can be (|y - μ| > 10⁶ σ): beyond, neither the loss nor the
    # float32 gradient it sends back to the network can overflow.
    z2 = torch.clamp((z * z).sum(-1), max=_MAX_Z2)
    return -0.5 * z2 - dim * log_std - 0.5 * dim * _LOG_2PI


def mixture_log_prob(
    target: torch.Tensor, log_weights: torch.Tensor, means: torch.Tensor, log_stds: torch.Tensor
) -> torch.Tensor:
    """``log Σ_c π_c N(target; ε_c, s_c² I₃)``: targets ``(B, J, 3)``, components ``(B, J, C…)``.

    ``log_weights`` must be normalised (a ``log_softmax``).
    """
    comp = gaussian_log_prob(target[..., None, :], means, log_stds)  # (B, J, C)
    return torch.logsumexp(log_weights + comp, dim=-1)


def sgn_nll(mean: torch.Tensor, log_std: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """SGN: ``-log N(y; μ, σ² I)`` per frame and joint.

    ``mean`` ``(B, J, 3)``, ``log_std`` ``(B, J)``.
    """
    mean, log_std, target = _f64(mean, log_std, target)
    return -gaussian_log_prob(target, mean, log_std)


def mixture_nll(
    log_weights: torch.Tensor, means: torch.Tensor, log_stds: torch.Tensor, target: torch.Tensor
) -> torch.Tensor:
    """MDN (eq. 6.13): ``-log Σ_c π_c N(y; ε_c, s_c² I)`` per frame and joint.

    ``log_weights`` ``(B, J, C)`` normalised, ``means`` ``(B, J, C, 3)``, ``log_stds``
    ``(B, J, C)``, ``target`` ``(B, J, 3)``.
    """
    log_weights, means, log_stds, target = _f64(log_weights, means, log_stds, target)
    return -mixture_log_prob(target, log_weights, means, log_stds)


def hmdn_nll(
    vis_logit: torch.Tensor,
    mean: torch.Tensor,
    log_std: torch.Tensor,
    log_weights: torch.Tensor,
    means: torch.Tensor,
    log_stds: torch.Tensor,
    target: torch.Tensor,
    visible: torch.Tensor,
    mode: str = "soft",
) -> torch.Tensor:
    """HMDN loss per frame and joint: ``L_vis + L_single + L_multi`` (eqs. 6.6-6.11).

    ``vis_logit`` ``(B, J)`` (w = sigmoid), the visible Gaussian ``mean`` ``(B, J, 3)``
    and ``log_std`` ``(B, J)``, the occluded mixture as in :func:`mixture_nll`,
    ``visible`` ``(B, J)`` the 0/1 labels; ``mode`` ``soft`` (default) or ``hard``.
    """
    if mode not in HMDN_LOSSES:
        raise ValueError(f"HMDN loss must be one of {', '.join(HMDN_LOSSES)}, got {mode!r}")
    vis_logit, mean, log_std, log_weights, means, log_stds, target = _f64(
        vis_logit, mean, log_std, log_weights, means, log_stds, target
    )
    v = visible.to(torch.float64)
    # eq. 6.7 from the logit: log w = logsigmoid(l), log(1 - w) = logsigmoid(-l)
    l_vis = F.binary_cross_entropy_with_logits(vis_logit, v, reduction="none")
    nll_single = -gaussian_log_prob(target, mean, log_std)
    nll_multi = -mixture_log_prob(target, log_weights, means, log_stds)
    if mode == "hard":  # eqs. 6.8-6.9; where(), not v * nll, so 0 · inf can never occur
        branch = torch.where(v > 0.5, nll_single, nll_multi)
    else:  # eqs. 6.10-6.11
        w = torch.sigmoid(vis_logit).detach()
        branch = w * nll_single + (1 - w) * nll_multi
    return l_vis + branch


def reduce(per_joint: torch.Tensor) -> torch.Tensor:
    """The training objective: the mean over frames and joints of a ``(B, J)`` loss."""
    return per_joint.mean()
