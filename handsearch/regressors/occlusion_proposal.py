"""The HMDN proposal: per joint, visible with probability w, then a Gaussian or a mixture.

Chapter 6.4's two-level hierarchy as a :class:`Proposal` over K independent joints
(``dim = 3K``, joint-major like every layer proposal). For joint k,

    p(y) = w·N(y; μ, σ²) + (1 - w)·Σ_c π_c N(y; ε_c, s_c²)        (eq. 6.12)

and a sample first draws the visibility v ~ Bernoulli(w) (eq. 6.1), then the location
from the visible Gaussian (v = 1, eq. 6.2) or the occluded mixture (v = 0, eq. 6.3) —
the sampling of Chapter 6.4.3. :meth:`OcclusionProposal.sample_with_visibility`
also returns the drawn v.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import logsumexp

from handsearch.regressors.proposals import Proposal

__all__ = ["OcclusionProposal"]

_LOG_2PI = np.log(2 * np.pi)


def _finite(name: str, arr: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def _stds(name: str, std: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Standard deviations broadcast to ``shape``: one per Gaussian ``(...)`` or per coordinate."""
    std = np.asarray(std, dtype=np.float64)
    if std.shape == shape[:-1]:
        std = std[..., None]
    if not np.all(np.isfinite(std)) or np.any(std <= 0):
        raise ValueError(f"{name} must be finite and positive")
    try:
        return np.broadcast_to(std, shape)
    except ValueError:
        raise ValueError(
            f"{name} has shape {std.shape}, expected {shape[:-1]} or {shape}"
        ) from None


def _log_normal(x: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """Diagonal Gaussian log densities over the last axis (arrays broadcast)."""
    z = (x - mean) / std
    return -0.5 * np.sum(z * z, axis=-1) - np.log(std).sum(axis=-1) - 0.5 * x.shape[-1] * _LOG_2PI


class OcclusionProposal(Proposal):
    """K independent joints, each a visible Gaussian or an occluded mixture (Chapter 6.4).

    ``visibility`` w ``(*batch, K)`` in [0, 1]; the visible Gaussians ``mean``
    ``(*batch, K, 3)`` and ``std`` ``(*batch, K)`` (one σ per joint) or
    ``(*batch, K, 3)``; the occluded mixtures ``weights`` ``(*batch, K, C)``
    (normalised here), ``means`` ``(*batch, K, C, 3)`` and ``stds`` ``(*batch, K, C)``
    or ``(*batch, K, C, 3)``. Batch shape ``batch``, ``dim = 3K``.
    """

    def __init__(
        self,
        visibility: np.ndarray,
        mean: np.ndarray,
        std: np.ndarray,
        weights: np.ndarray,
        means: np.ndarray,
        stds: np.ndarray,
    ) -> None:
        mean = _finite("visible means", np.asarray(mean, dtype=np.float64))
        if mean.ndim < 2:
            raise ValueError(f"visible means must have shape (..., K, 3), got {mean.shape}")
        batch_k = mean.shape[:-1]
        w = np.asarray(visibility, dtype=np.float64)
        if w.shape != batch_k:
            raise ValueError(f"visibility must have shape {batch_k}, got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any((w < 0) | (w > 1)):
            raise ValueError("visibility probabilities must lie in [0, 1]")
        means = _finite("occluded means", np.asarray(means, dtype=np.float64))
        if (
            means.ndim != mean.ndim + 1
            or means.shape[:-2] != batch_k
            or (means.shape[-1] != mean.shape[-1])
        ):
            raise ValueError(
                f"occluded means must have shape {(*batch_k, 'C', mean.shape[-1])}, "
                f"got {means.shape}"
            )
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != means.shape[:-1]:
            raise ValueError(
                f"occluded weights must have shape {means.shape[:-1]}, got {weights.shape}"
            )
        if not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ValueError("occluded mixture weights must be finite and >= 0")
        total = weights.sum(axis=-1, keepdims=True)
        if np.any(total <= 0):
            raise ValueError("occluded mixture weights must not all be zero")
        self.visibility = w
        self.visible_mean = mean
        self.visible_std = _stds("visible stds", std, mean.shape)
        self.weights = weights / total
        self.means = means
        self.stds = _stds("occluded stds", stds, means.shape)
        self.batch_shape = batch_k[:-1]
        self.joints = batch_k[-1]
        self.dim = self.joints * mean.shape[-1]

    @property
    def components(self) -> int:
        """Number C of components of each occluded mixture."""
        return self.means.shape[-2]

    @property
    def mean(self) -> np.ndarray:
        """The expectation ``w μ + (1 - w) Σ_c π_c ε_c`` of every joint, flattened."""
        occluded = np.einsum("...c,...cd->...d", self.weights, self.means)
        w = self.visibility[..., None]
        return (w * self.visible_mean + (1 - w) * occluded).reshape(*self.batch_shape, self.dim)

    def sample_with_visibility(
        self, m: int, rng: np.random.Generator | int | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``m`` samples ``(*batch, m, 3K)`` and the visibility drawn for each, ``(*batch, m, K)``.

        ``v = 1`` where the joint was drawn from its visible Gaussian.
        """
        m = self._check_m(m)
        rng = np.random.default_rng(rng)
        k, c, d = self.joints, self.components, self.visible_mean.shape[-1]
        n = int(np.prod(self.batch_shape, dtype=np.int64))
        rows = np.arange(n * k).reshape(n, 1, k)  # one row per distribution and joint
        visible = rng.random((n, m, k)) < self.visibility.reshape(n, 1, k)
        # the occluded component by inverse CDF (C is small: comparing beats a search)
        cdf = np.cumsum(self.weights.reshape(n, 1, k, c), axis=-1)
        u = rng.random((n, m, k, 1)) * cdf[..., -1:]
        comp = (u > cdf).sum(axis=-1)
        comp = np.where(visible, c, np.minimum(comp, c - 1))  # component c: the visible one
        table = np.concatenate([self.means.reshape(n * k, c, d),
                                self.visible_mean.reshape(n * k, 1, d)], axis=1)  # fmt: skip
        spread = np.concatenate([self.stds.reshape(n * k, c, d),
                                 self.visible_std.reshape(n * k, 1, d)], axis=1)  # fmt: skip
        pick = (rows * (c + 1) + comp).ravel()
        # float32 draws take half the time (as in Gaussian.sample); samples are float64
        noise = rng.standard_normal((n * m * k, d), dtype=np.float32)
        out = np.take(table.reshape(-1, d), pick, axis=0)
        out += noise * np.take(spread.reshape(-1, d), pick, axis=0)
        samples = out.reshape(*self.batch_shape, m, k * d)
        return samples, visible.reshape(*self.batch_shape, m, k)

    def sample(self, m: int, rng: np.random.Generator | int | None) -> np.ndarray:
        return self.sample_with_visibility(m, rng)[0]

    def joint_log_prob(self, x: np.ndarray) -> np.ndarray:
        """Per-joint log densities ``(*batch, n, K)`` of points ``(*batch, n, 3K)``."""
        x = self._check_points(x)
        d = self.visible_mean.shape[-1]
        y = x.reshape(*x.shape[:-1], self.joints, d)  # (*batch, n, K, d)
        with np.errstate(divide="ignore"):
            log_w, log_not_w = np.log(self.visibility), np.log1p(-self.visibility)
            log_pi = np.log(self.weights)
        vis = _log_normal(y, self.visible_mean[..., None, :, :], self.visible_std[..., None, :, :])
        comp = _log_normal(y[..., None, :], self.means[..., None, :, :, :],
                           self.stds[..., None, :, :, :])  # (*batch, n, K, C)  # fmt: skip
        occ = logsumexp(comp + log_pi[..., None, :, :], axis=-1)
        return np.logaddexp(vis + log_w[..., None, :], occ + log_not_w[..., None, :])

    def log_prob(self, x: np.ndarray) -> np.ndarray:
        return self.joint_log_prob(x).sum(axis=-1)

    def __getitem__(self, index: Any) -> OcclusionProposal:
        return OcclusionProposal(
            self.visibility[index], self.visible_mean[index], self.visible_std[index],
            self.weights[index], self.means[index], self.stds[index],
        )  # fmt: skip
