"""Proposal distributions over partial poses: Gaussian, Gaussian mixture, empirical.

A regressor in handsearch does not return one pose: it proposes a distribution over
the next partial pose, which the optimizers search. Every proposal is batched: it
has a ``batch_shape`` (frames, chains, ...) and an event dimension ``dim`` (3 × the
layer's joints), and

* ``sample(m, rng)`` returns ``(*batch_shape, m, dim)``,
* ``mean`` is ``(*batch_shape, dim)``,
* ``log_prob(x)`` takes ``(*batch_shape, n, dim)`` and returns ``(*batch_shape, n)``.

An unbatched proposal has ``batch_shape == ()``: samples ``(m, dim)``. Indexing a
proposal (``p[i]``) selects along its batch axes.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

import numba
import numpy as np
from scipy.special import logsumexp

__all__ = ["Empirical", "Gaussian", "GaussianMixture", "Independent", "Proposal"]

_LOG_2PI = np.log(2 * np.pi)


class Proposal(ABC):
    """A batch of distributions over ``dim``-dimensional partial poses."""

    batch_shape: tuple[int, ...]
    dim: int

    @abstractmethod
    def sample(self, m: int, rng: np.random.Generator | int | None) -> np.ndarray:
        """``m`` samples of each distribution: ``(*batch_shape, m, dim)``."""

    @property
    @abstractmethod
    def mean(self) -> np.ndarray:
        """The mean ``(*batch_shape, dim)``."""

    @abstractmethod
    def log_prob(self, x: np.ndarray) -> np.ndarray:
        """Log densities ``(*batch_shape, n)`` of points ``(*batch_shape, n, dim)``."""

    @abstractmethod
    def __getitem__(self, index: Any) -> Proposal:
        """The proposals selected along the batch axes."""

    def _check_points(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        expected = (*self.batch_shape, x.shape[-2] if x.ndim >= 2 else -1, self.dim)
        if (
            x.ndim != len(self.batch_shape) + 2
            or x.shape[:-2] != self.batch_shape
            or (x.shape[-1] != self.dim)
        ):
            raise ValueError(
                f"points must have shape (*batch_shape, n, dim) = {expected}, got {x.shape}"
            )
        return x

    @staticmethod
    def _check_m(m: int) -> int:
        if int(m) != m or m < 0:
            raise ValueError(f"number of samples must be an integer >= 0, got {m}")
        return int(m)


def _positive(name: str, arr: np.ndarray) -> np.ndarray:
    arr = np.asarray(arr, dtype=np.float64)
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name} must be finite and positive")
    return arr


class Gaussian(Proposal):
    """Diagonal Gaussians: ``mean`` and ``std`` ``(*batch_shape, dim)``."""

    def __init__(self, mean: np.ndarray, std: np.ndarray) -> None:
        mean = np.asarray(mean, dtype=np.float64)
        if mean.ndim < 1 or not np.all(np.isfinite(mean)):
            raise ValueError(f"Gaussian mean must be a finite array (..., dim), got {mean.shape}")
        std = np.broadcast_to(_positive("Gaussian std", std), mean.shape)
        self._mean, self.std = mean, std
        self.batch_shape, self.dim = mean.shape[:-1], mean.shape[-1]

    @property
    def mean(self) -> np.ndarray:
        return self._mean

    def sample(self, m: int, rng: np.random.Generator | int | None) -> np.ndarray:
        m = self._check_m(m)
        rng = np.random.default_rng(rng)
        # float32 draws take half the time; the samples themselves are float64
        noise = rng.standard_normal((*self.batch_shape, m, self.dim), dtype=np.float32)
        return self._mean[..., None, :] + noise * self.std[..., None, :]

    def log_prob(self, x: np.ndarray) -> np.ndarray:
        x = self._check_points(x)
        z = (x - self._mean[..., None, :]) / self.std[..., None, :]
        log_norm = np.log(self.std).sum(axis=-1)[..., None] + 0.5 * self.dim * _LOG_2PI
        return -0.5 * np.sum(z * z, axis=-1) - log_norm

    def __getitem__(self, index: Any) -> Gaussian:
        return Gaussian(self._mean[index], self.std[index])


class GaussianMixture(Proposal):
    """Mixtures of diagonal Gaussians.

    ``weights`` ``(*batch_shape, C)`` (normalised here), ``means`` and ``stds``
    ``(*batch_shape, C, dim)``.
    """

    def __init__(self, weights: np.ndarray, means: np.ndarray, stds: np.ndarray) -> None:
        means = np.asarray(means, dtype=np.float64)
        if means.ndim < 2 or not np.all(np.isfinite(means)):
            raise ValueError(f"mixture means must be finite (..., C, dim), got {means.shape}")
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != means.shape[:-1]:
            raise ValueError(
                f"mixture weights must have shape {means.shape[:-1]}, got {weights.shape}"
            )
        if not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ValueError("mixture weights must be finite and >= 0")
        total = weights.sum(axis=-1, keepdims=True)
        if np.any(total <= 0):
            raise ValueError("mixture weights must not all be zero")
        self.weights = weights / total
        self.means = means
        self.stds = np.broadcast_to(_positive("mixture stds", stds), means.shape)
        self.batch_shape, self.dim = means.shape[:-2], means.shape[-1]

    @property
    def components(self) -> int:
        """Number of mixture components C."""
        return self.means.shape[-2]

    @property
    def mean(self) -> np.ndarray:
        return np.einsum("...c,...cd->...d", self.weights, self.means)

    def sample(self, m: int, rng: np.random.Generator | int | None) -> np.ndarray:
        m = self._check_m(m)
        rng = np.random.default_rng(rng)
        flat_w = self.weights.reshape(-1, self.components)
        cdf = np.cumsum(flat_w, axis=1)
        u = rng.random((flat_w.shape[0], m)) * cdf[:, -1:]
        comp = np.minimum((u[:, :, None] > cdf[:, None, :]).sum(axis=2), self.components - 1)
        means = self.means.reshape(-1, self.components, self.dim)
        stds = self.stds.reshape(-1, self.components, self.dim)
        rows = np.arange(flat_w.shape[0])[:, None]
        noise = rng.standard_normal((flat_w.shape[0], m, self.dim))
        out = means[rows, comp] + noise * stds[rows, comp]
        return out.reshape(*self.batch_shape, m, self.dim)

    def log_prob(self, x: np.ndarray) -> np.ndarray:
        x = self._check_points(x)
        diff = (x[..., :, None, :] - self.means[..., None, :, :]) / self.stds[..., None, :, :]
        log_norm = np.log(self.stds).sum(axis=-1) + 0.5 * self.dim * _LOG_2PI  # (..., C)
        comp = -0.5 * np.sum(diff * diff, axis=-1) - log_norm[..., None, :]
        with np.errstate(divide="ignore"):
            log_w = np.log(self.weights)[..., None, :]
        return logsumexp(comp + log_w, axis=-1)

    def __getitem__(self, index: Any) -> GaussianMixture:
        return GaussianMixture(self.weights[index], self.means[index], self.stds[index])


class Empirical(Proposal):
    """Weighted sample sets ``(*batch_shape, n, dim)``, optionally smoothed by a Gaussian kernel.

    Without a ``bandwidth`` it resamples the stored points (the random forest's leaf
    samples) and has no density; with one it is the kernel density estimate, a
    Gaussian mixture with one component per point.
    """

    def __init__(
        self,
        samples: np.ndarray,
        weights: np.ndarray | None = None,
        bandwidth: float | np.ndarray | None = None,
    ) -> None:
        samples = np.asarray(samples, dtype=np.float64)
        if samples.ndim < 2 or samples.shape[-2] < 1 or not np.all(np.isfinite(samples)):
            raise ValueError(
                f"empirical samples must be a finite (..., n >= 1, dim) array, got {samples.shape}"
            )
        if weights is None:
            weights = np.ones(samples.shape[:-1])
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != samples.shape[:-1] or np.any(weights < 0):
            raise ValueError(f"empirical weights must be >= 0 with shape {samples.shape[:-1]}")
        total = weights.sum(axis=-1, keepdims=True)
        if np.any(total <= 0):
            raise ValueError("empirical weights must not all be zero")
        self.samples, self.weights = samples, weights / total
        self.bandwidth = None if bandwidth is None else _positive("bandwidth", bandwidth)
        self.batch_shape, self.dim = samples.shape[:-2], samples.shape[-1]

    @property
    def mean(self) -> np.ndarray:
        return np.einsum("...n,...nd->...d", self.weights, self.samples)

    def _mixture(self) -> GaussianMixture:
        if self.bandwidth is None:
            raise ValueError(
                "an unsmoothed empirical distribution has no density; give a bandwidth"
            )
        stds = np.broadcast_to(self.bandwidth, self.samples.shape)
        return GaussianMixture(self.weights, self.samples, stds)

    def sample(self, m: int, rng: np.random.Generator | int | None) -> np.ndarray:
        m = self._check_m(m)
        rng = np.random.default_rng(rng)
        if self.bandwidth is not None:
            return self._mixture().sample(m, rng)
        n = self.samples.shape[-2]
        flat_w = self.weights.reshape(-1, n)
        cdf = np.cumsum(flat_w, axis=1)
        u = rng.random((flat_w.shape[0], m)) * cdf[:, -1:]
        pick = np.minimum(_count_below(cdf, u), n - 1)
        rows = np.arange(flat_w.shape[0])[:, None]
        out = self.samples.reshape(-1, n, self.dim)[rows, pick]
        return out.reshape(*self.batch_shape, m, self.dim)

    def log_prob(self, x: np.ndarray) -> np.ndarray:
        return self._mixture().log_prob(x)

    def __getitem__(self, index: Any) -> Empirical:
        bw = self.bandwidth
        if bw is not None and np.ndim(bw) > 1:
            bw = bw[index]
        return Empirical(self.samples[index], self.weights[index], bw)


@numba.njit(cache=True)
def _count_below(cdf: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Per row, how many entries of the nondecreasing ``cdf`` ``(R, n)`` lie below each ``u``.

    The inverse-CDF index of every draw ``u`` ``(R, m)``, by binary search: the same
    numbers as counting ``cdf < u`` (the draw's sample), in O(m log n) per row instead
    of O(m n), which the forests' leaves (hundreds of samples per row) made the cost of
    drawing.
    """
    rows, n = cdf.shape
    out = np.empty(u.shape, dtype=np.int64)
    for r in range(rows):
        for k in range(u.shape[1]):
            lo, hi = 0, n  # first index whose cdf is >= u
            value = u[r, k]
            while lo < hi:
                mid = (lo + hi) // 2
                if cdf[r, mid] < value:
                    lo = mid + 1
                else:
                    hi = mid
            out[r, k] = lo
    return out


class Independent(Proposal):
    """Independent blocks: the product of proposals over consecutive parts of the vector.

    Used for a layer whose fingers are proposed separately (one proposal per finger);
    every part has the same batch shape.
    """

    def __init__(self, parts: Sequence[Proposal]) -> None:
        parts = list(parts)
        if not parts:
            raise ValueError("Independent needs at least one part")
        shapes = {p.batch_shape for p in parts}
        if len(shapes) != 1:
            raise ValueError(f"all parts must share one batch shape, got {sorted(shapes)}")
        self.parts = parts
        self.batch_shape = parts[0].batch_shape
        self.dim = sum(p.dim for p in parts)
        self._bounds = np.cumsum([0] + [p.dim for p in parts])

    @property
    def mean(self) -> np.ndarray:
        return np.concatenate([p.mean for p in self.parts], axis=-1)

    def sample(self, m: int, rng: np.random.Generator | int | None) -> np.ndarray:
        rng = np.random.default_rng(rng)
        return np.concatenate([p.sample(m, rng) for p in self.parts], axis=-1)

    def log_prob(self, x: np.ndarray) -> np.ndarray:
        x = self._check_points(x)
        return sum(
            p.log_prob(x[..., a:b]) for p, a, b in zip(self.parts, self._bounds, self._bounds[1:])
        )

    def __getitem__(self, index: Any) -> Independent:
        return Independent([p[index] for p in self.parts])
