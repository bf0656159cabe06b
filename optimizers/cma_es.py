"""Batched CMA-ES: B independent (μ/μ_w, λ)-CMA-ES searches advanced together as arrays.

The algorithm is the standard one of N. Hansen, "The CMA Evolution Strategy: A
Tutorial" (arXiv:1604.00772, 2016), Appendix A (algorithm summary) with the default
parameters of its Table 1, positive recombination weights only. Per problem, with
``(D², B) = eigh(C)`` and z_k ~ N(0, I) drawn per offspring and dimension::

    y_k = B D z_k,   x_k = m + σ y_k                                  (sampling, k = 1..λ)
    <y>_w = Σ_i w_i y_{i:λ}                  (i:λ the i-th best of the λ, i = 1..μ)
    m   <- m + σ <y>_w                                                (c_m = 1)
    p_σ <- (1 - c_σ) p_σ + sqrt(c_σ (2 - c_σ) μ_eff) C^{-1/2} <y>_w
    σ   <- σ exp(c_σ / d_σ (|p_σ| / E|N(0, I)| - 1))
    h_σ  = [|p_σ| / sqrt(1 - (1 - c_σ)^(2(g+1))) < (1.4 + 2 / (d + 1)) E|N(0, I)|]
    p_c <- (1 - c_c) p_c + h_σ sqrt(c_c (2 - c_c) μ_eff) <y>_w
    C   <- (1 + c_1 δ(h_σ) - c_1 - c_μ) C + c_1 p_c p_cᵀ + c_μ Σ_i w_i y_{i:λ} y_{i:λ}ᵀ

with δ(h_σ) = (1 - h_σ) c_c (2 - c_c) (the stall of p_c when σ is growing fast);
C^{-1/2} <y>_w is computed as B <z>_w, which is the same vector. The eigendecomposition
is redone after every update, batched (``np.linalg.eigh`` of each ``(d, d)``, the
batch over Numba's threads): d is at most 15 or so here, where Hansen's lazy update
interval 1 / (10 d (c_1 + c_μ)) is below one generation anyway. After the update that
spends the budget it is left to the next ask, if any (HSO asks none: with λ = 30 and
a budget of 150 that saves one decomposition in six); the condition-number check of
that last update then reads the previous decomposition. ``diagonal=True`` is
sep-CMA (Ros & Hansen, PPSN 2008): C is kept diagonal (B = I), and c_1, c_μ are
multiplied by (d + 2) / 3.

Start, as :mod:`~handsearch.optimizers.cma_package` (the ``cma``-package reference):
m is the mean of the M proposal samples (clipped into the bounds), C = diag(spread²)
with ``spread`` their per-dimension standard deviation (the problem's ``scale`` where
they do not spread: M = 1, or a constant coordinate), σ = ``sigma``. The samples
themselves are not evaluated.

Bounds. Offspring are drawn from the unbounded Gaussian and scored where the protocol
clips them into the bounds, and the update learns from the points as evaluated: for
an offspring that was clipped, y = (x_clipped - m) / σ, z = D^{-1} Bᵀ y, shortened to
the Mahalanobis length |z| <= sqrt(d) + 2d / (d + 2) — Hansen's rule for solutions
that were not sampled from the distribution ("Injecting external solutions into
CMA-ES", arXiv:1110.4181, 2011; ``cma``'s ``repair_genotype``). Learning from the
unclipped samples instead lets σ run away when the optimum lies on a bound (the
samples beyond it all score alike, and their steps pile up in p_σ). The new mean, a
weighted mean of points inside the box, is inside it too (clipped against rounding).

Budget and stopping. Every generation asks λ points per problem; a last generation cut
short by the budget is scored (its best point counts) but not used for the update, as
with ``cma-ref``. A problem meets a termination criterion of ``cma``'s kind — ``tolx``
(σ max(|p_c|, sqrt(diag C)) < 1e-11 in every coordinate), ``tolfun`` (the energies of
the generation and the best energies of the last 10 + ⌈30 d / λ⌉ generations span less
than 1e-11), a condition number of C above 1e14, or a non-finite update — and is then
frozen (its distribution no longer changes; it keeps being sampled, since the batch
advances together). The batch stops when every problem has met one.

Randomness: one ``rng.standard_normal((B, λ, d))`` per generation from the Generator
passed in, so a batch of one consumes exactly the stream a single search would, and
``minimize`` and ``minimize_batch`` of one problem agree. As for ``pso``, problems in a
batch do not interact, but problem b's draws depend on B: a batch does not reproduce
each problem solved alone with another seed.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numba
import numpy as np

from handsearch.optimizers._validation import check_positive
from handsearch.optimizers.protocol import BatchProblem, Optimizer
from handsearch.optimizers.registry import register

__all__ = ["CMAES", "CMAParameters", "default_popsize"]

TOLX = 1e-11
"""tolx: a problem stops when σ max(|p_c|, sqrt(diag C)) is below this in every coordinate."""
TOLFUN = 1e-11
"""tolfun: a problem stops when its recent energies span less than this."""
MAX_CONDITION = 1e14
"""A problem stops when the condition number of its C exceeds this."""


@numba.njit(parallel=True, cache=True)
def _eigh_batch(C, values, vectors):
    """``np.linalg.eigh`` of each matrix of ``C`` ``(B, d, d)``, the batch split over threads.

    The same LAPACK routine as NumPy's (tested: equal results), but NumPy decomposes a
    stack one matrix after another in one thread; for the 400 covariance matrices of an
    HSO layer (d = 15-18) this runs 1.5-2 times faster on two cores.
    """
    for b in numba.prange(C.shape[0]):
        w, v = np.linalg.eigh(C[b])
        values[b] = w
        vectors[b] = v


def default_popsize(d: int) -> int:
    """λ = 4 + ⌊3 ln d⌋, the tutorial's (and ``cma``'s) default population size."""
    return 4 + int(3 * np.log(d))


@dataclass(frozen=True)
class CMAParameters:
    """The strategy parameters of Table 1 of Hansen's tutorial for dimension d and λ.

    ``weights`` are the μ = ⌊λ/2⌋ positive weights w_i ∝ ln((λ+1)/2) - ln i, summing
    to 1; ``mueff`` = 1 / Σ w_i²; ``chi_n`` ≈ E|N(0, I)| = sqrt(d)(1 - 1/(4d) + 1/(21d²)).
    With ``diagonal`` (sep-CMA), c_1 and c_μ are multiplied by (d + 2) / 3.
    """

    dim: int
    popsize: int
    weights: np.ndarray
    mueff: float
    c_sigma: float
    d_sigma: float
    c_c: float
    c_1: float
    c_mu: float
    chi_n: float

    @property
    def mu(self) -> int:
        """μ, the number of parents (offspring with a positive weight)."""
        return len(self.weights)

    @classmethod
    def of(cls, d: int, popsize: int, *, diagonal: bool = False) -> CMAParameters:
        """The defaults for dimension ``d`` and population ``popsize`` (λ >= 2)."""
        mu = popsize // 2
        w = np.log((popsize + 1) / 2) - np.log(np.arange(1, mu + 1))
        w /= w.sum()
        mueff = float(1.0 / np.sum(w**2))
        c_sigma = (mueff + 2) / (d + mueff + 5)
        d_sigma = 1 + 2 * max(0.0, np.sqrt((mueff - 1) / (d + 1)) - 1) + c_sigma
        c_c = (4 + mueff / d) / (d + 4 + 2 * mueff / d)
        alpha_cov = 2.0
        c_1 = alpha_cov / ((d + 1.3) ** 2 + mueff)
        c_mu = alpha_cov * (mueff - 2 + 1 / mueff) / ((d + 2) ** 2 + alpha_cov * mueff / 2)
        if diagonal:  # Ros & Hansen 2008: a diagonal C learns (d + 2) / 3 times faster
            c_1, c_mu = c_1 * (d + 2) / 3, c_mu * (d + 2) / 3
        c_mu = min(1 - c_1, c_mu)
        chi_n = np.sqrt(d) * (1 - 1 / (4 * d) + 1 / (21 * d**2))
        w.setflags(write=False)
        return cls(
            dim=d,
            popsize=popsize,
            weights=w,
            mueff=mueff,
            c_sigma=float(c_sigma),
            d_sigma=float(d_sigma),
            c_c=float(c_c),
            c_1=float(c_1),
            c_mu=float(c_mu),
            chi_n=float(chi_n),
        )


@register("cma")
class CMAES(Optimizer):
    """CMA-ES (Hansen's tutorial), batched, from the mean and spread of the proposal samples."""

    batched = True

    def __init__(
        self, popsize: int | None = None, sigma: float = 1.0, diagonal: bool = False
    ) -> None:
        owner = type(self).__name__
        if popsize is not None and (
            isinstance(popsize, bool) or not isinstance(popsize, numbers.Integral) or popsize < 2
        ):
            raise ValueError(
                f"{owner}: option popsize must be None or an integer >= 2 (λ; μ = λ // 2 "
                f"parents), got {popsize!r}"
            )
        self.popsize = None if popsize is None else int(popsize)
        self.sigma = check_positive(sigma, "sigma", owner)
        if not isinstance(diagonal, bool):
            raise ValueError(f"{owner}: option diagonal must be True or False, got {diagonal!r}")
        self.diagonal = diagonal

    # -- setup -------------------------------------------------------------------------
    def _setup_batch(
        self, batch: BatchProblem, rng: np.random.Generator, budget: int | None
    ) -> None:
        B, M, d = batch.initial.shape
        lam = self.popsize if self.popsize is not None else default_popsize(d)
        self.params_ = CMAParameters.of(d, lam, diagonal=self.diagonal)
        spread = batch.initial.std(axis=1) if M > 1 else np.zeros((B, d))
        spread = np.where(spread > 0, spread, batch.scale)
        self.lower_, self.upper_ = batch.lower, batch.upper
        self.mean_ = np.clip(batch.initial.mean(axis=1), self.lower_, self.upper_)
        self.sigma_ = np.full(B, self.sigma)
        self.C_ = spread[:, :, None] ** 2 * np.eye(d)
        self.p_sigma_ = np.zeros((B, d))
        self.p_c_ = np.zeros((B, d))
        self.generation_ = 0
        self.done_ = np.zeros(B, dtype=bool)
        self._history = np.full((B, 10 + -(-30 * d // lam)), np.nan)  # tolfun's best energies
        self._cut = False
        self._stale = False
        self._decompose()

    def _decompose(self) -> None:
        """``B_`` (eigenvectors, columns) and ``D_`` (sqrt of eigenvalues) of every C."""
        if self.diagonal:
            self.D_ = np.sqrt(np.maximum(np.diagonal(self.C_, axis1=1, axis2=2), 0.0))
            self.B_ = None
            return
        C = np.ascontiguousarray(self.C_, dtype=np.float64)
        values, self.B_ = np.empty(C.shape[:2]), np.empty(C.shape)
        _eigh_batch(C, values, self.B_)
        self.D_ = np.sqrt(np.maximum(values, 0.0))

    # -- ask ---------------------------------------------------------------------------
    def _ask_batch(self) -> np.ndarray:
        if self._stale:
            self._decompose()
            self._stale = False
        B, d = self.mean_.shape
        self._z = self.rng_.standard_normal((B, self.params_.popsize, d))
        self._y = self._z * self.D_[:, None, :]  # rows: (D z_k)ᵀ
        if self.B_ is not None:
            self._y = np.matmul(self._y, self.B_.transpose(0, 2, 1))  # rows: (B D z_k)ᵀ
        self._x = self.mean_[:, None, :] + self.sigma_[:, None, None] * self._y
        return self._x

    # -- tell --------------------------------------------------------------------------
    def _tell_batch(self, X: np.ndarray, F: np.ndarray) -> None:
        if X.shape[1] < self.params_.popsize:  # cut short by the budget: scored, not learnt
            self._cut = True
            return
        p = self.params_
        y, z = self._repaired(X) if self._bounded else (self._y, self._z)
        order = np.argsort(F, axis=1, kind="stable")[:, : p.mu, None]
        y = np.take_along_axis(y, order, axis=1)  # (B, μ, d), best first
        z = np.take_along_axis(z, order, axis=1)
        w = p.weights
        y_w = np.matmul(w, y)  # (B, d); matmul, not einsum: 2-3x faster on these stacks
        z_w = np.matmul(w, z)
        whitened = z_w if self.B_ is None else np.matmul(self.B_, z_w[:, :, None])[:, :, 0]

        mean = np.clip(self.mean_ + self.sigma_[:, None] * y_w, self.lower_, self.upper_)
        p_sigma = (1 - p.c_sigma) * self.p_sigma_ + np.sqrt(
            p.c_sigma * (2 - p.c_sigma) * p.mueff
        ) * whitened
        norm = np.linalg.norm(p_sigma, axis=1)
        sigma = self.sigma_ * np.exp(p.c_sigma / p.d_sigma * (norm / p.chi_n - 1))
        g = self.generation_ + 1
        h_sigma = norm / np.sqrt(1 - (1 - p.c_sigma) ** (2 * g)) < (1.4 + 2 / (p.dim + 1)) * p.chi_n
        p_c = (1 - p.c_c) * self.p_c_ + (h_sigma * np.sqrt(p.c_c * (2 - p.c_c) * p.mueff))[
            :, None
        ] * y_w
        delta = (1 - h_sigma) * p.c_c * (2 - p.c_c)
        if self.B_ is None:
            rank_one = p_c[:, :, None] * np.eye(p.dim) * p_c[:, None, :]
            rank_mu = np.matmul(w, y * y)[:, :, None] * np.eye(p.dim)
        else:
            rank_one = p_c[:, :, None] * p_c[:, None, :]
            rank_mu = np.matmul(y.transpose(0, 2, 1) * w, y)  # Σ_i w_i y_i y_iᵀ
        decay = 1 + p.c_1 * delta - p.c_1 - p.c_mu
        C = decay[:, None, None] * self.C_ + p.c_1 * rank_one + p.c_mu * rank_mu

        finite = (
            np.isfinite(mean).all(axis=1)
            & np.isfinite(sigma)
            & (sigma > 0)
            & np.isfinite(C).all(axis=(1, 2))
        )
        live = ~self.done_ & finite
        self.done_ |= ~finite
        self.mean_ = np.where(live[:, None], mean, self.mean_)
        self.p_sigma_ = np.where(live[:, None], p_sigma, self.p_sigma_)
        self.p_c_ = np.where(live[:, None], p_c, self.p_c_)
        self.sigma_ = np.where(live, sigma, self.sigma_)
        self.C_ = np.where(live[:, None, None], C, self.C_)
        self.generation_ = g
        if self.budget_ is not None and self.budget_ - g * p.popsize < 1:
            self._stale = True  # no generation follows: ask decomposes, should one be asked
        else:
            self._decompose()
        self._check_termination(F, live)

    def _repaired(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(y, z)`` of the points as evaluated: clipped offspring re-expressed, length-limited.

        Offspring that clipping did not move keep their sampled y and z exactly.
        """
        moved = X != self._x  # (B, λ, d): coordinates the bounds clipped
        if not moved.any():
            return self._y, self._z
        y = np.where(moved, (X - self.mean_[:, None, :]) / self.sigma_[:, None, None], self._y)
        with np.errstate(divide="ignore", invalid="ignore"):  # D = 0: a frozen problem
            z = y if self.B_ is None else np.matmul(y, self.B_)  # rows: (Bᵀ y_k)ᵀ
            z = z / self.D_[:, None, :]
            d = self.params_.dim
            limit = np.minimum(1.0, (np.sqrt(d) + 2 * d / (d + 2)) / np.linalg.norm(z, axis=2))
        rows = moved.any(axis=2, keepdims=True)
        limit = np.where(rows, limit[..., None], 1.0)
        return y * limit, np.where(rows, z, self._z) * limit

    def _check_termination(self, F: np.ndarray, live: np.ndarray) -> None:
        """Mark the live problems that meet tolx, tolfun or the condition limit as done."""
        history = self._history
        history[:, (self.generation_ - 1) % history.shape[1]] = F.min(axis=1)
        span = np.maximum(np.nanmax(history, axis=1), F.max(axis=1)) - np.minimum(
            np.nanmin(history, axis=1), F.min(axis=1)
        )
        stds = np.sqrt(np.diagonal(self.C_, axis1=1, axis2=2))
        tolx = (self.sigma_[:, None] * np.maximum(np.abs(self.p_c_), stds) < TOLX).all(axis=1)
        with np.errstate(divide="ignore"):
            condition = (self.D_.max(axis=1) / self.D_.min(axis=1)) ** 2
        self.done_ |= live & ((span < TOLFUN) | tolx | ~(condition <= MAX_CONDITION))

    def _is_stopped(self) -> bool:
        return self._cut or bool(getattr(self, "done_", np.zeros(1, dtype=bool)).all())
